"""Mapping benchmarks: insertion cost against map size, batch against incremental (the first
seed's Fig. 6), and other layout methods on the same descriptors.

Run from the repository root::

    python benchmarks/bench_mapping.py                 # everything (a few minutes)
    python benchmarks/bench_mapping.py --only insert --nodes 10000
    python benchmarks/bench_mapping.py --only fig6
    python benchmarks/bench_mapping.py --only compare
    python benchmarks/bench_mapping.py --only real --logs data/office.mcap /tmp/hall.mcap

Insertion timings are wall-clock per ``update``; on a shared machine run with
``OPENBLAS_NUM_THREADS=1`` (a multi-threaded BLAS matrix-vector product stalls under load).

Synthetic data: descriptors are random Fourier features of the true position (d = 896, the
size of a 56-row Fourier signature with 16 harmonics per row) plus noise, so that descriptor
distance grows about linearly with metric distance near a point and saturates further away
(the seed's Fig. 4); odometry is integrated from the true steps with length noise, heading
noise and a heading bias.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from appmap.mapmetrics import evaluate_map  # noqa: E402
from appmap.spring import SpringParams, relax  # noqa: E402
from appmap.topomap import (  # noqa: E402
    InitLayout,
    MapParams,
    TopologicalMap,
    appearance_springs,
    build_batch,
    refine,
)


# -- synthetic data --------------------------------------------------------------------------

def serpentine(nx: int, ny: int, step: float) -> np.ndarray:
    """(nx * ny, 2) positions of a serpentine drive over a grid, row by row."""
    rows = []
    for iy in range(ny):
        xs = np.arange(nx) if iy % 2 == 0 else np.arange(nx)[::-1]
        rows.append(np.column_stack([xs * step, np.full(nx, iy * step)]))
    return np.vstack(rows)


def random_walk(n: int, step: float, size: float, seed: int = 0) -> np.ndarray:
    """(n, 2) positions of a walk of fixed step length with a wandering heading, kept in a
    ``size`` square by turning back at the walls."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, 2))
    heading = 0.0
    for t in range(1, n):
        heading += rng.normal(0.0, 0.3)
        nxt = pts[t - 1] + step * np.array([math.cos(heading), math.sin(heading)])
        if np.any(nxt < 0) or np.any(nxt > size):
            heading += math.pi
            nxt = pts[t - 1] + step * np.array([math.cos(heading), math.sin(heading)])
        pts[t] = nxt
    return pts


