"""The replay pipeline: frame -> panorama -> filtered -> descriptor -> localization -> map.

:class:`Pipeline` has one verb, :meth:`Pipeline.process`, called once per frame. It talks to
a :class:`~appmap.viz.sinks.Sink` after each frame; it never imports a viewer.

Two modes:

* **mapping** (no reference map): each frame is first localized against the map built so far
  (its best earlier nodes: place recognition along the way), then inserted as a new node.
* **localization** (a reference map): each frame is localized against the fixed map.
"""

from __future__ import annotations

import math
import time

import numpy as np

from appmap.image.camera import CameraModel
from appmap.config import ProcessConfig
from appmap.descriptors.base import Descriptor
from appmap.image.filters import make_filter
from appmap.errors import AppmapError
from appmap.localize.localizer import Localization, Localizer
from appmap.localize.sequence import SequenceLocalizer
from appmap.localize.store import DescriptorStore
from appmap.mapping.mapfile import MapData
from appmap.mapping import TopologicalMap
from appmap.records import Frame, Pose2D
from appmap.viz.sinks import FrameResult, MapSnapshot, NullSink, Sink
from appmap.image.unwarp import Unwarper
from appmap.localize.verify import SpectralVerifier

__all__ = ["Pipeline", "Preprocessor", "angle_diff_deg"]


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
    """The distinct node pairs joined by springs (``i < j``, sorted), kept up to date from
    the springs each map update adds and removes, so that a per-frame snapshot costs a sorted
    insert instead of re-sorting every spring of the map (``TopologicalMap.edges``); the final
    map is still read from ``TopologicalMap.edges``."""

    def __init__(self) -> None:
        self._codes = np.zeros(0, dtype=np.int64)  # i << 32 | j, sorted
        self._pairs: np.ndarray | None = None

    def add(self, i: np.ndarray, j: np.ndarray) -> None:
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        if i.size == 0:
            return
        codes = np.unique((np.minimum(i, j) << 32) | np.maximum(i, j))
        at = np.searchsorted(self._codes, codes)
        present = np.zeros(codes.shape, dtype=bool)
        inside = at < len(self._codes)
        present[inside] = self._codes[at[inside]] == codes[inside]
        if not present.all():
            self._codes = np.insert(self._codes, at[~present], codes[~present])
            self._pairs = None

    def remove(self, pairs: np.ndarray) -> None:
        """Forget node pairs ``(i, j)``, ``i < j``, no longer joined."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if pairs.shape[0] == 0:
            return
        codes = (pairs[:, 0] << 32) | pairs[:, 1]
        keep = ~np.isin(self._codes, codes)
        if not keep.all():
            self._codes = self._codes[keep]
            self._pairs = None

    @property
    def pairs(self) -> np.ndarray:
        """(m, 2) int64, read-only."""
        if self._pairs is None:
            pairs = np.empty((len(self._codes), 2), dtype=np.int64)
            np.right_shift(self._codes, 32, out=pairs[:, 0])
            np.bitwise_and(self._codes, 0xFFFFFFFF, out=pairs[:, 1])
            pairs.flags.writeable = False
            self._pairs = pairs
        return self._pairs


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
        self.prepare = Preprocessor(config, camera)
        self.verifier = SpectralVerifier() if config.verify else None
        self.reference = reference
        self.map: TopologicalMap | None = None
        if reference is not None:
            self.store = DescriptorStore.from_arrays(reference.position, reference.orientation,
                                                     reference.stamps_ns, reference.verify)
            self.truths = _Truths(np.asarray(reference.truth, dtype=np.float64))
        else:
            self.store = None  # made at the first frame, when the descriptor's shape is known
            self.truths = _Truths(np.zeros((0, 3)))
            self.map = TopologicalMap(config.map, heading=self._heading_to)
        self._edges = _EdgeSet()
        self.localizer: Localizer | None = None
        self.sequence: SequenceLocalizer | None = None
        if sequence:
            if reference is None:
                raise AppmapError("sequence localization needs a map to localize against: "
                                  "give --map")
            if self.verifier is None or self.store.verify is None:
                raise AppmapError("sequence localization needs the map's verification records: "
                                  "rebuild the map with [localize] verify = true")
            self.sequence = SequenceLocalizer(self.store, reference.xy, reference.headings,
                                              self.verifier, k=config.k,
                                              keep_history=keep_history)
        self.sink.camera(camera.image_shape)
        if reference is not None:
            self.sink.reference_map(np.asarray(reference.xy), np.asarray(reference.edges))

    def process(self, frame: Frame) -> FrameResult:
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        panorama = self.prepare.unwarp(frame.image)
        t1 = time.perf_counter()
        filtered = self.prepare.filter(panorama[None])[0]
        t2 = time.perf_counter()
        batch = self.descriptor.describe(filtered[None])
        position, orientation = batch.position[0], batch.orientation[0]
        record = (self.verifier.records(filtered[None])[0] if self.verifier is not None
                  else None)
        t3 = time.perf_counter()
        timings.update(unwarp=t1 - t0, filter=t2 - t1, describe=t3 - t2)

        if self.store is None:
            self.store = DescriptorStore(position.shape[0], orientation.shape,
                                         orientation.dtype,
                                         verify_shape=None if record is None else record.shape)
        if self.localizer is None:
            self.localizer = Localizer(self.descriptor, self.store, self.config.k,
                                       verifier=self.verifier)
        localization = (self.localizer.localize(frame.stamp_ns, position, orientation, record)
                        if self.store.size else None)
        single = belief = pose = None
        if self.sequence is not None and localization is not None:
            odom = frame.odom if self.config.use_odometry else None
            estimate = self.sequence.step(frame.stamp_ns, position, record, odom,
                                          shortlist=localization.shortlist)
            single = localization
            localization = Localization(frame.stamp_ns, estimate.candidates,
                                        float(estimate.posterior[0]))
            belief, pose = (estimate.nodes, estimate.belief), estimate.pose
        t4 = time.perf_counter()
        timings["localize"] = t4 - t3

        best_truth = pos_err = head_err = None
        if localization is not None and localization.best is not None:
            best_truth, pos_err, head_err = self.errors(localization.best, frame.truth)

        snapshot = None
        if self.map is not None:
            odom_xy = odom_yaw = None
            if self.config.use_odometry and frame.odom is not None:
                odom_xy, odom_yaw = frame.odom.xy, frame.odom.yaw_rad
            update = self.map.update(position, odom_xy, frame.stamp_ns, odom_yaw, orientation)
            self.store.add(position, orientation, frame.stamp_ns, record)
            self.truths.add(frame.truth)
            self._edges.remove(update.removed)
            self._edges.add(update.springs.i, update.springs.j)
            snapshot = MapSnapshot(positions=self.map.positions, edges=self._edges.pairs,
                                   energy=np.asarray(update.energy), new_node=update.node,
                                   folded=update.folded)
            timings["map"] = time.perf_counter() - t4

        map_heading = None
        if localization is not None and localization.best is not None:
            best = localization.best
            node_heading = (self.map.heading(best.node) if self.map is not None
                            else float(self.reference.headings[best.node]))
            if math.isfinite(node_heading):
                # heading_rad is the frame's yaw less the node's (see head_err above)
                map_heading = math.remainder(node_heading + best.heading_rad, 2 * math.pi)
                if self.sequence is None:
                    x, y = self.node_xy()[best.node]
                    pose = Pose2D(float(x), float(y), map_heading)

        result = FrameResult(frame=frame, panorama=panorama, filtered=filtered,
                             position=position, orientation=orientation,
                             localization=localization, map=snapshot, timings_s=timings,
                             best_truth=best_truth, position_error_m=pos_err,
                             heading_error_deg=head_err, map_heading_rad=map_heading,
                             pose=pose, single=single, belief=belief)
        self.sink.frame(result)
        return result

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

    def _heading_to(self, orientation: np.ndarray, node: int) -> float:
        """The frame's yaw less map node ``node``'s, as the descriptor measures it (for the
        map's loop closures)."""
        return float(self.descriptor.heading_rad(orientation, self.store.orientation[node]))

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
