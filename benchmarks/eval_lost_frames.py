"""Logs that lost frames or odometry: the map against the truth.

    python -m benchmarks.eval_lost_frames [--devsets ../shared/devsets] [--out FILE.md]

*Lost frames* (the visual odometry of a drive without wheel odometry):
Each drive (the simulator's corridor2 route and kitchen loop; with ``--devsets`` also a-drive
and b-route, odometry left out) is written again without some of its frames, their stamps
missing as a camera that dropped them would leave them: ``drop8`` / ``drop30`` that many frames
at random, ``runN`` N frames in a row every 25. Each log is mapped as ``appmap process LOG``
maps a log without odometry (the visual odometry, docs/mapping.md) and scored as
``../shared/devsets/score.py map`` scores a map (Procrustes disparity, reflection allowed; the
share of each node's 4 nearest true neighbours among its 4 nearest in the map), with the
number of chains the pose graph ended with (1: the drive held together).

*Lost odometry* (the map with wheel odometry): logs written again with the odometry message of
a few frames left out (the first ones, and a gap or two later: a bag whose camera started
before its odometry), mapped as ``appmap process LOG`` maps them, scored the same way beside
the same log with all of its odometry.

*A restarted odometry* (a driver that restarts mid-log: its odometry from zero again): logs
written again with the odometry from a frame on in a new frame placed at the robot, mapped
as ``appmap process LOG`` maps them, beside the restarted odometry itself (dead reckoning)
and the log with its odometry intact; then the same restarts with the ``RESTART_GAP``
frames up to the restart logged without odometry (a driver down a moment), beside the log
with those frames' odometry left out and not restarted.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from appmap.config import load_config
from appmap.image.camera import METADATA_NAME
from appmap.log.replay import Replay
from appmap.log.writer import LogWriter
from appmap.mapping.quality import neighbour_preservation, procrustes_disparity
from appmap.process import run
from appmap.records import Pose2D
from benchmarks.common import DEFAULT_CACHE, sim_log

#: (name, frames lost): at random (``drop``) or in runs every 25 frames (``run``)
LOSSES = [("drop8", 8), ("drop30", 30), ("run1", 1), ("run2", 2), ("run4", 4), ("run6", 6),
          ("run10", 10)]


def lost(name: str, count: int, n: int) -> set[int]:
    """The frames of an ``n``-frame drive that loss ``name`` takes out (never the first or last
    five)."""
    if name.startswith("drop"):
        rng = np.random.default_rng(1)
        return set(rng.choice(np.arange(5, n - 5), count, replace=False).tolist())
    return {i for start in range(12, n - count - 2, 25) for i in range(start, start + count)}


#: (simulator set, trajectory, drift, frames whose odometry message is left out)
ODOMETRY_GAPS = [("hall", "grid", "bias", (0, 1, 2, 40, 41, 80)),
                 ("corridor2", "grid", "bias", (0, 1, 100, 101, 200, 250)),
                 ("hall", "loop", "walk", (0, 1, 30, 31, 32, 60)),
                 ("living-room", "grid", "walk", (0, 1, 2, 50, 51, 52, 53, 120, 200))]
DEVSET_GAPS = (0, 1, 2, 3, 4, 60, 61, 120)   # a-grid's
#: (simulator set, trajectory, drift, the frame where the odometry restarts from zero)
RESTARTS = [("hall", "grid", "bias", 54), ("corridor2", "grid", "bias", 175),
            ("hall", "loop", "walk", 60)]
#: frames without odometry up to a restart (the fourth table: a driver down a moment)
RESTART_GAP = 4


def write_restarted(src: Path, dst: Path, at: int, gap: int = 0) -> None:
    """``src`` with its odometry restarted from zero at frame ``at`` (a driver restart: from
    there on the poses are those of a new odometry frame placed at the robot, turned with
    it); with ``gap``, the odometry of the ``gap`` frames up to ``at`` left out (the driver
    down a moment before it came back)."""
    replay = Replay(src)
    frames = list(replay)
    origin = frames[at].odom
    c, s = math.cos(-origin.yaw_rad), math.sin(-origin.yaw_rad)
    with LogWriter(dst) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(frames):
            w.write_image(frame.stamp_ns, np.asarray(frame.image))
            w.write_truth(frame.stamp_ns, frame.truth)
            o = frame.odom
            if o is None or at - gap < i <= at:
                continue
            if i >= at:
                dx, dy = o.x - origin.x, o.y - origin.y
                o = Pose2D(c * dx - s * dy, s * dx + c * dy,
                           math.remainder(o.yaw_rad - origin.yaw_rad, 2.0 * math.pi))
            w.write_odometry(frame.stamp_ns, o)


def write_without_odometry(src: Path, dst: Path, frames) -> None:
    """``src`` with the odometry message of ``frames`` left out."""
    replay = Replay(src)
    with LogWriter(dst) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(replay):
            w.write_image(frame.stamp_ns, np.asarray(frame.image))
            w.write_truth(frame.stamp_ns, frame.truth)
            if i not in frames and frame.odom is not None:
                w.write_odometry(frame.stamp_ns, frame.odom)


def write_lossy(src: Path, dst: Path, name: str, count: int) -> None:
    """``src`` without its odometry and without the frames of loss ``name``."""
    replay = Replay(src)
    frames = list(replay)
    gone = lost(name, count, len(frames))
    with LogWriter(dst) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(frames):
            if i not in gone:
                w.write_image(frame.stamp_ns, np.asarray(frame.image))
                w.write_truth(frame.stamp_ns, frame.truth)


def score(log: Path, use_odometry: bool = False) -> tuple[float, float, int]:
    """(disparity, 4-neighbour preservation, chains) of ``log`` mapped (without odometry
    unless ``use_odometry``)."""
    pipeline = run(log, load_config(None, use_odometry=use_odometry)).pipeline
    est, truth = pipeline.node_xy(), pipeline.node_truth()[:, :2]
    disparity = procrustes_disparity(est, truth)
    keep = neighbour_preservation(est, truth, k=4)   # score.py's: 4 nearest against 4 nearest
    graph = pipeline.map.pose_graph
    chains = int(np.sum(graph._chain[: graph.n] == np.arange(graph.n))) if graph else 0
    return disparity, keep, chains


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devsets", type=Path, help="../shared/devsets: add a-drive, b-route")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--out", type=Path, help="write the table (markdown) here")
    args = parser.parse_args()
    drives = {"sim route corridor2": sim_log(args.cache, "corridor2", trajectory="route"),
              "sim loop kitchen": sim_log(args.cache, "kitchen", trajectory="loop")}
    if args.devsets:
        drives["devsets a-drive"] = args.devsets / "a-drive.mcap"
        drives["devsets b-route"] = args.devsets / "b-route.mcap"
    work = args.cache / "lost-frames"
    work.mkdir(parents=True, exist_ok=True)
    lines = ["| drive | frames lost | disparity | 4-neighbours | chains |", "|---|---|---|---|---|"]
    for label, src in drives.items():
        cases = [("none", src)]
        for name, count in LOSSES:
            dst = work / f"{src.stem}_{name}.mcap"
            write_lossy(src, dst, name, count)
            cases.append((name, dst))
        for name, log in cases:
            disparity, keep, chains = score(log)
            lines.append(f"| {label} | {name} | {disparity:.4f} | {keep:.3f} | {chains} |")
            print(lines[-1], flush=True)
    lines += ["", "| log | frames without odometry | disparity | 4-neighbours | with all its "
              "odometry |", "|---|---|---|---|---|"]
    logs = [(f"sim {s} {t} {d}", sim_log(args.cache, s, trajectory=t, drift=d), gaps)
            for s, t, d, gaps in ODOMETRY_GAPS]
    if args.devsets:
        logs.append(("devsets a-grid", args.devsets / "a-grid.mcap", DEVSET_GAPS))
    for label, src, gaps in logs:
        dst = work / f"{src.stem}_odometry-gaps.mcap"
        write_without_odometry(src, dst, set(gaps))
        disparity, keep, _ = score(dst, use_odometry=True)
        whole, whole_keep, _ = score(src, use_odometry=True)
        lines.append(f"| {label} | {', '.join(map(str, gaps))} | {disparity:.4f} | {keep:.3f} "
                     f"| {whole:.4f} / {whole_keep:.3f} |")
        print(lines[-1], flush=True)
    lines += ["", "| log | odometry restarted at frame | disparity | 4-neighbours | dead "
              "reckoning | with its odometry intact |", "|---|---|---|---|---|---|"]
    logs = [(f"sim {s} {t} {d}", sim_log(args.cache, s, trajectory=t, drift=d), at)
            for s, t, d, at in RESTARTS]
    if args.devsets:
        logs += [("devsets a-grid", args.devsets / "a-grid.mcap", 90),
                 ("devsets a-drive", args.devsets / "a-drive.mcap", 100),
                 ("devsets b-route", args.devsets / "b-route.mcap", 160)]
    for label, src, at in logs:
        dst = work / f"{src.stem}_restart{at}.mcap"
        write_restarted(src, dst, at)
        disparity, keep, _ = score(dst, use_odometry=True)
        poses = [(f.odom.xy, f.truth.xy) for f in Replay(dst)]
        dead = procrustes_disparity(np.array([o for o, _ in poses]),
                                    np.array([t for _, t in poses]))
        whole, whole_keep, _ = score(src, use_odometry=True)
        lines.append(f"| {label} | {at} | {disparity:.4f} | {keep:.3f} | {dead:.4f} "
                     f"| {whole:.4f} / {whole_keep:.3f} |")
        print(lines[-1], flush=True)
    lines += ["", "| log | odometry restarted at frame, the frames before without it | "
              "disparity | 4-neighbours | the same frames without odometry, not restarted |",
              "|---|---|---|---|---|"]
    for label, src, at in logs:
        dst = work / f"{src.stem}_restart{at}_gap{RESTART_GAP}.mcap"
        write_restarted(src, dst, at, RESTART_GAP)
        disparity, keep, _ = score(dst, use_odometry=True)
        gapped = work / f"{src.stem}_gap{at}.mcap"
        write_without_odometry(src, gapped, set(range(at - RESTART_GAP + 1, at + 1)))
        alone, alone_keep, _ = score(gapped, use_odometry=True)
        lines.append(f"| {label} | {at}, {at - RESTART_GAP + 1}-{at} | {disparity:.4f} | "
                     f"{keep:.3f} | {alone:.4f} / {alone_keep:.3f} |")
        print(lines[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
