"""Mapping benchmarks: insertion cost against map size, and the map on real logs beside dead
reckoning and scikit-learn's Isomap (k = 8) on the same descriptors (docs/mapping.md).

Run from the repository root::

    python -m benchmarks.bench_mapping --only insert --nodes 10000 [--no-odometry]
    python -m benchmarks.bench_mapping --only real --logs data/office.mcap /tmp/hall.mcap

(The first seed's batch against incremental maps, its Fig. 6, is ``appmap evaluate
evaluations/papers.toml``.)

Insertion timings are wall-clock per ``update``, with BLAS held to one thread by the package
(a multi-threaded BLAS matrix-vector product stalls under load).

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
import time
from pathlib import Path

import numpy as np

from appmap.mapping import MapParams, TopologicalMap
from appmap.mapping.quality import evaluate_map
from tests.synthetic import position_features, random_walk, serpentine

# -- synthetic data --------------------------------------------------------------------------

def odometry(xy: np.ndarray, length_noise: float = 0.02, heading_noise_deg: float = 0.5,
             heading_bias_deg_per_m: float = 1.0, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Dead reckoning of the drive: (n, 2) positions and (n,) yaw, from the true step lengths
    and turns with noise and bias; and the true yaw along the drive."""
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
    yaw = np.concatenate([[heading[0]], psi])
    true_yaw = np.concatenate([heading, heading[-1:]])
    return np.column_stack([out.real, out.imag]), yaw, true_yaw


# -- benchmarks ------------------------------------------------------------------------------

def bench_insert(n_nodes: int, use_odometry: bool, trajectory: str, bias_deg_per_m: float,
                 heading_noise_deg: float) -> None:
    if trajectory == "serpentine":
        side = int(math.ceil(math.sqrt(n_nodes)))
        xy = serpentine(side, int(math.ceil(n_nodes / side)), 0.5)[:n_nodes]
    else:
        xy = random_walk(n_nodes, 0.5, 0.5 * math.sqrt(n_nodes) / 2)
    desc = position_features(xy)
    odom, yaw, true_yaw = odometry(xy, length_noise=0.02, heading_noise_deg=heading_noise_deg,
                                   heading_bias_deg_per_m=bias_deg_per_m)
    rng = np.random.default_rng(7)
    # loop closures measure the true relative heading with 0.5 deg of noise
    tmap = TopologicalMap(MapParams(use_odometry=use_odometry), heading=lambda q, nodes: np.array(
        [true_yaw[int(q)] - true_yaw[j] + math.radians(0.5) * rng.normal() for j in nodes]))
    times = np.zeros(n_nodes)
    cpu = np.zeros(n_nodes)  # process CPU time: less sensitive to other load on the machine
    global_at = np.zeros(n_nodes, bool)
    start = time.perf_counter()
    for t in range(n_nodes):
        t0, c0 = time.perf_counter(), time.process_time()
        update = tmap.update(desc[t], odom[t], t * 100_000_000, yaw[t], np.array(t))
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


def bench_solver(n_nodes: int) -> None:
    """The pose graph's final factor graph on the synthetic serpentine (as ``insert``):
    GTSAM's Levenberg-Marquardt on the whole graph (what a global pass runs) against iSAM2
    fed the same factors node by node (docs/mapping.md: which solver, and why)."""
    import gtsam

    side = int(math.ceil(math.sqrt(n_nodes)))
    xy = serpentine(side, int(math.ceil(n_nodes / side)), 0.5)[:n_nodes]
    desc = position_features(xy)
    odom, yaw, true_yaw = odometry(xy)
    rng = np.random.default_rng(7)
    tmap = TopologicalMap(MapParams(), heading=lambda q, nodes: np.array(
        [true_yaw[int(q)] - true_yaw[j] + math.radians(0.5) * rng.normal() for j in nodes]))
    for t in range(n_nodes):
        tmap.update(desc[t], odom[t], t * 100_000_000, yaw[t], np.array(t))
    tmap.finish()
    pg = tmap.pose_graph
    m = pg._m
    heading, ranged = pg._heading_on[:m].copy(), pg._range_on[:m].copy()
    graph = pg._graph(heading, ranged)
    dead = pg._odometry_layout()
    print(f"\n== solvers on the final pose graph: {n_nodes} nodes, {graph.size()} factors "
          f"({int(heading.sum())} heading, {int(ranged.sum())} range closures) ==")
    for name, start in (("LM from dead reckoning", dead), ("LM from the solution", pg.poses)):
        t0 = time.perf_counter()
        out, iterations, cost = pg._solve(heading, ranged, start)
        dt = time.perf_counter() - t0
        q = evaluate_map(out[:, :2], xy, step=0.5)
        print(f"{name:<28} {dt:7.2f} s  {iterations:3d} iterations  error {cost:12.2f}  "
              f"disparity {q.disparity:.4f}")
    # iSAM2: the factors of each node as it comes (its odometry step and its closures)
    by_node: dict[int, list] = {}
    for k in range(graph.size()):
        factor = graph.at(k)
        by_node.setdefault(max(factor.keys()), []).append(factor)
    params = gtsam.ISAM2Params()
    isam = gtsam.ISAM2(params)
    times = []
    t0 = time.perf_counter()
    for t in range(n_nodes):
        new = gtsam.NonlinearFactorGraph()
        for factor in by_node.get(t, []):
            new.add(factor)
        values = gtsam.Values()
        values.insert(t, gtsam.Pose2(*(dead[t] if t == 0 else
                                       _compose_np(isam_pose(isam, t - 1), dead, t))))
        t1 = time.perf_counter()
        isam.update(new, values)
        times.append(time.perf_counter() - t1)
    total = time.perf_counter() - t0
    result = isam.calculateEstimate()
    out = np.array([[result.atPose2(t).x(), result.atPose2(t).y()] for t in range(n_nodes)])
    q = evaluate_map(out, xy, step=0.5)
    print(f"{'iSAM2, node by node':<28} {total:7.2f} s  update median {np.median(times)*1e3:.2f} "
          f"ms, max {np.max(times)*1e3:.0f} ms  error {graph.error(result):12.2f}  "
          f"disparity {q.disparity:.4f}")
    diff = np.hypot(*(out - pg.poses[:, :2]).T)
    print(f"iSAM2 against LM: node positions differ by median {np.median(diff):.4f} m, "
          f"max {diff.max():.4f} m")


