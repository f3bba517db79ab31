"""The descriptor store's nearest-neighbour search and the localizer."""

from __future__ import annotations

import numpy as np

from appmap.descriptors.fourier import FourierSignature
from appmap.localize.localizer import Localizer
from appmap.localize.store import DescriptorStore
from tests.synthetic import smooth_panorama, smooth_panoramas


def _store(x: np.ndarray, **options) -> DescriptorStore:
    return DescriptorStore.from_arrays(x, np.zeros((len(x), 1), np.complex64),
                                       np.arange(len(x)), **options)


def test_exact_search_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 32)).astype(np.float32)
    store = _store(x)
    for q in rng.normal(size=(20, 32)).astype(np.float32):
        idx, dist = store.nearest(q, 5)
        d = np.linalg.norm(x - q, axis=1)
        np.testing.assert_array_equal(idx, np.argsort(d)[:5])
        np.testing.assert_allclose(dist, np.sort(d)[:5], rtol=1e-4)


def _trajectory(rng: np.random.Generator, n: int, length: float) -> np.ndarray:
    """(n, 256) float32 descriptors along a trajectory of ``length`` (low intrinsic
    dimension, as in a map): 40 sines of it mixed, with noise."""
    t = np.linspace(0, length, n)
    feats = np.stack([np.sin(t * f + p) for f, p in rng.normal(size=(40, 2))], axis=1)
    x = (feats @ rng.normal(size=(40, 256))).astype(np.float32)
    x += rng.normal(0, 0.05, x.shape).astype(np.float32)
    return x


def test_indexed_search_agrees_with_exact_on_structured_descriptors() -> None:
    """Descriptors along a trajectory (low intrinsic dimension, as in a map)."""
    rng = np.random.default_rng(1)
    n = 6000
    x = _trajectory(rng, n, 40.0)
    indexed = _store(x, index_from=1000)
    exact = _store(x, index_from=10**9)
    queries = x[rng.choice(n, 100)] + rng.normal(0, 0.05, (100, 256)).astype(np.float32)
    same = sum(np.array_equal(indexed.nearest(q, 3)[0], exact.nearest(q, 3)[0])
               for q in queries)
    assert same >= 97
    # rows added after the index was built are still found
    extra = rng.normal(size=256).astype(np.float32) * 50
    indexed.add(extra, np.zeros(1, np.complex64), 99)
    assert indexed.nearest(extra, 1)[0][0] == n


def test_localizer_top_k_and_heading() -> None:
    fs = FourierSignature()
    panos = np.stack([smooth_panorama(seed=s) / 255.0 for s in range(5)]).astype(np.float32)
    batch = fs.describe(panos)
    store = DescriptorStore.from_arrays(batch.position, batch.orientation, np.arange(5) * 10)
    loc = Localizer(fs, store, k=3)
    query = fs.describe(np.roll(panos[2], -32, axis=1)[None])  # turned +45 degrees
    result = loc.localize(7, query.position[0], query.orientation[0])
    assert [c.rank for c in result.candidates] == [1, 2, 3]
    best = result.best
    assert best.node == 2 and best.map_stamp_ns == 20
    assert abs(np.degrees(best.heading_rad) - 45.0) < 0.1
    assert 0.0 < result.confidence <= 1.0


