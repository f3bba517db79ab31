"""Quality of a map against the ground-truth positions of its nodes.

A topological map has its own frame and, without odometry, its own units, and an
appearance-only map may come out mirrored (descriptor distances cannot tell a layout from its
mirror image). Metric errors are therefore taken after the best similarity transform, with or
without a reflection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree, procrustes

__all__ = [
    "align_similarity",
    "rmse_aligned",
    "procrustes_disparity",
    "neighbour_preservation",
    "grid_edges",
    "edge_precision_recall",
    "MapQuality",
    "evaluate_map",
    "typical_step",
]


def _pair(est, truth) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(est, dtype=np.float64)
    b = np.asarray(truth, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
        raise ValueError(f"estimate {a.shape} and truth {b.shape} must both be (n, 2)")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("positions have non-finite values")
    return a, b


def align_similarity(est: np.ndarray, truth: np.ndarray, allow_reflection: bool = True
                     ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Best similarity transform of ``est`` onto ``truth`` (Umeyama 1991, least squares).

    Parameters
    ----------
    est : (n, 2) float
        Map positions (map units).
    truth : (n, 2) float
        True positions (metres).
    allow_reflection : bool
        Let ``R`` be a reflection (det -1) when that fits better: an appearance-only map is
        only defined up to a mirror image. False forces a proper rotation (Umeyama's sign
        correction), right for maps built with odometry.

    Returns
    -------
    aligned : (n, 2) float64
        ``scale * est @ R.T + t``.
    scale : float
    R : (2, 2) float64
        Orthogonal matrix.
    t : (2,) float64
        Translation, metres.
    """
    a, b = _pair(est, truth)
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - mu_a, b - mu_b
    var_a = float(np.sum(ac * ac)) / a.shape[0]
    if var_a == 0:
        return np.tile(mu_b, (a.shape[0], 1)), 0.0, np.eye(2), mu_b.copy()
    cov = bc.T @ ac / a.shape[0]
    u, s, vt = np.linalg.svd(cov)
    sign = np.eye(2)
    if not allow_reflection and np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[1, 1] = -1.0
    rot = u @ sign @ vt
    scale = float(np.trace(np.diag(s) @ sign)) / var_a
    t = mu_b - scale * rot @ mu_a
    return scale * a @ rot.T + t, scale, rot, t


def rmse_aligned(est: np.ndarray, truth: np.ndarray, allow_reflection: bool = True) -> float:
    """Root-mean-square position error after :func:`align_similarity` (truth units)."""
    aligned, _, _, _ = align_similarity(est, truth, allow_reflection)
    _, b = _pair(est, truth)
    return float(np.sqrt(np.mean(np.sum((aligned - b) ** 2, axis=1))))


def procrustes_disparity(est: np.ndarray, truth: np.ndarray) -> float:
    """Disparity of :func:`scipy.spatial.procrustes`: the sum of squared differences left
    after both sets are centred, scaled to unit Frobenius norm and ``est`` is optimally
    rotated (reflections allowed); 0 for a perfect map, at most 1."""
    a, b = _pair(est, truth)
    if np.ptp(a, axis=0).max() == 0:
        return 1.0
    return float(procrustes(b, a)[2])


def _true_neighbours(truth: np.ndarray, k: int, step: float | None) -> list[np.ndarray]:
    tree = cKDTree(truth)
    if step is not None:
        return [np.array(sorted(set(row) - {i}), dtype=np.int64)
                for i, row in enumerate(tree.query_ball_point(truth, step * 1.01))]
    kk = min(k + 1, truth.shape[0])
    _, idx = tree.query(truth, k=kk)
    idx = np.asarray(idx).reshape(truth.shape[0], kk)
    return [row[row != i][:k] for i, row in enumerate(idx)]


