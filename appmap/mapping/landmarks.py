"""Graph-geodesic distances to landmarks and landmark MDS (de Silva and Tenenbaum, "Global
versus local methods in nonlinear dimensionality reduction", NIPS 2002).

Isomap measures long distances along chains of short ones (shortest paths in a nearest
neighbour graph) and lays the nodes out by classical MDS of all pairwise geodesic distances:
``O(n^2)`` memory and an ``O(n^3)`` eigenproblem. Landmark MDS needs the distances to ``L``
landmarks only (``L`` Dijkstra runs, ``O(L n log n)``): the landmarks are embedded by classical
MDS and every other node is placed by distance-based triangulation from its distances to them.
Landmarks are picked by farthest-point sampling, so they spread over the graph.

The appearance-only map (:mod:`appmap.mapping.appearance`) lays out maps beyond its exact
Isomap limit with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

__all__ = ["Landmarks", "farthest_landmarks", "landmark_mds"]


@dataclass(frozen=True, slots=True)
class Landmarks:
    """Landmark nodes and the graph-geodesic distances of every node to them.

    Attributes
    ----------
    nodes : (L,) int64
        The landmarks, in the order picked.
    distances : (L, n) float64
        ``distances[a, u]``: shortest-path length from landmark ``a`` to node ``u`` (inf when
        not connected).
    """

    nodes: np.ndarray
    distances: np.ndarray


def farthest_landmarks(graph: sparse.spmatrix, count: int, first: int = 0) -> Landmarks:
    """Pick ``count`` landmarks by farthest-point sampling on a weighted graph.

    Parameters
    ----------
    graph : (n, n) sparse matrix
        Edge lengths (> 0); treated as undirected.
    count : int
        Landmarks wanted (at most ``n``).
    first : int
        The first landmark.

    Returns
    -------
    Landmarks
        Each next landmark is the node farthest (by shortest path) from those picked so far;
        nodes not connected to ``first`` are never picked.
    """
    graph = sparse.csr_matrix(graph)
    n = graph.shape[0]
    if not 0 <= first < n:
        raise ValueError(f"first landmark {first} is not a node of a graph of {n}")
    count = max(1, min(int(count), n))
    nodes = [int(first)]
    rows = [dijkstra(graph, directed=False, indices=first)]
    nearest = rows[0].copy()
    for _ in range(count - 1):
        reach = np.where(np.isfinite(nearest), nearest, -1.0)
        nxt = int(np.argmax(reach))
        if reach[nxt] <= 0:  # every reachable node is a landmark already
            break
        nodes.append(nxt)
        rows.append(dijkstra(graph, directed=False, indices=nxt))
        np.minimum(nearest, rows[-1], out=nearest)
    return Landmarks(np.asarray(nodes, dtype=np.int64), np.vstack(rows))


def landmark_mds(landmarks: Landmarks, dims: int = 2) -> np.ndarray | None:
    """Landmark MDS layout of every node from its distances to the landmarks.

    Parameters
    ----------
    landmarks : Landmarks
        With finite distances (one connected graph).
    dims : int

    Returns
    -------
    (n, dims) float64 or None
        The layout, in the units of the distances; None when it is not defined (fewer than
        ``dims + 1`` landmarks, infinite distances, or a landmark configuration of fewer than
        ``dims`` positive eigenvalues).
    """
    d = landmarks.distances
    count = landmarks.nodes.shape[0]
    if count < dims + 1 or not np.all(np.isfinite(d)):
        return None
    d2 = d * d
    own = d2[:, landmarks.nodes]  # (L, L)
    own = 0.5 * (own + own.T)
    centre = np.eye(count) - 1.0 / count
    gram = -0.5 * centre @ own @ centre
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1][:dims]
    values, vectors = values[order], vectors[:, order]
    if not np.all(values > 1e-12 * max(values[0], 1e-300)):
        return None
    pseudo = vectors / np.sqrt(values)  # (L, dims): the pseudo-inverse of the landmark layout
    return -0.5 * (d2 - own.mean(axis=1)[:, None]).T @ pseudo
