"""``appmap process`` as a library call: replay a log through the pipeline, collect results.

The CLI is thin glue over :func:`run`; tests and the evaluation call it directly.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import logging
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from appmap.atomic import AtomicFile
from appmap.cache import MapCache
from appmap.config import ProcessConfig
from appmap.descriptors.base import Descriptor
from appmap.descriptors.registry import make_descriptor
from appmap.errors import AppmapError, MapFileError
from appmap.image.camera import CameraModel
from appmap.localize.lighting import CANDIDATES, Choice, choose_filter, distinctiveness
from appmap.localize.localizer import Localization
from appmap.localize.sequence import smooth
from appmap.localize.verify import SpectralVerifier
from appmap.log.replay import Replay
from appmap.mapping.mapfile import MapData, is_map_file, load_map
from appmap.pipeline import FrameDescriber, Pipeline, Preprocessor
from appmap.records import Frame, Pose2D
from appmap.viz.sinks import NullSink, Sink, Summary

__all__ = [
    "BLOCK",
    "MATCHES_HEADER",
    "NODES_HEADER",
    "CsvOut",
    "RunResult",
    "Topics",
    "blocks",
    "check_compatible",
    "choose_lighting",
    "chosen_reference",
    "describe_log",
    "localization_stats",
    "make_fitted_descriptor",
    "one_thread",
    "open_log",
    "reference_map",
    "run",
    "write_nodes",
]

log = logging.getLogger(__name__)

#: frames a log is replayed in at once (memory: a few MB of images and records per block)
BLOCK = 64
MATCHES_HEADER = ("query_time_ns", "rank", "map_time_ns", "distance", "heading_deg")
NODES_HEADER = ("time_ns", "x", "y")


@dataclass(frozen=True)
class Topics:
    image: str | None = None
    odom: str | None = None
    truth: str | None = None


class CsvOut:
    """A CSV written atomically (:class:`appmap.atomic.AtomicFile`): :meth:`commit` puts it in
    place, :meth:`abort` leaves no file."""

    def __init__(self, path: str | Path, header: tuple[str, ...]) -> None:
        self._out = AtomicFile(path, "w", newline="")
        self._csv = csv.writer(self._out.file)
        self._csv.writerow(header)

    def row(self, values: tuple) -> None:
        self._csv.writerow(values)

    def commit(self) -> None:
        self._out.commit()

    def abort(self) -> None:
        self._out.abort()


@dataclass
class RunResult:
    pipeline: Pipeline
    replay: Replay
    summary: Summary
    position_errors_m: list[float] = field(default_factory=list)
    heading_errors_deg: list[float] = field(default_factory=list)
    #: (stamp, the frame's pose in the map frame or None) of every localized frame
    poses: list[tuple[int, Pose2D | None]] = field(default_factory=list)
    #: (stamp, localization) of every localized frame, as --matches writes them
    localizations: list[tuple[int, Localization]] = field(default_factory=list)


def open_log(log_path: str | Path, config: ProcessConfig, camera: CameraModel | None,
             topics: Topics) -> Replay:
    """The log replayed as :func:`run` replays it (the same camera, topics and tolerances)."""
    return _open(log_path, config, camera, topics)


def _open(log_path: str | Path, config: ProcessConfig, camera: CameraModel | None,
          topics: Topics) -> Replay:
    return Replay(log_path, camera, image_topic=topics.image, odom_topic=topics.odom,
                  truth_topic=topics.truth, tolerance_ns=int(config.pose_tolerance_s * 1e9),
                  use_odometry=config.use_odometry)


def without_missing_odometry(config: ProcessConfig, replay: Replay) -> ProcessConfig:
    """``config`` with ``use_odometry`` off when the log has no odometry: such a log (every
    import, every camera recording without ``--odometry``) maps, and is summarised, exactly
    as with ``--no-odometry``."""
    if config.use_odometry and (replay.odometry is None or len(replay.odometry) == 0):
        return dataclasses.replace(config, map=dataclasses.replace(config.map,
                                                                   use_odometry=False))
    return config


def make_fitted_descriptor(config: ProcessConfig, replay: Replay | None = None,
                           state: dict[str, np.ndarray] | None = None) -> Descriptor:
    """The configured descriptor, fitted on the replay's frames when it needs fitting
    (rotational PCA is not incremental: its basis is learned from the whole map log first)."""
    descriptor = make_descriptor(config.descriptor, config.params_of())
    if not descriptor.needs_fit:
        return descriptor
    if state:
        descriptor.load_state(state)
        return descriptor
    if replay is None:
        raise AppmapError(f"the {config.descriptor} descriptor needs a map to fit on")
    prepare = Preprocessor(config, replay.camera)
    panoramas = np.stack([prepare(frame.image)[1] for frame in replay]) if len(replay) else None
    if panoramas is None or len(panoramas) == 0:
        raise AppmapError(f"{replay.path}: no usable frames to fit the {config.descriptor} "
                          "descriptor on")
    replay.report.restart()
    descriptor.fit(panoramas)
    return descriptor


def reference_map(map_path: str | Path, config: ProcessConfig, camera: CameraModel | None,
                  topics: Topics, *, layout: bool = True,
                  cache: MapCache | None = None) -> MapData:
    """The map to localize against: a saved map file, or built from an MCAP log exactly as
    ``appmap process MAP`` would build it.

    ``layout`` False: from a log, only what localization needs -- the nodes' descriptors,
    verification records, stamps and ground truth (:func:`describe_log`), not the relaxed
    map (its ``xy`` and ``headings`` are NaN, it has no edges). With a ``cache``
    (:class:`appmap.cache.MapCache`) what is built from a log is kept there and taken from
    there the next time the same log comes with the same settings.
    """
    if is_map_file(map_path):
        data = load_map(map_path)
        check_compatible(data.params, config.identity(), map_path)
        return data
    keys = {}
    if cache is not None and not Path(map_path).is_file():
        cache = None   # the replay says what is wrong with the path
    if cache is not None:
        settings = {"config": _map_settings(config), "topics": dataclasses.asdict(topics),
                    "camera": None if camera is None else dataclasses.asdict(camera)}
        keys = {kind: cache.key(map_path, settings, kind) for kind in ("map", "descriptors")}
        for kind in ("map",) if layout else ("map", "descriptors"):
            data = cache.get(keys[kind])
            if data is not None:
                log.info("map of %s (%s) from the cache", map_path, kind)
                return data
    if layout:
        data = run(map_path, config, camera=camera, topics=topics).pipeline.map_data()
    else:
        data = describe_log(map_path, config, camera, topics)
    if cache is not None:
        cache.put(keys["map" if layout else "descriptors"], data)
    return data


def _map_settings(config: ProcessConfig) -> dict:
    """The settings that shape a map built from a log (all but ``k``, which only says how
    many candidates a query reports)."""
    settings = config.to_dict()
    settings["localize"] = {k: v for k, v in settings["localize"].items() if k != "k"}
    return settings


def describe_log(log_path: str | Path, config: ProcessConfig, camera: CameraModel | None,
                 topics: Topics) -> MapData:
    """The nodes of the map ``appmap process LOG`` would build, without laying it out: every
    usable frame's descriptors, verification record, stamp and ground truth, as the map would
    hold them (``xy`` and ``headings`` NaN, no edges)."""
    with one_thread():
        replay = _open(log_path, config, camera, topics)
        descriptor = make_fitted_descriptor(config, replay)
        verifier = SpectralVerifier() if config.verify else None
        describer = FrameDescriber(config, replay.camera, descriptor, verifier)
        positions, orientations, records, stamps, truth = [], [], [], [], []
        for frames in blocks(replay, BLOCK):
            described = describer(frames)
            positions.append(described.batch.position)
            orientations.append(described.batch.orientation)
            if described.records is not None:
                records.append(described.records)
            stamps += [f.stamp_ns for f in frames]
            truth += [(f.truth.x, f.truth.y, f.truth.yaw_rad) if f.truth else (math.nan,) * 3
                      for f in frames]
    report = replay.report
    for reason, count in report.skipped.items():
        log.warning("%s: skipped %d frame(s): %s", log_path, count, reason)
    if not positions:
        raise AppmapError(f"{log_path}: none of its {report.frames_in_log} frames could be used "
                          f"({'; '.join(report.skipped) or 'no frames'})")
    n = len(stamps)
    return MapData(params=config.identity(), position=np.concatenate(positions),
                   orientation=np.concatenate(orientations),
                   stamps_ns=np.asarray(stamps, dtype=np.int64), xy=np.full((n, 2), np.nan),
                   edges=np.zeros((0, 2), dtype=np.int64), truth=np.asarray(truth, np.float64),
                   state=descriptor.state(), headings=None,
                   verify=np.concatenate(records) if records else None)


def choose_lighting(log_path: str | Path, references: dict[str, MapData],
                    configs: dict[str, ProcessConfig], camera: CameraModel | None,
                    topics: Topics, replay: Replay | None = None) -> Choice:
    """The illumination filter to localize ``log_path`` with (:mod:`appmap.localize.lighting`):
    its first block of frames localized against ``references[name]`` under ``configs[name]``
    for each candidate filter, the one whose matches stand out more chosen. ``replay``: the
    log already open (read again from the start afterwards, its counts restarted)."""
    names = [name for name in CANDIDATES if name in references]
    scores: dict[str, float] = {}
    with one_thread():
        # the filters change nothing the replay reads: the frames are read once
        if replay is None:
            replay = _open(log_path, configs[names[0]], camera, topics)
        first = next(blocks(replay, BLOCK), [])
        replay.report.restart()
        if not first:
            return Choice(CANDIDATES[0], {}, 0)
        for name in names:
            config, reference = configs[name], references[name]
            descriptor = make_fitted_descriptor(config, state=reference.state)
            verifier = SpectralVerifier() if config.verify else None
            described = FrameDescriber(config, replay.camera, descriptor, verifier)(first)
            scores[name] = distinctiveness(descriptor, reference, described)
    return Choice(choose_filter(scores), scores, len(first))


def chosen_reference(log_path: str | Path, map_path: str | Path, config: ProcessConfig,
                     camera: CameraModel | None, topics: Topics, *, layout: bool = True,
                     cache: MapCache | None = None, replay: Replay | None = None
                     ) -> tuple[ProcessConfig, MapData, Choice]:
    """``config`` with the illumination filter :func:`choose_lighting` chooses for
    ``log_path``, and the map built from the log ``map_path`` (:func:`reference_map`) under it
    (the map's descriptors made under each candidate, kept in ``cache``; ``replay``, the query
    log already open, see there)."""
    configs = {name: dataclasses.replace(config, filter=name) for name in CANDIDATES}
    references = {name: reference_map(map_path, cfg, None, topics, layout=False, cache=cache)
                  for name, cfg in configs.items()}
    choice = choose_lighting(log_path, references, configs, camera, topics, replay)
    config = configs[choice.filter]
    reference = references[choice.filter]
    if layout:
        reference = reference_map(map_path, config, None, topics, layout=True, cache=cache)
    return config, reference, choice


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """BLAS and OpenCV on one thread meanwhile (see :func:`run`): the products, remaps and
    filters here are small, and threads that wait for a busy core cost more than they give
    (OpenCV's two threads took 15 % more CPU time for the image stages of 1,000 frames, and
    more wall time, on a loaded 2-core machine). The values are the same either way."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(before)


