"""Sequence localization: aliased places, a kidnap, no odometry, the smoother."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.localize.store import DescriptorStore
from appmap.records import Pose2D
from appmap.localize.sequence import (ROUGH_GRID, SequenceLocalizer, likelihood, rough_headings,
                                     smooth)
from appmap.localize.verify import SpectralVerifier

H, ROWS = 63, 8
STEP = 0.1


def unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x.reshape(len(x), -1), axis=1).reshape(-1, 1, 1)


def corridor(n: int, period: int | None, seed: int = 0, unique_end: bool = False):
    """A corridor of ``n`` nodes 10 cm apart along +x, all facing +x. With ``period``, places
    repeat every ``period`` nodes (aliased) except the first three (or the last three with
    ``unique_end``), which look like nothing else."""
    rng = np.random.default_rng(seed)
    looks = unit(rng.normal(size=(n, H, ROWS)) + 1j * rng.normal(size=(n, H, ROWS)))
    if period is not None:
        distinct = range(n - 3, n) if unique_end else range(3)
        for i in range(n):
            if i not in distinct:
                looks[i] = looks[3 + (i - 3) % period if not unique_end else i % period]
    looks = looks.astype(np.complex64)
    xy = np.stack([np.arange(n) * STEP, np.zeros(n)], axis=1)
    store = DescriptorStore.from_arrays(
        np.abs(looks).reshape(n, -1).astype(np.float32), np.zeros((n, 1), np.complex64),
        np.arange(n, dtype=np.int64) * 10, verify=looks)
    return store, xy, np.zeros(n), looks


def observe(looks: np.ndarray, node: int, noise: float, rng) -> tuple[np.ndarray, np.ndarray]:
    rec = looks[node] + noise * (rng.normal(size=looks[node].shape)
                                 + 1j * rng.normal(size=looks[node].shape))
    rec = unit(rec[None])[0].astype(np.complex64)
    return np.abs(rec).reshape(-1).astype(np.float32), rec


def drive(loc, looks, path, noise=0.05, odometry=True, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for t, node in enumerate(path):
        position, rec = observe(looks, node, noise, rng)
        odom = Pose2D(STEP * t, 0.0, 0.0) if odometry else None  # odometry: one step a frame
        out.append(loc.step(t, position, rec, odom))
    return out


def test_the_likelihood_is_relative_to_the_frames_best() -> None:
    d = np.array([0.5, 0.6, 0.9, 1.0, 1.1])
    like = likelihood(d)
    assert like[0] == 1.0 and np.all(np.diff(like) < 0)
    np.testing.assert_allclose(likelihood(d + 0.7), like)  # an offset on every node drops out


def test_aliased_corridor_single_frames_are_ambiguous_the_sequence_is_not() -> None:
    store, xy, headings, looks = corridor(40, period=6)
    verifier = SpectralVerifier()
    loc = SequenceLocalizer(store, xy, headings, verifier)
    path = list(range(40))
    estimates = drive(loc, looks, path)
    seq_right = [e.best.node == node for e, node in zip(estimates, path)]
    # single frames: the nearest record is one of the aliases, right by chance
    rng = np.random.default_rng(1)
    single = []
    for node in path:
        _, rec = observe(looks, node, 0.05, rng)
        single.append(int(np.argmin(verifier.distances(rec, store.verify))) == node)
    assert np.mean(single[3:]) < 0.5
    assert all(seq_right)
    assert all(e.pose is not None and abs(e.pose.x - STEP * n) < STEP for e, n in
               zip(estimates, path))


def test_a_kidnapped_robot_is_found_again_within_ten_frames() -> None:
    store, xy, headings, looks = corridor(60, period=None, seed=3)
    loc = SequenceLocalizer(store, xy, headings, SpectralVerifier())
    path = list(range(0, 20)) + list(range(40, 60))  # carried from node 19 to node 40
    estimates = drive(loc, looks, path, noise=0.08)
    assert all(e.best.node == n for e, n in zip(estimates[:20], path[:20]))
    after = [e.best.node == n for e, n in zip(estimates[20:], path[20:])]
    first = after.index(True)
    assert first < 10 and all(after[first:])


def test_without_odometry_a_random_walk_still_carries_the_belief() -> None:
    """Noisy frames where single frames often err: the random walk keeps the belief near
    where it was."""
    store, xy, headings, looks = corridor(50, period=None, seed=5)
    verifier = SpectralVerifier()
    path = list(range(50))
    noise = 0.22
    rng = np.random.default_rng(1)
    single = []
    for node in path:
        _, rec = observe(looks, node, noise, rng)
        best = int(np.argmin(verifier.distances(rec, store.verify)))
        single.append(abs(best - node) <= 1)
    loc = SequenceLocalizer(store, xy, headings, verifier)
    estimates = drive(loc, looks, path, noise=noise, odometry=False)
    seq = [abs(e.best.node - n) <= 1 for e, n in zip(estimates, path)]
    assert np.mean(single) < 0.9
    assert np.mean(seq) > np.mean(single) + 0.05


def test_the_smoother_uses_the_frames_after() -> None:
    """Aliased places with the distinctive one at the end: filtering is lost until it gets
    there, smoothing knows every frame."""
    store, xy, headings, looks = corridor(30, period=5, unique_end=True, seed=7)
    loc = SequenceLocalizer(store, xy, headings, SpectralVerifier(), keep_history=True)
    path = list(range(30))
    filtered = drive(loc, looks, path)
    smoothed = smooth(loc)
    assert np.mean([e.best.node == n for e, n in zip(filtered, path)]) < 0.7
    assert all(e.best.node == n for e, n in zip(smoothed, path))
    with pytest.raises(ValueError, match="keep_history"):
        smooth(SequenceLocalizer(store, xy, headings, SpectralVerifier()))


def test_needs_verification_records() -> None:
    store = DescriptorStore.from_arrays(np.ones((3, 4), np.float32), np.zeros((3, 1)),
                                        np.arange(3))
    with pytest.raises(ValueError, match="verification records"):
        SequenceLocalizer(store, np.zeros((3, 2)), np.zeros(3), SpectralVerifier())


def test_turned_frames_give_the_heading() -> None:
    store, xy, headings, looks = corridor(20, period=None, seed=9)
    loc = SequenceLocalizer(store, xy, headings, SpectralVerifier())
    k = np.arange(1, H + 1)[:, None]
    theta = math.radians(25.0)
    rec = (looks[5] * np.exp(1j * k * theta)).astype(np.complex64)
    est = loc.step(0, np.abs(rec).reshape(-1).astype(np.float32), rec, None)
    assert est.best.node == 5
    assert abs(math.degrees(est.best.heading_rad) - 25.0) < 0.1
    assert abs(math.degrees(est.pose.yaw_rad) - 25.0) < 0.1


def test_rough_headings_are_the_correlations_maximiser_within_half_a_grid_step() -> None:
    """The rough heading is the whole-panorama correlation's maximiser over the verifier's
    heading harmonics (the verifier's coarse stage, before its sector refinement), found
    here on a grid 128 times finer."""
    _, _, _, looks = corridor(8, period=None, seed=11)
    verifier = SpectralVerifier()
    h = verifier.heading_harmonics - 1
    k = np.arange(1, H + 1)[:, None]
    grid = np.linspace(-math.pi, math.pi, 128 * ROUGH_GRID, endpoint=False)
    phase = np.exp(-1j * np.arange(1, h + 1)[:, None] * grid[None, :])     # (h, grid)
    rng = np.random.default_rng(4)
    for theta in rng.uniform(-math.pi, math.pi, size=6):
        rec = (looks[2] * np.exp(1j * k * theta)).astype(np.complex64)
        nodes = np.arange(8)
        rough = rough_headings(verifier, rec, looks, nodes)
        cross = np.sum(rec[None, :h].astype(np.complex128) * np.conj(looks[:, :h]), axis=2)
        exact = grid[np.argmax((cross @ phase).real, axis=1)]
        assert np.all(np.abs(np.remainder(rough - exact + math.pi, 2 * math.pi) - math.pi)
                      <= math.pi / ROUGH_GRID + 2 * math.pi / len(grid))
        assert np.all((rough > -math.pi) & (rough <= math.pi))


def test_the_weighed_distances_are_exact_among_the_best_and_bounds_elsewhere() -> None:
    """The shortlist's and the motion model's nodes are weighed alike: the frame's best
    exactly, every other node at an upper bound of its verified distance."""
    store, xy, headings, looks = corridor(200, period=None, seed=13)
    verifier = SpectralVerifier()
    loc = SequenceLocalizer(store, xy, headings, verifier, keep_history=True)
    drive(loc, looks, list(range(20, 45)), noise=0.1)
    for frame in loc.history[1:]:
        exact = verifier.distances(frame.record, store.verify[frame.nodes])
        assert np.all(frame.distance >= exact - 1e-12)
        best = np.argsort(exact, kind="stable")[: max(loc.k, 2)]
        np.testing.assert_array_equal(frame.distance[best], exact[best])