def test_a_block_of_queries_gets_what_each_query_alone_gets() -> None:
    """The batched search ranks by one matrix product and re-ranks exactly: each query's
    neighbours and distances equal, to the last digit, those of the query searched alone,
    on near-duplicates (ties) as well as on ordinary descriptors, with and without the
    index."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=(600, 64)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    x[300:340] = x[300]          # exact duplicates: ties broken by the lower row
    x[340:360] = x[301] + np.float32(1e-7)
    queries = np.concatenate([x[rng.choice(600, 30)]
                              + rng.normal(0, 0.05, (30, 64)).astype(np.float32),
                              x[300:302], rng.normal(size=(10, 64)).astype(np.float32)])
    for options in ({}, {"index_from": 128}):
        store = _store(x, **options)
        idx, dist = store.nearest_many(queries, 50)
        for i, q in enumerate(queries):
            alone_idx, alone_dist = store.nearest(q, 50)
            np.testing.assert_array_equal(idx[i], alone_idx)
            np.testing.assert_array_equal(dist[i], alone_dist)
        if not options:   # the exact search is exact: brute force in float64 agrees
            d = np.linalg.norm(x.astype(np.float64)[None] - queries.astype(np.float64)[:, None],
                               axis=2)
            np.testing.assert_allclose(dist, np.sort(d, axis=1)[:, :50], atol=1e-5)
            assert list(idx[30, :40]) == list(range(300, 340))


def test_localizer_block_equals_frame_by_frame() -> None:
    from appmap.localize.verify import SpectralVerifier
    fs, verifier = FourierSignature(), SpectralVerifier()
    panos = smooth_panoramas(120, seed=4)
    batch, records = fs.describe(panos), verifier.records(panos)
    store = DescriptorStore.from_arrays(batch.position[:100], batch.orientation[:100],
                                        np.arange(100) * 10, records[:100])
    queries = np.roll(panos[95:], 17, axis=2) + 0.02 * smooth_panoramas(25, seed=5)
    qb, qr = fs.describe(queries), verifier.records(queries)
    for v in (verifier, None):
        loc = Localizer(fs, store, k=3, verifier=v)
        block = loc.localize_many(np.arange(25), qb.position, qb.orientation,
                                  qr if v else None)
        alone = [loc.localize(i, qb.position[i], qb.orientation[i], qr[i] if v else None)
                 for i in range(25)]
        assert block == alone
        assert all(r.best.node == 95 + i for i, r in enumerate(block[:5]))


def test_verified_distances_kept_exact_for_the_nearest() -> None:
    """Leaving far candidates unrefined changes none of the nearest ``keep`` distances, and
    the others are never nearer than they would be refined."""
    from appmap.localize.verify import SpectralVerifier
    verifier = SpectralVerifier()
    panos = smooth_panoramas(60, seed=6)
    records = verifier.records(panos)
    queries = verifier.records(np.roll(panos[:8], 5, axis=2) + 0.05 * smooth_panoramas(8, seed=7))
    cands = records[np.random.default_rng(8).permutation(60)[None].repeat(8, 0)]
    full = verifier.distances_many(queries, cands)
    kept = verifier.distances_many(queries, cands, keep=3)
    for f, k in zip(full, kept):
        near = np.argsort(f, kind="stable")[:3]
        np.testing.assert_array_equal(np.argsort(k, kind="stable")[:3], near)
        np.testing.assert_array_equal(k[near], f[near])
        assert np.all(k >= f)


def test_a_growing_block_gets_what_frame_by_frame_insertion_gets() -> None:
    """A map being built: each frame of a block against the nodes before it, the block's
    own earlier frames included, equals localizing and adding the frames one at a time."""
    from appmap.localize.verify import SpectralVerifier
    fs, verifier = FourierSignature(), SpectralVerifier()
    panos = smooth_panoramas(90, seed=9)
    panos[70:75] = panos[69]            # repeated frames: ties with the block's own frames
    batch, records = fs.describe(panos), verifier.records(panos)
    stamps = np.arange(90) * 10

    def store_of(n: int) -> DescriptorStore:
        store = DescriptorStore(batch.position.shape[1], batch.orientation.shape[1:],
                                batch.orientation.dtype, verify_shape=records.shape[1:])
        for i in range(n):
            store.add(batch.position[i], batch.orientation[i], stamps[i], records[i])
        return store

    for v in (verifier, None):
        one = store_of(60)
        loc = Localizer(fs, one, k=3, verifier=v)
        alone = []
        for i in range(60, 90):
            alone.append(loc.localize(stamps[i], batch.position[i], batch.orientation[i],
                                      records[i] if v else None))
            one.add(batch.position[i], batch.orientation[i], stamps[i], records[i])
        grown = Localizer(fs, store_of(60), k=3, verifier=v)
        assert grown.grows_exactly(30)
        block = grown.localize_growing(stamps[60:], batch.position[60:],
                                       batch.orientation[60:], records[60:] if v else None)
        assert block == alone
        assert block[11].best.node == 69 and block[11].best.distance < 1e-6   # frame 71
    assert not Localizer(fs, store_of(10), k=3, verifier=verifier).grows_exactly(5)


def test_a_growing_indexed_store_finds_what_an_exact_scan_finds() -> None:
    """A map being built: rows added after the PCA index was fitted are projected on its
    basis as they come (no exact scan of them), the basis fitted again when the table has
    doubled; each new row's nearest earlier rows are still the exact scan's."""
    rng = np.random.default_rng(3)
    n = 3000
    x = _trajectory(rng, n, 60.0)
    grown = DescriptorStore(256, (1,), np.complex64, index_from=500)
    same = checked = 0
    fitted = set()
    for i, row in enumerate(x):
        if i >= 500 and i % 10 == 0:
            got = grown.nearest(row, 4)[0]
            d = np.linalg.norm(x[:i] - row, axis=1)
            same += np.array_equal(got, np.argsort(d, kind="stable")[:4])
            checked += 1
            fitted.add(grown._projection.fitted)
            assert grown._projection.size == i     # every row is in the index
        grown.add(row, np.zeros(1, np.complex64), i)
    assert same >= 0.97 * checked
    assert len(fitted) == 3                        # fitted at 500, 1001 and 2003 rows
