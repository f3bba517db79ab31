"""The first seed's batch map (section 2.2): every image tied to its ``k`` nearest images
under the threshold at once, and the whole system relaxed from a random (or PCA) start."""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from appmap.mapping.params import SeedParams, SpringParams
from appmap.mapping.spring import Springs, relax, stiffness

__all__ = ["PROJECT_RELAXATION", "InitLayout", "appearance_springs", "build_batch"]

#: This project's relaxation (a step capped at the stability bound, light relative damping,
#: particle drag near critical for the slow modes) for comparison with the seed's dynamics.
PROJECT_RELAXATION = SpringParams(xi=2.0, s_tot=1000, damping=0.1, drag=0.3, limit_step=True,
                                  step_safety=0.8, speed_tol=1e-4, force_tol=1e-4)


class InitLayout(Enum):
    """Start layout of :func:`build_batch`."""

    RANDOM = "random"  #: uniform in a square holding the nodes at their typical spacing
    PCA = "pca"  #: the descriptors' first two principal components


def appearance_springs(descriptors: np.ndarray, params: SeedParams = SeedParams()) -> Springs:
    """Appearance springs among all images at once (the seed's non-incremental map).

    Each image is tied to its ``params.k`` nearest images under the threshold (relative to the
    median nearest-neighbour distance of the whole set); a pair chosen from both sides gives
    one spring; every image keeps its nearest. Rest length = descriptor distance.

    Parameters
    ----------
    descriptors : (n, d) float
    params : SeedParams

    Returns
    -------
    Springs
        ``i < j``, sorted by ``(i, j)``.
    """
    x = np.asarray(descriptors, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"descriptors must be (n >= 2, d), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("descriptors have non-finite values")
    n = x.shape[0]
    sq = np.einsum("ij,ij->i", x, x)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * (x @ x.T), 0.0))
    np.fill_diagonal(dist, np.inf)
    k = min(params.k, n - 1)
    near = np.argpartition(dist, k - 1, axis=1)[:, :k]
    near_d = np.take_along_axis(dist, near, axis=1)
    nn = near_d.min(axis=1)
    scale = float(np.median(nn)) if np.median(nn) > 0 else 1.0
    rows = np.repeat(np.arange(n), k)
    cols = near.reshape(-1)
    keep = near_d.reshape(-1) < params.threshold * scale
    keep[np.arange(n) * k + np.argmin(near_d, axis=1)] = True  # every image keeps one spring
    a, b = np.minimum(rows[keep], cols[keep]), np.maximum(rows[keep], cols[keep])
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    d = dist[pairs[:, 0], pairs[:, 1]]
    return Springs.scalar(pairs[:, 0], pairs[:, 1], d, stiffness(d, params.law, 1.0, scale))


def build_batch(descriptors: np.ndarray, params: SeedParams = SeedParams(),
                init: InitLayout = InitLayout.RANDOM, spring: SpringParams | None = None,
                seed: int = 0) -> np.ndarray:
    """Build the map from all images at once and relax it in one go (seed section 2.2).

    Parameters
    ----------
    descriptors : (n, d) float
    params : SeedParams
        Neighbours, threshold, stiffness law, and the relaxation (``params.whole``).
    init : InitLayout
        Start layout: random (the seed lets the system "evolve freely") or PCA.
    spring : SpringParams or None
        Relaxation instead of ``params.whole``.
    seed : int
        Seed of the random layout.

    Returns
    -------
    (n, 2) float64
        Node positions, descriptor units.
    """
    springs = appearance_springs(descriptors, params)
    x = np.asarray(descriptors, dtype=np.float64)
    n = x.shape[0]
    init = InitLayout(init)
    if init is InitLayout.PCA:
        centred = x - x.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        start = centred @ vt[:2].T
        if start.shape[1] < 2:
            start = np.column_stack([start, np.zeros(n)])
    else:
        rng = np.random.default_rng(seed)
        spacing = float(np.median(springs.rest)) if len(springs) else 1.0
        start = rng.uniform(0.0, spacing * math.sqrt(n), size=(n, 2))
    result = relax(start, springs, params.whole if spring is None else spring)
    return np.array(result.positions)
