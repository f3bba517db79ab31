"""The map nodes' descriptors for localization: a growing table searched for nearest neighbours.

The position descriptors sit in one growing float32 matrix with their squared norms, so a query
costs one matrix-vector product and a partial sort; from a few thousand nodes on, a PCA
projection ranks them first (see :class:`DescriptorStore`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["DescriptorStore"]


class _Projection:
    """A PCA projection of the stored descriptors, for a coarse first pass over large maps."""

    def __init__(self, rows: np.ndarray, dims: int, rng: np.random.Generator) -> None:
        sample = rows if len(rows) <= 4096 else rows[rng.choice(len(rows), 4096, replace=False)]
        self.mean = sample.mean(axis=0)
        centred = sample - self.mean
        # the leading eigenvectors of the (d, d) scatter matrix span the same subspace as the
        # leading right singular vectors of the sample, at a sixth of the cost of its SVD
        scatter = (centred.T @ centred).astype(np.float64)
        d = scatter.shape[0]
        _, vectors = scipy.linalg.eigh(scatter, subset_by_index=[d - dims, d - 1],
                                       driver="evr")
        self.basis = np.ascontiguousarray(vectors[:, ::-1], dtype=np.float32)  # (d, dims)
        self.rows = np.ascontiguousarray((rows - self.mean) @ self.basis)  # (n, dims)
        self.sq = np.einsum("ij,ij->i", self.rows, self.rows)
        self.size = len(rows)


class DescriptorStore:
    """A growing table of position descriptors, orientation records and frame stamps.

    Nearest-neighbour queries scan the whole table exactly while it is small. From
    ``index_from`` rows on, a PCA projection of the rows to ``index_dims`` dimensions is kept
    (rebuilt when the table has grown by a quarter): a query ranks all rows in the projection,
    then re-ranks the best ``index_candidates`` with the full descriptors, so its cost grows
    with ``index_dims`` instead of the full dimension. The result equals the exact scan
    whenever the true neighbours are among the candidates (checked by
    ``benchmarks/bench_localize.py``).
    """

    def __init__(self, dim: int, orientation_shape: tuple[int, ...], orientation_dtype,
                 capacity: int = 256, *, index_from: int = 4096, index_dims: int = 128,
                 index_candidates: int = 192,
                 verify_shape: tuple[int, ...] | None = None) -> None:
        self._pos = np.zeros((capacity, dim), dtype=np.float32)
        self._sq = np.zeros(capacity, dtype=np.float32)
        self._orient = np.zeros((capacity, *orientation_shape), dtype=orientation_dtype)
        self._stamps = np.zeros(capacity, dtype=np.int64)
        self._verify = (np.zeros((capacity, *verify_shape), dtype=np.complex64)
                        if verify_shape is not None else None)
        self.size = 0
        self.index_from = index_from
        self.index_dims = min(index_dims, dim)
        self.index_candidates = index_candidates
        self._projection: _Projection | None = None
        self._rng = np.random.default_rng(0)

    @classmethod
    def from_arrays(cls, position: np.ndarray, orientation: np.ndarray,
                    stamps_ns: np.ndarray, verify: np.ndarray | None = None,
                    **options) -> DescriptorStore:
        n = len(position)
        store = cls(position.shape[1], orientation.shape[1:], orientation.dtype,
                    capacity=max(1, n), verify_shape=None if verify is None else verify.shape[1:],
                    **options)
        store._pos[:n] = position
        store._sq[:n] = np.einsum("ij,ij->i", store._pos[:n], store._pos[:n])
        store._orient[:n] = orientation
        store._stamps[:n] = stamps_ns
        if verify is not None:
            store._verify[:n] = verify
        store.size = n
        return store

    def _grow(self) -> None:
        cap = 2 * len(self._pos)
        for name in ("_pos", "_sq", "_orient", "_stamps", "_verify"):
            old = getattr(self, name)
            if old is None:
                continue
            new = np.zeros((cap, *old.shape[1:]), dtype=old.dtype)
            new[: self.size] = old[: self.size]
            setattr(self, name, new)

    def add(self, position: np.ndarray, orientation: np.ndarray, stamp_ns: int,
            verify: np.ndarray | None = None) -> int:
        if self.size == len(self._pos):
            self._grow()
        i = self.size
        self._pos[i] = position
        self._sq[i] = float(np.dot(self._pos[i], self._pos[i]))
        self._orient[i] = orientation
        self._stamps[i] = stamp_ns
        if self._verify is not None:
            if verify is None:
                raise ValueError("this store keeps verification records: give one")
            self._verify[i] = verify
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

    @property
    def verify(self) -> np.ndarray | None:
        """(n, ...) complex64 verification records, or None when the store keeps none."""
        return None if self._verify is None else self._verify[: self.size]

    @property
    def nbytes(self) -> int:
        """Memory held by the stored rows (and the index, when built)."""
        n = self.size
        total = self._pos[:n].nbytes + self._sq[:n].nbytes + self._orient[:n].nbytes + 8 * n
        if self._verify is not None:
            total += self._verify[:n].nbytes
        if self._projection is not None:
            total += self._projection.rows.nbytes + self._projection.basis.nbytes
        return total

    def _exact(self, q: np.ndarray, rows: slice | np.ndarray) -> np.ndarray:
        return self._sq[rows] - 2.0 * (self._pos[rows] @ q) + np.float32(np.dot(q, q))

    def nearest(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, Euclidean distances) of the ``k`` nearest rows, nearest first."""
        n = self.size
        if n == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
        q = np.asarray(query, dtype=np.float32)
        k = min(k, n)
        if n < self.index_from or self.index_candidates <= k:
            sq = self._exact(q, slice(0, n))
            idx = np.argpartition(sq, k - 1)[:k] if k < n else np.arange(n)
        else:
            proj = self._projection
            if proj is None or n > 1.25 * proj.size:
                proj = self._projection = _Projection(self._pos[:n], self.index_dims, self._rng)
            pq = (q - proj.mean) @ proj.basis
            coarse = proj.sq - 2.0 * (proj.rows @ pq)
            m = min(self.index_candidates, proj.size)
            cand = np.argpartition(coarse, m - 1)[:m]
            cand = np.concatenate([cand, np.arange(proj.size, n)])  # rows added since
            sq_c = self._exact(q, cand)
            keep = np.argpartition(sq_c, k - 1)[:k] if k < len(cand) else np.arange(len(cand))
            idx, sq = cand[keep], None
            sq = self._exact(q, idx)
            order = np.argsort(sq, kind="stable")
            return idx[order], np.sqrt(np.maximum(sq[order], 0.0))
        idx = idx[np.argsort(sq[idx], kind="stable")]
        return idx, np.sqrt(np.maximum(sq[idx], 0.0))
