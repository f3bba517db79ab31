"""End-to-end replay speed: frames per second of ``appmap process``, without and with a Rerun
recording (.rrd) being written, start-up measured apart from the steady state.

    python -m benchmarks.bench_replay [--log LOG.mcap] [--repeat 3]

Each run is a fresh child process (one thread for BLAS, OpenMP and OpenCV) that times:

* ``imports``: the appmap modules with numpy, scipy, OpenCV (and rerun when recording);
* ``start-up``: from the call of :func:`appmap.process.run` to the end of the first block of
  frames, less that block at the steady rate (the log's first pass, the pipeline and the
  sink being made);
* ``steady``: frames per second from the end of the first block to the end of the last;
* ``finish``: summary, map quality, the time series and closing the recording;
* ``total``: frames over the whole :func:`run` call, start-up and finish included.

Besides mapping runs (the default pipeline: every frame becomes a map node) it times a run
localizing against a fixed map made from the same log (no map insertions), which bounds what
the stages other than mapping cost, and it times reading the log alone (MCAP chunks, CDR,
pixels) with the rosbags deserializer against the fast path of ``appmap.log.ros``.
"""

from __future__ import annotations

import os
import time

_T_START = time.perf_counter()  # before the other imports: they are part of start-up

import argparse
import json
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

from benchmarks.common import (
    DEFAULT_CACHE,
    Measurement,
    at_least,
    child_env,
    sim_log,
)

SECTION = "replay"
TARGET_FPS = 200.0


# --------------------------------------------------------------------------- child process


class _TimedSink:
    """Forwards to a sink and adds up the time spent in it and the stage timings."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.sink_s = 0.0
        self.stages: dict[str, float] = defaultdict(float)

    def camera(self, shape) -> None:
        self.inner.camera(shape)

    def reference_map(self, positions, edges) -> None:
        self.inner.reference_map(positions, edges)

    def frame(self, result) -> None:
        for stage, seconds in result.timings_s.items():
            self.stages[stage] += seconds
        t = time.perf_counter()
        self.inner.frame(result)
        self.sink_s += time.perf_counter() - t

    def warning(self, stamp_ns, text) -> None:
        self.inner.warning(stamp_ns, text)

    def finish(self, summary) -> None:
        self.inner.finish(summary)


def child(log: str, rrd: str | None, map_file: str | None) -> dict:
    """One replay, timed; returns plain numbers (printed as JSON to the parent)."""
    import cv2
    cv2.setNumThreads(1)
    from appmap.config import load_config
    from appmap.mapping.mapfile import load_map
    from appmap.process import run
    from appmap.viz.sinks import NullSink
    if rrd:
        from appmap.viz.rerun_bridge import RerunSink
    imported = time.perf_counter()
    rss_imported = _rss_mb()
    config = load_config()
    reference = load_map(map_file) if map_file else None
    stamps: list[tuple[int, float]] = []   # (frames done, time), once per block
    t0 = time.perf_counter()
    inner = RerunSink(Path(log).stem, rrd=rrd) if rrd else NullSink()
    sink = _TimedSink(inner)
    result = run(log, config, sink=sink, reference=reference,
                 progress=lambda done, total: stamps.append((done, time.perf_counter())))
    t_run = time.perf_counter()
    if rrd:
        inner.close()
    t_end = time.perf_counter()
    n = stamps[-1][0] if stamps else 0
    # from the end of the first block to the end of the last
    steady = ((n - stamps[0][0]) / (stamps[-1][1] - stamps[0][1]) if len(stamps) > 1
              else float("nan"))
    return {
        "frames": n,
        "imports_s": imported - _T_START,
        "startup_s": (stamps[0][1] - t0) - (stamps[0][0] / steady if len(stamps) > 1
                                             else 0.0),
        "steady_fps": steady,
        "finish_s": t_end - stamps[-1][1],
        "close_s": t_end - t_run,
        "total_fps": n / (t_end - t0),
        "sink_ms": 1e3 * sink.sink_s / n,
        "stages_ms": {k: 1e3 * v / n for k, v in sink.stages.items()},
        "rrd_bytes": os.path.getsize(rrd) if rrd else 0,
        "map_nodes": result.summary.map_nodes,
        "rss_after_imports_mb": rss_imported,
        # VmHWM, not ru_maxrss: on Linux ru_maxrss keeps the parent's RSS across fork + exec
        "peak_rss_mb": _rss_mb("VmHWM:"),
        "store_bytes": result.pipeline.store.nbytes if result.pipeline.store else 0,
    }


def _rss_mb(field: str = "VmRSS:") -> float:
    """Resident set size now (``VmRSS``) or at its peak (``VmHWM``), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def run_child(log: Path, rrd: Path | None = None, map_file: Path | None = None) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.bench_replay", "--child", str(log)]
    if rrd:
        cmd += ["--rrd", str(rrd)]
    if map_file:
        cmd += ["--map", str(map_file)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=child_env())
    return json.loads(out.stdout.strip().splitlines()[-1])


