"""The descriptor store's nearest-neighbour search and the localizer."""

from __future__ import annotations

import numpy as np

from appmap.descriptors.fourier import FourierSignature
from appmap.localize.localizer import Localizer
from appmap.localize.store import DescriptorStore
from tests.synthetic import smooth_panorama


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


def test_indexed_search_agrees_with_exact_on_structured_descriptors() -> None:
    """Descriptors along a trajectory (low intrinsic dimension, as in a map)."""
    rng = np.random.default_rng(1)
    n = 6000
    t = np.linspace(0, 40, n)
    feats = np.stack([np.sin(t * f + p) for f, p in rng.normal(size=(40, 2))], axis=1)
    x = (feats @ rng.normal(size=(40, 256))).astype(np.float32)
    x += rng.normal(0, 0.05, x.shape).astype(np.float32)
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
