"""The map nodes' descriptors for localization: a growing table searched for nearest neighbours.

The position descriptors sit in one growing float32 matrix with their squared norms, so a query
costs one matrix-vector product and a partial sort; from a few thousand nodes on, a PCA
projection ranks them first (see :class:`DescriptorStore`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DescriptorStore"]

#: candidates measured exactly beyond the k asked for
_MARGIN = 16
#: elements of the (queries, rows) score matrix computed at once
_SCORE_ELEMENTS = 1 << 21
#: elements of the (queries, candidates, dims) differences computed at once (2 MB: the
#: gathered rows stay in the cache while they are subtracted, squared and summed; 16 MB at a
#: time took three times as long)
_EXACT_ELEMENTS = 1 << 19


def _grow_tables(owner: object, names: tuple[str, ...], size: int, cap: int) -> None:
    """Replace the tables ``names`` of ``owner`` (arrays, or None: left as they are) by zeroed
    ones of ``cap`` rows holding their first ``size`` rows."""
    for name in names:
        old = getattr(owner, name)
        if old is None:
            continue
        new = np.zeros((cap, *old.shape[1:]), dtype=old.dtype)
        new[:size] = old[:size]
        setattr(owner, name, new)


class _Projection:
    """A PCA projection of the stored descriptors, for a coarse first pass over large maps."""

    def __init__(self, rows: np.ndarray, dims: int, rng: np.random.Generator) -> None:
        import scipy.linalg  # here: a map below index_from rows never needs it (0.1 s)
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
        self._rows = np.ascontiguousarray((rows - self.mean) @ self.basis)  # (cap, dims)
        self._sq = np.einsum("ij,ij->i", self._rows, self._rows)
        self.fitted = self.size = len(rows)  # rows the basis was fitted on; rows projected

    @property
    def rows(self) -> np.ndarray:
        """(size, dims) float32 projected rows."""
        return self._rows[: self.size]

    @property
    def sq(self) -> np.ndarray:
        return self._sq[: self.size]

    def extend(self, rows: np.ndarray) -> None:
        """Project rows added to the store since (the basis as it is) and append them."""
        n = self.size + len(rows)
        if n > len(self._rows):
            _grow_tables(self, ("_rows", "_sq"), self.size, max(n, 2 * len(self._rows)))
        projected = (rows - self.mean) @ self.basis
        self._rows[self.size: n] = projected
        self._sq[self.size: n] = np.einsum("ij,ij->i", projected, projected)
        self.size = n


class DescriptorStore:
    """A growing table of position descriptors, orientation records and frame stamps.

    Nearest-neighbour queries scan the whole table exactly while it is small. From
    ``index_from`` rows on, a PCA projection of the rows to ``index_dims`` dimensions is kept
    (rows added later are projected on the same basis as they come, and the basis is fitted
    again when the table has doubled, so that a growing table's projections cost in total
    about linearly in its rows): a query ranks all rows in the projection,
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
        self._rng: np.random.Generator | None = None   # made with the first index

    @classmethod
    def from_arrays(cls, position: np.ndarray, orientation: np.ndarray,
                    stamps_ns: np.ndarray, verify: np.ndarray | None = None,
                    **options) -> DescriptorStore:
        """A store holding these rows; arrays already of the store's types are taken as they
        are, not copied (a row added later copies them into a larger table)."""
        n = len(position)
        store = cls(position.shape[1], orientation.shape[1:], orientation.dtype, capacity=1,
                    verify_shape=None if verify is None else verify.shape[1:], **options)
        store._pos = np.ascontiguousarray(position, dtype=np.float32)
        store._sq = np.einsum("ij,ij->i", store._pos, store._pos)
        store._orient = np.ascontiguousarray(orientation)
        store._stamps = np.ascontiguousarray(stamps_ns, dtype=np.int64)
        if verify is not None:
            store._verify = np.ascontiguousarray(verify, dtype=np.complex64)
        store.size = n
        if n == 0:
            store._grow_to(1)
        return store

    def _grow(self) -> None:
        self._grow_to(2 * len(self._pos))

    def _grow_to(self, cap: int) -> None:
        _grow_tables(self, ("_pos", "_sq", "_orient", "_stamps", "_verify"), self.size, cap)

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

    def _exact_rows(self, queries: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(b, d) queries, (b, m) row indices -> (b, m) float32 squared distances, each from
        the difference of the two vectors, so that a query's value does not depend on the
        other queries it is computed with (the batched and the per-frame paths agree to the
        last digit)."""
        out = np.empty(rows.shape, dtype=np.float32)
        step = max(1, _EXACT_ELEMENTS // max(1, rows.shape[1] * queries.shape[1]))
        for s in range(0, len(rows), step):
            diff = self._pos[rows[s:s + step]]
            np.subtract(diff, queries[s:s + step, None, :], out=diff)
            np.square(diff, out=diff)
            out[s:s + step] = diff.sum(axis=2)
        return out

    def _best(self, queries: np.ndarray, cand: np.ndarray, k: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` best of each query's candidates by exact distance, ties to the lower row:
        (indices (b, k), squared distances (b, k), all candidates' squared distances)."""
        exact = self._exact_rows(queries, cand)
        order = np.lexsort((cand, exact), axis=1)[:, :k]
        return (np.take_along_axis(cand, order, axis=1),
                np.take_along_axis(exact, order, axis=1), exact)

    def nearest(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, Euclidean distances) of the ``k`` nearest rows, nearest first."""
        idx, dist = self.nearest_many(np.asarray(query)[None], k)
        return idx[0], dist[0]

    def nearest_many(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(b, k) indices and Euclidean distances of each query's ``k`` nearest rows, nearest
        first (ties to the lower row), for (b, d) queries: one matrix product for the block.

        The product ranks the rows; the best ``k + margin`` are then measured exactly (from
        the difference of the vectors). A query whose ranking could have left out one of its
        true ``k`` nearest -- its last candidate's rank score is within the product's rounding
        bound of its ``k``-th exact distance -- is measured exactly against every row. The
        result is therefore the same whether a query comes alone or in a block.
        """
        q = np.ascontiguousarray(queries, dtype=np.float32).reshape(len(queries), -1)
        n, b = self.size, len(q)
        if n == 0 or b == 0:
            return np.zeros((b, 0), dtype=np.int64), np.zeros((b, 0), dtype=np.float32)
        k = min(k, n)
        if n >= self.index_from and self.index_candidates > k:
            idx, sq = self._nearest_indexed(q, k)
        else:
            idx, sq = self._nearest_exact(q, k)
        return idx, np.sqrt(np.maximum(sq, 0.0))

    def grows_exactly(self, b: int, k: int) -> bool:
        """Whether :meth:`nearest_growing` can take ``b`` queries for ``k`` neighbours: the
        store holds at least ``k`` rows, and with the ``b`` added it stays below the index."""
        return k <= self.size and self.size + b <= self.index_from

    def nearest_growing(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(b, k) indices and distances of each query's ``k`` nearest among the stored rows
        and the queries before it (query ``i`` as row ``size + i``): what :meth:`nearest`
        gives each query when the queries before it have been added (a map being built),
        to the last digit. Only when :meth:`grows_exactly`."""
        q = np.ascontiguousarray(queries, dtype=np.float32).reshape(len(queries), -1)
        n0, b = self.size, len(q)
        if not self.grows_exactly(b, k):
            raise ValueError(f"{b} queries for {k} neighbours in a store of {n0} rows")
        idx, sq = self._nearest_exact(q, k)
        # the queries among themselves, as _exact_rows measures a row against a query
        among = np.empty((b, b), dtype=np.float32)
        for j in range(b):
            diff = q[:j] - q[j]
            np.square(diff, out=diff)
            among[j, :j] = diff.sum(axis=1)
        among[np.triu_indices(b)] = np.inf    # not yet added: query j sees rows i < j
        cand = np.concatenate([idx, np.broadcast_to(n0 + np.arange(b), (b, b))], axis=1)
        both = np.concatenate([sq, among], axis=1)
        order = np.lexsort((cand, both), axis=1)[:, :k]
        sq = np.take_along_axis(both, order, axis=1)
        return np.take_along_axis(cand, order, axis=1), np.sqrt(np.maximum(sq, 0.0))

    def _nearest_exact(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The exact ``k`` nearest rows (``k`` at most their number)."""
        n, b = self.size, len(q)
        m = min(n, k + _MARGIN)
        if m == n:
            return self._best(q, np.broadcast_to(np.arange(n), (b, n)), k)[:2]
        qq = np.einsum("ij,ij->i", q, q)
        idx = np.empty((b, k), dtype=np.int64)
        sq = np.empty((b, k), dtype=np.float32)
        step = max(1, _SCORE_ELEMENTS // n)
        # rounding bound of |p|^2 - 2 p.q + |q|^2 in float32 over d terms (both ways of
        # computing it), against the largest row norm
        d = q.shape[1]
        gamma = 2.0 * d * np.finfo(np.float32).eps
        top = float(np.sqrt(self._sq[:n].max()))
        for s in range(0, b, step):
            block = q[s:s + step]
            scores = self._sq[None, :n] - 2.0 * (block @ self._pos[:n].T)
            scores += qq[s:s + step, None]
            cand = np.argpartition(scores, m - 1, axis=1)[:, :m]
            last = np.take_along_axis(scores, cand[:, m - 1:m], axis=1)[:, 0]
            best, best_sq, _ = self._best(block, cand, k)
            bound = gamma * (top + np.sqrt(qq[s:s + step])) ** 2
            unsure = np.flatnonzero(last - bound <= best_sq[:, -1])
            for i in unsure:   # a near tie at the edge of the candidates: every row
                best[i], best_sq[i], _ = self._best(block[i:i + 1],
                                                    np.arange(n)[None], k)
            idx[s:s + step], sq[s:s + step] = best, best_sq
        return idx, sq

    def _nearest_indexed(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        n = self.size
        proj = self._projection
        if proj is None or n > 2 * proj.fitted:
            if self._rng is None:
                self._rng = np.random.default_rng(0)
            proj = self._projection = _Projection(self._pos[:n], self.index_dims, self._rng)
        elif n > proj.size:   # rows added since: projected with the basis as it is
            proj.extend(self._pos[proj.size:n])
        m = min(self.index_candidates, proj.size)
        idx = np.empty((len(q), k), dtype=np.int64)
        sq = np.empty((len(q), k), dtype=np.float32)
        step = max(1, _SCORE_ELEMENTS // proj.size)
        rows, rows_sq = proj.rows, proj.sq
        for s in range(0, len(q), step):
            pq = (q[s:s + step] - proj.mean) @ proj.basis
            coarse = rows_sq[None, :] - 2.0 * (pq @ rows.T)
            cand = np.argpartition(coarse, m - 1, axis=1)[:, :m]
            idx[s:s + step], sq[s:s + step], _ = self._best(q[s:s + step], cand, k)
        return idx, sq
