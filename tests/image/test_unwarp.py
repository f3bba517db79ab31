"""Unwarping and resampling to the working size, against the CONVENTIONS geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.image.camera import CameraModel
from appmap.errors import CameraModelError
from appmap.image.unwarp import Unwarper, WorkingSize
from tests.synthetic import smooth_panorama


def donut_from_panorama(pano: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Render a catadioptric frame by sampling a panorama (same elevation range) at each pixel's
    azimuth and elevation, as the CONVENTIONS formula says."""
    rows, cols = pano.shape
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    du, dv = u - camera.center_x, v - camera.center_y
    azimuth = np.mod(np.arctan2(-dv, du), 2 * math.pi)
    rho = np.hypot(du, dv)
    span = camera.elevation_max_deg - camera.elevation_min_deg
    elev = camera.elevation_min_deg + (rho - camera.radius_inner) / (
        camera.radius_outer - camera.radius_inner) * span
    row = (camera.elevation_max_deg - elev) / span * (rows - 1)
    col = azimuth / (2 * math.pi) * cols
    r0 = np.clip(np.round(row).astype(int), 0, rows - 1)
    c0 = np.round(col).astype(int) % cols
    out = pano[r0, c0]
    out[(rho < camera.radius_inner - 1) | (rho > camera.radius_outer + 1)] = 0
    return out


def test_panoramic_identity_at_working_size() -> None:
    pano = smooth_panorama()
    unwarp = Unwarper(CameraModel.panoramic(56, 256, -45, 25), WorkingSize(56, 256))
    out = unwarp(pano)
    np.testing.assert_allclose(out, pano / 255.0, atol=1e-5)


def test_panoramic_downsampling_keeps_column_zero_forward() -> None:
    big = np.kron(smooth_panorama(56, 256), np.ones((2, 4), dtype=np.uint8))  # 112 x 1024
    # shift so column 0 of the big image looks forward: block replication centres column c*4+1.5
    big = np.roll(big, -2, axis=1)
    out = Unwarper(CameraModel.panoramic(112, 1024, -45, 25))(big)
    ref = smooth_panorama() / 255.0
    assert np.corrcoef(out.ravel(), ref.ravel())[0, 1] > 0.98


def test_catadioptric_unwarp_matches_panorama() -> None:
    pano = smooth_panorama()
    cam = CameraModel.catadioptric(480, 480, 239.5, 239.5, 50, 230, -45, 25)
    donut = donut_from_panorama(pano, cam)
    out = Unwarper(cam)(donut)
    ref = pano / 255.0
    corr = np.corrcoef(out[2:-2].ravel(), ref[2:-2].ravel())[0, 1]
    assert corr > 0.97
    # azimuth convention: a wrong sign or quarter turn would decorrelate it
    assert np.corrcoef(np.fliplr(out)[2:-2].ravel(), ref[2:-2].ravel())[0, 1] < 0.8


def test_frame_size_mismatch_is_reported() -> None:
    unwarp = Unwarper(CameraModel.panoramic(56, 256, -45, 25))
    with pytest.raises(CameraModelError, match="camera model says 256x56"):
        unwarp(np.zeros((50, 256), dtype=np.uint8))


def test_camera_model_round_trip_and_errors(tmp_path) -> None:
    cam = CameraModel.catadioptric(400, 400, 199.5, 199.5, 48, 192, -40, 20)
    assert CameraModel.from_mapping(cam.to_metadata()) == cam
    with pytest.raises(CameraModelError, match="needs keys"):
        CameraModel.from_mapping({"projection": "catadioptric", "width": "10"})
    with pytest.raises(CameraModelError, match="unknown key"):
        CameraModel.from_mapping({**cam.to_metadata(), "focal": "3"})
    path = tmp_path / "cam.toml"
    path.write_text('projection = "panoramic"\nrows = 56\ncols = 256\n'
                    'elevation_min_deg = -45\nelevation_max_deg = 25\n')
    from appmap.image.camera import load_camera_file
    assert load_camera_file(path) == CameraModel.panoramic(56, 256, -45, 25)
