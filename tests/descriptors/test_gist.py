"""Gist-Gabor: its Gabor bank against LEAR's (itself checked against LEAR's ``compute_gist``
output), rotation invariance, heading by cell matching."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from appmap.descriptors.gist import GistGabor, GistParams, gabor_bank
from appmap.descriptors.registry import descriptor_params, make_descriptor
from appmap.errors import ConfigError
from tests.conftest import TEST_DATA
from tests.descriptors.lear_gist import lear_gabor_bank, lear_gist, read_pnm

ORACLE = TEST_DATA / "lear-gist"

#: result file -> keyword arguments matching its compute_gist command line (oracle README).
ORACLE_CASES = {
    "scene.no_arg.result": {},
    "scene.nblocks2.result": {"nblocks": 2},
    "scene.nblocks4.result": {"nblocks": 4},
    "scene.ops_4_4_4.result": {"orientations_per_scale": (4, 4, 4)},
    "scene.ops_8_8_8.result": {"orientations_per_scale": (8, 8, 8)},
}

@pytest.mark.parametrize("result_file", sorted(ORACLE_CASES))
def test_lear_oracle(result_file: str) -> None:
    image = read_pnm(ORACLE / "scene.ppm")
    assert image.shape == (96, 96, 3)
    expected = np.array((ORACLE / result_file).read_text().split(), dtype=np.float64)
    got = lear_gist(image, **ORACLE_CASES[result_file])
    assert got.dtype == np.float32 and got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)


def test_lear_grey_is_replicated_channels() -> None:
    grey = read_pnm(ORACLE / "scene.ppm")[:, :, 1]
    out = lear_gist(grey, nblocks=2).reshape(3, -1)
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_array_equal(out[0], out[2])


def test_lear_rejects_tiny_and_bad_shapes() -> None:
    with pytest.raises(ValueError, match="8x8"):
        lear_gist(np.zeros((6, 6, 3), np.uint8))
    with pytest.raises(ValueError, match="height, width"):
        lear_gist(np.zeros((16, 16, 4), np.uint8))


def test_lear_image_size_resizes_and_crops_the_centre() -> None:
    """``image_size``: the shorter side scaled to the size, then the centre square: the same
    vector as LEAR's program given that square."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(40, 60, 3), dtype=np.uint8)
    got = lear_gist(image, nblocks=2, orientations_per_scale=(4,), image_size=32)
    square = cv2.resize(image.astype(np.float32), (48, 32), interpolation=cv2.INTER_LINEAR)
    expected = lear_gist(square[:, 8:40], nblocks=2, orientations_per_scale=(4,))
    assert got.shape == (3 * 4 * 4,)
    np.testing.assert_array_equal(got, expected)
    assert not np.array_equal(got, lear_gist(square[:, :32], nblocks=2,
                                             orientations_per_scale=(4,)))


@pytest.mark.parametrize("size", [32, 96])
def test_gabor_bank_is_lears_on_square_images(size: int) -> None:
    """The library's bank equals LEAR's ``create_gabor`` (whose vectors match compute_gist's
    output above) where LEAR's is defined, square images of even size, at LEAR's 0.3
    cycles per pixel; scales and orientations in the same order."""
    np.testing.assert_allclose(gabor_bank(3, 8, (size, size), 0.3),
                               lear_gabor_bank((8, 8, 8), size, size), rtol=0, atol=1e-6)
    np.testing.assert_allclose(gabor_bank(2, 4, (size, size), 0.3),
                               lear_gabor_bank((4, 4), size, size), rtol=0, atol=1e-6)


ROWS, COLS = 32, 128


