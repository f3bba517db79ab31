"""The verification from the records in place (SpectralVerifier.cross_gathered and
distances_of_cross) against the records gathered first (cross_many, distances_many)."""

from __future__ import annotations

import numpy as np
import pytest

from appmap.localize.verify import SpectralVerifier
from tests.synthetic import smooth_panoramas


def test_gathered_cross_spectra_and_distances_are_those_of_the_gathered_records() -> None:
    verifier = SpectralVerifier()
    records = verifier.records(smooth_panoramas(40, seed=3))
    queries = verifier.records(smooth_panoramas(6, seed=4))
    picks = np.random.default_rng(5).integers(0, len(records), (6, 25))
    gathered = records[picks]
    cross = verifier.cross_gathered(queries, records, picks)
    assert cross.dtype == np.complex64 and cross.shape == (6, 25, records.shape[1])
    assert np.array_equal(cross, verifier.cross_many(queries, gathered))
    for keep in (None, 3):
        assert np.array_equal(verifier.distances_of_cross(cross, keep),
                              verifier.distances_many(queries, gathered, keep=keep))
    # each query's own candidates: a query alone gets what it gets in the block
    assert np.array_equal(verifier.cross_gathered(queries[2:3], records, picks[2:3])[0],
                          cross[2])


def test_gathered_headings_are_those_of_the_gathered_records() -> None:
    verifier = SpectralVerifier()
    records = verifier.records(smooth_panoramas(40, seed=6))
    queries = verifier.records(smooth_panoramas(30, seed=7))
    rng = np.random.default_rng(8)
    for m in (3, 23):      # one chunk of queries, and several (a chunk is 24 pairs)
        picks = rng.integers(-len(records), len(records), (30, m))
        headings = verifier.headings_gathered(queries, records, picks)
        assert headings.shape == (30, m)
        assert np.array_equal(headings, verifier.headings_many(queries, records[picks]))
    # the cross-spectra of the same candidates, gathered again in between, are as before
    assert np.array_equal(verifier.cross_gathered(queries, records, picks),
                          verifier.cross_many(queries, records[picks]))
    with pytest.raises(IndexError):
        verifier.headings_gathered(queries[:1], records, np.array([[0, len(records)]]))
