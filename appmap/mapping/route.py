"""Shortest routes over the topological map (the first seed's closing remark: knowing the
topology and the current node, the robot can travel the shortest path to a target)."""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from appmap.errors import AppmapError

__all__ = ["shortest_route", "route_length"]


def _graph(positions: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, sparse.csr_matrix]:
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"positions must be (n, 2), got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions have non-finite values")
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n = pos.shape[0]
    if e.size and (e.min() < 0 or e.max() >= n):
        raise ValueError(f"edge end out of range for {n} nodes: {int(e.min())}..{int(e.max())}")
    e = e[e[:, 0] != e[:, 1]]
    length = np.hypot(*(pos[e[:, 0]] - pos[e[:, 1]]).T)
    # coincident nodes are still joined: a zero entry would read as "no edge"
    length = np.maximum(length, np.finfo(np.float64).tiny)
    graph = sparse.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    graph.sum_duplicates()
    return pos, graph


def shortest_route(positions: np.ndarray, edges: np.ndarray, start: int, goal: int) -> list[int]:
    """Nodes of the shortest route from ``start`` to ``goal`` (Dijkstra, undirected edges of
    length equal to the map distance between their nodes).

    Parameters
    ----------
    positions : (n, 2) float
        Node positions in the map frame.
    edges : (m, 2) int
        Node pairs joined by an edge (either order).
    start, goal : int
        Node indices.

    Returns
    -------
    list of int
        ``[start, ..., goal]``; ``[start]`` when ``start == goal``.

    Raises
    ------
    AppmapError
        When ``start`` or ``goal`` is not a node, or ``goal`` cannot be reached.
    """
    pos, graph = _graph(positions, edges)
    n = pos.shape[0]
    for name, node in (("start", start), ("goal", goal)):
        if not 0 <= int(node) < n:
            raise AppmapError(f"route {name} node {node} is not in the map (nodes 0..{n - 1})")
    start, goal = int(start), int(goal)
    if start == goal:
        return [start]
    dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    if not np.isfinite(dist[goal]):
        raise AppmapError(f"node {goal} cannot be reached from node {start}: the map graph "
                          "has no path between them")
    route = [goal]
    while route[-1] != start:
        route.append(int(pred[route[-1]]))
    return route[::-1]


def route_length(positions: np.ndarray, route: list[int]) -> float:
    """Length of a route through ``positions`` (map units)."""
    pos = np.asarray(positions, dtype=np.float64)
    idx = np.asarray(route, dtype=np.int64)
    if idx.size < 2:
        return 0.0
    return float(np.sum(np.hypot(*(pos[idx[1:]] - pos[idx[:-1]]).T)))