def _best(runs: list[dict]) -> dict:
    """The run with the best steady state, with the best start-up/finish of all runs."""
    best = dict(max(runs, key=lambda r: r["steady_fps"]))
    for key in ("imports_s", "startup_s", "finish_s"):
        best[key] = min(r[key] for r in runs)
    best["total_fps"] = max(r["total_fps"] for r in runs)
    return best


# --------------------------------------------------------------------------- reading alone


def reading_rates(log: Path, repeat: int) -> dict[str, float]:
    """The log alone: ms per frame of the Replay iteration, the first pass (s), and the CDR
    decoding of one Image and of one pose message (rosbags; the fast path for poses)."""
    from appmap.log import ros
    from appmap.log.replay import Replay
    from appmap.log.scan import LogScanner
    from benchmarks.common import best_of

    replay = Replay(log)
    n = len(replay)
    iterate = best_of(lambda: sum(1 for _ in replay), repeat) / n
    opened = best_of(lambda: Replay(log), repeat)
    scanner = LogScanner(log)
    images, poses = [], []
    for channel, _, _, data in scanner.messages():
        if channel.msgtype == ros.IMAGE:
            images.append(data)
        elif channel.msgtype in (ros.ODOMETRY, ros.POSE_STAMPED):
            poses.append((channel.msgtype, data))
    images, poses = images[:500], poses[:1000]
    rosbags = best_of(lambda: [ros.decode(ros.IMAGE, d) for d in images], repeat)
    pose_slow = best_of(lambda: [ros.pose_of(t, ros.decode(t, d)) for t, d in poses],
                        repeat)
    pose_fast = best_of(lambda: [ros.decode_pose(t, d) for t, d in poses], repeat)
    return {"iterate_ms": 1e3 * iterate, "open_s": opened,
            "cdr_image_ms": 1e3 * rosbags / len(images),
            "pose_rosbags_us": 1e6 * pose_slow / len(poses),
            "pose_fast_us": 1e6 * pose_fast / len(poses)}


# --------------------------------------------------------------------------- the benchmark


