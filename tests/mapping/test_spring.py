"""The mass-spring-damper physics: invariants on small synthetic layouts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import procrustes
from scipy.spatial.distance import pdist, squareform

from appmap.errors import ConfigError
from appmap.mapping.folds import detect_folds, fold_scores
from appmap.mapping.params import SpringParams, StiffnessLaw
from appmap.mapping.spring import (
    Springs,
    energy,
    relax,
    stable_step,
    stiffness,
)


def grid(nx: int, ny: int, step: float = 1.0) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


def exact_springs(points: np.ndarray, radius: float) -> Springs:
    dist = squareform(pdist(points))
    i, j = np.nonzero(np.triu(dist <= radius, 1))
    return Springs.scalar(i, j, dist[i, j], 1.0)


@pytest.fixture
def layout():
    truth = grid(5, 5)
    springs = exact_springs(truth, 1.5)
    start = truth + np.random.default_rng(0).normal(0.0, 0.2, truth.shape)
    return truth, springs, start


def test_relaxed_grid_returns_to_its_layout(layout):
    truth, springs, start = layout
    result = relax(start, springs, SpringParams(xi=0.1, s_tot=2000))
    assert result.converged and not result.diverged
    assert procrustes(truth, result.positions)[2] < 1e-6
    # at rest the springs hold their rest lengths
    e = result.positions[springs.i] - result.positions[springs.j]
    assert np.allclose(np.hypot(e[:, 0], e[:, 1]), springs.rest, atol=1e-3)


@pytest.mark.parametrize("xi", [0.001, 0.01, 0.03])
def test_energy_does_not_grow_under_damping(layout, xi):
    _, springs, start = layout
    result = relax(start, springs, SpringParams(xi=xi, s_tot=400))
    steps = np.diff(result.energy)
    assert result.energy[-1] < result.energy[0]
    # the explicit update gains O(dT^3) at most in a step; relative to the start energy
    assert steps.max() <= 1e-5 * result.energy[0]


def test_energy_matches_the_trace(layout):
    _, springs, start = layout
    result = relax(start, springs, SpringParams(xi=0.1, s_tot=50))
    assert result.energy[0] == pytest.approx(energy(start, None, springs))
    assert result.energy[-1] == pytest.approx(
        energy(result.positions, result.velocities, springs))


@pytest.mark.parametrize("xi", [5.0, 50.0])
def test_too_large_step_recovers_without_nan(layout, xi):
    truth, springs, start = layout
    result = relax(start, springs, SpringParams(xi=xi, s_tot=2000))
    assert np.all(np.isfinite(result.positions)) and np.all(np.isfinite(result.velocities))
    assert np.all(np.isfinite(result.energy))
    assert result.diverged and result.recovered and result.retries > 0
    assert result.xi < xi
    assert procrustes(truth, result.positions)[2] < 1e-4


def test_hopeless_divergence_returns_a_finite_state(layout):
    _, springs, start = layout
    params = SpringParams(xi=50.0, s_tot=500, max_retries=1)
    result = relax(start, springs, params)
    assert result.diverged and not result.recovered and not result.converged
    assert np.all(np.isfinite(result.positions))


def test_limit_step_makes_a_large_xi_safe(layout):
    truth, springs, start = layout
    result = relax(start, springs, SpringParams(xi=50.0, s_tot=2000, limit_step=True))
    assert not result.diverged and result.converged
    assert procrustes(truth, result.positions)[2] < 1e-6
    assert np.isfinite(stable_step(springs, len(truth), SpringParams()))


def test_fixed_particles_stay_and_the_free_one_finds_its_place():
    anchors = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    target = np.array([1.2, 0.7])
    points = np.vstack([anchors, [[0.3, 0.3]]])
    rest = np.hypot(*(anchors - target).T)
    springs = Springs.scalar([3, 3, 3], [0, 1, 2], rest, 1.0)
    fixed = np.array([True, True, True, False])
    result = relax(points, springs, SpringParams(xi=0.2, s_tot=3000), fixed=fixed)
    assert np.array_equal(result.positions[:3], anchors)
    assert np.allclose(result.positions[3], target, atol=1e-3)


def test_vector_springs_reproduce_the_offsets():
    truth = np.cumsum(np.random.default_rng(1).normal(size=(10, 2)), axis=0)
    i, j = np.arange(1, 10), np.arange(9)
    springs = Springs.vector(i, j, truth[i] - truth[j], 2.0)
    fixed = np.zeros(10, bool)
    fixed[0] = True
    start = np.vstack([truth[:1], np.zeros((9, 2))])
    # a long chain has slow modes that relative damping barely reaches; drag damps them
    params = SpringParams(xi=1.0, s_tot=3000, limit_step=True, drag=0.3)
    result = relax(start, springs, params, fixed=fixed)
    assert result.converged
    assert np.allclose(result.positions, truth, atol=1e-3)


def test_coincident_ends_are_pushed_apart():
    springs = Springs.scalar([0], [1], [1.0], 1.0)
    result = relax(np.zeros((2, 2)), springs, SpringParams(xi=0.1, s_tot=2000))
    assert np.hypot(*(result.positions[0] - result.positions[1])) == pytest.approx(1.0, abs=1e-3)


def test_fold_detection_flags_a_folded_grid_and_not_a_good_one():
    truth = grid(8, 8)
    springs = exact_springs(truth, 1.5)
    noisy = truth + np.random.default_rng(2).normal(0.0, 0.05, truth.shape)
    good = detect_folds(noisy, springs)
    assert not good.folded and good.fraction == 0.0
    folded = truth.copy()
    folded[:, 0] = 3.5 - np.abs(folded[:, 0] - 3.5) + 0.25 * (folded[:, 0] > 3.5)
    report = detect_folds(folded, springs)
    assert report.folded and report.fraction > 0.1
    assert fold_scores(truth, springs).min() == 1.0


def test_stiffness_laws_fall_with_distance():
    d = np.array([0.0, 1.0, 2.0])
    assert np.allclose(stiffness(d, StiffnessLaw.INVERSE, 2.0, 1.0), [2.0, 1.0, 2 / 3])
    assert np.allclose(stiffness(d, StiffnessLaw.GAUSSIAN, 1.0, 1.0), np.exp(-0.5 * d**2))
    assert np.allclose(stiffness(d, "constant", 3.0), 3.0)
    springs = Springs.from_distances([0, 1, 2], [1, 2, 3], d,
                                     SpringParams(threshold=1.5, law="constant"), scale=2.0)
    assert len(springs) == 2 and np.allclose(springs.rest, [0.0, 2.0])


def test_bad_input_is_refused():
    with pytest.raises(ConfigError):
        SpringParams(xi=0.0)
    with pytest.raises(ValueError):
        Springs.scalar([0], [0], [1.0], 1.0)
    with pytest.raises(ValueError):
        relax(np.zeros((2, 2)), Springs.scalar([0], [5], [1.0], 1.0))
    with pytest.raises(ValueError):
        relax(np.full((2, 2), np.nan), Springs.scalar([0], [1], [1.0], 1.0))