def descriptors(xy: np.ndarray, d: int = 896, sigma_m: float = 1.0, noise: float = 0.01,
                seed: int = 0) -> np.ndarray:
    """(n, d) float32 random Fourier features of the positions plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 1.0 / sigma_m, (2, d))
    b = rng.uniform(0.0, 2 * math.pi, d)
    out = np.empty((xy.shape[0], d), np.float32)
    for lo in range(0, xy.shape[0], 4096):
        chunk = xy[lo:lo + 4096]
        out[lo:lo + 4096] = (math.sqrt(2.0 / d) * np.cos(chunk @ w + b)
                             + noise * rng.normal(size=(chunk.shape[0], d)))
    return out


def odometry(xy: np.ndarray, length_noise: float = 0.03, heading_noise_deg: float = 1.0,
             heading_bias_deg_per_m: float = 3.0, seed: int = 1) -> np.ndarray:
    """(n, 2) dead-reckoned positions: true step lengths and turns with noise and bias."""
    rng = np.random.default_rng(seed)
    z = xy[:, 0] + 1j * xy[:, 1]
    dz = np.diff(z)
    heading = np.angle(dz)
    turn = np.angle(np.exp(1j * np.diff(np.concatenate([heading[:1], heading]))))
    length = np.abs(dz)
    noisy = (turn + np.deg2rad(heading_bias_deg_per_m) * length
             + np.deg2rad(heading_noise_deg) * rng.normal(size=dz.shape))
    psi = heading[0] + np.cumsum(noisy)
    steps = length * (1 + length_noise * rng.normal(size=dz.shape)) * np.exp(1j * psi)
    out = np.concatenate([[z[0]], z[0] + np.cumsum(steps)])
    return np.column_stack([out.real, out.imag])


# -- benchmarks ------------------------------------------------------------------------------

def bench_insert(n_nodes: int, use_odometry: bool, trajectory: str, bias_deg_per_m: float,
                 heading_noise_deg: float) -> None:
    if trajectory == "serpentine":
        side = int(math.ceil(math.sqrt(n_nodes)))
        xy = serpentine(side, int(math.ceil(n_nodes / side)), 0.5)[:n_nodes]
    else:
        xy = random_walk(n_nodes, 0.5, 0.5 * math.sqrt(n_nodes) / 2)
    desc = descriptors(xy)
    odom = odometry(xy, length_noise=0.02, heading_noise_deg=heading_noise_deg,
                    heading_bias_deg_per_m=bias_deg_per_m)
    tmap = TopologicalMap(MapParams(use_odometry=use_odometry))
    times = np.zeros(n_nodes)
    cpu = np.zeros(n_nodes)  # process CPU time: less sensitive to other load on the machine
    global_at = np.zeros(n_nodes, bool)
    start = time.perf_counter()
    for t in range(n_nodes):
        t0, c0 = time.perf_counter(), time.process_time()
        update = tmap.update(desc[t], odom[t], t * 100_000_000)
        times[t] = time.perf_counter() - t0
        cpu[t] = time.process_time() - c0
        global_at[t] = update.global_pass
    t0 = time.perf_counter()
    tmap.finish()
    final_s = time.perf_counter() - t0
    total = time.perf_counter() - start
    drift = (f"odometry: 2% length noise, {heading_noise_deg} deg/step heading noise, "
             f"{bias_deg_per_m} deg/m heading bias" if use_odometry else "no odometry")
    print(f"\n== insertion cost, {trajectory}, {drift}, d = {desc.shape[1]}, {n_nodes} nodes, "
          f"total {total:.1f} s ==")
    print(f"{'map size':>10} {'median ms':>10} {'cpu ms':>7} {'mean ms':>8} {'p95 ms':>7} "
          f"{'max ms':>7} {'mean incl. global ms':>21} {'global passes':>14}")
    edges = [0, 100, 500, 1000, 2000, 5000, 10000, 20000, 50000]
    for lo, hi in zip(edges[:-1], edges[1:]):
        if lo >= n_nodes:
            break
        hi = min(hi, n_nodes)
        sel = slice(lo, hi)
        local = times[sel][~global_at[sel]]
        local_cpu = cpu[sel][~global_at[sel]]
        print(f"{lo:>5}-{hi:<5} {np.median(local) * 1e3:>9.2f} {np.median(local_cpu) * 1e3:>7.2f} "
              f"{local.mean() * 1e3:>8.2f} {np.percentile(local, 95) * 1e3:>7.2f} "
              f"{local.max() * 1e3:>7.2f} {times[sel].mean() * 1e3:>21.2f} "
              f"{int(global_at[sel].sum()):>14}")
    tail = slice(-min(500, n_nodes), None)
    last, last_cpu = times[tail][~global_at[tail]], cpu[tail][~global_at[tail]]
    half = times[n_nodes // 2:]
    print(f"last {last.size} insertions without a global pass: median {np.median(last)*1e3:.2f} "
          f"ms wall, {np.median(last_cpu)*1e3:.2f} ms cpu (target <= 5 ms); mean over the "
          f"second half with global passes amortised: {half.mean()*1e3:.2f} ms; final "
          f"global pass (finish) {final_s:.2f} s")
    print(f"(OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; on a "
          "loaded machine a multi-threaded matrix-vector product stalls: set it to 1)")
    q = evaluate_map(tmap.positions, xy, tmap.edges, 0.5 if trajectory == "serpentine" else None)
    line = (f"map quality: disparity {q.disparity:.4f}, neighbour preservation "
            f"{q.neighbours:.3f}, rmse {q.rmse_m:.3f} m, folded {tmap.folded}")
    if use_odometry:
        dr = evaluate_map(odom, xy, step=0.5 if trajectory == "serpentine" else None)
        line += f"; dead reckoning: disparity {dr.disparity:.4f}, rmse {dr.rmse_m:.2f} m"
    print(line)


def _grid_case(nx: int, ny: int, seed: int = 0):
    xy = serpentine(nx, ny, 0.5)
    return xy, descriptors(xy, seed=seed)


def bench_fig6(sizes: list[tuple[int, int]], xis: list[float]) -> None:
    """Batch against incremental build time and quality for the seed's three xi (Fig. 6).

    Both use the seed's eqs. 4-5 as they stand: relative damping only, no step cap
    (divergence is recovered by halving xi), s_tot = 1000.
    """
    print("\n== batch vs incremental (seed Fig. 6): appearance only, grid at 0.5 m, d = 896 ==")
    print(f"{'xi':>5} {'images':>7} {'batch s':>8} {'incr s':>8} {'batch disp':>11} "
          f"{'incr disp':>10} {'batch nb':>9} {'incr nb':>8} {'batch retries':>14}")
    for xi in xis:
        paper = SpringParams(xi=xi, s_tot=1000, damping=1.0, drag=0.0)
        for nx, ny in sizes:
            xy, desc = _grid_case(nx, ny)
            params = MapParams(use_odometry=False, whole=paper)
            t0 = time.perf_counter()
            springs = appearance_springs(desc, params)
            rng = np.random.default_rng(0)
            spacing = float(np.median(springs.rest))
            startpos = rng.uniform(0, spacing * math.sqrt(len(xy)), (len(xy), 2))
            result = relax(startpos, springs, paper)
            t_batch = time.perf_counter() - t0
            place = SpringParams(xi=xi, s_tot=200, damping=1.0)
            local = SpringParams(xi=xi, s_tot=300, damping=1.0)
            incr = MapParams(use_odometry=False, place=place, local=local, whole=paper,
                             global_period=0)
            t0 = time.perf_counter()
            tmap = TopologicalMap(incr)
            for t in range(len(xy)):
                tmap.update(desc[t], None, t)
            tmap.finish()
            t_incr = time.perf_counter() - t0
            qb = evaluate_map(result.positions, xy, step=0.5)
            qi = evaluate_map(tmap.positions, xy, step=0.5)
            print(f"{xi:>5} {len(xy):>7} {t_batch:>8.2f} {t_incr:>8.2f} {qb.disparity:>11.4f} "
                  f"{qi.disparity:>10.4f} {qb.neighbours:>9.3f} {qi.neighbours:>8.3f} "
                  f"{result.retries:>14}")


def bench_compare(nx: int, ny: int, seeds: int) -> None:
    """This project's maps against Isomap, MDS and dead reckoning on the same data."""
    try:
        from sklearn.manifold import MDS, Isomap
    except ImportError:
        MDS = Isomap = None
    print(f"\n== layout methods, {nx}x{ny} grid at 0.5 m, serpentine, d = 896, odometry with 3% "
          f"length noise, 1 deg/step heading noise, 3 deg/m heading bias, mean over "
          f"{seeds} seeds (disparity / 4-neighbour preservation / seconds) ==")
    rows: dict[str, list[tuple[float, float, float]]] = {}

    def add(name: str, est: np.ndarray, xy: np.ndarray, seconds: float) -> None:
        q = evaluate_map(est, xy, step=0.5)
        rows.setdefault(name, []).append((q.disparity, q.neighbours, seconds))

    for seed in range(seeds):
        xy = serpentine(nx, ny, 0.5)
        desc = descriptors(xy, seed=seed)
        odom = odometry(xy, seed=seed + 100)
        add("dead reckoning", odom, xy, 0.0)
        for name, use_odom, extra in (("incremental + odometry", True, {}),
                                      ("incremental, appearance only", False, {}),
                                      ("incremental + odometry + refine", True,
                                       {"refine": True})):
            t0 = time.perf_counter()
            tmap = TopologicalMap(MapParams(use_odometry=use_odom, global_period=16, **extra))
            for t in range(len(xy)):
                tmap.update(desc[t], odom[t], t)
            tmap.finish()
            add(name, tmap.positions, xy, time.perf_counter() - t0)
        t0 = time.perf_counter()
        pos = build_batch(desc, MapParams(), init=InitLayout.RANDOM, seed=seed)
        add("batch, random start", pos, xy, time.perf_counter() - t0)
        t0 = time.perf_counter()
        pos = build_batch(desc, MapParams(), init=InitLayout.PCA)
        add("batch, PCA start", pos, xy, time.perf_counter() - t0)
        t0 = time.perf_counter()
        springs = appearance_springs(desc, MapParams())
        add("batch PCA + refine", refine(pos, springs), xy,
            time.perf_counter() - t0 + rows["batch, PCA start"][-1][2])
        if Isomap is not None:
            t0 = time.perf_counter()
            emb = Isomap(n_neighbors=8, n_components=2).fit_transform(desc.astype(np.float64))
            add("sklearn Isomap (k=8)", emb, xy, time.perf_counter() - t0)
            dist = np.linalg.norm(desc[:, None, :].astype(np.float64) - desc[None], axis=2)
            t0 = time.perf_counter()
            with warnings.catch_warnings():  # parameter renames across scikit-learn versions
                warnings.simplefilter("ignore", FutureWarning)
                emb = MDS(n_components=2, dissimilarity="precomputed", random_state=seed,
                          n_init=4).fit_transform(dist)
            add("sklearn metric MDS", emb, xy, time.perf_counter() - t0)
    if Isomap is None:
        print("sklearn Isomap / MDS: skipped (scikit-learn not installed)")
    print(f"{'method':<34} {'disparity':>10} {'worst':>8} {'neighbours':>11} {'seconds':>8}")
    for name, values in rows.items():
        v = np.asarray(values)
        print(f"{name:<34} {v[:, 0].mean():>10.4f} {v[:, 0].max():>8.4f} {v[:, 1].mean():>11.3f} "
              f"{v[:, 2].mean():>8.3f}")


