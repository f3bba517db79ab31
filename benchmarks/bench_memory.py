"""Memory: bytes per map node, and the peak resident memory of replays as the log grows.

    python -m benchmarks.bench_memory [--quick]

* Per node, traced with ``tracemalloc`` in this process: the descriptor store (position
  descriptor, orientation record, stamp) and the topological map (its copy of the descriptor,
  springs, bookkeeping), for Fourier signatures of simulated panoramas.
* Peak RSS (``VmHWM``) of replays in child processes on logs of 1,000, 5,000 and 10,000
  frames (random drives through the ``office`` set): localizing against a fixed map of 1,000
  nodes (the replay itself: its memory should not grow with the log), and mapping (where every
  frame becomes a node, so memory grows by the bytes per node and nothing else).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np

from benchmarks.common import DEFAULT_CACHE, Measurement, child_env, sim_log

SECTION = "memory"
LOG_FRAMES = (1_000, 5_000, 10_000)


def per_node_bytes(position: np.ndarray, orientation: np.ndarray, map_nodes: int
                   ) -> tuple[float, float]:
    """(descriptor store bytes per node, topological map bytes per node), traced."""
    from appmap.localize.store import DescriptorStore
    from appmap.mapping import MapParams, TopologicalMap

    n = len(position)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    store = DescriptorStore(position.shape[1], orientation.shape[1:], orientation.dtype)
    for i in range(n):
        store.add(position[i], orientation[i], i)
    store.nearest(position[0], 3)  # the index, when the store is large enough to have one
    store_bytes = (tracemalloc.get_traced_memory()[0] - base) / n
    del store
    base = tracemalloc.get_traced_memory()[0]
    tmap = TopologicalMap(MapParams(use_odometry=False))
    for i in range(map_nodes):
        tmap.update(position[i], None, i)
    map_bytes = (tracemalloc.get_traced_memory()[0] - base) / map_nodes
    tracemalloc.stop()
    return store_bytes, map_bytes


def measure(cache: Path = DEFAULT_CACHE, quick: bool = False, out=print) -> list[Measurement]:
    from benchmarks.bench_localize import fourier_signatures
    from benchmarks.bench_replay import run_child

    frames = (500, 1000, 2000) if quick else LOG_FRAMES
    logs = {n: sim_log(cache, "office", frames=n, trajectory="random", seed=0) for n in frames}
    position, orientation = fourier_signatures(logs[frames[-1]], cache)
    store_b, map_b = per_node_bytes(position, orientation, 500 if quick else 2000)

    work = Path(tempfile.mkdtemp(prefix="bench-memory-"))
    map_file = work / "map.npz"
    subprocess.run([sys.executable, "-m", "appmap", "process", str(logs[frames[0]]),
                    "--save-map", str(map_file), "--no-progress"], check=True,
                   env=child_env(), capture_output=True)
    localizing = {n: run_child(log, map_file=map_file) for n, log in logs.items()}
    mapping = {n: run_child(log) for n, log in logs.items()}

    out(f"\nBytes per node (tracemalloc): descriptor store {store_b:,.0f}, topological map "
        f"{map_b:,.0f} (Fourier signature: 896 float32 + 56 x 16 complex64 = "
        f"{896 * 4 + 56 * 16 * 8:,} bytes of descriptor)")
    out(f"\n{'frames':>7} {'localizing: peak RSS MB':>24} {'after imports':>14} "
        f"{'mapping: peak RSS MB':>21} {'map nodes':>10} {'store MB':>9}")
    for n in frames:
        loc, mp = localizing[n], mapping[n]
        out(f"{n:>7} {loc['peak_rss_mb']:>24.1f} {loc['rss_after_imports_mb']:>14.1f} "
            f"{mp['peak_rss_mb']:>21.1f} {mp['map_nodes']:>10} {mp['store_bytes'] / 1e6:>9.1f}")
    first, last = frames[0], frames[-1]
    loc_growth = localizing[last]["peak_rss_mb"] - localizing[first]["peak_rss_mb"]
    map_slope = ((mapping[last]["peak_rss_mb"] - mapping[first]["peak_rss_mb"]) * 2**20
                 / (mapping[last]["map_nodes"] - mapping[first]["map_nodes"]))
    out(f"localizing: peak RSS grows {loc_growth:+.1f} MB from {first:,} to {last:,} frames; "
        f"mapping: {map_slope / 1024:.1f} KiB of peak RSS per added node")
    return [
        Measurement(SECTION, "descriptor store per node", store_b / 1024, "KiB",
                    note="Fourier 56x16, tracemalloc"),
        Measurement(SECTION, "topological map per node", map_b / 1024, "KiB",
                    note=f"tracemalloc, {500 if quick else 2000} nodes, appearance only"),
        Measurement(SECTION, "mapping replay, peak RSS per node", map_slope / 1024, "KiB",
                    note=f"slope of peak RSS, {first:,} to {last:,} frames"),
        Measurement(SECTION, f"localizing replay peak RSS, {first:,} frames",
                    localizing[first]["peak_rss_mb"], "MB", note="1,000-node map"),
        Measurement(SECTION, f"localizing replay peak RSS, {last:,} frames",
                    localizing[last]["peak_rss_mb"], "MB",
                    note=f"{loc_growth:+.1f} MB from {first:,} frames"
                    + (": flat" if abs(loc_growth) < 20 else ": grows")),
        Measurement(SECTION, f"replay start-up (first pass), {last:,}-frame log",
                    localizing[last]["startup_s"], "s",
                    note=f"{localizing[first]['startup_s']:.2f} s for {first:,} frames"),
        Measurement(SECTION, f"mapping replay peak RSS, {last:,} frames",
                    mapping[last]["peak_rss_mb"], "MB", note=f"{mapping[last]['map_nodes']:,} "
                    "nodes"),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    args = parser.parse_args()
    from benchmarks.common import pin_threads, print_table
    pin_threads()
    print_table(measure(args.cache, args.quick))


if __name__ == "__main__":
    main()
