"""The replay pipeline: frame -> panorama -> filtered -> descriptor -> localization -> map.

:class:`Pipeline` has one verb, :meth:`Pipeline.process`, called once per frame. It talks to
a :class:`~appmap.viz.sinks.Sink` after each frame; it never imports a viewer.

Two modes:

* **mapping** (no reference map): each frame is first localized against the map built so far
  (its best earlier nodes: place recognition along the way), then inserted as a new node.
* **localization** (a reference map): each frame is localized against the fixed map.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from appmap.config import ProcessConfig
from appmap.descriptors.base import Descriptor, DescriptorBatch
from appmap.image.camera import CameraModel
from appmap.image.filters import make_filter
from appmap.image.unwarp import Unwarper
from appmap.errors import AppmapError
from appmap.localize.localizer import Localization, Localizer
from appmap.localize.sequence import SequenceLocalizer
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import SpectralVerifier

if TYPE_CHECKING:
    from appmap.mapping.topomap import TopologicalMap
from appmap.mapping.mapfile import MapData
from appmap.records import Frame, Pose2D
from appmap.viz.sinks import FrameResult, MapSnapshot, NullSink, Sink

__all__ = ["DescribedBlock", "FrameDescriber", "Pipeline", "Preprocessor", "angle_diff_deg"]


def angle_diff_deg(a_rad: float, b_rad: float) -> float:
    """a - b wrapped to (-180, 180] degrees."""
    return math.degrees(math.remainder(a_rad - b_rad, 2 * math.pi))


class Preprocessor:
    """Frame pixels -> (unwarped panorama, filtered panorama) at the working size."""

    def __init__(self, config: ProcessConfig, camera: CameraModel) -> None:
        self.unwarp = Unwarper(camera, config.working)
        self.filter = make_filter(config.filter, (config.working.rows, config.working.cols),
                                  camera.elevation_max_deg - camera.elevation_min_deg)

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        panorama = self.unwarp(image)
        return panorama, self.filter(panorama[None])[0]


@dataclass(frozen=True)
class DescribedBlock:
    """A block of frames after the image stages.

    panoramas, filtered : (b, rows, cols) float32 unwarped and filtered panoramas
    batch : the descriptors, (b, ...) each
    records : (b, harmonics - 1, rows) complex64 verification records, or None
    timings_s : seconds each stage took for the whole block
    """

    panoramas: np.ndarray
    filtered: np.ndarray
    batch: DescriptorBatch
    records: np.ndarray | None
    timings_s: dict[str, float]


class FrameDescriber:
    """Frames -> :class:`DescribedBlock`: unwarp, filter, describe, verification records.

    Every stage works row by row (each frame's values are the same alone or in a block).
    """

    def __init__(self, config: ProcessConfig, camera: CameraModel, descriptor: Descriptor,
                 verifier: SpectralVerifier | None) -> None:
        self.prepare = Preprocessor(config, camera)
        self.descriptor = descriptor
        self.verifier = verifier

    def __call__(self, frames: Sequence[Frame]) -> DescribedBlock:
        t0 = time.perf_counter()
        unwarp = self.prepare.unwarp
        panoramas = np.stack([unwarp(frame.image) for frame in frames])
        t1 = time.perf_counter()
        filtered = self.prepare.filter(panoramas)
        t2 = time.perf_counter()
        batch = self.descriptor.describe(filtered)
        records = self.verifier.records(filtered) if self.verifier is not None else None
        t3 = time.perf_counter()
        return DescribedBlock(panoramas, filtered, batch, records,
                              {"unwarp": t1 - t0, "filter": t2 - t1, "describe": t3 - t2})


class _Truths:
    """Ground truth per map node (NaN where unknown)."""

    def __init__(self, values: np.ndarray) -> None:
        self._rows = [tuple(map(float, row)) for row in np.asarray(values).reshape(-1, 3)]

    def add(self, pose: Pose2D | None) -> None:
        self._rows.append((pose.x, pose.y, pose.yaw_rad) if pose else (math.nan,) * 3)

    def at(self, node: int) -> Pose2D | None:
        x, y, yaw = self._rows[node]
        return None if math.isnan(x) else Pose2D(x, y, yaw)

    @property
    def values(self) -> np.ndarray:
        return np.array(self._rows, dtype=np.float64).reshape(-1, 3)


class _EdgeSet:
    """The distinct node pairs joined by springs (``i < j``, in the order they came), kept up
    to date from the springs each map update adds and removes, so that a per-frame snapshot
    costs what the update added (an append to a growing table, whose first rows a snapshot
    views) instead of copying or re-sorting every edge of the map; the final map is still read
    from ``TopologicalMap.edges``."""

    def __init__(self) -> None:
        self._codes: set[int] = set()  # i << 32 | j
        self._rows = np.zeros((64, 2), dtype=np.int64)
        self._m = 0

    def add(self, i: np.ndarray, j: np.ndarray) -> None:
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        if i.size == 0:
            return
        a, b = np.minimum(i, j), np.maximum(i, j)
        new = [code for code in np.unique((a << 32) | b).tolist() if code not in self._codes]
        if not new:
            return
        self._codes.update(new)
        m = self._m + len(new)
        if m > len(self._rows):
            # a new table: the snapshots given out keep viewing the old one
            rows = np.zeros((max(m, 2 * len(self._rows)), 2), dtype=np.int64)
            rows[: self._m] = self._rows[: self._m]
            self._rows = rows
        codes = np.asarray(new, dtype=np.int64)
        self._rows[self._m: m, 0] = codes >> 32
        self._rows[self._m: m, 1] = codes & 0xFFFFFFFF
        self._m = m

    def remove(self, pairs: np.ndarray) -> None:
        """Forget node pairs ``(i, j)``, ``i < j``, no longer joined."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if pairs.shape[0] == 0:
            return
        gone = {code for code in ((pairs[:, 0] << 32) | pairs[:, 1]).tolist()
                if code in self._codes}
        if not gone:
            return
        self._codes -= gone
        rows = self._rows[: self._m]
        keep = ~np.isin((rows[:, 0] << 32) | rows[:, 1], np.fromiter(gone, np.int64))
        kept = rows[keep]
        # a new table: the snapshots given out keep viewing the old one
        self._rows = np.zeros((max(64, 2 * len(kept)), 2), dtype=np.int64)
        self._rows[: len(kept)] = kept
        self._m = len(kept)

    @property
    def pairs(self) -> np.ndarray:
        """(m, 2) int64, read-only."""
        view = self._rows[: self._m]
        view.flags.writeable = False
        return view


class Pipeline:
    """Runs every stage on one frame at a time.

    Parameters
    ----------
    config : ProcessConfig
    camera : CameraModel of the frames
    descriptor : a descriptor, already fitted when it needs fitting
    sink : where each stage's output goes (a NullSink by default)
    reference : a map to localize against; without it the frames build a map
    sequence : localize against ``reference`` with the sequence filter
        (:mod:`appmap.localize.sequence`): ``localization`` then ranks the nodes by posterior
        and ``single`` keeps the single-frame answer
    keep_history : keep what the smoother needs (:func:`appmap.localize.sequence.smooth`)
    """

    def __init__(self, config: ProcessConfig, camera: CameraModel, descriptor: Descriptor,
                 sink: Sink | None = None, reference: MapData | None = None,
                 sequence: bool = False, keep_history: bool = False) -> None:
        self.config = config
        self.descriptor = descriptor
        self.sink = sink or NullSink()
        self.verifier = SpectralVerifier() if config.verify else None
        self.describer = FrameDescriber(config, camera, descriptor, self.verifier)
        self.prepare = self.describer.prepare
        self.reference = reference
        self.map: TopologicalMap | None = None
        if reference is not None:
            self.store = DescriptorStore.from_arrays(reference.position, reference.orientation,
                                                     reference.stamps_ns, reference.verify)
            self.truths = _Truths(np.asarray(reference.truth, dtype=np.float64))
        else:
            # GTSAM and the map's modules: imported only when a map is built
            from appmap.mapping.topomap import TopologicalMap

            self.store = None  # made at the first frame, when the descriptor's shape is known
            self.truths = _Truths(np.zeros((0, 3)))
            # (the log's odometry may start after its first frames: process.run turned
            # use_odometry off for a log without any)
            self.map = TopologicalMap(config.map, heading=self._heading_to,
                                      parallax=self._parallax_to if self.verifier else None,
                                      odometry=config.use_odometry)
        self._edges = _EdgeSet()
        # a map without wheel odometry: visual odometry when the frames are a drive (decided
        # at the first block, appmap.mapping.visual)
        self.visual = None
        self._visual_decided = reference is not None
        self.localizer: Localizer | None = None
        self.sequence: SequenceLocalizer | None = None
        if sequence:
            if reference is None:
                raise AppmapError("sequence localization needs a map to localize against: "
                                  "give --map")
            if self.verifier is None or self.store.verify is None:
                raise AppmapError("sequence localization needs the map's verification records: "
                                  "rebuild the map with [localize] verify = true")
            if reference.headings is None or np.isnan(np.asarray(reference.xy)).all():
                raise AppmapError("sequence localization needs the map laid out (node "
                                  "positions and headings), not only its descriptors")
            self.sequence = SequenceLocalizer(self.store, reference.xy, reference.headings,
                                              self.verifier, k=config.k,
                                              keep_history=keep_history)
        self.sink.camera(camera.image_shape)
        if reference is not None:
            self.sink.reference_map(np.asarray(reference.xy), np.asarray(reference.edges))

    def process(self, frame: Frame) -> FrameResult:
        """One frame through every stage (a live source's path: a block of one)."""
        return self.process_block([frame])[0]

    def process_block(self, frames: Sequence[Frame]) -> list[FrameResult]:
        """Frames through every stage, in order; the sink gets one result per frame.

        The frames are unwarped, filtered and described as one block; against a reference
        map they are localized as one block too (a matrix product with the map), while a map
        being built takes them one at a time (each frame is matched against the nodes before
        it). Every result is the one :meth:`process` gives the frame alone, to the last digit.
        """
        if not frames:
            return []
        n = len(frames)
        described = self.describer(frames)
        t1 = time.perf_counter()
        timings = {stage: seconds / n for stage, seconds in described.timings_s.items()}
        batch, records = described.batch, described.records

        if self.store is None:
            self.store = DescriptorStore(batch.position.shape[1], batch.orientation.shape[1:],
                                         batch.orientation.dtype,
                                         verify_shape=None if records is None
                                         else records.shape[1:])
        if self.localizer is None:
            self.localizer = Localizer(self.descriptor, self.store, self.config.k,
                                       verifier=self.verifier)
        results = []
        if self.map is None:
            stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
            localizations = (self.localizer.localize_many(stamps, batch.position,
                                                          batch.orientation, records)
                             if self.store.size else [None] * n)
            per_frame = dict(timings, localize=(time.perf_counter() - t1) / n)
            for i, frame in enumerate(frames):
                if self.sequence is not None and localizations[i] is not None:
                    result = self._filtered(frame, described, i, localizations[i], per_frame)
                else:
                    result = self._result(frame, described, i, localizations[i], None,
                                          per_frame)
                self.sink.frame(result)
                results.append(result)
            return results
        if not self._visual_decided:
            self._decide_visual(batch.position)
        growing = None
        t2 = time.perf_counter()
        if self.localizer.grows_exactly(n):
            # each frame against the nodes before it, the block's frames included, at once
            growing = self.localizer.localize_growing(
                np.array([f.stamp_ns for f in frames], dtype=np.int64), batch.position,
                batch.orientation, records)
        block_localize = (time.perf_counter() - t2) / n
        for i, frame in enumerate(frames):
            t2 = time.perf_counter()
            record = None if records is None else records[i]
            position, orientation = batch.position[i], batch.orientation[i]
            if growing is not None:
                localization = growing[i]
            else:
                localization = (self.localizer.localize(frame.stamp_ns, position, orientation,
                                                        record)
                                if self.store.size else None)
            t3 = time.perf_counter()
            localize_s = block_localize if growing is not None else t3 - t2
            odom_xy = odom_yaw = None
            new_chain = False
            if self.config.use_odometry and frame.odom is not None:
                odom_xy, odom_yaw = frame.odom.xy, frame.odom.yaw_rad
            elif self.visual is not None:
                pose = self._visual_step(frame.stamp_ns, position, record)
                odom_xy, odom_yaw, new_chain = pose.xy, pose.yaw_rad, self.visual.broke
            update = self.map.update(position, odom_xy, frame.stamp_ns, odom_yaw, orientation,
                                     record, new_chain=new_chain)
            self.store.add(position, orientation, frame.stamp_ns, record)
            self.truths.add(frame.truth)
            self._edges.remove(update.removed)
            self._edges.add(update.springs.i, update.springs.j)
            snapshot = MapSnapshot(positions=self.map.positions, edges=self._edges.pairs,
                                   energy=np.asarray(update.energy), new_node=update.node,
                                   folded=update.folded)
            per_frame = dict(timings, localize=localize_s, map=time.perf_counter() - t3)
            result = self._result(frame, described, i, localization, snapshot, per_frame)
            self.sink.frame(result)
            results.append(result)
        return results

    def _filtered(self, frame: Frame, described: DescribedBlock, i: int,
                  single: Localization, timings: dict[str, float]) -> FrameResult:
        """One frame of a sequence: the filter's step after the frame's single-frame
        localization (whose verified shortlist it weighs the frame at)."""
        t0 = time.perf_counter()
        odom = frame.odom if self.config.use_odometry else None
        record = None if described.records is None else described.records[i]
        estimate = self.sequence.step(frame.stamp_ns, described.batch.position[i], record,
                                      odom, single=single)
        localization = Localization(frame.stamp_ns, estimate.candidates,
                                    float(estimate.posterior[0]))
        timings = dict(timings, sequence=time.perf_counter() - t0)
        return self._result(frame, described, i, localization, None, timings, single=single,
                            belief=(estimate.nodes, estimate.belief), pose=estimate.pose)

    def _result(self, frame: Frame, described: DescribedBlock, i: int,
                localization: Localization | None, snapshot: MapSnapshot | None,
                timings: dict[str, float], single: Localization | None = None,
                belief: tuple[np.ndarray, np.ndarray] | None = None,
                pose: Pose2D | None = None) -> FrameResult:
        best_truth = pos_err = head_err = map_heading = None
        best = localization.best if localization is not None else None
        if best is not None:
            best_truth, pos_err, head_err = self.errors(best, frame.truth)
            node_heading = (self.map.heading(best.node) if self.map is not None
                            else float(self.reference.headings[best.node]))
            if math.isfinite(node_heading):
                # heading_rad is the frame's yaw less the node's (see head_err above)
                map_heading = math.remainder(node_heading + best.heading_rad, 2 * math.pi)
                if self.sequence is None:
                    x, y = self.node_xy()[best.node]
                    pose = Pose2D(float(x), float(y), map_heading)
        return FrameResult(frame=frame, panorama=described.panoramas[i],
                           filtered=described.filtered[i], position=described.batch.position[i],
                           orientation=described.batch.orientation[i],
                           localization=localization, map=snapshot, timings_s=timings,
                           best_truth=best_truth, position_error_m=pos_err,
                           heading_error_deg=head_err, map_heading_rad=map_heading,
                           pose=pose, single=single, belief=belief)

    def errors(self, best, truth: Pose2D | None
               ) -> tuple[Pose2D | None, float | None, float | None]:
        """(ground truth of the best node, its distance to the frame's truth in metres, the
        heading error in degrees) for the rank-1 candidate ``best`` of a frame with ground
        truth ``truth`` (Nones where either truth is unknown)."""
        best_truth = self.truths.at(best.node) if truth is not None else None
        if best_truth is None:
            return None, None, None
        pos_err = float(np.hypot(truth.x - best_truth.x, truth.y - best_truth.y))
        head_err = angle_diff_deg(best.heading_rad, truth.yaw_rad - best_truth.yaw_rad)
        return best_truth, pos_err, head_err

    def _decide_visual(self, positions: np.ndarray) -> None:
        """Before the first frame is mapped: visual odometry (:mod:`appmap.mapping.visual`)
        when the map gets no wheel odometry, has verification records and the frames of this
        first block are a drive; the map then is the pose graph's, over the visual steps."""
        from appmap.mapping.topomap import TopologicalMap
        from appmap.mapping.visual import VisualOdometry, is_drive

        self._visual_decided = True
        params = self.config.map
        if (self.config.use_odometry or self.verifier is None or params.method == "seed"
                or not params.appearance.order_prior
                or not is_drive(positions, params.appearance.max_k)):
            return
        self.visual = VisualOdometry()
        self.map = TopologicalMap(dataclasses.replace(params, use_odometry=True),
                                  heading=self._heading_to, parallax=self._parallax_to,
                                  measured_steps=False)

    def _visual_step(self, stamp_ns: int, position: np.ndarray,
                     record: np.ndarray) -> Pose2D:
        """The frame's visual odometry pose (``self.visual.broke``: its chain breaks here): a
        step from the frame before when the two are consecutive in time and the one before is
        among this one's nearest earlier nodes in appearance (the appearance graph's order
        rule), ``max_k`` of them per frame period between the two: after ``n`` periods (frames
        lost) the robot passed ``n`` times as many places, any of which may look nearer
        (b-route with six frames lost in every 25: 0.596 -> 0.003 in disparity; the test at
        ``max_k`` broke its chain; docs/mapping.md)."""
        turn = parallax = None
        t = self.store.size
        if t > 0 and self.visual.consecutive(stamp_ns):
            k = self.config.map.appearance.max_k * self.visual.periods(stamp_ns)
            near, _ = self.store.nearest(position, k)
            if t - 1 in near.tolist():
                turns, parallaxes = self.verifier.heading_and_parallax(
                    record, self.store.verify, np.array([t - 1]))
                turn, parallax = float(turns[0]), parallaxes[0]
        return self.visual.step(stamp_ns, turn, parallax)

    def _parallax_to(self, record: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """The frame's rotational parallax against each map node of ``nodes`` (for the
        bearings of the map's range closures)."""
        return self.verifier.parallax_gathered(record, self.store.verify, nodes)

    def _heading_to(self, orientation: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """The frame's yaw less that of each map node of ``nodes``, as the descriptor
        measures it (for the map's loop closures): in one batch where the descriptor has one
        (``headings_rad``, the Fourier signature's)."""
        references = self.store.orientation[np.asarray(nodes, dtype=np.int64)]
        many = getattr(self.descriptor, "headings_rad", None)
        if many is not None:
            return many(orientation, references)
        return np.array([self.descriptor.heading_rad(orientation, r) for r in references],
                        dtype=np.float64)

    def finish(self) -> None:
        """End of the log: let the map run its last global pass (``TopologicalMap.finish``)."""
        if self.map is not None:
            self.map.finish()

    # -- the map as it stands
    def node_xy(self) -> np.ndarray:
        if self.map is not None:
            return np.asarray(self.map.positions, dtype=np.float64).reshape(-1, 2)
        return np.asarray(self.reference.xy)

    def node_edges(self) -> np.ndarray:
        if self.map is not None:
            return np.asarray(self.map.edges, dtype=np.int64).reshape(-1, 2)
        return np.asarray(self.reference.edges)

    def node_headings(self) -> np.ndarray:
        """(n,) node headings in the map frame, rad (NaN where unknown)."""
        if self.map is not None:
            return np.asarray(self.map.headings, dtype=np.float64)
        return np.asarray(self.reference.headings, dtype=np.float64)

    def node_truth(self) -> np.ndarray:
        return self.truths.values.reshape(-1, 3)

    def map_data(self) -> MapData:
        """The map built so far, for saving."""
        if self.store is None:
            raise ValueError("no frame was processed")
        return MapData(params=self.config.identity(), position=self.store.position.copy(),
                       orientation=self.store.orientation.copy(),
                       stamps_ns=self.store.stamps_ns.copy(), xy=self.node_xy(),
                       edges=self.node_edges(), truth=self.node_truth(),
                       state=self.descriptor.state(), headings=self.node_headings(),
                       verify=None if self.store.verify is None else self.store.verify.copy())