def panoramas(n: int, seed: int = 0) -> np.ndarray:
    """Blocky panoramas with smooth shading: structure at several Gabor scales."""
    rng = np.random.default_rng(seed)
    blocks = np.kron(rng.uniform(0.2, 0.8, size=(n, ROWS // 8, COLS // 8)), np.ones((8, 8)))
    az = 2 * np.pi * np.arange(COLS) / COLS
    shade = 0.1 * np.cos(az[None, None, :] * rng.integers(1, 4, size=(n, 1, 1)))
    return np.clip(blocks + shade + rng.normal(scale=0.02, size=blocks.shape), 0, 1).astype(
        np.float32
    )


def test_shapes_and_bank() -> None:
    params = GistParams(scales=2, orientations=4, horizontal_cells=4, vertical_cells=16)
    batch = GistGabor(params).describe(panoramas(3))
    assert batch.position.shape == (3, 8 * 4) and batch.position.dtype == np.float32
    assert batch.orientation.shape == (3, 8, 16) and batch.orientation.dtype == np.float32
    bank = gabor_bank(2, 4, (48, COLS))
    assert bank.shape == (8, 48, COLS)
    assert bank.max() <= 1.0 and bank[:, 0, 0].max() <= math.exp(-3.5) + 1e-6  # as createGabor


@pytest.mark.parametrize("cells", [1, 3, 7, 15])
def test_position_invariant_to_whole_cell_rotations(cells: int) -> None:
    desc = GistGabor(GistParams(vertical_cells=16))
    ref = panoramas(1, seed=2)[0]
    spacing = COLS // 16
    query = np.roll(ref, -cells * spacing, axis=1)
    batch = desc.describe(np.stack([ref, query]))
    np.testing.assert_allclose(batch.position[1], batch.position[0], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(
        batch.orientation[1], np.roll(batch.orientation[0], -cells, axis=1), rtol=1e-4, atol=1e-6
    )
    heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
    expected = 2 * math.pi * cells * spacing / COLS
    assert abs(math.remainder(heading - expected, 2 * math.pi)) < 1e-4


def test_position_invariant_to_any_integer_roll() -> None:
    desc = GistGabor()
    ref = panoramas(1, seed=3)[0]
    batch = desc.describe(np.stack([ref, np.roll(ref, 13, axis=1)]))
    np.testing.assert_allclose(batch.position[1], batch.position[0], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("width", [None, 8])
def test_heading_within_resolution_for_any_roll(width: int | None) -> None:
    desc = GistGabor(GistParams(vertical_cells=16, vertical_cell_width=width))
    resolution_deg = 360 / 16
    rng = np.random.default_rng(5)
    ref = panoramas(1, seed=4)[0]
    for shift in rng.integers(-COLS // 2, COLS // 2, size=8):
        query = np.roll(ref, -int(shift), axis=1)  # CCW turn of `shift` columns
        batch = desc.describe(np.stack([ref, query]))
        heading = desc.heading_rad(batch.orientation[1], batch.orientation[0])
        err = math.degrees(math.remainder(heading - 2 * math.pi * shift / COLS, 2 * math.pi))
        assert abs(err) <= resolution_deg / 2, (shift, err)


def test_without_prefilter_the_responses_scale_with_the_image() -> None:
    """No prefilter: the Gabor magnitudes are linear in the image, so a gain of 2 doubles
    every band and cell; with it (log and local contrast), the gain mostly drops out."""
    images = panoramas(2)
    plain = GistGabor(GistParams(prefilter=False, vertical_cells=8))
    one, two = plain.describe(images), plain.describe(2 * images)
    np.testing.assert_allclose(two.position, 2 * one.position, rtol=1e-4)
    np.testing.assert_allclose(two.orientation, 2 * one.orientation, rtol=1e-4)
    pre = GistGabor(GistParams(prefilter=True, vertical_cells=8))
    ratio = pre.describe(2 * images).position / pre.describe(images).position
    assert np.all(np.abs(ratio - 1) < 0.5)


def test_without_padding_the_rows_wrap() -> None:
    """``vertical_padding = 0``: the filtering is circular in both axes, so rolling the rows
    leaves the vertical cells (full-height means) unchanged; with padding it does not."""
    images = panoramas(2)
    rolled = np.roll(images, 5, axis=1)
    flat = GistGabor(GistParams(vertical_padding=0, vertical_cells=8))
    np.testing.assert_allclose(flat.describe(rolled).orientation,
                               flat.describe(images).orientation, rtol=1e-4, atol=1e-6)
    padded = GistGabor(GistParams(vertical_padding=8, vertical_cells=8))
    assert not np.allclose(padded.describe(rolled).orientation,
                           padded.describe(images).orientation, rtol=1e-3)


def test_params_validation() -> None:
    with pytest.raises(ConfigError, match="valid keys"):
        descriptor_params("gist", {"masks": 4})
    with pytest.raises(ConfigError, match="divide"):
        GistGabor(GistParams(vertical_cells=10)).describe(panoramas(1))
    with pytest.raises(ConfigError):
        GistParams(scales=0)
    assert descriptor_params("gist", {"scales": 1}).filters == 4
    assert GistGabor.name == "gist" and GistGabor.needs_fit is False
    assert GistGabor().state() == {}


def test_registry_builds_gist() -> None:
    desc = make_descriptor("gist", {"vertical_cells": 8})
    assert isinstance(desc, GistGabor) and desc.params.vertical_cells == 8
    with pytest.raises(ConfigError, match="valid keys"):
        make_descriptor("gist", {"cells": 8})


def test_out_of_range_pixels_stay_finite() -> None:
    """Resampling ringing can push pixels slightly below 0; the log must not give NaN."""
    images = panoramas(1) - 0.05
    batch = GistGabor().describe(images)
    assert np.all(np.isfinite(batch.position)) and np.all(np.isfinite(batch.orientation))
