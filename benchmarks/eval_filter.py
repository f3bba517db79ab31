"""Which homomorphic filter to use by default: measured, not guessed.

A map is recorded under day light; queries at other poses (the grid shifted by 0.24 and 0.14
of its step, random headings) are recorded under every other lighting and through a
catadioptric camera. For each filter setting the Fourier signature localizes each query;
a query is correct when its best node is the map node nearest to its true position.

    python -m benchmarks.eval_filter [--set office] [--out docs/filter.md]

Prints a Markdown table (and writes it with ``--out``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from appmap.descriptors.fourier import FourierSignature
from appmap.image.homomorphic import (
    PRESETS,
    HomomorphicFilter,
    HomomorphicParams,
    Normalisation,
)
from appmap.image.unwarp import Unwarper
from appmap.log.replay import Replay

CANDIDATES: dict[str, HomomorphicParams] = {
    **{f"preset {name}": p for name, p in PRESETS.items()},
    "high-pass D0=5, log z-score": HomomorphicParams(d0=5, n=2, alpha_h=1.0, alpha_l=0.0,
                                                     normalisation=Normalisation.LOG_ZSCORE),
    "high-pass D0=20, log z-score": HomomorphicParams(d0=20, n=2, alpha_h=1.0, alpha_l=0.0,
                                                      normalisation=Normalisation.LOG_ZSCORE),
    "D0=5 alpha 1.5/0.5, log z-score": HomomorphicParams(
        d0=5, n=2, alpha_h=1.5, alpha_l=0.5, normalisation=Normalisation.LOG_ZSCORE),
    "D0=5 alpha 1.5/0.5, min-max": HomomorphicParams(d0=5, n=2, alpha_h=1.5, alpha_l=0.5),
    "paper alphas, log z-score": HomomorphicParams(d0=50, n=3, alpha_h=0.21, alpha_l=0.20,
                                                   normalisation=Normalisation.LOG_ZSCORE),
}


def record(out: Path, *args: str) -> Path:
    cmd = [sys.executable, "-m", "appmap", "record", "sim", "-o", str(out), *args]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    replay = Replay(path)
    unwarp = Unwarper(replay.camera)
    panos, truth = [], []
    for frame in replay:
        panos.append(unwarp(frame.image))
        truth.append(frame.truth.xy)
    return np.stack(panos), np.array(truth)


def recall(fs: FourierSignature, filt: HomomorphicFilter, map_p, map_xy, q_p, q_xy) -> float:
    a = fs.describe(filt(map_p)).position
    b = fs.describe(filt(q_p)).position
    d = (b * b).sum(1)[:, None] - 2 * b @ a.T + (a * a).sum(1)[None]
    best = d.argmin(1)
    true_d = np.linalg.norm(q_xy[:, None] - map_xy[None], axis=2)
    ok = true_d[np.arange(len(q_xy)), best] <= true_d.min(1) + 0.01
    return float(ok.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="office")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        map_p, map_xy = load(record(t / "map.mcap", "--set", args.set))
        queries = {}
        from recorders.sim.sets import get_set
        step = get_set(args.set).step_m
        dx, dy = 0.24 * step, 0.14 * step  # off the grid, nearest to the same grid node
        shift = ["--offset", f"{dx:.3f}", f"{dy:.3f}", "--heading", "random"]
        for light in ("day", "night", "lamps-off", "dim"):
            queries[light] = load(record(t / f"{light}.mcap", "--set", args.set, "--lighting",
                                         light, *shift))
        queries["day, catadioptric"] = load(record(
            t / "cata.mcap", "--set", args.set, "--projection", "catadioptric", *shift))
    fs = FourierSignature()
    shape = map_p.shape[1:]
    lines = ["| filter | " + " | ".join(queries) + " | mean |",
             "|---|" + "---|" * (len(queries) + 1)]
    for name, params in CANDIDATES.items():
        filt = HomomorphicFilter(params, shape)
        values = [recall(fs, filt, map_p, map_xy, qp, qxy) for qp, qxy in queries.values()]
        lines.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in values)
                     + f" | {np.mean(values):.2f} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        args.out.write_text(
            f"Recall@1 of the Fourier signature (16 coefficients), map: set {args.set} under day "
            "light; queries: the grid shifted by (0.24, 0.14) grid steps, random headings.\n\n"
            f"Command: `python -m benchmarks.eval_filter --set {args.set}`\n\n{table}\n")


if __name__ == "__main__":
    main()