def blocks(frames: Iterable[Frame], size: int) -> Iterator[list[Frame]]:
    """Consecutive lists of ``size`` frames (the last one shorter)."""
    block: list[Frame] = []
    for frame in frames:
        block.append(frame)
        if len(block) == size:
            yield block
            block = []
    if block:
        yield block


def check_compatible(saved: dict, wanted: dict, path: str | Path) -> None:
    """Refuse a map made with other settings than ``wanted``, naming only the values that
    differ (``descriptor_params.coefficients: map 16, query 8``), not whole tables."""
    diffs = []
    for key in wanted:
        mine, theirs = saved.get(key), wanted[key]
        if isinstance(mine, dict) and isinstance(theirs, dict):
            diffs += [f"{key}.{k}: map {mine.get(k)!r}, query {theirs.get(k)!r}"
                      for k in sorted(set(mine) | set(theirs)) if mine.get(k) != theirs.get(k)]
        elif mine != theirs:
            diffs.append(f"{key}: map {mine!r}, query {theirs!r}")
    if diffs:
        raise MapFileError(f"{path} was made with other parameters than this query uses "
                           f"({'; '.join(diffs)}); rebuild the map or use the same settings")


def localization_stats(results: list[tuple[float, float | None]],
                       against_map: bool = True) -> list[str]:
    """Summary lines from (position error m, heading error deg) pairs of rank-1 matches.

    ``against_map`` False: the frames were matched against the nodes built before them (a
    map being built), whose nearest is usually a step away: the position error is then that
    distance, and the heading error includes the parallax of the step."""
    if not results:
        return []
    pos = np.array([r[0] for r in results])
    head = np.array([abs(r[1]) for r in results if r[1] is not None])
    what = ("localization vs ground truth" if against_map else
            "matching each frame against the earlier nodes (true distance to the best)")
    lines = [f"{what}: rank-1 position error median {np.median(pos):.3f} m,"
             f" 90th percentile {np.percentile(pos, 90):.3f} m over {len(pos)} frames"]
    if head.size and against_map:
        lines.append(f"heading error of rank-1 matches: median {np.median(head):.2f} deg, "
                     f"{np.mean(head <= 2.0) * 100:.1f}% within 2 deg")
    elif head.size:  # a node a step away sees the room from elsewhere: not a heading error
        lines.append(f"heading of each frame against that earlier node: median "
                     f"{np.median(head):.2f} deg from the truth, parallax of the "
                     f"{np.median(pos):.2f} m included (headings are judged against a map: "
                     "--map)")
    return lines


