"""Homomorphic filter: identity, illumination suppression, circularity in azimuth."""

from __future__ import annotations

import numpy as np
import pytest

from dataclasses import replace

from appmap.errors import ConfigError
from appmap.image.homomorphic import (
    PAPER,
    PRESETS,
    ROBUST,
    HomomorphicFilter,
    HomomorphicParams,
    Normalisation,
    VerticalBoundary,
    homomorphic_filter,
)

ROWS, COLS = 24, 96


def scene(n: int = 2, seed: int = 0) -> np.ndarray:
    """Textured reflectance in [0.2, 0.9]: blocky patches plus fine noise."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0.2, 0.9, size=(n, ROWS // 4, COLS // 8))
    texture = np.kron(coarse, np.ones((4, 8)))
    texture += rng.normal(scale=0.03, size=texture.shape)
    return np.clip(texture, 0.05, 1.0).astype(np.float32)


def smooth_gain(phase: float, strength: float) -> np.ndarray:
    """A smooth multiplicative illumination field (one lobe around the turn, a vertical ramp)."""
    az = 2 * np.pi * np.arange(COLS) / COLS
    el = np.linspace(0.0, 1.0, ROWS)
    field = 1.0 + strength * np.cos(az - phase)[None, :] + 0.3 * strength * (el[:, None] - 0.5)
    return field.astype(np.float32)


def relative_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Scale-free distance: zero-mean, unit-norm images compared."""
    a = (a - a.mean()) / np.linalg.norm(a - a.mean())
    b = (b - b.mean()) / np.linalg.norm(b - b.mean())
    return float(np.linalg.norm(a - b))


@pytest.mark.parametrize("vertical", list(VerticalBoundary))
def test_identity_when_alphas_are_one(vertical: VerticalBoundary) -> None:
    params = HomomorphicParams(
        d0=5.0, n=2, alpha_h=1.0, alpha_l=1.0, vertical=vertical, normalisation=Normalisation.NONE
    )
    images = scene(3)
    out = HomomorphicFilter(params, (ROWS, COLS)).apply(images)
    assert out.dtype == np.float32 and out.shape == images.shape
    np.testing.assert_allclose(out, images, atol=2e-5)


def test_off_preset_is_identity() -> None:
    images = scene(2)
    np.testing.assert_array_equal(homomorphic_filter(images, PRESETS["off"]), images)


@pytest.mark.parametrize("strength", [0.3, 0.6])
def test_smooth_illumination_is_attenuated(strength: float) -> None:
    reflectance = scene(1, seed=4)[0]
    lit_a = reflectance * smooth_gain(0.0, strength)
    lit_b = reflectance * smooth_gain(2.5, strength)
    filt = HomomorphicFilter(ROBUST, (ROWS, COLS))
    before = relative_distance(lit_a, lit_b)
    after = relative_distance(filt.apply(lit_a), filt.apply(lit_b))
    assert after < 0.75 * before, (before, after)


@pytest.mark.parametrize("normalisation", [Normalisation.MINMAX, Normalisation.LOG_ZSCORE])
def test_global_gain_removed_by_normalisation(normalisation: Normalisation) -> None:
    images = scene(1)[0]
    params = replace(ROBUST, normalisation=normalisation)
    filt = HomomorphicFilter(params, (ROWS, COLS))
    # ln(eps + g f) is not exactly ln g + ln f; keep eps negligible for this check.
    filt_tiny_eps = HomomorphicFilter(replace(params, eps=1e-6), (ROWS, COLS))
    np.testing.assert_allclose(
        filt_tiny_eps.apply(0.5 * images), filt_tiny_eps.apply(images), atol=1e-4
    )
    out = filt.apply(images)
    if normalisation is Normalisation.MINMAX:
        assert out.min() == pytest.approx(0.0) and out.max() == pytest.approx(1.0)
    else:
        assert out.mean() == pytest.approx(0.0, abs=1e-5) and out.std() == pytest.approx(1.0)


@pytest.mark.parametrize("vertical", list(VerticalBoundary))
@pytest.mark.parametrize("shift", [1, 17, -40])
def test_roll_commutes(vertical: VerticalBoundary, shift: int) -> None:
    params = replace(ROBUST, vertical=vertical)
    filt = HomomorphicFilter(params, (ROWS, COLS))
    images = scene(2, seed=1)
    np.testing.assert_allclose(
        filt.apply(np.roll(images, shift, axis=2)),
        np.roll(filt.apply(images), shift, axis=2),
        atol=2e-5,
    )


