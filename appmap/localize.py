"""Localization: the nearest map nodes in descriptor space, with a heading for each.

The map's position descriptors sit in one growing float32 matrix with their squared norms, so
a query costs one matrix-vector product and a partial sort.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appmap.descriptors.base import Descriptor

__all__ = ["Candidate", "Localization", "DescriptorStore", "Localizer"]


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
    """

    stamp_ns: int
    candidates: tuple[Candidate, ...]
    confidence: float

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


class DescriptorStore:
    """A growing table of position descriptors, orientation records and frame stamps."""

    def __init__(self, dim: int, orientation_shape: tuple[int, ...], orientation_dtype,
                 capacity: int = 256) -> None:
        self._pos = np.zeros((capacity, dim), dtype=np.float32)
        self._sq = np.zeros(capacity, dtype=np.float32)
        self._orient = np.zeros((capacity, *orientation_shape), dtype=orientation_dtype)
        self._stamps = np.zeros(capacity, dtype=np.int64)
        self.size = 0

    @classmethod
    def from_arrays(cls, position: np.ndarray, orientation: np.ndarray,
                    stamps_ns: np.ndarray) -> DescriptorStore:
        store = cls(position.shape[1], orientation.shape[1:], orientation.dtype,
                    capacity=max(1, len(position)))
        for row in range(len(position)):
            store.add(position[row], orientation[row], int(stamps_ns[row]))
        return store

    def _grow(self) -> None:
        cap = 2 * len(self._pos)
        for name in ("_pos", "_sq", "_orient", "_stamps"):
            old = getattr(self, name)
            new = np.zeros((cap, *old.shape[1:]), dtype=old.dtype)
            new[: self.size] = old[: self.size]
            setattr(self, name, new)

    def add(self, position: np.ndarray, orientation: np.ndarray, stamp_ns: int) -> int:
        if self.size == len(self._pos):
            self._grow()
        i = self.size
        self._pos[i] = position
        self._sq[i] = float(np.dot(position, position))
        self._orient[i] = orientation
        self._stamps[i] = stamp_ns
        self.size += 1
        return i

    @property
    def position(self) -> np.ndarray:
        return self._pos[: self.size]

    @property
    def orientation(self) -> np.ndarray:
        return self._orient[: self.size]

    @property
    def stamps_ns(self) -> np.ndarray:
        return self._stamps[: self.size]

    def nearest(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, Euclidean distances) of the ``k`` nearest rows, nearest first."""
        n = self.size
        if n == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
        q = np.asarray(query, dtype=np.float32)
        sq = self._sq[:n] - 2.0 * (self._pos[:n] @ q) + np.float32(np.dot(q, q))
        k = min(k, n)
        idx = np.argpartition(sq, k - 1)[:k] if k < n else np.arange(n)
        idx = idx[np.argsort(sq[idx], kind="stable")]
        return idx, np.sqrt(np.maximum(sq[idx], 0.0))


class Localizer:
    """Finds the best ``k`` nodes of a store for a described frame and their headings."""

    def __init__(self, descriptor: Descriptor, store: DescriptorStore, k: int = 3) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.descriptor = descriptor
        self.store = store
        self.k = k

    def localize(self, stamp_ns: int, position: np.ndarray,
                 orientation: np.ndarray) -> Localization:
        idx, dist = self.store.nearest(position, max(self.k, 2))
        candidates = []
        for rank, (node, d) in enumerate(zip(idx[: self.k], dist[: self.k]), start=1):
            heading = self.descriptor.heading_rad(orientation, self.store.orientation[node])
            candidates.append(Candidate(rank, int(node), int(self.store.stamps_ns[node]),
                                        float(d), float(math.remainder(heading, 2 * math.pi))))
        if len(dist) >= 2 and dist[1] > 0:
            confidence = float(np.clip(1.0 - dist[0] / dist[1], 0.0, 1.0))
        else:
            confidence = 1.0 if len(dist) == 1 else 0.0
        return Localization(stamp_ns, tuple(candidates), confidence)
