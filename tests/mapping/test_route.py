"""Shortest routes over a small map graph."""

from __future__ import annotations

import numpy as np
import pytest

from appmap.errors import AppmapError
from appmap.mapping.route import route_length, shortest_route

#         1
#   0 --/   \-- 2
#   |           |
#   3 --------- 4        5 (alone)
POSITIONS = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0], [0.0, -0.5], [2.0, -0.5], [9.0, 9.0]])
EDGES = np.array([[0, 1], [1, 2], [0, 3], [4, 3], [2, 4]])


def test_shortest_route_follows_the_shorter_side():
    assert shortest_route(POSITIONS, EDGES, 0, 2) == [0, 1, 2]
    assert shortest_route(POSITIONS, EDGES, 3, 2) == [3, 4, 2]
    assert shortest_route(POSITIONS, EDGES, 2, 3) == [2, 4, 3]  # edges are undirected
    assert route_length(POSITIONS, [0, 1, 2]) == pytest.approx(2 * np.hypot(1.0, 0.5))


def test_start_is_goal():
    assert shortest_route(POSITIONS, EDGES, 4, 4) == [4]


def test_lengths_come_from_the_map():
    moved = POSITIONS.copy()
    moved[1] = [1.0, 5.0]  # the top path becomes long
    assert shortest_route(moved, EDGES, 0, 2) == [0, 3, 4, 2]


def test_duplicate_and_coincident_nodes_still_connect():
    pos = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    edges = np.array([[0, 1], [1, 0], [1, 2]])
    assert shortest_route(pos, edges, 0, 2) == [0, 1, 2]


def test_unreachable_or_unknown_nodes_raise():
    with pytest.raises(AppmapError, match="cannot be reached"):
        shortest_route(POSITIONS, EDGES, 0, 5)
    with pytest.raises(AppmapError, match="not in the map"):
        shortest_route(POSITIONS, EDGES, 0, 6)
    with pytest.raises(AppmapError):
        shortest_route(POSITIONS, EDGES, -1, 2)
    with pytest.raises(ValueError):
        shortest_route(POSITIONS, np.array([[0, 7]]), 0, 1)
