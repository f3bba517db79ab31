"""False minima of a relaxed map: where the layout folds over itself (the first seed's
"false minimum", its Fig. 5), what lies next to a node in the layout is no longer tied to it by
the graph. :func:`fold_scores` measures that per node, :func:`detect_folds` gives the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from appmap.mapping.spring import Springs, as_layout, check_ends
from appmap.records import readonly

__all__ = ["FoldReport", "detect_folds", "fold_scores"]


@dataclass(frozen=True, slots=True)
class FoldReport:
    """Verdict of :func:`detect_folds`.

    Attributes
    ----------
    scores : (n,) float64
        Neighbourhood consistency per particle in [0, 1] (see :func:`fold_scores`).
    folded_nodes : (n,) bool
        Particles whose score is below the node threshold.
    folded : bool
        The layout holds a fold: the share of ``folded_nodes`` exceeds the allowed fraction.
    fraction : float
        Share of particles flagged.
    """

    scores: np.ndarray = field(repr=False)
    folded_nodes: np.ndarray = field(repr=False)
    folded: bool
    fraction: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "scores", readonly(self.scores))
        object.__setattr__(self, "folded_nodes", readonly(self.folded_nodes))


def _adjacency(springs: Springs, n: int) -> sparse.csr_matrix:
    rows = np.concatenate([springs.i, springs.j])
    cols = np.concatenate([springs.j, springs.i])
    adj = sparse.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0  # duplicates summed above; an edge counts once
    return adj


def fold_scores(positions: np.ndarray, springs: Springs, hops: int = 2) -> np.ndarray:
    """Neighbourhood consistency of a relaxed layout, per particle.

    A particle with ``m`` distinct spring neighbours scores the share of its ``m`` nearest
    particles in the layout that are within two spring hops of it. Where the layout is
    faithful, what lies next to a particle is tied to it directly or through a common
    neighbour, even when noise shuffles the order of its nearest neighbours; where the map
    folds over itself (the seed's "false minimum", its Fig. 5), particles from a distant part
    of the graph come to lie next to it and the score drops towards 0.5 or below. Particles
    with no spring score 1.

    Parameters
    ----------
    positions : (n, 2) float
    springs : Springs
    hops : int
        Spring hops that count as close (2; 3 suits a sparse graph such as an odometry chain
        with one loop closure per node, where a node's neighbour in the next pass is often
        three hops away).

    Returns
    -------
    (n,) float64 in [0, 1]
    """
    pos = as_layout(positions)
    n = pos.shape[0]
    check_ends(springs, n)
    scores = np.ones(n)
    if n < 2 or len(springs) == 0:
        return scores
    adj = _adjacency(springs, n)
    degree = np.diff(adj.indptr)
    kmax = int(min(degree.max(), n - 1))
    _, near = cKDTree(pos).query(pos, k=kmax + 1)
    near = np.asarray(near).reshape(n, kmax + 1)
    # drop each particle itself (coincident particles may come first in any order)
    rows = np.arange(n)
    not_self = near != rows[:, None]
    rank = np.cumsum(not_self, axis=1)
    keep = not_self & (rank <= degree[:, None])
    us = np.broadcast_to(rows[:, None], near.shape)[keep]
    vs = near[keep]
    reach, power = adj.copy(), adj
    for _ in range(max(1, hops) - 1):
        power = (power @ adj).tocsr()
        reach = reach + power
    reach = reach.tocsr()
    close = np.asarray(reach[us, vs]).reshape(-1) > 0
    counted = np.bincount(us, minlength=n)
    hits = np.bincount(us, close.astype(np.float64), minlength=n)
    has = counted > 0
    scores[has] = hits[has] / counted[has]
    return scores


def detect_folds(positions: np.ndarray, springs: Springs, node_threshold: float = 0.6,
                 max_fraction: float = 0.1, hops: int = 2) -> FoldReport:
    """Flag false minima (folds) in a relaxed layout.

    Parameters
    ----------
    positions : (n, 2) float
    springs : Springs
    node_threshold : float
        A particle is inconsistent when fewer than this share of its nearest layout
        neighbours are within two spring hops (default 0.6: where two sheets of the map lie on
        top of each other, about half of a particle's layout neighbours come from the other
        sheet, so its score is near 0.5).
    max_fraction : float
        The layout is folded when more than this share of particles is inconsistent (default
        0.1; a faithful layout of noisy springs has a few inconsistent border particles).
    hops : int
        See :func:`fold_scores`.

    Returns
    -------
    FoldReport
    """
    scores = fold_scores(positions, springs, hops)
    flagged = scores < node_threshold
    fraction = float(flagged.mean()) if flagged.size else 0.0
    return FoldReport(scores=scores, folded_nodes=flagged, folded=fraction > max_fraction,
                      fraction=fraction)
