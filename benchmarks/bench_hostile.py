"""Hostile logs: what `appmap process` costs on image bombs (issue 19).

    python -m benchmarks.bench_hostile [--repeat N]

Builds, in a temporary folder, the issue's image-bomb log (a catadioptric 400 x 400 PNG log of
6 frames, every other one a 20000 x 20000 PNG of zeros, 395 KB each), the same with JPEG bombs
(a 335-byte JPEG whose frame header claims 20000 x 20000) and, as the reference, the 3 good
frames alone. Runs ``appmap process`` on each in a child process and reports its exit status,
the frames used and skipped, its peak resident memory (``ru_maxrss`` of that child alone, from
``os.wait4``) and its wall time (the best of ``--repeat`` runs; the peak is the largest).
Targets for the bomb logs: exit 0, 3 frames used, 3 skipped, <= 300 MB and <= 3 s.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

from benchmarks.common import Measurement, at_most, child_env

SECTION = "hostile"


def run_process(log: Path) -> dict:
    """``appmap process LOG`` in a child: exit status, wall seconds, peak RSS (MB), stderr."""
    from tests.hostile_corpus import run_measured
    code, stderr, peak_mb, wall = run_measured(
        [sys.executable, "-m", "appmap", "process", str(log), "--no-progress"], env=child_env())
    return {"exit": code, "wall_s": wall, "peak_rss_mb": peak_mb, "stderr": stderr}


def summarise(stderr: str) -> tuple[int | None, int | None]:
    """(frames used, frames skipped) from the summary line of ``appmap process``."""
    found = re.search(r"frames: (\d+) used, (\d+) skipped", stderr)
    return (int(found.group(1)), int(found.group(2))) if found else (None, None)


def measure(repeat: int = 3, out=print) -> list[Measurement]:
    from tests.hostile_corpus import bomb_log

    work = Path(tempfile.mkdtemp(prefix="bench-hostile-"))
    rows: list[Measurement] = []
    out(f"appmap process on image-bomb logs (6 frames: 3 good 400x400, 3 bombs "
        f"20000x20000) and on the 3 good frames alone; best wall of {repeat}, largest peak RSS")
    out(f"{'log':<10} {'bytes':>8} {'exit':>5} {'used':>5} {'skipped':>8} {'wall s':>7} "
        f"{'peak RSS MB':>12}")
    logs = {"healthy": bomb_log(work / "healthy.mcap", frames=3, good_every=1),
            "png": bomb_log(work / "bomb_png.mcap", bomb="png"),
            "jpeg": bomb_log(work / "bomb_jpeg.mcap", bomb="jpeg")}
    for name, log in logs.items():
        runs = [run_process(log) for _ in range(repeat)]
        wall = min(r["wall_s"] for r in runs)
        peak = max(r["peak_rss_mb"] for r in runs)
        used, skipped = summarise(runs[0]["stderr"])
        out(f"{name:<10} {log.stat().st_size:>8,} {runs[0]['exit']:>5} {used!s:>5} "
            f"{skipped!s:>8} {wall:>7.2f} {peak:>12.0f}")
        reasons = sorted({line for line in runs[0]["stderr"].splitlines() if "skipp" in line})
        for line in reasons:
            out(f"    {line}")
        note = f"exit {runs[0]['exit']}, {used} used, {skipped} skipped"
        if name == "healthy":   # the reference: the same three good frames, no bombs
            rows.append(Measurement(SECTION, "healthy 3-frame log: peak RSS", peak, "MB",
                                    note=note + "; the reference"))
            rows.append(Measurement(SECTION, "healthy 3-frame log: wall time", wall, "s",
                                    note=note + "; the reference"))
            continue
        rows.append(at_most(SECTION, f"{name} image-bomb log: peak RSS", peak, "MB", 300, note))
        rows.append(at_most(SECTION, f"{name} image-bomb log: wall time", wall, "s", 3, note))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    from benchmarks.common import print_table
    print_table(measure(args.repeat))


if __name__ == "__main__":
    main()
