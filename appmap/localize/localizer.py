"""Localization: the nearest map nodes in descriptor space, verified, with a heading for each.

The nodes' descriptors are in a :class:`~appmap.localize.store.DescriptorStore`.  With a
verifier (:mod:`appmap.localize.verify`, the default) the ``SHORTLIST`` nearest nodes are
re-ranked by the rotation-aligned distance of the whole panorama, and the headings come from
the verifier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from appmap.descriptors.base import Descriptor
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import SHORTLIST, SpectralVerifier

__all__ = ["Candidate", "Localization", "Localizer"]

#: queries verified at once against a fixed map (each query's candidates are gathered in turn;
#: this bounds the block's (queries * shortlist, grid) rotation search, 3 MB at 32)
_VERIFY_BLOCK = 32
#: queries verified at once in a growing map (bounds the (queries, shortlist, harmonics, rows)
#: records gathered)
_GROW_BLOCK = 8


@dataclass(frozen=True, slots=True)
class Candidate:
    """One map node proposed for a query frame."""

    rank: int
    node: int
    map_stamp_ns: int
    distance: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class Localization:
    """The best map nodes for one frame, best first.

    ``confidence`` in [0, 1]: 1 - d1 / d2 (the ratio test); 0 when the best two are equally
    close, near 1 when the best node stands out.
    ``shortlist``: with verification, every verified node and its verified distance, best first
    (what the sequence filter weighs the frame at, without verifying them again).
    """

    stamp_ns: int
    candidates: tuple[Candidate, ...]
    confidence: float
    shortlist: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False,
                                                            repr=False)

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


class Localizer:
    """Finds the best ``k`` nodes of a store for a described frame and their headings.

    With a ``verifier`` (and a store that keeps its records) the ``shortlist`` nearest nodes by
    descriptor are re-ranked by verified distance, which is then the candidates' distance, and
    headings come from the verifier; without one, the descriptor's distance and heading are
    used (the papers' single-stage localization).
    """

    def __init__(self, descriptor: Descriptor, store: DescriptorStore, k: int = 3,
                 verifier: SpectralVerifier | None = None, shortlist: int = SHORTLIST) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.descriptor = descriptor
        self.store = store
        self.k = k
        self.verifier = verifier
        self.shortlist = max(shortlist, k, 2)

    def localize(self, stamp_ns: int, position: np.ndarray, orientation: np.ndarray,
                 verify: np.ndarray | None = None) -> Localization:
        """The best nodes of one described frame (a block of one, :meth:`localize_many`)."""
        return self.localize_many(
            np.array([stamp_ns], dtype=np.int64), np.asarray(position)[None],
            np.asarray(orientation)[None], None if verify is None else np.asarray(verify)[None]
        )[0]

    def localize_many(self, stamps_ns: np.ndarray, positions: np.ndarray,
                      orientations: np.ndarray, verify: np.ndarray | None = None
                      ) -> list[Localization]:
        """The best nodes of a block of described frames against the store as it is.

        Parameters
        ----------
        stamps_ns : (b,) int64 frame log times
        positions : (b, d) position descriptors
        orientations : (b, ...) orientation records
        verify : (b, harmonics - 1, rows) verification records, or None

        Returns
        -------
        list of Localization, one per frame, each exactly as the frame alone would get it
        (the searches and the verification are computed row by row).
        """
        b = len(stamps_ns)
        records = self.store.verify
        if self.verifier is not None and records is not None and verify is not None:
            shortlists, _ = self.store.nearest_many(positions, self.shortlist)
            out: list[Localization] = []
            for s in range(0, b, _VERIFY_BLOCK):
                out += self._verified(stamps_ns[s:s + _VERIFY_BLOCK],
                                      shortlists[s:s + _VERIFY_BLOCK],
                                      verify[s:s + _VERIFY_BLOCK], records)
            return out
        idx, dist = self.store.nearest_many(positions, max(self.k, 2))
        out = []
        for i in range(b):
            headings = [self.descriptor.heading_rad(orientations[i], self.store.orientation[n])
                        for n in idx[i, :self.k]]
            out.append(self._localization(int(stamps_ns[i]), idx[i], dist[i], headings))
        return out

    def grows_exactly(self, b: int) -> bool:
        """Whether a block of ``b`` frames can go through :meth:`localize_growing`."""
        verified = self.verifier is not None and self.store.verify is not None
        return self.store.grows_exactly(b, self.shortlist if verified else max(self.k, 2))

    def localize_growing(self, stamps_ns: np.ndarray, positions: np.ndarray,
                         orientations: np.ndarray, verify: np.ndarray | None = None
                         ) -> list[Localization]:
        """The best nodes of each frame of a block among the stored nodes and the block's
        frames before it (frame ``i`` as node ``store.size + i``): what :meth:`localize` gives
        each frame of a map being built, when every frame is added after it is localized, to
        the last digit (only when :meth:`grows_exactly`; the caller adds the frames)."""
        b, n0 = len(stamps_ns), self.store.size
        stamps = np.concatenate([self.store.stamps_ns, np.asarray(stamps_ns, np.int64)])
        records = self.store.verify
        if self.verifier is not None and records is not None and verify is not None:
            shortlists, _ = self.store.nearest_growing(positions, self.shortlist)
            out: list[Localization] = []
            for s in range(0, b, _GROW_BLOCK):
                idx = shortlists[s:s + _GROW_BLOCK]
                old = idx < n0
                cands = np.empty((*idx.shape, *records.shape[1:]), dtype=records.dtype)
                cands[old] = records[idx[old]]
                cands[~old] = verify[idx[~old] - n0]
                query = verify[s:s + _GROW_BLOCK]
                dist = self.verifier.distances_many(query, cands, keep=max(self.k, 2))
                order = np.argsort(dist, axis=1, kind="stable")
                idx = np.take_along_axis(idx, order, axis=1)
                dist = np.take_along_axis(dist, order, axis=1)
                top = np.take_along_axis(cands, order[:, :self.k, None, None], axis=1)
                headings = self.verifier.headings_many(query, top)
                out += [self._localization(int(stamps_ns[s + i]), idx[i], dist[i], headings[i],
                                           stamps) for i in range(len(idx))]
            return out
        idx, dist = self.store.nearest_growing(positions, max(self.k, 2))
        store_orient = self.store.orientation
        out = []
        for i in range(b):
            headings = [self.descriptor.heading_rad(
                orientations[i], store_orient[n] if n < n0 else orientations[n - n0])
                for n in idx[i, :self.k]]
            out.append(self._localization(int(stamps_ns[i]), idx[i], dist[i], headings, stamps))
        return out

    def _verified(self, stamps_ns: np.ndarray, idx: np.ndarray, verify: np.ndarray,
                  records: np.ndarray) -> list[Localization]:
        # only the best k (and the second, for the confidence) need exact distances
        cross = self.verifier.cross_gathered(verify, records, idx)
        dist = self.verifier.distances_of_cross(cross, keep=max(self.k, 2))
        order = np.argsort(dist, axis=1, kind="stable")
        idx = np.take_along_axis(idx, order, axis=1)
        dist = np.take_along_axis(dist, order, axis=1)
        headings = self.verifier.headings_gathered(verify, records, idx[:, :self.k])
        return [self._localization(int(stamps_ns[i]), idx[i], dist[i], headings[i],
                                   shortlist=(idx[i], dist[i]))
                for i in range(len(stamps_ns))]

    def _localization(self, stamp_ns: int, idx: np.ndarray, dist: np.ndarray,
                      headings, stamps: np.ndarray | None = None,
                      shortlist: tuple[np.ndarray, np.ndarray] | None = None) -> Localization:
        stamps = self.store.stamps_ns if stamps is None else stamps
        nodes = idx[:self.k]
        # as Python numbers first (tolist gives what int() and float() of each element give)
        candidates = tuple(
            Candidate(rank, node, stamp, d, float(math.remainder(float(h), 2 * math.pi)))
            for rank, (node, stamp, d, h) in enumerate(
                zip(nodes.tolist(), stamps[nodes].tolist(), dist[:self.k].tolist(), headings),
                start=1))
        if len(dist) >= 2 and dist[1] > 0:
            # the ratio in the distances' own precision, clipped to [0, 1] (NaN stays NaN)
            confidence = min(max(float(1.0 - dist[0] / dist[1]), 0.0), 1.0)
        else:
            confidence = 1.0 if len(dist) == 1 else 0.0
        return Localization(stamp_ns, candidates, confidence, shortlist)
