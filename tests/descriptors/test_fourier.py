"""Fourier Signature: rotation invariance of the moduli and the heading convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.descriptors import maximise_trig_poly
from appmap.descriptors.fourier import FourierParams, FourierSignature
from appmap.descriptors.registry import descriptor_params
from appmap.errors import ConfigError
from tests.synthetic import harmonic_panoramas, smooth_panoramas

ROWS, COLS = 12, 64


def fourier_rotate(image: np.ndarray, shift_cols: float) -> np.ndarray:
    """``out[:, c] = image[:, c + shift_cols]`` for real-valued shifts (band-limited)."""
    cols = image.shape[-1]
    k = np.fft.rfftfreq(cols, 1.0 / cols)
    phase = np.exp(2j * np.pi * k * shift_cols / cols)
    spec = np.fft.rfft(image.astype(np.float64), axis=-1) * phase
    if cols % 2 == 0:
        spec[..., -1] = spec[..., -1].real * np.cos(np.pi * shift_cols)
    return np.fft.irfft(spec, n=cols, axis=-1).astype(np.float32)


def test_matches_rfft() -> None:
    pano = harmonic_panoramas(3)
    expected = np.fft.rfft(pano.astype(np.float64), axis=-1)[..., :10]
    # the seeds' position vector: the raw moduli of k = 0 .. K-1
    paper = FourierSignature(FourierParams(coefficients=10, paper=True)).describe(pano)
    assert paper.orientation.shape == (3, ROWS, 10)
    assert paper.orientation.dtype == np.complex64
    assert paper.position.shape == (3, ROWS * 10)
    assert paper.position.dtype == np.float32
    np.testing.assert_allclose(paper.orientation, expected, atol=1e-3)
    np.testing.assert_allclose(paper.position, np.abs(expected).reshape(3, -1), atol=1e-3)
    # the default: square-rooted moduli of k = 1 .. K-1, the vector at unit norm
    batch = FourierSignature(FourierParams(coefficients=10)).describe(pano)
    np.testing.assert_allclose(batch.orientation, expected, atol=1e-3)
    assert batch.position.shape == (3, ROWS * 9) and batch.position.dtype == np.float32
    root = np.sqrt(np.abs(expected[..., 1:])).reshape(3, -1)
    root /= np.linalg.norm(root, axis=1, keepdims=True)
    np.testing.assert_allclose(batch.position, root, atol=1e-4)  # sqrt of float32 noise
    np.testing.assert_allclose(np.linalg.norm(batch.position, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("shift", [1, 5, -7, 20, 31, 32])
def test_integer_roll_invariance_and_heading(shift: int) -> None:
    desc = FourierSignature(FourierParams(coefficients=8))
    ref = harmonic_panoramas(1)[0]
    query = np.roll(ref, -shift, axis=1)  # query[:, c] = ref[:, c + shift]
    batch = desc.describe(np.stack([ref, query]))
    np.testing.assert_allclose(batch.position[0], batch.position[1], rtol=1e-4, atol=1e-4)
    heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
    expected = math.remainder(2 * math.pi * shift / COLS, 2 * math.pi)
    err = math.remainder(heading - expected, 2 * math.pi)
    assert abs(math.degrees(err)) < 0.1, (shift, math.degrees(heading))


def test_convention_sign_counter_clockwise_positive() -> None:
    """A feature at column 10 seen at column 6 after a CCW turn of 4 columns: +4 columns."""
    ref = np.zeros((4, COLS), np.float32)
    ref[:, 8:13] = np.hanning(7)[1:-1]
    query = np.zeros_like(ref)
    query[:, 4:9] = np.hanning(7)[1:-1]
    desc = FourierSignature()
    batch = desc.describe(np.stack([ref, query]))
    heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
    assert math.degrees(heading) == pytest.approx(4 * 360 / COLS, abs=0.1)


@pytest.mark.parametrize("shift", [0.25, 0.5, 3.3, -2.71, 17.9])
def test_subpixel_heading(shift: float) -> None:
    desc = FourierSignature(FourierParams(coefficients=8))
    ref = harmonic_panoramas(1, seed=3)[0]
    query = fourier_rotate(ref, shift)
    batch = desc.describe(np.stack([ref, query]))
    heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
    expected = 2 * math.pi * shift / COLS
    assert abs(math.degrees(math.remainder(heading - expected, 2 * math.pi))) < 0.1


def test_random_headings_full_range() -> None:
    rng = np.random.default_rng(7)
    desc = FourierSignature(FourierParams(coefficients=8))
    ref = harmonic_panoramas(1, seed=5)[0]
    for theta in rng.uniform(-math.pi, math.pi, size=20):
        query = fourier_rotate(ref, theta * COLS / (2 * math.pi))
        batch = desc.describe(np.stack([ref, query]))
        heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
        assert -math.pi < heading <= math.pi
        assert abs(math.degrees(math.remainder(heading - theta, 2 * math.pi))) < 0.1


def test_heading_of_identical_is_zero() -> None:
    desc = FourierSignature()
    batch = desc.describe(harmonic_panoramas(1))
    assert abs(desc.heading_rad(batch.orientation[0], batch.orientation[0])) < 1e-6


def test_trig_poly_maximiser_pure_tone() -> None:
    theta = 1.234
    freqs = np.array([1, 2, 3])
    cross = np.exp(1j * freqs * theta) * np.array([1.0, 0.5, 0.25])
    assert maximise_trig_poly(cross, freqs, grid=64) == pytest.approx(theta, abs=1e-9)


def test_params_refuse_unknown_and_bad() -> None:
    assert descriptor_params("fourier", {"coefficients": 8}).coefficients == 8
    with pytest.raises(ConfigError, match="coefficients"):
        descriptor_params("fourier", {"coeffs": 8})
    with pytest.raises(ConfigError):
        FourierParams(coefficients=0)
    with pytest.raises(ConfigError):
        FourierSignature(FourierParams(coefficients=40)).describe(harmonic_panoramas(1))


def test_no_state() -> None:
    desc = FourierSignature()
    assert desc.state() == {}
    desc.load_state({})
    assert FourierSignature.needs_fit is False
    assert FourierSignature.name == "fourier"


def test_registry_builds_fourier_and_refuses_unknown() -> None:
    from appmap.descriptors.registry import DESCRIPTORS, make_descriptor

    assert set(DESCRIPTORS) == {"fourier", "pca", "gist"}
    desc = make_descriptor("fourier", {"coefficients": 4})
    assert isinstance(desc, FourierSignature) and desc.params.coefficients == 4
    assert isinstance(make_descriptor("fourier", None), FourierSignature)
    with pytest.raises(ConfigError, match=r"valid descriptors are \['fourier', 'gist', 'pca'\]"):
        make_descriptor("hog", None)
    with pytest.raises(ConfigError, match="valid keys"):
        make_descriptor("fourier", {"k": 4})


def test_a_panorama_is_described_to_the_bit_whatever_its_block() -> None:
    """The batched replay's promise (issue 15) starts here: one panorama's descriptor is the
    same bits alone, in a block of 7 or in one of 300 (more than a product's chunk)."""

    panos = smooth_panoramas(300, seed=3)
    fs = FourierSignature()
    every = fs.describe(panos)
    for size in (1, 7):
        for i in (0, 5, 6, 299):
            start = min(i, 300 - size)
            part = fs.describe(panos[start:start + size])
            np.testing.assert_array_equal(part.position[i - start], every.position[i])
            np.testing.assert_array_equal(part.orientation[i - start], every.orientation[i])


def test_headings_in_one_batch_equal_one_at_a_time() -> None:
    """The batched heading (the map's loop closures) is the per-pair heading to the last bit,
    for rotated copies, unrelated panoramas, an all-zero record and a batch of one."""
    rng = np.random.default_rng(3)
    desc = FourierSignature()
    ref = smooth_panoramas(6, seed=2)
    rotated = np.stack([fourier_rotate(p, s) for p, s in zip(ref, rng.uniform(-30, 30, 6))])
    noisy = rotated + 0.05 * rng.random(rotated.shape).astype(np.float32)
    orientation = desc.describe(np.concatenate([ref, noisy, np.zeros_like(ref[:1])])).orientation
    for i in range(len(orientation)):
        for nodes in (rng.choice(len(orientation), 5), np.array([i]), np.arange(13)):
            one = [desc.heading_rad(orientation[i], orientation[j]) for j in nodes]
            many = desc.headings_rad(orientation[i], orientation[nodes])
            assert many.dtype == np.float64 and many.shape == (len(nodes),)
            assert many.tolist() == one
    assert desc.headings_rad(orientation[0], orientation[:0]).shape == (0,)
