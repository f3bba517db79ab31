"""Sequence localization (``appmap process QUERY --map MAP --sequence``) beside single frames.

For each drive against its map, one frame at a time, with the sequence filter and with the
smoother, scored as ``../shared/devsets/score.py drive`` scores a drive:

* **within**: the rank-1 node lies within ``radius`` of the frame's true position (0.75 grid
  steps: 7.5 cm on a 10 cm grid, where some node always does);
* **recall@1**: the rank-1 node is the truly nearest one (ties within 1 mm);
* the same two over the first and the second half of the drive (the devsets' a-drive changes
  lamps half way; the simulator's drives here keep one lighting throughout);
* **heading**: share of the frames whose rank-1 node is within ``radius`` with the heading
  within 2 degrees; **answered**: share of the frames with an answer.

Then the re-localization after a kidnap (a drive spliced: its first half, then the robot
carried to the third quarter, the odometry unaware), and the cost per frame of the
single-frame localization and of the filter on top of it over two 10,000-node maps: corridor1
as a 10,000-frame random walk saw it, and the worst case, corridor1's grid padded with
far-away exact copies of it (:func:`cost_section`).

    python -m benchmarks.eval_sequence                   # simulator drives, kidnap, cost
    python -m benchmarks.eval_sequence --devsets ../shared/devsets   # and a-drive vs a-grid
    python -m benchmarks.eval_sequence --out docs/sequence-results.md
    python -m benchmarks.eval_sequence --cost-only       # the cost alone

The simulated logs are rendered once into the benchmarks' cache (``--cache``; the random walk
is 10,000 frames, about 370 MB and some minutes), and every map is built once, into the
cache's ``maps`` folder (a :class:`~appmap.cache.MapCache`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from appmap.cache import MapCache
from appmap.config import load_config
from appmap.image.camera import METADATA_NAME
from appmap.localize.sequence import SequenceLocalizer, step_in_robot_frame
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import SpectralVerifier
from appmap.log.replay import Replay
from appmap.log.writer import LogWriter
from appmap.mapping.mapfile import MapData
from appmap.process import Topics, chosen_reference, reference_map, run
from appmap.records import Pose2D
from benchmarks.common import DEFAULT_CACHE, sim_log

#: Drives of the simulator: (image set, lighting of the drive). The maps are the sets' grids
#: under day light.
SIM_DRIVES = [("corridor1", "day"), ("kitchen", "day"), ("hall", "day"), ("office", "day"),
              ("corridor1", "dim"), ("kitchen", "dim"), ("corridor1", "night"),
              ("kitchen", "night"), ("hall", "night")]
MODES = (None, "filter", "smooth")


def score(answers: list[tuple[int, list[int], float]], node_truth: np.ndarray,
          drive_truth: list[Pose2D], radius: float) -> dict[str, float]:
    """score.py's drive score from (frame, ranked nodes, rank-1 heading deg) per answer."""
    by_frame = {i: (nodes, heading) for i, nodes, heading in answers}
    near, nearest, heading_ok = [], [], []
    for i, truth in enumerate(drive_truth):
        d = np.hypot(node_truth[:, 0] - truth.x, node_truth[:, 1] - truth.y)
        nodes, heading = by_frame.get(i, ([], math.nan))
        dist = d[nodes[0]] if nodes else math.inf
        near.append(dist <= radius)
        nearest.append(bool(nodes) and dist <= d.min() + 1e-3)
        if dist <= radius:
            true_rel = math.degrees(math.remainder(truth.yaw_rad - node_truth[nodes[0], 2],
                                                   2 * math.pi))
            heading_ok.append(abs(math.remainder(heading - true_rel, 360.0)) <= 2.0)
    near, nearest = np.array(near), np.array(nearest)
    half = len(drive_truth) // 2
    return {"within": near.mean(), "within 1st/2nd half": (near[:half].mean(),
                                                          near[half:].mean()),
            "recall@1": nearest.mean(), "recall@1 1st/2nd half": (nearest[:half].mean(),
                                                                  nearest[half:].mean()),
            "heading<=2deg": float(np.mean(heading_ok)) if heading_ok else 0.0,
            "answered": len(by_frame) / len(drive_truth)}


def grid_step(xy: np.ndarray) -> float:
    from scipy.spatial import cKDTree
    return float(np.median(cKDTree(xy).query(xy, 2)[0][:, 1]))


