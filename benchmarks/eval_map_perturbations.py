"""Maps of logs another camera or exposure could have given: the map against the truth, beside
the plain references of the same perturbed log.

    python -m benchmarks.eval_map_perturbations [--devsets ../shared/devsets] [--out FILE.md]

Each log (the simulator's hall grid with its odometry and its corridor2 route without; with
``--devsets`` also a-grid with and without its odometry, a-drive and b-route without) is
written again with every frame perturbed (:mod:`appmap.evaluation.perturb`: blur, JPEG,
gamma, sensor noise; and two exposures that change from frame to frame, as an auto-exposure
does: a gain drawn anew for every frame, ``jitter``, and one swinging slowly, ``swing``),
mapped as ``appmap process LOG`` maps it (``--no-odometry`` where said) and scored as
``../shared/devsets/score.py map`` scores a map (Procrustes disparity, reflection allowed; the
share of each node's 4 nearest true neighbours among its 4 nearest in the map). Beside it, on
the same perturbed log: the odometry alone (dead reckoning, with odometry) and scikit-learn's
Isomap (k = 8) on the plain Fourier signature (the first 16 DFT magnitudes of every row of the
raw image, L2-normalised: the devsets' baseline). scikit-learn is needed here only.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from appmap.config import load_config
from appmap.evaluation.perturb import Perturbation, perturb_log
from appmap.image.camera import METADATA_NAME
from appmap.log.replay import Replay
from appmap.log.writer import LogWriter
from appmap.mapping.quality import neighbour_preservation, procrustes_disparity
from appmap.process import run
from benchmarks.common import DEFAULT_CACHE, sim_log

#: (name, perturbation of appmap.evaluation.perturb, or an exposure that changes per frame)
CONDITIONS = [("none", None), ("blur 1.5 px", Perturbation("blur", 1.5)),
              ("JPEG 50", Perturbation("jpeg", 50.0)), ("gamma 0.8", Perturbation("gamma", 0.8)),
              ("noise 0.03", Perturbation("noise", 0.03)), ("exposure jitter 0.75-1.25", "jitter"),
              ("exposure swing 0.6-1.4", "swing")]


def write_exposure(src: Path, dst: Path, kind: str) -> None:
    """``src`` with each frame's exposure gain drawn anew (``jitter``: uniform 0.75-1.25) or
    swinging (``swing``: 1 + 0.4 sin over 60 frames), clipped at full scale."""
    replay = Replay(src)
    rng = np.random.default_rng(5)
    with LogWriter(dst) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(replay):
            image = np.asarray(frame.image)
            full = 255.0 if image.dtype == np.uint8 else 65535.0
            gain = (rng.uniform(0.75, 1.25) if kind == "jitter"
                    else 1.0 + 0.4 * math.sin(2.0 * math.pi * i / 60.0))
            out = np.clip(image.astype(np.float64) * gain, 0.0, full).round()
            w.write_image(frame.stamp_ns, out.astype(image.dtype))
            if frame.odom is not None:
                w.write_odometry(frame.stamp_ns, frame.odom)
            if frame.truth is not None:
                w.write_truth(frame.stamp_ns, frame.truth)


def plain_isomap(log: Path) -> np.ndarray:
    """scikit-learn Isomap (k = 8) of the plain Fourier signatures of ``log``'s frames."""
    from sklearn.manifold import Isomap

    rows = []
    for frame in Replay(log):
        image = np.asarray(frame.image, dtype=np.float64)
        if image.ndim == 3:
            image = image.mean(axis=2)
        rows.append(np.abs(np.fft.fft(image, axis=1)[:, :16]).ravel())
    x = np.stack(rows)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return Isomap(n_neighbors=8, n_components=2).fit_transform(x)


def measure(est: np.ndarray, truth: np.ndarray) -> str:
    return (f"{procrustes_disparity(est, truth):.4f} / "
            f"{neighbour_preservation(est, truth, k=4):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devsets", type=Path, help="../shared/devsets: add a-grid, a-drive, "
                        "b-route")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--out", type=Path, help="write the table (markdown) here")
    args = parser.parse_args()
    logs = [("sim hall grid", sim_log(args.cache, "hall"), True),
            ("sim corridor2 route", sim_log(args.cache, "corridor2", trajectory="route"), False)]
    if args.devsets:
        logs += [("devsets a-grid", args.devsets / "a-grid.mcap", True),
                 ("devsets a-grid", args.devsets / "a-grid.mcap", False),
                 ("devsets a-drive", args.devsets / "a-drive.mcap", False),
                 ("devsets b-route", args.devsets / "b-route.mcap", False)]
    work = args.cache / "map-perturbations"
    work.mkdir(parents=True, exist_ok=True)
    lines = ["| log | odometry | condition | appmap | dead reckoning | plain FS + Isomap k=8 |",
             "|---|---|---|---|---|---|"]
    for label, src, use_odometry in logs:
        for name, condition in CONDITIONS:
            log = src
            if condition is not None:
                slug = condition if isinstance(condition, str) else condition.slug
                log = work / f"{src.stem}_{slug}.mcap"
                if not log.exists():
                    if isinstance(condition, str):
                        write_exposure(src, log, condition)
                    else:
                        perturb_log(src, log, condition)
            pipeline = run(log, load_config(None, use_odometry=use_odometry)).pipeline
            truth = pipeline.node_truth()[:, :2]
            graph = pipeline.map.pose_graph
            dead = "-"
            if use_odometry and graph is not None:
                odom = np.array([f.odom.xy for f in Replay(log)])
                dead = measure(odom, truth)
            lines.append(f"| {label} | {'yes' if use_odometry else 'no'} | {name} | "
                         f"{measure(pipeline.node_xy(), truth)} | {dead} | "
                         f"{measure(plain_isomap(log), truth)} |")
            print(lines[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
