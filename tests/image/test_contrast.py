"""Local contrast normalisation: invariances that make it the default filter."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi

from appmap.image.contrast import EPS, LocalContrast, local_contrast
from appmap.image.filters import FILTERS, make_filter

ROWS, COLS = 56, 256


def textured(n: int = 2, seed: int = 0, contrast: float = 0.08) -> np.ndarray:
    """Panoramas with detail at every scale (smoothed noise), intensities around 0.5."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(n, ROWS, COLS))
    images = sum(ndi.gaussian_filter(noise, (0, s, s), mode="wrap") * s for s in (1, 3, 8))
    return (0.5 + contrast * images / images.std()).astype(np.float32)


def test_shape_dtype_and_unit_local_contrast() -> None:
    out = LocalContrast((ROWS, COLS), eps=0.01)(textured())
    assert out.shape == (2, ROWS, COLS) and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    # locally standardised: about zero mean and unit spread away from flat regions
    assert abs(float(out.mean())) < 0.1
    assert 0.6 < float(out.std()) < 1.2


def test_affine_intensity_change_drops_out_above_the_contrast_floor() -> None:
    """Exposure, gain and offset: a f + b gives the same output where the local contrast is far
    above eps (exactly with eps = 0); an offset drops out everywhere."""
    exact = LocalContrast((ROWS, COLS), eps=0.0)
    images = textured()
    np.testing.assert_allclose(exact(1.7 * images + 0.1), exact(images), atol=2e-3)
    norm = LocalContrast((ROWS, COLS))  # the default floor, eps = EPS
    strong = textured(contrast=1.0)     # local contrast about 4 eps
    base, changed = norm(strong), norm(1.7 * strong + 0.1)
    assert float(np.abs(changed - base).mean()) < 0.05 * float(np.abs(base).mean())
    weak = textured(contrast=0.005)     # far below the floor: kept, scaled by 1 / eps
    np.testing.assert_allclose(norm(weak + 0.2), norm(weak), atol=1e-4)
    np.testing.assert_allclose(norm(2.0 * (weak - 0.5) + 0.5), 2.0 * norm(weak), rtol=0.02,
                               atol=1e-3)


def test_a_smooth_illumination_field_drops_out_approximately() -> None:
    images = textured()
    rows = np.linspace(0.0, 1.0, ROWS)[:, None]
    cols = np.linspace(0.0, 2 * np.pi, COLS, endpoint=False)[None, :]
    field = (0.6 + 0.3 * rows) * (1.0 + 0.25 * np.cos(cols))  # a lamp to one side, brighter below
    norm = LocalContrast((ROWS, COLS), eps=0.0)
    base, lit = norm(images), norm(images * field[None].astype(np.float32))
    corr = np.corrcoef(base.ravel(), lit.ravel())[0, 1]
    assert corr > 0.98
    # while the raw images are far apart
    assert np.corrcoef(images.ravel(), (images * field).ravel())[0, 1] < 0.9


def test_circular_in_azimuth() -> None:
    """Rolling the columns (turning the robot) rolls the output exactly."""
    images = textured(1)[0]
    norm = LocalContrast((ROWS, COLS))
    np.testing.assert_allclose(norm(np.roll(images, 37, axis=1)), np.roll(norm(images), 37, axis=1),
                               atol=1e-5)


def test_flat_panorama_stays_flat() -> None:
    flat = np.full((ROWS, COLS), 0.4, dtype=np.float32)
    assert np.abs(local_contrast(flat)).max() < 1e-3
    # noise below the floor is not blown up to unit contrast
    rng = np.random.default_rng(1)
    noisy = flat + rng.normal(0.0, EPS / 10, flat.shape).astype(np.float32)
    assert float(local_contrast(noisy).std()) < 0.2


def test_the_neighbourhood_is_round_in_degrees() -> None:
    """Panoramas of another resolution get the same normalisation, resampled."""
    images = textured(1)[0]
    small = ndi.zoom(images, 0.5, order=1, grid_mode=True, mode="grid-wrap")
    a = LocalContrast((ROWS, COLS))(images)
    b = LocalContrast(small.shape)(small)
    a_small = ndi.zoom(a, 0.5, order=1, grid_mode=True, mode="grid-wrap")
    assert np.corrcoef(a_small.ravel(), b.ravel())[0, 1] > 0.8


def test_registry_names_and_refusals() -> None:
    assert FILTERS[0] == "contrast"
    for name in FILTERS:
        out = make_filter(name, (ROWS, COLS))(textured(1))
        assert out.shape == (1, ROWS, COLS) and np.all(np.isfinite(out))
    with pytest.raises(Exception, match="unknown filter 'sharp'"):
        make_filter("sharp", (ROWS, COLS))
    with pytest.raises(ValueError, match="built for panoramas"):
        LocalContrast((ROWS, COLS))(np.zeros((2, 10, 10), np.float32))
