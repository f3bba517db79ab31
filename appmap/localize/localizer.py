"""Localization: the nearest map nodes in descriptor space, verified, with a heading for each.

The nodes' descriptors are in a :class:`~appmap.localize.store.DescriptorStore`.  With a
verifier (:mod:`appmap.localize.verify`, the default) the ``SHORTLIST`` nearest nodes are
re-ranked by the rotation-aligned distance of the whole panorama, and the headings come from
the verifier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appmap.descriptors.base import Descriptor
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import SHORTLIST, SpectralVerifier

__all__ = ["Candidate", "Localization", "Localizer"]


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
    shortlist: tuple[np.ndarray, np.ndarray] | None = None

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
        records = self.store.verify
        shortlist = None
        if self.verifier is not None and records is not None and verify is not None:
            idx, _ = self.store.nearest(position, self.shortlist)
            dist = self.verifier.distances(verify, records[idx])
            order = np.argsort(dist, kind="stable")
            idx, dist = idx[order], dist[order]
            headings = self.verifier.headings_rad(verify, records[idx[: self.k]])
            shortlist = (idx, dist)
        else:
            idx, dist = self.store.nearest(position, max(self.k, 2))
            headings = [self.descriptor.heading_rad(orientation, self.store.orientation[node])
                        for node in idx[: self.k]]
        candidates = []
        for rank, (node, d, h) in enumerate(zip(idx[: self.k], dist[: self.k], headings),
                                            start=1):
            candidates.append(Candidate(rank, int(node), int(self.store.stamps_ns[node]),
                                        float(d), float(math.remainder(h, 2 * math.pi))))
        if len(dist) >= 2 and dist[1] > 0:
            confidence = float(np.clip(1.0 - dist[0] / dist[1], 0.0, 1.0))
        else:
            confidence = 1.0 if len(dist) == 1 else 0.0
        return Localization(stamp_ns, tuple(candidates), confidence, shortlist)
