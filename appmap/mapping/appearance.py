"""The appearance graph: who looks like whom, and the appearance-only layout (the seeds' map).

Descriptor distances are only locally linear in metric distance (they saturate beyond a step
or two; the first seed's Fig. 4), so, as in Isomap, only each node's closest looking nodes say
how far apart they are and longer distances are measured along chains of short ones.

- :class:`NeighbourIndex` keeps each node's ``max_k`` nearest nodes in descriptor space up to
  date as nodes come (one search of the localizer's descriptor store per insertion, exact
  while the map is small, in its PCA index beyond; the earlier nodes that now count the new
  one among theirs are updated too).
- :func:`neighbour_graph` picks the neighbourhood from the data: the smallest ``k`` (at least
  ``min_k``) whose symmetric k-nearest-neighbour graph is connected, rather than a fixed ``k``
  (four neighbours suit a grid, where they are the four grid neighbours, and cut a route into
  pieces; eight suit a route). With ``order_prior`` a frame and the one before it join the
  graph when their stamps are consecutive and they look at least as alike as the frame and
  its ``max_k``-th nearest: a drive is one chain whatever else looks alike. An unordered image
  set has no such pairs beyond chance, so the prior costs it nothing.
- :func:`isomap_layout` lays the graph out by classical MDS of its shortest-path lengths
  (Isomap), exactly up to ``EXACT_LIMIT`` nodes and by landmark MDS
  (:mod:`appmap.mapping.landmarks`) beyond.

The layout is in descriptor units (spring length = descriptor distance, as in the seed): a
similarity transform from metres, which is all an appearance-only map can know.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.linalg import eigh
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.sparse.linalg import cg

from appmap.localize.store import DescriptorStore
from appmap.mapping.landmarks import farthest_landmarks, landmark_mds
from appmap.mapping.seed import grow

__all__ = ["EXACT_LIMIT", "LANDMARKS", "NeighbourIndex", "isomap_layout", "neighbour_graph",
           "refine_layout"]

INDEX_FROM = 1024  #: the descriptor store's PCA index from this many nodes on (exact below)
REFINE_ROUNDS = 10  #: stress-majorisation rounds of :func:`refine_layout` (see there)
EXACT_LIMIT = 1500  #: up to this many nodes the layout is Isomap exactly (all shortest paths)
LANDMARKS = 64  #: landmarks of the landmark-MDS layout beyond EXACT_LIMIT


class NeighbourIndex:
    """Descriptors and each node's ``size`` nearest other nodes, kept up to date.

    The descriptors live in the localizer's :class:`~appmap.localize.store.DescriptorStore`, whose
    nearest-neighbour search scans the table exactly while it is small and, from
    ``DescriptorStore.index_from`` rows on, ranks the rows in a PCA projection and re-ranks
    the best candidates with the full descriptors (the store's own index, not another one):
    an insertion then costs a scan in the projection's few dimensions instead of the
    descriptor's, so that it stays about flat up to maps of some ten thousand nodes.

    A new node also enters the lists of the earlier nodes that now count it among their
    nearest. Those are looked for among its own ``REVERSE`` times ``size`` nearest (a node
    whose nearest include the new one is, but where the density of the frames jumps, among
    the new one's nearest too), so that no insertion scans the whole table twice.

    Parameters
    ----------
    size : int
        Neighbours kept per node.
    """

    REVERSE = 4  #: the earlier nodes checked for the new one: its REVERSE * size nearest

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._store: DescriptorStore | None = None
        self._ids = np.zeros((0, self.size), np.int64)  # nearest first, -1: none
        self._dist = np.zeros((0, self.size))  # inf: none

    @property
    def n(self) -> int:
        return 0 if self._store is None else self._store.size

    @property
    def descriptors(self) -> np.ndarray:
        """(n, d) float32 view."""
        if self._store is None:
            return np.zeros((0, 0), np.float32)
        return self._store.position

    def neighbours(self, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(n, k) ids (-1: none) and descriptor distances (inf: none), nearest first."""
        k = self.size if k is None else k
        return self._ids[: self.n, :k], self._dist[: self.n, :k]

    def add(self, descriptor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Insert a descriptor; returns its nearest earlier nodes and their distances (at
        most ``size``, nearest first)."""
        q = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if self._store is None:
            self._store = DescriptorStore(q.shape[0], (), np.uint8, index_from=INDEX_FROM)
        store = self._store
        if q.shape[0] != store.position.shape[1]:
            raise ValueError(f"descriptor has {q.shape[0]} values, the map's have "
                             f"{store.position.shape[1]}")
        if not np.all(np.isfinite(q)):
            raise ValueError("descriptor has non-finite values")
        t = store.size
        # the nearest earlier nodes (exact distances of the candidates, nearest first)
        cand, _ = store.nearest(q, self.REVERSE * self.size)
        diff = store.position[cand] - q
        cand_d = np.sqrt(np.einsum("ij,ij->i", diff, diff, dtype=np.float64))
        order = np.argsort(cand_d, kind="stable")
        cand, cand_d = cand[order].astype(np.int64), cand_d[order]
        store.add(q, 0, 0)
        for name in ("_ids", "_dist"):
            setattr(self, name, grow(getattr(self, name), t + 1))
        self._ids[t] = -1
        self._dist[t] = math.inf
        near, near_d = cand[: self.size], cand_d[: self.size]
        self._ids[t, : near.shape[0]] = near
        self._dist[t, : near.shape[0]] = near_d
        # earlier nodes that now count t among their nearest
        closer = cand_d < self._dist[cand, -1]
        for j, dj in zip(cand[closer].tolist(), cand_d[closer].tolist()):
            at = int(np.searchsorted(self._dist[j], dj, side="right"))
            self._dist[j, at + 1:] = self._dist[j, at:-1].copy()
            self._ids[j, at + 1:] = self._ids[j, at:-1].copy()
            self._dist[j, at], self._ids[j, at] = dj, t
        return near, near_d


def _graph(n: int, i: np.ndarray, j: np.ndarray, w: np.ndarray) -> sparse.csr_matrix:
    """Upper-triangular graph of the pairs (each pair once, its shortest length)."""
    a, b = np.minimum(i, j).astype(np.int64), np.maximum(i, j).astype(np.int64)
    keep = a != b
    a, b, w = a[keep], b[keep], np.asarray(w, dtype=np.float64)[keep]
    order = np.lexsort((w, b, a))
    a, b, w = a[order], b[order], w[order]
    first = np.ones(a.shape[0], bool)
    first[1:] = (a[1:] != a[:-1]) | (b[1:] != b[:-1])
    a, b, w = a[first], b[first], w[first]
    # a zero length would drop the edge from the sparse matrix
    floor = 1e-9 * max(float(w.max(initial=0.0)), 1e-300)
    return sparse.csr_matrix((np.maximum(w, floor), (a, b)), shape=(n, n))


def neighbour_graph(index: NeighbourIndex, min_k: int, max_k: int,
                    order_pairs: np.ndarray | None = None) -> tuple[sparse.csr_matrix, int]:
    """The appearance graph: edge lengths = descriptor distances.

    Parameters
    ----------
    index : NeighbourIndex
    min_k, max_k : int
        Range of the neighbourhood; the smallest connected ``k`` in it is used.
    order_pairs : (m, 2) int or None
        Pairs of consecutive frames of one drive to join as well (see the module text).

    Returns
    -------
    graph : (n, n) csr_matrix, upper triangular
        Still disconnected at ``max_k``: each smaller component is joined to the rest by its
        shortest edge to another component.
    k : int
    """
    n = index.n
    ids, dist = index.neighbours()
    extra_i = extra_j = np.zeros(0, np.int64)
    extra_w = np.zeros(0)
    if order_pairs is not None and len(order_pairs):
        pairs = np.asarray(order_pairs, dtype=np.int64).reshape(-1, 2)
        desc = index.descriptors
        extra_w = np.linalg.norm(desc[pairs[:, 0]].astype(np.float64)
                                 - desc[pairs[:, 1]].astype(np.float64), axis=1)
        extra_i, extra_j = pairs[:, 0], pairs[:, 1]
    rows = np.repeat(np.arange(n), ids.shape[1]).reshape(n, -1)
    k_top = min(max_k, ids.shape[1])
    graph = None
    chosen = k_top
    for k in range(min(min_k, k_top), k_top + 1):
        sel = ids[:, :k] >= 0
        i = np.concatenate([rows[:, :k][sel], extra_i])
        j = np.concatenate([ids[:, :k][sel], extra_j])
        w = np.concatenate([dist[:, :k][sel], extra_w])
        graph = _graph(n, i, j, w)
        if connected_components(graph, directed=False)[0] <= 1:
            chosen = k
            break
    count, label = connected_components(graph, directed=False)
    if count > 1:
        graph = _join_components(index, graph, label, count)
    return graph, chosen


def _join_components(index: NeighbourIndex, graph: sparse.csr_matrix, label: np.ndarray,
                     count: int) -> sparse.csr_matrix:
    """Join every component but the largest to the rest by its shortest edge out."""
    desc = index.descriptors.astype(np.float64)
    coo = graph.tocoo()
    i, j, w = list(coo.row), list(coo.col), list(coo.data)
    biggest = int(np.argmax(np.bincount(label)))
    for c in range(count):
        if c == biggest:
            continue
        inside = np.flatnonzero(label == c)
        outside = np.flatnonzero(label != c)
        d = np.linalg.norm(desc[inside][:, None, :] - desc[outside][None, :, :], axis=2) \
            if inside.size * outside.size <= 4_000_000 else None
        if d is None:  # large: from the component's first node only
            d = np.linalg.norm(desc[outside] - desc[inside[0]], axis=1)[None, :]
            inside = inside[:1]
        a, b = np.unravel_index(int(np.argmin(d)), d.shape)
        i.append(int(inside[a]))
        j.append(int(outside[b]))
        w.append(float(d[a, b]))
    return _graph(graph.shape[0], np.asarray(i), np.asarray(j), np.asarray(w, dtype=float))


def isomap_layout(graph: sparse.csr_matrix, landmarks: int = LANDMARKS) -> np.ndarray:
    """Classical MDS of the graph's shortest-path lengths (Isomap); landmark MDS beyond
    ``EXACT_LIMIT`` nodes.

    Parameters
    ----------
    graph : (n, n) sparse, connected
    landmarks : int

    Returns
    -------
    (n, 2) float64, in the units of the edge lengths
    """
    n = graph.shape[0]
    if n < 3:
        return np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    if n <= EXACT_LIMIT:
        d = dijkstra(graph, directed=False)
        d[~np.isfinite(d)] = np.nanmax(np.where(np.isfinite(d), d, np.nan))
        d2 = d * d
        b = -0.5 * (d2 - d2.mean(axis=0)[None, :] - d2.mean(axis=1)[:, None] + d2.mean())
        values, vectors = eigh(b, subset_by_index=[n - 2, n - 1])
        return vectors[:, ::-1] * np.sqrt(np.maximum(values[::-1], 0.0))
    marks = farthest_landmarks(graph, landmarks)
    layout = landmark_mds(marks)
    if layout is None:
        raise ValueError("the appearance graph has no two-dimensional layout")
    return layout


def refine_layout(layout: np.ndarray, graph: sparse.spmatrix, rounds: int = REFINE_ROUNDS
                  ) -> np.ndarray:
    """The layout with the graph's own edges brought towards their lengths: a few rounds of
    stress majorisation (SMACOF, the Guttman transform solved by conjugate gradients) of
    ``sum w (|x_i - x_j| - d_ij)^2`` over the edges, ``w = 1 / max(d_ij, median d)^2``.

    Isomap places the nodes by shortest-path lengths, which are longer than the straight
    distance they stand for wherever the graph's chains bend, and landmark MDS adds its own
    error; each edge, within the descriptor's locally linear range, is the better local
    measurement. Weighting by the inverse square length (Sammon's choice, floored at the
    median edge so that near-duplicate frames do not dominate) keeps the short ones exact;
    starting at the Isomap layout keeps its global shape. Local stress alone has no global
    term, so run to convergence it lets the global shape drift: the rounds are few
    (``REFINE_ROUNDS``; measured on the simulator's hall, appearance only: Isomap alone
    0.050 / 0.81, 5 to 20 rounds 0.037-0.039 / 0.90-0.92, 50 rounds 0.044 / 0.85, 200 rounds
    0.062 / 0.77, disparity / 4-neighbours; docs/mapping.md). It does not bring back the
    wiggles of a drive whose graph is a chain: the chain's edges hold no curvature.

    Parameters
    ----------
    layout : (n, 2) float
    graph : (n, n) sparse, upper triangular, edge lengths
    rounds : int

    Returns
    -------
    (n, 2) float64
    """
    coo = sparse.coo_matrix(graph)
    n = layout.shape[0]
    keep = coo.row != coo.col
    i, j, d = coo.row[keep], coo.col[keep], coo.data[keep].astype(np.float64)
    if n < 3 or i.size == 0:
        return np.asarray(layout, dtype=np.float64)
    w = 1.0 / np.maximum(d, float(np.median(d))) ** 2
    weights = sparse.coo_matrix((w, (i, j)), shape=(n, n))
    weights = (weights + weights.T).tocsr()
    lap = sparse.diags(np.asarray(weights.sum(axis=1)).ravel()) - weights
    lap = (lap + sparse.identity(n) * 1e-9 * float(lap.diagonal().mean())).tocsr()
    x = np.array(layout, dtype=np.float64)
    for _ in range(rounds):
        length = np.maximum(np.hypot(*(x[i] - x[j]).T), 1e-12 * float(np.median(d)))
        b = sparse.coo_matrix((w * d / length, (i, j)), shape=(n, n))
        b = (b + b.T).tocsr()
        rhs = (sparse.diags(np.asarray(b.sum(axis=1)).ravel()) - b) @ x
        x = np.column_stack([cg(lap, rhs[:, k], x0=x[:, k], rtol=1e-6, maxiter=200)[0]
                             for k in range(2)])
    return x
