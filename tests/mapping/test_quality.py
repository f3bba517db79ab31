"""Map quality measures on hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import procrustes

from appmap.mapping.quality import (
    align_similarity,
    edge_precision_recall,
    evaluate_map,
    grid_edges,
    neighbour_preservation,
    procrustes_disparity,
    rmse_aligned,
)


def grid(nx: int = 5, ny: int = 4, step: float = 0.5) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


def rotate(points: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return points @ np.array([[c, -s], [s, c]]).T


def test_identity_has_no_error():
    truth = grid()
    q = evaluate_map(truth, truth, grid_edges(truth, 0.5), step=0.5)
    assert q.rmse_m == pytest.approx(0.0, abs=1e-12)
    assert q.disparity == pytest.approx(0.0, abs=1e-12)
    assert q.scale == pytest.approx(1.0)
    assert q.neighbours == 1.0 and q.edge_precision == 1.0 and q.edge_recall == 1.0


def test_rotated_scaled_copy_aligns_exactly():
    truth = grid()
    est = 3.7 * rotate(truth, 0.8) + np.array([10.0, -4.0])
    aligned, scale, rot, t = align_similarity(est, truth)
    assert np.allclose(aligned, truth, atol=1e-9)
    assert scale == pytest.approx(1 / 3.7)
    c, s = math.cos(-0.8), math.sin(-0.8)
    assert np.allclose(rot, [[c, -s], [s, c]], atol=1e-9)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert rmse_aligned(est, truth) == pytest.approx(0.0, abs=1e-9)
    assert procrustes_disparity(est, truth) == pytest.approx(0.0, abs=1e-12)
    assert neighbour_preservation(est, truth, step=0.5) == 1.0


def test_a_mirror_image_aligns_only_with_reflection():
    truth = grid()
    mirrored = truth * np.array([-1.0, 1.0]) * 2.0
    assert rmse_aligned(mirrored, truth, allow_reflection=True) == pytest.approx(0.0, abs=1e-9)
    assert rmse_aligned(mirrored, truth, allow_reflection=False) > 0.1
    _, _, rot, _ = align_similarity(mirrored, truth, allow_reflection=True)
    assert np.linalg.det(rot) == pytest.approx(-1.0)


def test_disparity_is_scipys():
    rng = np.random.default_rng(0)
    truth = grid()
    est = truth + rng.normal(0, 0.1, truth.shape)
    assert procrustes_disparity(est, truth) == pytest.approx(procrustes(truth, est)[2])
    assert procrustes_disparity(np.ones_like(truth), truth) == 1.0  # a collapsed map


def test_neighbour_preservation_counts_true_grid_neighbours():
    truth = grid(3, 3, 1.0)
    # the centre node has 4 true neighbours, corners 2, edges 3
    est = truth.copy()
    assert neighbour_preservation(est, truth, k=4, step=1.0) == 1.0
    swapped = truth.copy()
    swapped[[0, 8]] = swapped[[8, 0]]  # two far corners trade places
    assert neighbour_preservation(swapped, truth, k=4, step=1.0) < 0.8
    # without a step: the k nearest true nodes
    assert neighbour_preservation(est, truth, k=2) == 1.0


def test_edge_precision_recall():
    truth = grid(3, 3, 1.0)
    true_edges = grid_edges(truth, 1.0)
    assert len(true_edges) == 12
    assert edge_precision_recall(true_edges, truth, 1.0) == (1.0, 1.0)
    extra = np.vstack([true_edges[:6], [[0, 4], [0, 8]], true_edges[:2][:, ::-1]])
    precision, recall = edge_precision_recall(extra, truth, 1.0)
    assert precision == pytest.approx(6 / 8) and recall == pytest.approx(6 / 12)
    assert edge_precision_recall(np.zeros((0, 2)), truth, 1.0) == (1.0, 0.0)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        align_similarity(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        rmse_aligned(np.full((3, 2), np.nan), np.zeros((3, 2)))
