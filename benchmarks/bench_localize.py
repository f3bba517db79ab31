"""Localization latency against maps of 1,000, 10,000 and 100,000 nodes, one query at a time
(as the pipeline asks), with scikit-learn's NearestNeighbors and faiss side by side, and how
often the approximate searches return the exact scan's top 3.

    python -m benchmarks.bench_localize [--repeat 3] [--quick]

Descriptors are Fourier signatures (56 rows x 16 coefficients = 896 values) of simulated
panoramas: the map is a 10,000-frame random drive through the ``office`` set, the queries a
second drive (another seed) through the same set, both through the pipeline's unwarp and
filter. There is no simulated log of 100,000 frames (it would take half an hour to render), so
the 100,000-node map is synthetic: random Fourier features of the positions of a random walk
(``bench_mapping.descriptors``, the same dimension), queried at positions nearby.

Methods: ``DescriptorStore`` scanning exactly and with its PCA coarse index (the default from
4,096 nodes on), ``sklearn.neighbors.NearestNeighbors`` (brute force), and where faiss-cpu is
installed ``IndexFlatL2`` (exact) and ``IndexHNSWFlat`` (approximate, M = 32). scikit-learn
and faiss are optional: ``pip install scikit-learn faiss-cpu``; a missing one is skipped.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks.common import DEFAULT_CACHE, Measurement, at_most, sim_log

SECTION = "localize"
K = 3
TARGET_MS = 1.0        # one query against 10,000 nodes
SIZES = (1_000, 10_000, 100_000)


# --------------------------------------------------------------------------- data


def fourier_signatures(log: Path, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """(position (n, 896) float32, orientation (n, 56, 16) complex64) of every frame of a
    log, through the pipeline's preprocessing; cached beside the log."""
    out = cache / f"{log.stem}.fourier.npz"
    if out.exists() and out.stat().st_mtime >= log.stat().st_mtime:
        with np.load(out) as data:
            return data["position"], data["orientation"]
    from appmap.config import load_config
    from appmap.descriptors.fourier import FourierSignature
    from appmap.log.replay import Replay
    from appmap.pipeline import Preprocessor

    config = load_config()
    replay = Replay(log)
    prepare = Preprocessor(config, replay.camera)
    fourier = FourierSignature()
    positions, orientations, batch = [], [], []
    for frame in replay:
        batch.append(prepare(frame.image)[1])
        if len(batch) == 256:
            described = fourier.describe(np.stack(batch))
            positions.append(described.position)
            orientations.append(described.orientation)
            batch = []
    if batch:
        described = fourier.describe(np.stack(batch))
        positions.append(described.position)
        orientations.append(described.orientation)
    position = np.concatenate(positions)
    orientation = np.concatenate(orientations)
    np.savez(out, position=position, orientation=orientation)
    return position, orientation