def measure(cache: Path = DEFAULT_CACHE, repeat: int = 3, log: Path | None = None,
            out=print) -> list[Measurement]:
    log = log or sim_log(cache, "corridor2")
    work = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    map_file = work / "map.npz"
    subprocess.run([sys.executable, "-m", "appmap", "process", str(log), "--save-map",
                    str(map_file), "--no-progress"], check=True, env=child_env(),
                   capture_output=True)
    cases = {
        "mapping, no recording": dict(),
        "mapping, writing .rrd": dict(rrd=work / "replay.rrd"),
        "localizing, no recording": dict(map_file=map_file),
        "localizing, writing .rrd": dict(rrd=work / "localize.rrd", map_file=map_file),
    }
    results = {name: _best([run_child(log, **kw) for _ in range(repeat)])
               for name, kw in cases.items()}
    reading = reading_rates(log, repeat)

    frames = results["mapping, no recording"]["frames"]
    out(f"\nReplay of {log.name} ({frames} frames), best of {repeat} child processes")
    out(f"{'run':<26} {'steady fps':>10} {'total fps':>10} {'imports s':>10} "
        f"{'start-up s':>10} {'finish s':>9} {'sink ms/fr':>10} {'rrd MB':>7}")
    for name, r in results.items():
        out(f"{name:<26} {r['steady_fps']:>10.1f} {r['total_fps']:>10.1f} "
            f"{r['imports_s']:>10.2f} {r['startup_s']:>10.2f} {r['finish_s']:>9.2f} "
            f"{r['sink_ms']:>10.2f} {r['rrd_bytes'] / 1e6:>7.1f}")
    out("\nStage cost in the best runs (ms per frame, from the pipeline's own timings)")
    stages = sorted({s for r in results.values() for s in r["stages_ms"]},
                    key=["unwarp", "filter", "describe", "localize", "map"].index)
    out(f"{'run':<26} " + " ".join(f"{s:>9}" for s in stages) + f" {'sink':>9} {'rest':>9}")
    for name, r in results.items():
        per_frame = 1e3 / r["steady_fps"]
        known = sum(r["stages_ms"].values()) + r["sink_ms"]
        out(f"{name:<26} " + " ".join(f"{r['stages_ms'].get(s, 0.0):>9.3f}" for s in stages)
            + f" {r['sink_ms']:>9.3f} {per_frame - known:>9.3f}")
    out("('rest': reading and decoding the log, pose pairing, the run loop)")
    out(f"\nReading the log alone: {reading['iterate_ms']:.3f} ms/frame (Replay iteration), "
        f"first pass (Replay()) {reading['open_s']:.3f} s; CDR decoding of one Image message "
        f"(rosbags) {reading['cdr_image_ms']:.3f} ms; of one pose message: rosbags "
        f"{reading['pose_rosbags_us']:.1f} us, appmap.log.ros.decode_pose "
        f"{reading['pose_fast_us']:.1f} us")

    rows = []
    rec, plain = results["mapping, writing .rrd"], results["mapping, no recording"]
    rows.append(at_least(SECTION, "replay writing .rrd, steady state", rec["steady_fps"],
                         "frames/s", TARGET_FPS, f"{log.name}, {frames} frames, mapping"))
    rows.append(Measurement(SECTION, "replay writing .rrd, whole run", rec["total_fps"],
                            "frames/s", note=f"start-up {rec['startup_s']:.2f} s + imports "
                            f"{rec['imports_s']:.2f} s not included in fps"))
    rows.append(Measurement(SECTION, "replay without recording, steady state",
                            plain["steady_fps"], "frames/s"))
    loc = results["localizing, writing .rrd"]
    rows.append(at_least(SECTION, "localizing writing .rrd, steady state", loc["steady_fps"],
                         "frames/s", TARGET_FPS, "against a fixed map, no insertions"))
    rows.append(Measurement(SECTION, "replay start-up (first pass, set-up)", rec["startup_s"],
                            "s"))
    rows.append(Measurement(SECTION, "CDR decode of an Image (rosbags)",
                            reading["cdr_image_ms"], "ms", note="per frame; left as it is"))
    rows.append(Measurement(SECTION, "pose message decode, rosbags / fast path",
                            reading["pose_rosbags_us"], "us",
                            note=f"fast path {reading['pose_fast_us']:.1f} us (first pass)"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--rrd", help=argparse.SUPPRESS)
    parser.add_argument("--map", help=argparse.SUPPRESS)
    parser.add_argument("--log", type=Path, help="log to replay (default: sim corridor2)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.rrd, args.map)))
        return
    from benchmarks.common import pin_threads, print_table
    pin_threads()
    print_table(measure(args.cache, args.repeat, args.log))


if __name__ == "__main__":
    main()