def evaluate(map_path: Path, drive: Path, config,
             maps: MapCache | None = None) -> dict[str | None, dict[str, float]]:
    """The drive localized as ``appmap process DRIVE --map MAP [--sequence]`` localizes it:
    with the illumination filter chosen from the drive (:mod:`appmap.localize.lighting`)."""
    config, reference, _ = chosen_reference(drive, map_path, config, None, Topics(), cache=maps)
    node_truth = np.asarray(reference.truth, dtype=np.float64)
    radius = 0.75 * grid_step(node_truth[:, :2])
    frames = list(Replay(drive))
    index = {f.stamp_ns: i for i, f in enumerate(frames)}
    truth = [f.truth for f in frames]
    out = {}
    for mode in MODES:
        result = run(drive, config, reference=reference, sequence=mode)
        answers = _answers(result, index)
        out[mode] = score(answers, node_truth, truth, radius)
    return out


def _answers(result, index: dict[int, int]) -> list[tuple[int, list[int], float]]:
    rows = []
    for stamp, loc in result.localizations:
        rows.append((index[stamp], [c.node for c in loc.candidates],
                     math.degrees(loc.candidates[0].heading_rad)))
    return rows


# --------------------------------------------------------------------------- the kidnap


def splice(drive: Path, out: Path) -> int:
    """``drive``'s first half, then its last quarter: the robot carried from the middle of the
    drive to its third quarter, its odometry continuing from where it was (the wheels did not
    turn). Returns the index of the first frame after the carry."""
    replay = Replay(drive)
    frames = list(replay)
    n = len(frames)
    first, second = frames[: n // 2], frames[3 * n // 4:]
    period = frames[1].stamp_ns - frames[0].stamp_ns
    last, start = first[-1].odom, second[0].odom
    with LogWriter(out) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(first + second):
            stamp = frames[0].stamp_ns + i * period
            odom = frame.odom
            if i >= len(first):  # the odometry's step from the carry's start, from ``last``
                fwd, lat = step_in_robot_frame(start, odom)
                c, s = math.cos(last.yaw_rad), math.sin(last.yaw_rad)
                odom = Pose2D(last.x + c * fwd - s * lat, last.y + s * fwd + c * lat,
                              math.remainder(last.yaw_rad + odom.yaw_rad - start.yaw_rad,
                                             2 * math.pi))
            w.write_image(stamp, np.asarray(frame.image))
            w.write_odometry(stamp, odom)
            w.write_truth(stamp, frame.truth)
    return len(first)


def relocalization_frames(map_path: Path, spliced: Path, carry: int, config,
                          maps: MapCache | None = None) -> int | None:
    """Frames after the carry until the filter's rank-1 node is within 0.75 grid steps of the
    truth and stays so for the next 5 frames (None: never); the filter chosen from the spliced
    drive, as ``appmap process`` chooses it."""
    config, reference, _ = chosen_reference(spliced, map_path, config, None, Topics(),
                                            cache=maps)
    node_truth = np.asarray(reference.truth, dtype=np.float64)
    radius = 0.75 * grid_step(node_truth[:, :2])
    frames = list(Replay(spliced))
    result = run(spliced, config, reference=reference, sequence="filter")
    ok = []
    for (_stamp, loc), frame in zip(result.localizations, frames, strict=True):
        best = node_truth[loc.candidates[0].node]
        ok.append(math.hypot(best[0] - frame.truth.x, best[1] - frame.truth.y) <= radius)
    for i in range(carry, len(ok)):
        if all(ok[i:i + 6]):
            return i - carry
    return None


# --------------------------------------------------------------------------- the cost


def cost_per_frame_ms(reference: MapData, xy: np.ndarray, headings: np.ndarray, drive: Path,
                      config, passes: int = 3) -> dict[str, float]:
    """Process CPU times (ms) per frame of ``drive`` against ``reference`` (its nodes at
    ``xy`` facing ``headings``): ``single``, the single-frame localization (descriptor search
    over every node and verification of its shortlist); ``filter``, the filter's step on top of
    it (as in the pipeline, it weighs the frame at the single-frame localizer's verified
    shortlist and verifies only the nodes its motion model adds); ``total``, their sum; each
    the median over the frames (the first left out: it warms up) of the frame's best of
    ``passes`` passes over the drive (another process on the machine only ever adds time),
    ``filter p95`` the 95th percentile of the filter's. ``proposals`` (median, ``proposals
    p95``): the nodes the motion model added (verified by the filter)."""
    from appmap.descriptors.registry import make_descriptor
    from appmap.localize.localizer import Localizer
    from appmap.pipeline import Preprocessor
    n = len(reference.position)
    store = DescriptorStore.from_arrays(reference.position, reference.orientation,
                                        np.arange(n, dtype=np.int64), reference.verify)
    verifier = SpectralVerifier()
    replay = Replay(drive)
    prepare = Preprocessor(config, replay.camera)
    descriptor = make_descriptor(config.descriptor, config.params_of())
    if descriptor.needs_fit:
        descriptor.load_state(reference.state)
    frames = []
    for frame in replay:
        filtered = prepare(frame.image)[1]
        batch = descriptor.describe(filtered[None])
        frames.append((frame.stamp_ns, batch.position[0], batch.orientation[0],
                       verifier.records(filtered[None])[0], frame.odom))
    localizer = Localizer(descriptor, store, config.k, verifier=verifier)
    single = np.full((passes, len(frames)), np.inf)
    step = np.full((passes, len(frames)), np.inf)
    added = []
    for p in range(passes):
        seq = SequenceLocalizer(store, xy, headings, verifier, k=config.k)
        for i, (stamp, position, orientation, record, odom) in enumerate(frames):
            t0 = time.process_time()
            loc = localizer.localize(stamp, position, orientation, record)
            t1 = time.process_time()
            estimate = seq.step(stamp, position, record, odom, single=loc)
            t2 = time.process_time()
            single[p, i], step[p, i] = t1 - t0, t2 - t1
            if p == 0:
                added.append(len(np.setdiff1d(estimate.nodes, loc.shortlist[0])))
    single, step = single.min(axis=0)[1:], step.min(axis=0)[1:]
    return {"single": 1e3 * float(np.median(single)), "filter": 1e3 * float(np.median(step)),
            "filter p95": 1e3 * float(np.percentile(step, 95)),
            "total": 1e3 * float(np.median(single + step)),
            "proposals": float(np.median(added[1:])),
            "proposals p95": float(np.percentile(added[1:], 95))}


def random_walk_map(cache: Path, config, maps: MapCache | None, frames: int = 10_000
                    ) -> tuple[MapData, np.ndarray, np.ndarray]:
    """A map of ``frames`` nodes: corridor1 as a ``frames``-frame random walk sees it (every
    frame a node, a few cm apart), its nodes at their true poses (the cost does not depend on
    how the map was laid out, and the layout of 10,000 nodes is not needed here)."""
    walk = sim_log(cache, "corridor1", trajectory="random", frames=frames)
    reference = reference_map(walk, config, None, Topics(), layout=False, cache=maps)
    truth = np.asarray(reference.truth, dtype=np.float64)
    return reference, truth[:, :2], truth[:, 2]


def aliased_map(reference: MapData, nodes: int = 10_000
                ) -> tuple[MapData, np.ndarray, np.ndarray]:
    """The worst case of ``nodes`` nodes: ``reference``'s nodes and far-away exact copies of
    them. Every place then looks the same as its copies, so that the belief never settles: it
    is spread over the copies, and the filter carries the most nodes it carries
    (:data:`~appmap.localize.sequence.PROPOSALS`) every frame, each far from the others."""
    n = len(reference.xy)
    reps = math.ceil(nodes / n)

    def tiled(a):
        a = np.asarray(a)
        return np.tile(a, (reps,) + (1,) * (a.ndim - 1))[:nodes]

    xy = np.concatenate([np.asarray(reference.xy) + 1000.0 * r for r in range(reps)])[:nodes]
    padded = dataclasses.replace(reference, position=tiled(reference.position),
                                 orientation=tiled(reference.orientation),
                                 stamps_ns=np.arange(nodes, dtype=np.int64), xy=xy,
                                 edges=np.zeros((0, 2), np.int64), truth=tiled(reference.truth),
                                 headings=tiled(reference.headings),
                                 verify=tiled(reference.verify))
    return padded, xy, padded.headings


# --------------------------------------------------------------------------- the report


def _fmt(v) -> str:
    if isinstance(v, tuple):
        return " / ".join(f"{x:.3f}" for x in v)
    return f"{v:.3f}"


def table(rows: list[tuple[str, dict]]) -> list[str]:
    keys = ["within", "within 1st/2nd half", "recall@1", "recall@1 1st/2nd half",
            "heading<=2deg", "answered"]
    lines = ["| drive | method | " + " | ".join(keys) + " |",
             "|---|---|" + "---|" * len(keys)]
    for name, by_mode in rows:
        for mode, s in by_mode.items():
            label = {None: "single frames", "filter": "sequence filter",
                     "smooth": "sequence smoother"}[mode]
            lines.append(f"| {name} | {label} | " + " | ".join(_fmt(s[k]) for k in keys) + " |")
    return lines


def cost_section(cache: Path, config, maps: MapCache | None) -> list[str]:
    """The report's cost section: corridor1's loop drive over the two 10,000-node maps."""
    drive = sim_log(cache, "corridor1", trajectory="loop")
    grid = reference_map(sim_log(cache, "corridor1"), config, None, Topics(), cache=maps)
    walk = random_walk_map(cache, config, maps)
    rows = [(f"corridor1 mapped by a 10,000-frame random walk (nodes {100 * grid_step(walk[1]):.1f}"
             " cm apart, median)", cost_per_frame_ms(*walk, drive, config)),
            ("worst case: corridor1's grid and far-away exact copies of it",
             cost_per_frame_ms(*aliased_map(grid), drive, config))]
    lines = ["## Cost", "",
             "Per frame of corridor1's loop drive (day) over a 10,000-node map, process CPU "
             "time, one process, the median over the drive's frames of each frame's best of 3 "
             "passes (`python -m benchmarks.eval_sequence --cost-only`): *single frame*, the "
             "single-frame "
             "localization (descriptor search over the 10,000 nodes and verification of its "
             "shortlist); *filter*, the filter's step on top of it (`--sequence` runs both); "
             "*proposals*, the nodes the motion model added to the shortlist (those the filter "
             "verifies itself); the filter's and the proposals' 95th percentiles after the "
             "medians. The times move with what else runs on the machine: the single-frame "
             "column of the same run is the yardstick.", "",
             "| map | single frame | filter (95th pct) | total | proposals (95th pct) |",
             "|---|---|---|---|---|"]
    for name, c in rows:
        lines.append(f"| {name} | {c['single']:.2f} ms | **{c['filter']:.2f} ms** "
                     f"({c['filter p95']:.2f} ms) | {c['total']:.2f} ms | "
                     f"{c['proposals']:.0f} ({c['proposals p95']:.0f}) |")
    return lines + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devsets", type=Path, help="../shared/devsets: add a-drive vs a-grid")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--out", type=Path, help="write the report (markdown) here")
    parser.add_argument("--quick", action="store_true", help="two simulator drives only")
    parser.add_argument("--cost-only", action="store_true", help="the cost section only")
    args = parser.parse_args()
    config = load_config()
    maps = MapCache(args.cache / "maps")  # every map built once, whatever needs it
    if args.cost_only:
        print("\n".join(cost_section(args.cache, config, maps)))
        return
    lines = ["# Sequence localization: results", "",
             "From `python -m benchmarks.eval_sequence"
             + (" --devsets ../shared/devsets" if args.devsets else "") + "` "
             f"({time.strftime('%Y-%m-%d')}). Scored as `../shared/devsets/score.py drive` "
             "scores a drive (docs/sequence.md).", ""]
    rows = []
    drives = SIM_DRIVES[:2] if args.quick else SIM_DRIVES
    for set_name, lighting in drives:
        map_path = sim_log(args.cache, set_name)
        drive = sim_log(args.cache, set_name, trajectory="loop", lighting=lighting)
        rows.append((f"sim {set_name} loop, {lighting}", evaluate(map_path, drive, config, maps)))
        print("\n".join(table(rows[-1:])[2:]), flush=True)
    if args.devsets:
        d = args.devsets
        rows.append(("devsets a-drive vs a-grid", evaluate(d / "a-grid.mcap",
                                                           d / "a-drive.mcap", config, maps)))
        print("\n".join(table(rows[-1:])[2:]), flush=True)
    lines += ["## Drives", ""] + table(rows) + [""]

    lines += ["## Kidnap", "",
              "The drive's first half, then the robot carried to its third quarter (the "
              "odometry unaware): frames after the carry until the filter's rank-1 node is "
              "within 0.75 grid steps of the truth for 6 frames running.", "",
              "| drive | frames to re-localize |", "|---|---|"]
    kidnaps = [("corridor1", "day"), ("kitchen", "night")]
    for set_name, lighting in kidnaps:
        map_path = sim_log(args.cache, set_name)
        drive = sim_log(args.cache, set_name, trajectory="loop", lighting=lighting)
        spliced = args.cache / f"{drive.stem}_kidnap.mcap"
        carry = splice(drive, spliced)
        got = relocalization_frames(map_path, spliced, carry, config, maps)
        lines.append(f"| sim {set_name} loop, {lighting} | {got if got is not None else 'never'} |")
    if args.devsets:
        spliced = args.cache / "a-drive_kidnap.mcap"
        carry = splice(args.devsets / "a-drive.mcap", spliced)
        got = relocalization_frames(args.devsets / "a-grid.mcap", spliced, carry, config,
                                    maps)
        lines.append(f"| devsets a-drive vs a-grid | {got if got is not None else 'never'} |")
    print("\n".join(lines[-len(kidnaps) - 1:]), flush=True)

    lines += cost_section(args.cache, config, maps)
    print("\n".join(lines[-4:]), flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