def synthetic(n: int, queries: int, d: int = 896, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(map (n, d), queries (queries, d)) random Fourier features of a random walk."""
    from tests.synthetic import position_features, random_walk
    xy = random_walk(n, 0.5, 0.5 * math.sqrt(n) / 2, seed=seed)
    rng = np.random.default_rng(seed + 1)
    near = xy[rng.choice(n, queries)] + rng.normal(0.0, 0.1, (queries, 2))
    both = position_features(np.vstack([xy, near]), d=d, seed=seed)
    return both[:n], both[n:]


# --------------------------------------------------------------------------- searches


class _Search:
    """One method: a name, a set-up (timed), a single-query function returning indices."""

    def __init__(self, name: str, build: Callable[[np.ndarray], Callable[[np.ndarray],
                                                                          np.ndarray]],
                 exact: bool) -> None:
        self.name, self.build, self.exact = name, build, exact


def _store(index_from: int):
    from appmap.localize.store import DescriptorStore

    def build(x: np.ndarray):
        store = DescriptorStore.from_arrays(x, np.zeros((len(x), 1), np.complex64),
                                            np.arange(len(x)), index_from=index_from)
        store.nearest(x[0], K)  # builds the index when there is one
        return lambda q: store.nearest(q, K)[0]
    return build


def _sklearn(x: np.ndarray):
    from sklearn.neighbors import NearestNeighbors
    model = NearestNeighbors(n_neighbors=K, algorithm="brute").fit(x)
    return lambda q: model.kneighbors(q[None], return_distance=False)[0]


def _faiss_flat(x: np.ndarray):
    import faiss
    index = faiss.IndexFlatL2(x.shape[1])
    index.add(np.ascontiguousarray(x, dtype=np.float32))
    return lambda q: index.search(q[None], K)[1][0]


def _faiss_hnsw(x: np.ndarray):
    import faiss
    index = faiss.IndexHNSWFlat(x.shape[1], 32)
    index.hnsw.efSearch = 64
    index.add(np.ascontiguousarray(x, dtype=np.float32))
    return lambda q: index.search(q[None], K)[1][0]


def searches() -> tuple[list[_Search], list[str]]:
    methods = [_Search("DescriptorStore exact scan", _store(10**12), True),
               _Search("DescriptorStore PCA index", _store(4096), False)]
    skipped = []
    try:
        import sklearn  # noqa: F401
        methods.append(_Search("sklearn NearestNeighbors brute", _sklearn, True))
    except ImportError:
        skipped.append("scikit-learn (not installed)")
    try:
        import faiss
        faiss.omp_set_num_threads(1)
        methods.append(_Search("faiss IndexFlatL2", _faiss_flat, True))
        methods.append(_Search("faiss IndexHNSWFlat M=32 ef=64", _faiss_hnsw, False))
    except ImportError:
        skipped.append("faiss (not installed)")
    return methods, skipped


def latency_ms(query: Callable[[np.ndarray], np.ndarray], queries: np.ndarray,
               repeat: int) -> float:
    """Best over ``repeat`` passes of the mean time of one query (ms)."""
    for q in queries[: min(10, len(queries))]:
        query(q)
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        for q in queries:
            query(q)
        best = min(best, (time.perf_counter() - start) / len(queries))
    return 1e3 * best


def agreement(query: Callable[[np.ndarray], np.ndarray], truth: list[np.ndarray],
              queries: np.ndarray) -> tuple[float, float, float]:
    """(same ordered top 3, same top 1, share of the exact top 3 found) against ``truth``."""
    same = first = found = 0
    for q, exact in zip(queries, truth):
        got = np.asarray(query(q))
        same += bool(np.array_equal(got, exact))
        first += bool(got[0] == exact[0])
        found += len(set(got.tolist()) & set(exact.tolist()))
    n = len(queries)
    return same / n, first / n, found / (K * n)


# --------------------------------------------------------------------------- the benchmark


def measure(cache: Path = DEFAULT_CACHE, repeat: int = 3, quick: bool = False,
            out=print) -> list[Measurement]:
    map_frames = 2000 if quick else 10_000
    map_log = sim_log(cache, "office", frames=map_frames, trajectory="random", seed=0)
    query_log = sim_log(cache, "office", frames=1000, trajectory="random", seed=1)
    real_map, real_orient = fourier_signatures(map_log, cache)
    real_queries, query_orient = fourier_signatures(query_log, cache)
    sizes = [s for s in SIZES if s <= len(real_map)] + [SIZES[-1] // (10 if quick else 1)]
    methods, skipped = searches()
    rows: list[Measurement] = []
    table: list[str] = []
    agree_lines: list[str] = []
    for n in sizes:
        realistic = n <= len(real_map)
        if realistic:
            x, queries, kind = real_map[:n], real_queries, "Fourier signatures, sim office"
        else:
            x, queries = synthetic(n, 1000)
            kind = "synthetic random Fourier features"
        timed = queries[: 100 if n >= 100_000 else 200]
        truth = None
        for method in methods:
            start = time.perf_counter()
            query = method.build(x)
            build_s = time.perf_counter() - start
            ms = latency_ms(query, timed, repeat)
            line = f"{n:>8} {method.name:<32} {ms:>9.3f} {build_s:>8.2f}"
            if truth is None:  # the first method is the exact scan
                truth = [np.asarray(query(q)) for q in queries]
            elif not method.exact:
                same, first, found = agreement(query, truth, queries)
                line += f"   {100 * same:5.1f}% same top-3, {100 * first:5.1f}% same top-1"
                agree_lines.append(f"{n:>8} {method.name:<32} {100 * same:6.1f}% "
                                   f"{100 * first:6.1f}% {100 * found:6.1f}%  ({kind})")
                if method.name.startswith("DescriptorStore") and n >= 4096:
                    rows.append(Measurement(
                        SECTION, f"index top-3 = exact top-3, {n:,} nodes", 100 * same, "%",
                        note=f"{len(queries)} queries, {kind}; top-1 {100 * first:.1f}%"))
            table.append(line + f"   [{kind}]")
            label = f"query, {n:,} nodes, {method.name}"
            if n == 10_000 and method.name == "DescriptorStore PCA index":
                rows.append(at_most(SECTION, label, ms, "ms", TARGET_MS, kind))
            elif method.name.startswith("DescriptorStore") or n == 10_000:
                rows.append(Measurement(SECTION, label, ms, "ms", note=kind))
            del query
    loc_ms = localize_ms(real_map, real_orient, real_queries, query_orient, repeat)
    rows.append(Measurement(SECTION, f"Localizer.localize (search + {K} headings), "
                            f"{min(10_000, len(real_map)):,} nodes", loc_ms, "ms",
                            note="what the pipeline pays per frame"))
    out(f"\nOne query at a time, k = {K}, d = {real_map.shape[1]}, best of {repeat}")
    out(f"{'nodes':>8} {'method':<32} {'ms/query':>9} {'build s':>8}")
    out("\n".join(table))
    out(f"\nAgreement with the exact scan over {len(real_queries)} queries "
        f"(same ordered top 3 / same top 1 / exact top-3 nodes found)")
    out("\n".join(agree_lines))
    if skipped:
        out("skipped: " + ", ".join(skipped))
    return rows


def localize_ms(position, orientation, queries, query_orient, repeat: int) -> float:
    from appmap.descriptors.fourier import FourierSignature
    from appmap.localize.localizer import Localizer
    from appmap.localize.store import DescriptorStore
    n = min(10_000, len(position))
    store = DescriptorStore.from_arrays(position[:n], orientation[:n], np.arange(n))
    localizer = Localizer(FourierSignature(), store, K)
    timed = list(zip(queries[:200], query_orient[:200]))
    localizer.localize(0, *timed[0])
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        for p, o in timed:
            localizer.localize(0, p, o)
        best = min(best, (time.perf_counter() - start) / len(timed))
    return 1e3 * best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    args = parser.parse_args()
    from benchmarks.common import pin_threads, print_table
    pin_threads()
    print_table(measure(args.cache, args.repeat, args.quick))


if __name__ == "__main__":
    main()
