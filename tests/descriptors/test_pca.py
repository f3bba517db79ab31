"""Rotational PCA: the Fourier-domain solution equals plain PCA over explicit rotated copies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.descriptors.pca import PCAParams, RotationalPCA
from appmap.descriptors.registry import descriptor_params
from appmap.errors import ConfigError

ROWS, COLS = 8, 16


def random_panoramas(count: int, seed: int = 0, rows: int = ROWS, cols: int = COLS) -> np.ndarray:
    return np.random.default_rng(seed).random((count, rows, cols)).astype(np.float32)


def plain_pca(panoramas: np.ndarray, rotations: int):
    """Eigen-decomposition of the covariance of all explicitly rotated copies (float64)."""
    count, rows, cols = panoramas.shape
    step = cols // rotations
    copies = np.stack(
        [np.roll(p, -i * step, axis=1).ravel() for p in panoramas for i in range(rotations)]
    ).astype(np.float64)
    mean = copies.mean(axis=0)
    centred = copies - mean
    values, vectors = np.linalg.eigh(centred.T @ centred / len(copies))
    return values[::-1], vectors[:, ::-1], mean


def real_multiplicity(pca: RotationalPCA) -> np.ndarray:
    """Real principal directions per complex component: 1 for classes 0 and N/2, else 2."""
    classes = pca.classes
    return np.where((classes == 0) | (2 * classes == pca.rotations), 1, 2)


# (P, N): Gram path (P < rows * cols / N) and direct path (P > rows * cols / N).
CASES = [(6, 16), (6, 8), (20, 16), (40, 8), (20, 4), (5, 2)]


@pytest.mark.parametrize(("count", "rotations"), CASES)
def test_eigenvalues_equal_plain_pca(count: int, rotations: int) -> None:
    maps = random_panoramas(count, seed=count * 100 + rotations)
    pca = RotationalPCA(PCAParams(rotations=rotations, components=10_000))
    pca.fit(maps)
    values, _, _ = plain_pca(maps, rotations)
    ours = np.sort(np.repeat(pca.eigenvalues, real_multiplicity(pca)))[::-1]
    rank = int(np.sum(values > 1e-6 * values[0]))
    assert ours.size == rank
    np.testing.assert_allclose(ours, values[:rank], rtol=0, atol=1e-6 * values[0])


@pytest.mark.parametrize(("count", "rotations"), CASES)
@pytest.mark.parametrize("components", [3, 7])
def test_subspace_equals_plain_pca(count: int, rotations: int, components: int) -> None:
    maps = random_panoramas(count, seed=count + rotations)
    pca = RotationalPCA(PCAParams(rotations=rotations, components=components))
    pca.fit(maps)
    real_dims = int(real_multiplicity(pca).sum())
    values, vectors, mean = plain_pca(maps, rotations)
    assert values[real_dims - 1] - values[real_dims] > 1e-4 * values[0]  # a well-defined subspace
    queries = random_panoramas(3, seed=99)
    proj = pca.project(queries)
    # Reconstruction = orthogonal projection on the same subspace.
    basis = vectors[:, :real_dims]
    centred = queries.reshape(3, -1) - mean
    expected = (centred @ basis @ basis.T + mean).reshape(queries.shape)
    np.testing.assert_allclose(pca.reconstruct(proj), expected, atol=2e-5)
    # Energy captured: sum of multiplicity * |a|^2 equals the plain projection's squared norm.
    energy = (np.abs(proj) ** 2 * real_multiplicity(pca)).sum(axis=1)
    np.testing.assert_allclose(energy, ((centred @ basis) ** 2).sum(axis=1), rtol=1e-4)


@pytest.mark.parametrize("rotations", [16, 8, 4])
def test_whole_step_rotation_invariance_and_heading(rotations: int) -> None:
    maps = random_panoramas(12, seed=3)
    pca = RotationalPCA(PCAParams(rotations=rotations, components=20))
    pca.fit(maps)
    step = COLS // rotations
    ref = maps[5]
    for steps in range(rotations):
        query = np.roll(ref, -steps * step, axis=1)  # CCW turn of `steps` rotation steps
        batch = pca.describe(np.stack([ref, query]))
        np.testing.assert_allclose(batch.position[1], batch.position[0], rtol=1e-4, atol=1e-5)
        simulated = batch.orientation[0] * np.exp(1j * steps * pca.phase_lags_rad)  # eq. 12
        np.testing.assert_allclose(batch.orientation[1], simulated, atol=1e-4)
        heading = pca.heading_rad(batch.orientation[1], batch.orientation[0])
        expected = 2 * math.pi * steps / rotations
        resolution = 2 * math.pi / rotations
        assert abs(math.remainder(heading - expected, 2 * math.pi)) < 0.5 * resolution
        assert abs(math.remainder(heading - expected, 2 * math.pi)) < 1e-4  # exact on steps


def test_full_rotation_subpixel_heading() -> None:
    """With N = cols the refinement between steps is exact for band-limited rotations."""
    rng = np.random.default_rng(8)
    cols = 32
    k = np.arange(1, 6)
    az = 2 * np.pi * np.arange(cols) / cols
    waves = [np.cos(np.outer(k, az) + rng.uniform(0, 6, (k.size, 1))) for _ in range(10)]
    maps = np.stack(
        [0.5 + 0.05 * (rng.normal(size=(ROWS, k.size)) / k) @ w for w in waves]
    ).astype(np.float32)
    pca = RotationalPCA(PCAParams(components=30))
    pca.fit(maps)
    assert pca.rotations == cols
    ref = maps[2]
    for theta in (0.3, -1.1, 2.9, 0.05):
        spec = np.fft.rfft(ref.astype(np.float64), axis=1)
        spec *= np.exp(1j * np.arange(spec.shape[1]) * theta)
        spec[:, -1] = spec[:, -1].real * math.cos(theta * cols / 2)
        query = np.fft.irfft(spec, n=cols, axis=1).astype(np.float32)
        batch = pca.describe(np.stack([ref, query]))
        heading = pca.heading_rad(batch.orientation[1], batch.orientation[0])
        assert abs(math.degrees(math.remainder(heading - theta, 2 * math.pi))) < 0.1


def test_state_round_trip() -> None:
    maps = random_panoramas(7, seed=4)
    pca = RotationalPCA(PCAParams(rotations=8, components=9))
    pca.fit(maps)
    state = pca.state()
    assert set(state) == {"basis", "classes", "eigenvalues", "mean", "shape"}
    other = RotationalPCA(PCAParams(rotations=8, components=9))
    other.load_state({key: np.array(value) for key, value in state.items()})
    queries = random_panoramas(2, seed=5)
    np.testing.assert_array_equal(
        other.describe(queries).orientation, pca.describe(queries).orientation
    )
    with pytest.raises(ValueError, match="keys"):
        other.load_state({"basis": state["basis"]})


def test_errors() -> None:
    with pytest.raises(RuntimeError, match="fitted"):
        RotationalPCA().describe(random_panoramas(1))
    with pytest.raises(ConfigError, match="divide"):
        RotationalPCA(PCAParams(rotations=5)).fit(random_panoramas(3))
    with pytest.raises(ConfigError, match="valid keys"):
        descriptor_params("pca", {"eigenvectors": 3})
    pca = RotationalPCA(PCAParams(rotations=4, components=3))
    pca.fit(random_panoramas(3))
    with pytest.raises(ValueError, match="built for"):
        pca.describe(random_panoramas(1, rows=ROWS + 1))
    assert RotationalPCA.needs_fit is True and RotationalPCA.name == "pca"


@pytest.mark.parametrize(("count", "rotations"), [(6, 8), (40, 8)])
def test_per_class_path_matches_batched(count: int, rotations: int, monkeypatch) -> None:
    """Large problems go class by class with a top-k eigensolver; same answer."""
    import appmap.descriptors.pca as pca_module

    maps = random_panoramas(count, seed=11)
    batched = RotationalPCA(PCAParams(rotations=rotations, components=6))
    batched.fit(maps)
    monkeypatch.setattr(pca_module, "_BATCHED_MAX_DIM", 0)
    per_class = RotationalPCA(PCAParams(rotations=rotations, components=6))
    per_class.fit(maps)
    np.testing.assert_allclose(per_class.eigenvalues, batched.eigenvalues, rtol=1e-5)
    np.testing.assert_array_equal(per_class.classes, batched.classes)
    queries = random_panoramas(2, seed=12)
    np.testing.assert_allclose(
        per_class.describe(queries).position, batched.describe(queries).position, atol=1e-5
    )


def test_registry_builds_pca() -> None:
    from appmap.descriptors.registry import make_descriptor

    desc = make_descriptor("pca", {"rotations": 8, "components": 5})
    assert isinstance(desc, RotationalPCA) and desc.params.rotations == 8
    with pytest.raises(ConfigError, match="valid keys"):
        make_descriptor("pca", {"rotation": 8})
