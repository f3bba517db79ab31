"""Landmark selection and landmark MDS on graphs with known geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse
from scipy.spatial import procrustes

from appmap.mapping.landmarks import Landmarks, farthest_landmarks, landmark_mds


def _complete(points: np.ndarray) -> sparse.csr_matrix:
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    return sparse.csr_matrix(d)


def _path(n: int) -> sparse.csr_matrix:
    i = np.arange(n - 1)
    return sparse.csr_matrix((np.ones(n - 1), (i, i + 1)), shape=(n, n))


def test_exact_distances_give_back_the_layout():
    points = np.random.default_rng(0).uniform(0.0, 5.0, (60, 2))
    marks = farthest_landmarks(_complete(points), 8)
    layout = landmark_mds(marks)
    assert layout is not None and layout.shape == (60, 2)
    assert procrustes(points, layout)[2] < 1e-12
    # distances are preserved, not only the shape: no scale
    i, j = 3, 41
    assert np.linalg.norm(layout[i] - layout[j]) == pytest.approx(
        np.linalg.norm(points[i] - points[j]), rel=1e-9)


def test_geodesic_distances_of_a_nearest_neighbour_graph_unroll_a_strip():
    # a strip rolled into a half cylinder in 3-D: geodesic distances see it flat
    u, v = np.meshgrid(np.linspace(0.0, np.pi, 40), np.linspace(0.0, 1.0, 6))
    flat = np.column_stack([u.ravel() * 2.0, v.ravel()])
    rolled = np.column_stack([2.0 * np.cos(u.ravel()), 2.0 * np.sin(u.ravel()), v.ravel()])
    d = np.linalg.norm(rolled[:, None] - rolled[None], axis=2)
    k = np.argsort(d + np.diag(np.full(len(d), np.inf)), axis=1)[:, :6]
    rows = np.repeat(np.arange(len(d)), 6)
    graph = sparse.csr_matrix((d[rows, k.ravel()], (rows, k.ravel())), shape=d.shape)
    layout = landmark_mds(farthest_landmarks(graph, 16))
    assert procrustes(flat, layout)[2] < 0.02  # measured 0.011
    assert procrustes(rolled[:, :2], layout)[2] > 0.1  # straight-line MDS would fold it


def test_farthest_point_order_on_a_path():
    marks = farthest_landmarks(_path(11), 3, first=2)
    assert marks.nodes.tolist()[:2] == [2, 10]
    assert marks.nodes[2] == 6  # 4 from both 2 and 10 (node 0 is 2 from node 2)
    assert marks.distances.shape == (3, 11)
    assert marks.distances[1].tolist() == [10 - x for x in range(11)]


def test_count_is_capped_and_unreachable_nodes_are_never_picked():
    graph = sparse.block_diag([_path(4), _path(3)]).tocsr()
    marks = farthest_landmarks(graph, 20)
    assert set(marks.nodes.tolist()) <= {0, 1, 2, 3}
    assert len(marks.nodes) == 4
    assert np.isinf(marks.distances[:, 4:]).all()
    assert landmark_mds(marks) is None  # not one connected graph
    with pytest.raises(ValueError):
        farthest_landmarks(graph, 2, first=9)


def test_degenerate_configurations_have_no_layout():
    collinear = Landmarks(np.array([0, 1]), np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0]]))
    assert landmark_mds(collinear) is None  # fewer than dims + 1 landmarks
    line = np.column_stack([np.arange(6.0), np.zeros(6)])
    marks = farthest_landmarks(_complete(line), 4)
    assert landmark_mds(marks) is None  # a line has one positive eigenvalue only