def neighbour_preservation(est: np.ndarray, truth: np.ndarray, k: int = 4,
                           step: float | None = None) -> float:
    """Mean share of each node's true neighbours among its ``k`` nearest map neighbours.

    Parameters
    ----------
    est : (n, 2) float
    truth : (n, 2) float
    k : int
        Map neighbours looked at.
    step : float or None
        Grid step (metres): the true neighbours are the nodes within ``1.01 * step``, the
        4-connected neighbours on a grid (fewer at the borders). None: the ``k`` nearest
        true nodes.

    Returns
    -------
    float in [0, 1]
        1 when every true neighbour is among the map's ``k`` nearest; nodes with no true
        neighbour are left out.
    """
    a, b = _pair(est, truth)
    n = a.shape[0]
    if n < 2:
        return 1.0
    kk = min(k + 1, n)
    _, idx = cKDTree(a).query(a, k=kk)
    idx = np.asarray(idx).reshape(n, kk)
    shares = []
    for i, true in enumerate(_true_neighbours(b, k, step)):
        if true.size == 0:
            continue
        mapped = idx[i][idx[i] != i][:k]
        shares.append(np.isin(true, mapped).mean())
    return float(np.mean(shares)) if shares else 1.0


def grid_edges(truth: np.ndarray, step: float) -> np.ndarray:
    """(m, 2) int64 pairs ``i < j`` of nodes whose true distance is at most ``1.01 * step``."""
    b = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    pairs = cKDTree(b).query_pairs(step * 1.01, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def edge_precision_recall(edges: np.ndarray, truth: np.ndarray, step: float
                          ) -> tuple[float, float]:
    """Precision and recall of the map's edges against the true grid adjacency.

    Parameters
    ----------
    edges : (m, 2) int
        Map edges (either order; duplicates count once).
    truth : (n, 2) float
        True node positions, metres.
    step : float
        Grid step: a true edge joins nodes whose true distance is at most ``1.01 * step``.

    Returns
    -------
    precision, recall : float
        Share of map edges that are true edges (1 for no edges); share of true edges that
        the map has (1 when there are none).
    """
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    mine = {(min(a, b), max(a, b)) for a, b in e.tolist() if a != b}
    true = {tuple(p) for p in grid_edges(truth, step).tolist()}
    hit = len(mine & true)
    precision = hit / len(mine) if mine else 1.0
    recall = hit / len(true) if true else 1.0
    return float(precision), float(recall)


@dataclass(frozen=True, slots=True)
class MapQuality:
    """Map quality against ground truth (see the functions of this module).

    Attributes
    ----------
    rmse_m : float
        RMS position error after the similarity alignment, metres.
    scale : float
        Scale of that alignment (truth units per map unit).
    disparity : float
        Procrustes disparity.
    neighbours : float
        Neighbour preservation.
    edge_precision, edge_recall : float
        Against the grid adjacency (NaN when no step was given).
    """

    rmse_m: float
    scale: float
    disparity: float
    neighbours: float
    edge_precision: float
    edge_recall: float


def evaluate_map(est: np.ndarray, truth: np.ndarray, edges: np.ndarray | None = None,
                 step: float | None = None, k: int = 4, allow_reflection: bool = True
                 ) -> MapQuality:
    """All of this module's measures at once.

    Parameters
    ----------
    est : (n, 2) float
        Map positions.
    truth : (n, 2) float
        True positions, metres.
    edges : (m, 2) int or None
        Map edges, for precision and recall (needs ``step``).
    step : float or None
        Grid step, metres (true neighbours and edges); None for non-grid truth.
    k : int
        Map neighbours for :func:`neighbour_preservation`.
    allow_reflection : bool
        See :func:`align_similarity`.

    Returns
    -------
    MapQuality
    """
    aligned, scale, _, _ = align_similarity(est, truth, allow_reflection)
    _, b = _pair(est, truth)
    rmse = float(np.sqrt(np.mean(np.sum((aligned - b) ** 2, axis=1))))
    precision = recall = float("nan")
    if edges is not None and step is not None:
        precision, recall = edge_precision_recall(edges, truth, step)
    return MapQuality(rmse_m=rmse, scale=scale, disparity=procrustes_disparity(est, truth),
                      neighbours=neighbour_preservation(est, truth, k, step),
                      edge_precision=precision, edge_recall=recall)


def typical_step(truth_xy: np.ndarray) -> float:
    """The typical spacing of true positions (metres): the median nearest-neighbour distance,
    the grid step for a grid drive; NaN for fewer than two positions."""
    xy = np.asarray(truth_xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return math.nan
    d, _ = cKDTree(xy).query(xy, k=2)
    return float(np.median(d[:, 1]))