def _nearest_truth_recall(query_truth: np.ndarray, node_truth: np.ndarray,
                          ranked_nodes: list[list[int]], ks=(1, 2, 3)) -> dict[int, float]:
    """Share of queries whose truly nearest map node is among their first k candidates
    (ties within 1 mm count, as the devsets scorer counts them)."""
    valid = ~np.isnan(node_truth[:, 0])
    used = [i for i, (q, nodes) in enumerate(zip(query_truth, ranked_nodes))
            if not np.isnan(q[0]) and nodes]
    if not used or not valid.any():
        return {}
    top = max(ks)
    # each query's first candidates, -1 past its last
    ranked = np.full((len(used), top), -1, dtype=np.int64)
    for row, i in enumerate(used):
        nodes = ranked_nodes[i][:top]
        ranked[row, :len(nodes)] = nodes
    hits = np.zeros(ranked.shape, dtype=bool)
    step = max(1, (1 << 20) // len(node_truth))    # queries against every node at a time
    for s in range(0, len(used), step):
        q = np.asarray(query_truth)[used[s:s + step]]
        d = np.hypot(node_truth[None, :, 0] - q[:, 0, None],
                     node_truth[None, :, 1] - q[:, 1, None])
        d[:, ~valid] = np.inf
        best = d.min(axis=1)
        cand = ranked[s:s + step]
        near = np.take_along_axis(d, np.maximum(cand, 0), axis=1) <= (best + 1e-3)[:, None]
        hits[s:s + step] = near & (cand >= 0)
    found = np.logical_or.accumulate(hits, axis=1)   # found among the first r + 1
    return {k: float(np.count_nonzero(found[:, k - 1])) / len(used) for k in ks}


def map_quality(xy: np.ndarray, truth_xy: np.ndarray, edges: np.ndarray, metric: bool):
    """(MapQuality, ground truth brought into the map's frame by a similarity transform).

    A metric map (built with odometry) is aligned by a proper rotation; an appearance-only map
    is defined up to a mirror image, so a reflection is allowed there."""
    from appmap.mapping.quality import align_similarity, evaluate_map, typical_step
    step = typical_step(truth_xy)
    quality = evaluate_map(xy, truth_xy, edges, step=step if step > 0 else None,
                           allow_reflection=not metric)
    truth_in_map = align_similarity(truth_xy, xy, allow_reflection=not metric)[0]
    return quality, truth_in_map


def describe_quality(q, metric: bool) -> str:
    unit = " m" if metric else " m (after scaling)"
    return (f"map vs ground truth: RMSE {q.rmse_m:.3f}{unit}, Procrustes disparity "
            f"{q.disparity:.4f}, 4-neighbour preservation {q.neighbours:.3f}, edges precision "
            f"{q.edge_precision:.3f} recall {q.edge_recall:.3f}")


SEQUENCE_MODES = ("filter", "smooth")


@dataclass(frozen=True)
class _Answer:
    """What one localized frame left for the summary, the matches and the trajectory."""

    stamp_ns: int
    truth: Pose2D | None
    localization: Localization
    pose: Pose2D | None
    position_error_m: float | None
    heading_error_deg: float | None
    single: Localization | None = None  # with the sequence filter: the single-frame answer


def _smoothed(pipeline: Pipeline, answers: list[_Answer]) -> list[_Answer]:
    """The answers with the sequence smoother's ranking (the whole log behind every frame)."""
    estimates = smooth(pipeline.sequence)
    out = []
    for answer, est in zip(answers, estimates, strict=True):
        loc = Localization(answer.stamp_ns, est.candidates, float(est.posterior[0]))
        _, pos_err, head_err = pipeline.errors(loc.best, answer.truth)
        out.append(dataclasses.replace(answer, localization=loc, pose=est.pose,
                                       position_error_m=pos_err, heading_error_deg=head_err))
    return out


def _recall_line(label: str, answers: list[_Answer], truth: np.ndarray, single: bool) -> list[str]:
    rows = [(a.truth, a.single if single else a.localization) for a in answers
            if a.truth is not None]
    if not rows:
        return []
    recall = _nearest_truth_recall(np.array([(t.x, t.y, t.yaw_rad) for t, _ in rows]), truth,
                                   [[c.node for c in loc.candidates] for _, loc in rows])
    if not recall:
        return []
    return [f"{label}recall of the truly nearest node: "
            + ", ".join(f"@{k} {v:.3f}" for k, v in recall.items())]


def run(log_path: str | Path, config: ProcessConfig, *, camera: CameraModel | None = None,
        topics: Topics = Topics(), reference: MapData | None = None, sink: Sink | None = None,
        matches: CsvOut | None = None, progress: Callable[[int, int], None] | None = None,
        descriptor: Descriptor | None = None, sequence: str | None = None,
        block: int | None = None, replay: Replay | None = None) -> RunResult:
    """Replay ``log_path`` through every stage.

    With ``reference`` the frames are localized against that map; without it they build one.
    ``sequence`` ("filter" or "smooth", with a reference): localize with the sequence filter
    (:mod:`appmap.localize.sequence`), or rank the nodes by the smoother's posterior given the
    whole log (the viewer shows the filter as it runs).
    The frames go through the pipeline in blocks of ``block`` (default :data:`BLOCK`; 1: one
    at a time); the results are the same to the last digit whatever the block. ``replay``:
    ``log_path`` already open (:func:`open_log`), read from its start.

    BLAS and OpenCV run on one thread (:func:`one_thread`): the products here are small, and
    threads that wait for a busy core cost more than they give (a query against a 1,000-node
    map took 11 ms on two threads of a loaded 2-core machine, 0.35 ms on one).
    """
    if sequence is not None and sequence not in SEQUENCE_MODES:
        raise ValueError(f"sequence must be one of {SEQUENCE_MODES}, got {sequence!r}")
    with one_thread():
        return _run(log_path, config, camera=camera, topics=topics, reference=reference,
                    sink=sink, matches=matches, progress=progress, descriptor=descriptor,
                    sequence=sequence, block=BLOCK if block is None else block, replay=replay)


def odometry_notes(graph, stamps_ns) -> list[str]:
    """What the summary says of a map's odometry where it was not whole: the frames without
    it, the steps no wheel could have measured (a restart), a final check that dropped
    closures (``graph``: the map's :class:`~appmap.mapping.posegraph.PoseGraph`;
    ``stamps_ns``: the nodes' stamps)."""
    notes = []
    if graph.without_odometry:
        notes.append(f"{graph.without_odometry} frame(s) without it, each stepped from the one "
                     "before by its panorama's turn")
    if len(graph.broken_steps):
        first = int(stamps_ns[int(graph.broken_steps[0])] - stamps_ns[0]) / 1e9
        notes.append(f"{len(graph.broken_steps)} step(s) no wheel could have measured (a "
                     f"restart? the first {first:.1f} s into the log), taken from the panoramas")
    if graph.check_failed:
        notes.append("closures that bent it beyond its noise were dropped (final check)")
    return notes


def _run(log_path: str | Path, config: ProcessConfig, *, camera: CameraModel | None,
         topics: Topics, reference: MapData | None, sink: Sink | None,
         matches: CsvOut | None, progress: Callable[[int, int], None] | None,
         descriptor: Descriptor | None, sequence: str | None, block: int,
         replay: Replay | None = None) -> RunResult:
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    sink = sink or NullSink()
    if replay is None:
        replay = _open(log_path, config, camera, topics)
    config = without_missing_odometry(config, replay)
    if descriptor is None:
        descriptor = make_fitted_descriptor(
            config, replay if reference is None else None,
            state=reference.state if reference is not None else None)
    pipeline = Pipeline(config, replay.camera, descriptor, sink=sink, reference=reference,
                        sequence=sequence is not None, keep_history=sequence == "smooth")
    answers: list[_Answer] = []
    total = len(replay)
    done = 0
    for frames in blocks(replay, block):
        for result in pipeline.process_block(frames):
            frame = result.frame
            if result.localization is not None:
                answers.append(_Answer(frame.stamp_ns, frame.truth, result.localization,
                                       result.pose, result.position_error_m,
                                       result.heading_error_deg, result.single))
        done += len(frames)
        if progress is not None:
            progress(done, total)
    pipeline.finish()
    if sequence == "smooth" and answers:
        answers = _smoothed(pipeline, answers)
    if matches is not None:
        for answer in answers:
            for cand in answer.localization.candidates:
                matches.row((answer.stamp_ns, cand.rank, cand.map_stamp_ns,
                             f"{cand.distance:.6g}", f"{math.degrees(cand.heading_rad):.4f}"))
    errors = [(a.position_error_m, a.heading_error_deg) for a in answers
              if a.position_error_m is not None]
    report = replay.report
    for reason, count in report.skipped.items():
        sink.warning(None, f"skipped {count} frame(s): {reason}")
    if replay.damage.any:
        sink.warning(None, replay.damage.describe())

    lines = [f"frames: {report.frames_used} used, {report.frames_skipped} skipped"
             + (" (" + "; ".join(f"{n} {r}" for r, n in report.skipped.items()) + ")"
                if report.skipped else "")]
    if replay.damage.any:
        lines.append("damage: " + replay.damage.describe())
    xy, edges, truth = pipeline.node_xy(), pipeline.node_edges(), pipeline.node_truth()
    if reference is not None and len(xy) and np.isnan(xy).all():
        lines.append(f"map: {len(xy)} nodes (reference map: descriptors only, not laid out)")
    else:
        lines.append(f"map: {len(xy)} nodes, {len(edges)} edges"
                     + (" (reference map)" if reference is not None else ""))
    graph = pipeline.map.pose_graph if pipeline.map is not None else None
    if graph is not None and graph.measured_steps:
        stamps = pipeline.map.stamps_ns
        notes = odometry_notes(graph, stamps)
        if notes:
            lines.append("odometry: " + "; ".join(notes))
        for node in graph.broken_steps.tolist():
            sink.warning(int(stamps[node]), "the odometry jumps here (a restart?): its step "
                         "taken from the panoramas")
    aligned = None
    if reference is not None:
        label = {None: "", "filter": "sequence filter: ", "smooth": "sequence smoother: "}
        lines += _recall_line(label[sequence], answers, truth, single=False)
    lines += localization_stats(errors, against_map=reference is not None)
    if sequence is not None:
        lines += _recall_line("single frames: ", answers, truth, single=True)
        single_errors = []
        for a in answers:
            _, pos_err, head_err = pipeline.errors(a.single.best, a.truth)
            if pos_err is not None:
                single_errors.append((pos_err, head_err))
        lines += ["single frames: " + line for line in localization_stats(single_errors)]
        lines.append(f"sequence: every one of {len(answers)} frames answered"
                     if len(answers) == report.frames_used else
                     f"sequence: {len(answers)} of {report.frames_used} frames answered")
    if reference is None and len(xy) >= 3 and not np.isnan(truth[:, 0]).any():
        metric = (config.use_odometry and replay.odometry is not None
                  and len(replay.odometry) > 0)
        quality, aligned = map_quality(xy, truth[:, :2], edges, metric)
        lines.append(describe_quality(quality, metric))
    summary = Summary(frames_in_log=report.frames_in_log, frames_used=report.frames_used,
                      skipped=dict(report.skipped), map_nodes=len(xy), map_edges=len(edges),
                      lines=tuple(lines), node_xy=xy, edges=edges,
                      truth_xy=truth[:, :2] if len(truth) else None, truth_in_map=aligned)
    sink.finish(summary)
    if report.frames_used == 0:
        raise AppmapError(f"{log_path}: none of its {report.frames_in_log} frames could be used "
                          f"({'; '.join(report.skipped) or 'no frames'})")
    return RunResult(pipeline, replay, summary,
                     [e[0] for e in errors], [e[1] for e in errors if e[1] is not None],
                     [(a.stamp_ns, a.pose) for a in answers],
                     [(a.stamp_ns, a.localization) for a in answers])


def write_nodes(path: str | Path, pipeline: Pipeline) -> None:
    out = CsvOut(path, NODES_HEADER)
    try:
        stamps = (pipeline.store.stamps_ns if pipeline.store is not None
                  else np.zeros(0, dtype=np.int64))
        for stamp, (x, y) in zip(stamps, pipeline.node_xy()):
            out.row((int(stamp), f"{x:.6f}", f"{y:.6f}"))
        out.commit()
    except BaseException:
        out.abort()
        raise

