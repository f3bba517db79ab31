"""Verification by rotation-aligned spectra: distances, headings, and the two-stage localizer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.ndimage as ndi

from appmap.descriptors.fourier import FourierSignature
from appmap.localize.localizer import Localizer
from appmap.localize.store import DescriptorStore
from appmap.localize.verify import HARMONICS, SpectralVerifier

ROWS, COLS = 56, 256


def textured(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(n, ROWS, COLS))
    images = sum(ndi.gaussian_filter(noise, (0, s, s), mode="wrap") for s in (1, 3, 8))
    return (images / images.std()).astype(np.float32)


def turned(image: np.ndarray, theta_rad: float) -> np.ndarray:
    """The panorama a robot turned counter-clockwise by theta sees (CONVENTIONS: a world
    feature moves to lower columns): query[:, c] = reference[:, c + theta cols / 2 pi]."""
    spectrum = np.fft.rfft(image, axis=-1)
    k = np.arange(spectrum.shape[-1])
    shift = theta_rad * COLS / (2 * math.pi)
    return np.fft.irfft(spectrum * np.exp(2j * np.pi * k * shift / COLS), n=COLS,
                        axis=-1).astype(np.float32)


def test_records_are_unit_band_limited_spectra() -> None:
    verifier = SpectralVerifier()
    images = textured(3)
    records = verifier.records(images)
    assert records.shape == (3, HARMONICS - 1, ROWS) and records.dtype == np.complex64
    np.testing.assert_allclose(np.linalg.norm(records.reshape(3, -1), axis=1), 1.0, atol=1e-5)
    # the spectrum itself, harmonic-major: compare with numpy's
    expected = np.fft.rfft(images[0].astype(np.float64), axis=1)[:, 1:HARMONICS].T
    expected /= np.linalg.norm(expected)
    np.testing.assert_allclose(records[0], expected, atol=1e-5)
    # the row means (k = 0) do not enter: an offset per row changes nothing
    offset = images[0] + np.linspace(-1, 1, ROWS, dtype=np.float32)[:, None]
    np.testing.assert_allclose(verifier.records(offset)[0], records[0], atol=1e-5)


@pytest.mark.parametrize("theta_deg", [0.0, 3.3, -47.0, 120.5, 179.0])
def test_a_turned_copy_is_at_distance_zero_with_its_heading(theta_deg: float) -> None:
    verifier = SpectralVerifier()
    ref = textured(1)[0]
    query = turned(ref, math.radians(theta_deg))
    rq, rr = verifier.records(np.stack([query, ref]))
    distance = verifier.distances(rq, rr[None])[0]
    assert distance < 1e-3  # the 0.7-degree search grid costs a little at most
    heading = math.degrees(verifier.heading_rad(rq, rr))
    assert abs(math.remainder(heading - theta_deg, 360.0)) < 0.05


def test_distance_is_the_aligned_record_distance() -> None:
    """Against brute force: the squared distance of the records with the query turned back by
    each of many angles, minimised."""
    verifier = SpectralVerifier()
    a, b = textured(2, seed=3)
    ra, rb = verifier.records(np.stack([a, b]))
    k = np.arange(1, HARMONICS)[:, None]
    thetas = np.linspace(-math.pi, math.pi, 4096, endpoint=False)
    brute = min(float(np.sum(np.abs(ra * np.exp(-1j * k * t) - rb) ** 2)) for t in thetas)
    assert verifier.distances(ra, rb[None])[0] == pytest.approx(brute, abs=2e-3)
    assert 0.0 < brute <= 4.0


def test_the_localizer_reranks_the_shortlist_and_reports_verified_distances() -> None:
    """Two map places with the same rotation-invariant descriptor (one is the other mirrored
    in azimuth: equal moduli, other phases); the verifier tells them apart."""
    fourier = FourierSignature()
    verifier = SpectralVerifier()
    place = textured(1, seed=5)[0]
    mirrored = place[:, ::-1].copy()
    others = textured(20, seed=6)
    map_images = np.concatenate([mirrored[None], others, place[None]])
    batch = fourier.describe(map_images)
    store = DescriptorStore.from_arrays(batch.position, batch.orientation,
                                        np.arange(len(map_images), dtype=np.int64),
                                        verify=verifier.records(map_images))
    np.testing.assert_allclose(batch.position[0], batch.position[-1], atol=1e-4)
    query = turned(place, math.radians(30.0))
    q = fourier.describe(query[None])
    record = verifier.records(query[None])[0]
    verified = Localizer(fourier, store, k=3, verifier=verifier).localize(
        0, q.position[0], q.orientation[0], record)
    assert verified.best.node == len(map_images) - 1
    assert verified.best.distance < 1e-3
    assert abs(math.degrees(verified.best.heading_rad) - 30.0) < 0.05
    assert [c.distance for c in verified.candidates] == sorted(c.distance
                                                                for c in verified.candidates)
    # without the verifier, the two look the same to the descriptor
    plain = Localizer(fourier, store, k=3).localize(0, q.position[0], q.orientation[0])
    assert {plain.candidates[0].node, plain.candidates[1].node} == {0, len(map_images) - 1}


def warped(image: np.ndarray, theta_rad: float, parallax_rad: float, towards_rad: float
           ) -> np.ndarray:
    """The panorama seen turned by theta and moved a little: the feature a query column at
    azimuth phi sees is the reference's at phi + theta + parallax sin(phi - towards) (a
    translation's first-order effect at one depth), sampled by Fourier interpolation."""
    spectrum = np.fft.rfft(image.astype(np.float64), axis=-1)
    k = np.arange(spectrum.shape[-1])
    weight = np.where((k == 0) | (k == COLS // 2), 1.0, 2.0) / COLS
    phi = 2 * math.pi * np.arange(COLS) / COLS
    at = phi + theta_rad + parallax_rad * np.sin(phi - towards_rad)
    basis = np.exp(1j * np.outer(k, at))                       # (harmonics, cols)
    return np.real((spectrum * weight) @ basis).astype(np.float32)


@pytest.mark.parametrize("theta_deg, towards_deg", [(12.0, 0.0), (-75.0, 130.0), (40.0, 250.0)])
def test_the_heading_ignores_parallax_and_a_changed_sector(theta_deg: float,
                                                          towards_deg: float) -> None:
    """A query moved from the node (its view warped by 5 degrees of parallax) and with a sixth
    of its panorama changed (a lamp lit, a window dark): the heading stays within 0.2 degrees,
    where the whole-panorama correlation's best rotation is pulled two degrees off."""
    verifier = SpectralVerifier()
    ref = textured(1, seed=11)[0]
    query = warped(ref, math.radians(theta_deg), math.radians(5.0), math.radians(towards_deg))
    changed = slice(40, 83)                                     # 60 degrees of other content
    query[:, changed] = textured(1, seed=12)[0][:, changed]
    rq, rr = verifier.records(np.stack([query, ref]))
    heading = math.degrees(verifier.heading_rad(rq, rr))
    assert abs(math.remainder(heading - theta_deg, 360.0)) < 0.2
    # what the whole panorama's correlation gives (brute force over rotations)
    k = np.arange(1, HARMONICS)[:, None]
    thetas = np.radians(np.arange(-180.0, 180.0, 0.01))
    cross = np.sum(rq * np.conj(rr), axis=1)
    whole = thetas[np.argmax([np.real(np.sum(cross * np.exp(-1j * k[:, 0] * t))) for t in thetas])]
    assert abs(math.remainder(math.degrees(whole) - theta_deg, 360.0)) > 2.0


def test_a_sector_of_reversed_contrast_is_aligned_not_shifted() -> None:
    """A surface lit from the other side than in the map reverses its contrast: a query with a
    third of its panorama negated, and 3 degrees of parallax, still gets its heading within 0.1
    degrees (aligning each sector at its most positive correlation only: 0.46 degrees off)."""
    verifier = SpectralVerifier()
    ref = textured(1, seed=13)[0]
    theta_deg = -20.0
    query = warped(ref, math.radians(theta_deg), math.radians(3.0), math.radians(60.0))
    query[:, 100:186] *= -1.0
    rq, rr = verifier.records(np.stack([query, ref]))
    heading = math.degrees(verifier.heading_rad(rq, rr))
    assert abs(math.remainder(heading - theta_deg, 360.0)) < 0.1


@pytest.mark.parametrize("towards_deg", [0.0, 60.0, 135.0, 250.0])
def test_the_parallax_gives_the_direction_a_query_moved(towards_deg: float) -> None:
    """A query moved towards azimuth ``towards`` (its view warped by 4 degrees of parallax
    ``sin(phi - towards)``) and turned: the sine and cosine terms of the sectors' fit are the
    parallax's, ``4 (cos towards, -sin towards)`` degrees, whatever the turn."""
    verifier = SpectralVerifier()
    ref = textured(1, seed=21)[0]
    query = warped(ref, math.radians(25.0), math.radians(4.0), math.radians(towards_deg))
    rq, rr = verifier.records(np.stack([query, ref]))
    a, b = np.degrees(verifier.parallax_gathered(rq, rr[None], np.array([0]))[0])
    t = math.radians(towards_deg)
    assert abs(a - 4.0 * math.cos(t)) < 0.3 and abs(b + 4.0 * math.sin(t)) < 0.3
    # none where the pair has no sectors of its own
    blank = np.zeros_like(rr)
    assert np.isnan(verifier.parallax_gathered(rq, blank[None], np.array([0]))).all()
