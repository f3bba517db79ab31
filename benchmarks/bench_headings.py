"""Speed of the verifier's headings (:meth:`SpectralVerifier.headings_many`, the coarse search
and the sector refinement) beside the implementation they were first written as (commit
3920d02, kept in ``tests/localize/test_headings_reference.py``), in the same run, on records of
seeded synthetic panoramas (56 rows, 256 columns).

    OPENBLAS_NUM_THREADS=1 python -m benchmarks.bench_headings [--repeat 9]

Blocks: one frame's ``k = 3`` headings, a block of 8 frames' 24, one frame against the
sequence filter's 23 carried nodes, and 64 frames' 192. Each query's first reference is its
own panorama turned, the others are other panoramas. Each figure is the median of
``--repeat`` timings, the two implementations timed in turn (the machine may be shared),
the best beside it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from appmap.localize.verify import SpectralVerifier
from tests.synthetic import smooth_panoramas

__all__ = ["pairs", "main"]

#: (queries, references each) of the blocks timed
BLOCKS = ((1, 3), (8, 3), (1, 23), (64, 3))


def pairs(b: int = 64, m: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(b, 63, 56) query records and (b, m, 63, 56) reference records: each query is its
    first reference's panorama rolled by a seeded number of columns, with a little noise."""
    verifier = SpectralVerifier()
    rng = np.random.default_rng(seed)
    places = smooth_panoramas(b * m, seed=seed)
    shifts = rng.integers(0, 256, size=b)
    queries = np.stack([np.roll(places[i * m], shifts[i], axis=1) for i in range(b)])
    queries = queries + 0.02 * rng.normal(size=queries.shape).astype(np.float32)
    return (verifier.records(queries),
            verifier.records(places).reshape(b, m, *verifier.record_shape(places.shape[1])))


def main() -> None:
    from tests.localize.test_headings_reference import reference_headings

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args()
    verifier = SpectralVerifier()
    ways = {"now": verifier.headings_many,
            "3920d02": lambda q, r: reference_headings(verifier, q, r)}
    print(f"{'block':>8} {'now ms':>9} {'best':>7} {'3920d02 ms':>11} {'best':>7} {'ratio':>6}")
    for b, m in BLOCKS:
        q, r = pairs(b, m)
        times: dict[str, list[float]] = {name: [] for name in ways}
        for f in ways.values():
            f(q, r)
        for _ in range(args.repeat):
            for name, f in ways.items():
                start = time.perf_counter()
                f(q, r)
                times[name].append(1e3 * (time.perf_counter() - start))
        now, old = np.median(times["now"]), np.median(times["3920d02"])
        print(f"{b:>3} x {m:<3} {now:>9.2f} {min(times['now']):>7.2f} {old:>11.2f} "
              f"{min(times['3920d02']):>7.2f} {now / old:>6.2f}")


if __name__ == "__main__":
    main()
