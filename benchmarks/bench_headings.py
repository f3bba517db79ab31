"""Speed of the verifier's headings (:meth:`SpectralVerifier.headings_many`, the coarse search
and the sector refinement): milliseconds per block of 64 queries by 3 references, and per
pair, on records of seeded synthetic panoramas (56 rows, 256 columns).

    OPENBLAS_NUM_THREADS=1 python -m benchmarks.bench_headings [--repeat 7]

Each query's first reference is its own panorama turned, moved a column or two and noised
(what a correct match looks like), the other two are other panoramas. The figure is the
median of ``--repeat`` timings (the machine may be shared), the best beside it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from appmap.localize.verify import SpectralVerifier
from tests.synthetic import smooth_panoramas

__all__ = ["pairs", "main"]


def pairs(b: int = 64, m: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(b, 63, 56) query records and (b, m, 63, 56) reference records."""
    verifier = SpectralVerifier()
    rng = np.random.default_rng(seed)
    places = smooth_panoramas(b * m, seed=seed)
    shifts = rng.integers(0, 256, size=b)
    queries = np.stack([np.roll(places[i * m], shifts[i], axis=1) for i in range(b)])
    queries = queries + 0.02 * rng.normal(size=queries.shape).astype(np.float32)
    return (verifier.records(queries),
            verifier.records(places).reshape(b, m, *verifier.record_shape(places.shape[1])))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--b", type=int, default=64)
    parser.add_argument("--m", type=int, default=3)
    args = parser.parse_args()
    verifier = SpectralVerifier()
    q, r = pairs(args.b, args.m)
    verifier.headings_many(q, r)
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        verifier.headings_many(q, r)
        times.append(time.perf_counter() - start)
    median, best = 1e3 * float(np.median(times)), 1e3 * min(times)
    single = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        for i in range(8):
            verifier.headings_many(q[i:i + 1], r[i:i + 1])
        single.append((time.perf_counter() - start) / 8)
    print(f"headings_many, {args.b} x {args.m} pairs: median {median:.2f} ms (best {best:.2f}), "
          f"{1e3 * median / (args.b * args.m):.1f} us/pair; one query's {args.m}: median "
          f"{1e3 * float(np.median(single)):.3f} ms (best {1e3 * min(single):.3f})")


if __name__ == "__main__":
    main()