def test_mirror_avoids_top_bottom_wrap() -> None:
    """A bright top half and a dark bottom: the periodic DFT leaks the top into the last row."""
    image = np.full((ROWS, COLS), 0.1, np.float32)
    image[: ROWS // 2] = 0.9
    params = dict(d0=3.0, n=2, alpha_h=1.5, alpha_l=0.5, normalisation=Normalisation.NONE)
    mirror = homomorphic_filter(image, HomomorphicParams(vertical=VerticalBoundary.MIRROR,
                                                         **params))
    periodic = homomorphic_filter(image, HomomorphicParams(vertical=VerticalBoundary.PERIODIC,
                                                           **params))
    # The last row sits far from the edge in the scene; only the wrap puts an edge next to it.
    assert (abs(mirror[-1].mean() - mirror[-3].mean())
            < abs(periodic[-1].mean() - periodic[-3].mean()))


def test_paper_filter_is_almost_flat() -> None:
    filt = HomomorphicFilter(PAPER, (56, 256))
    assert filt.transfer.shape == (56, 129)
    assert filt.transfer.min() == pytest.approx(0.20, abs=1e-6)
    assert filt.transfer.max() <= 0.21 + 1e-6


def test_batch_and_single_agree() -> None:
    images = scene(3)
    filt = HomomorphicFilter(ROBUST, (ROWS, COLS))
    batch = filt.apply(images)
    np.testing.assert_allclose(filt.apply(images[1]), batch[1], atol=1e-6)
    with pytest.raises(ValueError, match="built for"):
        filt.apply(np.zeros((2, ROWS + 1, COLS), np.float32))


def test_params_validation() -> None:
    with pytest.raises(ConfigError):
        HomomorphicParams(d0=0.0)
    with pytest.raises(ConfigError, match="VerticalBoundary"):
        HomomorphicParams(vertical="wrap")
    assert set(PRESETS) == {"paper", "robust", "off", "night"}
    with pytest.raises(ConfigError, match="local_sigma"):
        HomomorphicParams(local_sigma=0.0)


def night_filter(name: str) -> HomomorphicFilter:
    # ln(eps + g f) is not exactly ln g + ln f; keep eps negligible for the gain check.
    params = PRESETS[name]
    if params.enabled:
        params = replace(params, eps=1e-6)
    return HomomorphicFilter(params, (ROWS, COLS))


@pytest.mark.parametrize("name", ["night", "off"])
def test_night_preset_removes_gain_and_smooth_ramp(name: str) -> None:
    """The night preset is invariant to a global gain and nearly so to a smooth illumination
    ramp (an azimuth lobe of +-30 % and a vertical ramp); the identity (``off``) is not.

    (``robust`` is closer still for so smooth a field, about 5e-4: the night preset normalises
    locally, so the lobe's curvature leaks into the flat patches; see docs/filter.md.)
    """
    reflectance = scene(2, seed=5)
    filt = night_filter(name)
    out = filt.apply(reflectance)
    gain_error = float(np.abs(filt.apply(0.3 * reflectance) - out).max())
    ramp = filt.apply(reflectance * smooth_gain(1.0, 0.3))
    ramp_error = max(relative_distance(a, b) for a, b in zip(out, ramp))
    if name == "night":
        assert out.dtype == np.float32 and out.shape == reflectance.shape
        np.testing.assert_allclose(out.mean(axis=(1, 2)), 0.0, atol=1e-4)
        np.testing.assert_allclose(out.std(axis=(1, 2)), 1.0, atol=1e-4)
        assert gain_error < 1e-3, gain_error
        assert ramp_error < 0.15, ramp_error
    else:
        assert gain_error > 0.1, gain_error
        assert ramp_error > 0.4, ramp_error


def test_night_preset_reference() -> None:
    """The night preset against a direct scipy.ndimage implementation (wrap in azimuth)."""
    import scipy.ndimage

    def gauss(x: np.ndarray, sigma: float) -> np.ndarray:
        return scipy.ndimage.gaussian_filter(x, sigma, mode=("reflect", "wrap"))

    def z(x: np.ndarray) -> np.ndarray:
        return (x - x.mean()) / x.std()

    image = scene(1, seed=6)[0]
    log_image = np.log(image.astype(np.float64) + 1e-2)
    smooth = gauss(log_image, 0.7)
    high = smooth - gauss(smooth, 2.0)
    contrast = z(high / np.sqrt(gauss(high * high, 2.0) + 1e-6))
    smooth = gauss(log_image, 1.0)
    grad_cols = np.roll(smooth, -1, axis=1) - np.roll(smooth, 1, axis=1)
    grad_rows = np.gradient(smooth, axis=0)
    expected = z(contrast + z(np.hypot(grad_cols, grad_rows)))
    got = homomorphic_filter(image, PRESETS["night"])
    np.testing.assert_allclose(got, expected, atol=2e-3)


@pytest.mark.parametrize("shift", [1, 17, -40])
def test_night_preset_roll_commutes_and_batches(shift: int) -> None:
    filt = HomomorphicFilter(PRESETS["night"], (ROWS, COLS))
    images = scene(3, seed=7)
    batch = filt.apply(images)
    np.testing.assert_allclose(filt.apply(np.roll(images, shift, axis=2)),
                               np.roll(batch, shift, axis=2), atol=1e-4)
    np.testing.assert_allclose(filt.apply(images[1]), batch[1], atol=1e-6)
