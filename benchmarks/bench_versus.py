"""appmap against the plain reference script, whole processes, in the same run.

    python -m benchmarks.bench_versus [--frames 1000] [--repeat 3]

Localization: a query log of random poses (random headings, 2-3 cm off the map's poses) is
localized against a map log of the same room (``sim corridor2``, a random walk of N frames)
by

* ``benchmarks/plain_reference.py MAP QUERY OUT.csv`` -- the plain numpy script;
* ``appmap process QUERY --map MAP.mcap --matches OUT.csv``, *cold*: an empty map cache
  (``XDG_CACHE_HOME`` a fresh folder), so the map log is read and described;
* the same, *warm*: the map cache holds what the cold run built;
* ``appmap process QUERY --map MAP.map --matches OUT.csv``: a saved map.

The four run in turn, ``--repeat`` rounds (so that the machine's load falls on all of them
alike); each figure is the median wall time of its runs, with the CPU time of the process
(``os.wait4``) and the best run beside it. Ratios are appmap's time over the plain
script's, of the medians and of the best runs: the plain script's time swings with the
kernel's time for its memory (it holds both logs' frames as float64, 600 MB; its system time
was 0.3 s in most runs here and 2-4 s in some), so read both. Both CSVs are
scored the same way against the logs' ground truth: the share of queries whose rank-1 map
frame is the truly nearest one (ties within 1 mm), and of those the share whose heading is
within 2 degrees.

Mapping: ``appmap process LOG`` (odometry, no viewer; and writing a .rrd) on random walks of
1,000 and 10,000 frames: frames per second of the whole process.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import (
    DEFAULT_CACHE,
    ROOT,
    Measurement,
    at_least,
    at_most,
    child_env,
)

__all__ = ["measure", "measure_mapping", "measure_signature"]

PLAIN = ROOT / "benchmarks" / "plain_reference.py"


def _log(cache: Path, name: str, frames: int, *extra: str) -> Path:
    """A simulated log rendered once into ``cache`` and reused."""
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"{name}-{frames}.mcap"
    if not path.exists():
        print(f"rendering {path.name} ...", file=sys.stderr, flush=True)
        subprocess.run([sys.executable, "-m", "appmap", "record", "sim", "--set", "corridor2",
                        "--trajectory", "random", "--frames", str(frames), *extra,
                        "-o", str(path) + ".part"],
                       check=True, env=child_env(), stdout=subprocess.DEVNULL, cwd=ROOT)
        os.replace(str(path) + ".part", path)
    return path


def _timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, float]:
    """(wall s, CPU s of the child, of which system s) of one command, which must succeed."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env or child_env(), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    stderr = proc.stderr.read()
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {stderr[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_stime


def _truth(log: Path) -> dict[int, tuple[float, float, float]]:
    from appmap.log.replay import Replay
    replay = Replay(log)
    out = {}
    for stamp in replay.truth.stamps if replay.truth is not None else ():
        pose = replay.truth.at(int(stamp))
        out[int(stamp)] = (pose.x, pose.y, pose.yaw_rad)
    return out


def score(matches: Path, map_log: Path, query_log: Path) -> tuple[float, float]:
    """(share of queries whose rank-1 frame is the truly nearest, share of those whose
    heading is within 2 degrees), from a matches CSV and the two logs' ground truth."""
    nodes, queries = _truth(map_log), _truth(query_log)
    stamps = np.array(sorted(nodes))
    xy = np.array([nodes[s][:2] for s in stamps])
    right = good = total = 0
    with matches.open() as fh:
        for row in csv.DictReader(fh):
            if row["rank"] != "1":
                continue
            q = queries.get(int(row["query_time_ns"]))
            node = nodes.get(int(row["map_time_ns"]))
            if q is None or node is None:
                continue
            total += 1
            d = np.hypot(xy[:, 0] - q[0], xy[:, 1] - q[1])
            if math.hypot(node[0] - q[0], node[1] - q[1]) <= d.min() + 1e-3:
                right += 1
                err = math.remainder(math.radians(float(row["heading_deg"]))
                                     - (q[2] - node[2]), 2 * math.pi)
                good += abs(math.degrees(err)) <= 2.0
    return (right / total if total else float("nan"), good / right if right else float("nan"))


def measure(cache: Path = DEFAULT_CACHE, repeat: int = 3, quick: bool = False, *,
            frames: int | None = None, out=print) -> list[Measurement]:
    """Localization: the plain script and appmap (cold, warm, saved map), whole processes."""
    n = frames or (300 if quick else 1000)
    map_log = _log(cache, "versus-map", n)
    query_log = _log(cache, "versus-query", n, "--heading", "random", "--offset", "0.02",
                     "0.03")
    work = Path(tempfile.mkdtemp(prefix="appmap-versus-"))
    try:
        return _measure(map_log, query_log, work, repeat, n, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _measure(map_log: Path, query_log: Path, work: Path, repeat: int, n: int,
             out) -> list[Measurement]:
    py = sys.executable
    saved = work / "map.map"
    _timed([py, "-m", "appmap", "process", str(map_log), "--save-map", str(saved),
            "--no-progress"])
    warm_env = {**child_env(), "XDG_CACHE_HOME": str(work / "warm")}
    csvs = {name: work / f"{name}.csv" for name in ("plain", "cold", "warm", "saved")}
    appmap = [py, "-m", "appmap", "process", str(query_log), "--no-progress", "--matches"]
    runs = {
        "plain": lambda: _timed([py, str(PLAIN), str(map_log), str(query_log),
                                 str(csvs["plain"])]),
        "cold": lambda: _timed(appmap + [str(csvs["cold"]), "--map", str(map_log)],
                               {**child_env(), "XDG_CACHE_HOME": tempfile.mkdtemp(
                                   dir=work, prefix="cold-")}),
        "warm": lambda: _timed(appmap + [str(csvs["warm"]), "--map", str(map_log)], warm_env),
        "saved": lambda: _timed(appmap + [str(csvs["saved"]), "--map", str(saved)]),
    }
    runs["warm"]()   # fills the warm cache
    times: dict[str, list[tuple[float, float, float]]] = {name: [] for name in runs}
    for _ in range(repeat):
        for name, run in runs.items():
            times[name].append(run())
    wall = {name: statistics.median(t[0] for t in ts) for name, ts in times.items()}
    cpu = {name: statistics.median(t[1] for t in ts) for name, ts in times.items()}
    system = {name: statistics.median(t[2] for t in ts) for name, ts in times.items()}
    best = {name: min(t[0] for t in ts) for name, ts in times.items()}
    labels = {
        "plain": "plain reference (benchmarks/plain_reference.py)",
        "cold": "appmap --map LOG.mcap, cold (empty map cache)",
        "warm": "appmap --map LOG.mcap, warm (map cached)",
        "saved": "appmap --map saved.map",
    }
    out(f"{n} queries against a {n}-frame map log (sim corridor2, random walks), whole "
        f"processes, median of {repeat}")
    out(f"{'':<52} {'wall s':>8} {'best s':>8} {'cpu s':>8} {'sys s':>8} {'x plain':>8} "
        f"{'best x':>8} {'rank-1 right':>13} {'heading <= 2 deg':>17}")
    rows = []
    for name in runs:
        right, good = score(csvs[name], map_log, query_log)
        ratio = wall[name] / wall["plain"]
        out(f"{labels[name]:<52} {wall[name]:>8.2f} {best[name]:>8.2f} {cpu[name]:>8.2f} "
            f"{system[name]:>8.2f} {ratio:>8.2f} {best[name] / best['plain']:>8.2f} "
            f"{right:>13.3f} {good:>17.3f}")
        note = (f"best {best[name]:.2f} s; CPU {cpu[name]:.2f} s (system {system[name]:.2f} s); "
                f"rank-1 truly nearest {right:.3f}, heading within 2 deg {good:.3f}")
        rows.append(Measurement("versus", labels[name], wall[name], "s", note=note))
    def note(name: str) -> str:
        return (f"medians; best against best {best[name] / best['plain']:.2f}, CPU-time ratio "
                f"{cpu[name] / cpu['plain']:.2f}")

    rows.append(at_most("versus", "cold / plain", wall["cold"] / wall["plain"], "x", 0.5,
                        note("cold")))
    rows.append(at_most("versus", "warm / plain", wall["warm"] / wall["plain"], "x", 0.3,
                        note("warm")))
    rows.append(Measurement("versus", "saved map / plain", wall["saved"] / wall["plain"], "x",
                            note=note("saved")))
    return rows


def measure_mapping(cache: Path = DEFAULT_CACHE, quick: bool = False, *,
                    out=print) -> list[Measurement]:
    """Mapping with odometry: whole ``appmap process LOG`` runs, frames per second."""
    sizes = (1000,) if quick else (1000, 10_000)
    rows = []
    work = Path(tempfile.mkdtemp(prefix="appmap-mapping-"))
    out("appmap process LOG (odometry), whole process, one run each")
    out(f"{'':<40} {'wall s':>8} {'cpu s':>8} {'frames/s':>9} {'ms/frame':>9}")
    try:
        per_frame = {}
        for n in sizes:
            log = _log(cache, "versus-map", n)
            for rrd in (False, True) if n == sizes[0] else (False,):
                cmd = [sys.executable, "-m", "appmap", "process", str(log), "--no-progress"]
                if rrd:
                    cmd += ["--rrd", str(work / "out.rrd")]
                wall, cpu, _ = _timed(cmd)
                name = f"mapping {n:,} frames" + (", writing a .rrd" if rrd else "")
                out(f"{name:<40} {wall:>8.2f} {cpu:>8.2f} {n / wall:>9.0f} "
                    f"{1000 * wall / n:>9.2f}")
                goal = 200 if rrd else 500
                rows.append(at_least("mapping-speed", name, n / wall, "frames/s", goal,
                                     f"CPU {cpu:.1f} s ({n / cpu:.0f} frames/s of CPU)"))
                if not rrd:
                    per_frame[n] = wall / n
        if len(per_frame) == 2:
            ratio = per_frame[sizes[1]] / per_frame[sizes[0]]
            out(f"cost per frame, {sizes[1]:,} against {sizes[0]:,} frames: {ratio:.2f} x")
            rows.append(at_most("mapping-speed", "cost per frame, 10k / 1k frames", ratio, "x",
                                1.2, "flat: about 1"))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return rows


def measure_signature(repeat: int = 3, *, out=print) -> list[Measurement]:
    """The Fourier signature as the pipeline calls it: blocks of ``appmap.process.BLOCK``
    filtered 56 x 256 panoramas."""
    from appmap.descriptors.fourier import FourierSignature
    from appmap.image.filters import make_filter
    from appmap.process import BLOCK
    from benchmarks.common import best_of
    from tests.synthetic import smooth_panoramas

    filtered = make_filter("contrast", (56, 256))(smooth_panoramas(BLOCK * 16))
    fourier = FourierSignature()
    blocks = [filtered[i:i + BLOCK] for i in range(0, len(filtered), BLOCK)]
    rates = {
        f"blocks of {BLOCK} (the pipeline)": len(filtered) / best_of(
            lambda: [fourier.describe(b) for b in blocks], repeat),
        f"one batch of {len(filtered)}": len(filtered) / best_of(
            lambda: fourier.describe(filtered), repeat),
        "one at a time": 256 / best_of(
            lambda: [fourier.describe(p[None]) for p in filtered[:256]], repeat),
    }
    rows = []
    for how, rate in rates.items():
        out(f"Fourier signature, {how}: {rate:,.0f} panoramas/s")
        if how.startswith("blocks"):
            rows.append(at_least("versus", f"Fourier signature, {how}", rate, "panoramas/s",
                                 50_000, "56 x 256, one core"))
        else:
            rows.append(Measurement("versus", f"Fourier signature, {how}", rate,
                                    "panoramas/s", note="the same run, for comparison"))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--mapping", action="store_true", help="also the mapping runs")
    args = parser.parse_args(argv)
    measure(args.cache, args.repeat, frames=args.frames)
    measure_signature(args.repeat)
    if args.mapping:
        measure_mapping(args.cache)


if __name__ == "__main__":
    main()