def bench_real(logs: list[str]) -> None:
    """Per log (real pipeline, ground truth): the map with odometry, appearance only, dead
    reckoning, and scikit-learn Isomap / metric MDS on the same descriptors (disparity /
    4-neighbour preservation)."""
    from appmap.config import load_config
    from appmap.process import _open, make_fitted_descriptor, run, truth_step, Topics
    from appmap.pipeline import Preprocessor
    try:
        from sklearn.manifold import MDS, Isomap
    except ImportError:
        MDS = Isomap = None
    print("\n== real logs: disparity / 4-neighbour preservation ==")
    print(f"{'log':<22} {'odometry':>13} {'appearance':>13} {'dead reck.':>13} "
          f"{'Isomap k=4':>13} {'Isomap k=8':>13} {'MDS':>13}")
    for log in logs:
        cells = []
        truth = None
        for use_odometry in (True, False):
            summary = run(log, load_config(None, use_odometry=use_odometry)).summary
            truth = np.asarray(summary.truth_xy)
            q = evaluate_map(summary.node_xy, truth, step=truth_step(truth),
                             allow_reflection=not use_odometry)
            cells.append((q.disparity, q.neighbours))
        config = load_config(None)
        replay = _open(log, config, None, Topics())
        descriptor = make_fitted_descriptor(config, replay)
        prepare = Preprocessor(config, replay.camera)
        desc, odom = [], []
        for frame in replay:
            desc.append(descriptor.describe(prepare(frame.image)[1][None]).position[0])
            odom.append(frame.odom.xy)
        desc = np.asarray(desc, np.float64)
        step = truth_step(truth)
        q = evaluate_map(np.asarray(odom), truth, step=step, allow_reflection=False)
        cells.append((q.disparity, q.neighbours))
        if Isomap is not None:
            for k in (4, 8):
                emb = Isomap(n_neighbors=k, n_components=2).fit_transform(desc)
                q = evaluate_map(emb, truth, step=step)
                cells.append((q.disparity, q.neighbours))
            dist = np.linalg.norm(desc[:, None, :] - desc[None], axis=2)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                emb = MDS(n_components=2, dissimilarity="precomputed", random_state=0,
                          n_init=4).fit_transform(dist)
            q = evaluate_map(emb, truth, step=step)
            cells.append((q.disparity, q.neighbours))
        print(f"{Path(log).stem:<22} " + " ".join(f"{d:>6.4f}/{n:.3f}" for d, n in cells))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=["insert", "fig6", "compare", "real"],
                        action="append")
    parser.add_argument("--logs", nargs="*", default=["data/office.mcap"],
                        help="logs with ground truth for --only real")
    parser.add_argument("--nodes", type=int, default=10_000)
    parser.add_argument("--trajectory", choices=["serpentine", "walk"], default="serpentine")
    parser.add_argument("--no-odometry", action="store_true")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--bias", type=float, default=1.0, help="odometry heading bias, deg/m")
    parser.add_argument("--heading-noise", type=float, default=0.5, help="deg per step")
    args = parser.parse_args(argv)
    only = set(args.only or ["insert", "fig6", "compare"])
    if "insert" in only:
        bench_insert(args.nodes, not args.no_odometry, args.trajectory, args.bias,
                     args.heading_noise)
    if "fig6" in only:
        bench_fig6([(3, 3), (4, 4), (5, 5), (6, 6), (6, 8), (8, 10)], [0.5, 0.1, 0.01])
    if "compare" in only:
        bench_compare(6, 8, args.seeds)
    if "real" in only:
        bench_real(args.logs)


if __name__ == "__main__":
    main()