def isam_pose(isam, t: int) -> np.ndarray:
    p = isam.calculateEstimatePose2(t)
    return np.array([p.x(), p.y(), p.theta()])


def _compose_np(prev: np.ndarray, dead: np.ndarray, t: int) -> np.ndarray:
    """``prev`` composed with the dead-reckoning step from ``t - 1`` to ``t``."""
    a, b = dead[t - 1], dead[t]
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    rel = (c * dx + s * dy, -s * dx + c * dy, b[2] - a[2])
    c, s = math.cos(prev[2]), math.sin(prev[2])
    return np.array([prev[0] + c * rel[0] - s * rel[1], prev[1] + s * rel[0] + c * rel[1],
                     prev[2] + rel[2]])


def bench_real(logs: list[str]) -> None:
    """Per log (real pipeline, ground truth): the map with odometry, appearance only, dead
    reckoning, and scikit-learn Isomap k = 8 on the same descriptors (disparity / 4-neighbour
    preservation). scikit-learn is needed here only; the library never imports it."""
    from appmap.config import load_config
    from appmap.mapping.quality import typical_step
    from appmap.process import run
    try:
        from sklearn.manifold import Isomap
    except ImportError:
        Isomap = None
    print("\n== real logs: disparity / 4-neighbour preservation ==")
    print(f"{'log':<26} {'odometry':>13} {'dead reck.':>13} {'appearance':>13} "
          f"{'Isomap k=8':>13}")
    for log in logs:
        cells = []
        truth = None
        result = None
        for use_odometry in (True, False):
            result = run(log, load_config(None, use_odometry=use_odometry))
            summary = result.summary
            truth = np.asarray(summary.truth_xy)
            metric = use_odometry and result.pipeline.map.mode == "posegraph"
            q = evaluate_map(summary.node_xy, truth, step=typical_step(truth),
                             allow_reflection=not metric)
            cells.append((q.disparity, q.neighbours) if metric or not use_odometry
                         else (math.nan, math.nan))
            if use_odometry:
                odom = [f.odom.xy for f in result.replay] if metric else None
                if odom is not None:
                    q = evaluate_map(np.asarray(odom), truth, step=typical_step(truth),
                                     allow_reflection=False)
                    cells.append((q.disparity, q.neighbours))
                else:
                    cells.append((math.nan, math.nan))
        desc = np.asarray(result.pipeline.store.position, np.float64)
        if Isomap is not None:
            emb = Isomap(n_neighbors=8, n_components=2).fit_transform(desc)
            q = evaluate_map(emb, truth, step=typical_step(truth))
            cells.append((q.disparity, q.neighbours))
        print(f"{Path(log).stem:<26} " + " ".join(
            f"{d:>6.4f}/{n:.3f}" if math.isfinite(d) else f"{'-':>13}" for d, n in cells),
            flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=["insert", "real", "solver"], action="append")
    parser.add_argument("--logs", nargs="*", default=["data/office.mcap"],
                        help="logs with ground truth for --only real")
    parser.add_argument("--nodes", type=int, default=10_000)
    parser.add_argument("--trajectory", choices=["serpentine", "walk"], default="serpentine")
    parser.add_argument("--no-odometry", action="store_true")
    parser.add_argument("--bias", type=float, default=1.0, help="odometry heading bias, deg/m")
    parser.add_argument("--heading-noise", type=float, default=0.5, help="deg per step")
    args = parser.parse_args(argv)
    only = set(args.only or ["insert"])
    if "insert" in only:
        bench_insert(args.nodes, not args.no_odometry, args.trajectory, args.bias,
                     args.heading_noise)
    if "real" in only:
        bench_real(args.logs)
    if "solver" in only:
        bench_solver(args.nodes)


if __name__ == "__main__":
    main()
