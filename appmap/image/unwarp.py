"""From a camera frame to a grey panorama of the working size.

Catadioptric frames are unwarped through the mirror model; panoramic frames are resampled.
Either way the result is a panorama in the CONVENTIONS orientation covering the camera's
elevation range at the working size (by default 56 x 256), so that maps and queries from
different cameras compare.

Sampling: each working pixel is the mean of ``f x f`` sub-samples taken at exact positions
(``f`` chosen from the source resolution), so downsampling is anti-aliased and column ``c``
of the result is centred exactly on azimuth ``c * 360 / cols``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from appmap.image.camera import CameraModel, Projection
from appmap.errors import CameraModelError

__all__ = ["WorkingSize", "Unwarper", "to_grey"]


@dataclass(frozen=True, slots=True)
class WorkingSize:
    rows: int = 56
    cols: int = 256

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 8:
            raise CameraModelError(f"working size {self.rows}x{self.cols} too small")


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) RGB uint8/uint16/float -> (H, W) float32 in [0, 1]."""
    if image.dtype == np.uint8:
        scale = 1.0 / 255.0
    elif image.dtype == np.uint16:
        scale = 1.0 / 65535.0
    else:
        scale = 1.0
    img = image.astype(np.float32, copy=False)
    if img.ndim == 3:
        img = img[:, :, 0] if img.shape[2] == 1 else cv2.cvtColor(img[:, :, :3], cv2.COLOR_RGB2GRAY)
    return img * np.float32(scale) if scale != 1.0 else img


def _offsets(factor: int) -> np.ndarray:
    """Sub-sample offsets in working-pixel units, centred on the pixel."""
    return (np.arange(factor) - (factor - 1) / 2.0) / factor


class Unwarper:
    """Maps frames of one camera to working-size panoramas; the sampling maps are built once.

    Parameters
    ----------
    camera : CameraModel
    size : WorkingSize
    """

    def __init__(self, camera: CameraModel, size: WorkingSize = WorkingSize()) -> None:
        self.camera = camera
        self.size = size
        rows, cols = size.rows, size.cols
        if camera.projection is Projection.PANORAMIC:
            src_rows, src_cols = camera.rows, camera.cols
            factor = max(1, min(4, math.ceil(max(src_cols / cols, src_rows / rows))))
        else:
            circumference = 2.0 * math.pi * camera.radius_outer
            ring = camera.radius_outer - camera.radius_inner
            factor = max(1, min(4, math.ceil(max(circumference / cols, ring / rows))))
        self.factor = factor
        # working coordinates of every sub-sample: row r + dr, column c + dc
        sub = _offsets(factor)
        r = (np.arange(rows)[:, None] + sub[None, :]).reshape(-1)          # rows * f
        c = (np.arange(cols)[:, None] + sub[None, :]).reshape(-1)          # cols * f
        elev_span = camera.elevation_max_deg - camera.elevation_min_deg
        azimuth = 2.0 * math.pi * c / cols                                 # radians, CCW
        # fraction of the way from the highest (0) to the lowest (1) elevation
        down = np.clip(r / (rows - 1), 0.0, 1.0)
        if camera.projection is Projection.PANORAMIC:
            src_y = down * (camera.rows - 1)
            src_x = np.mod(c * camera.cols / cols, camera.cols)
            map_x = np.broadcast_to(src_x[None, :], (r.size, c.size))
            map_y = np.broadcast_to(src_y[:, None], (r.size, c.size))
            self._border = cv2.BORDER_WRAP
        else:
            elevation = camera.elevation_max_deg - down * elev_span
            rho = camera.radius_inner + (elevation - camera.elevation_min_deg) / elev_span * (
                camera.radius_outer - camera.radius_inner)
            map_x = camera.center_x + rho[:, None] * np.cos(azimuth)[None, :]
            map_y = camera.center_y - rho[:, None] * np.sin(azimuth)[None, :]
            self._border = cv2.BORDER_REPLICATE
        self._map_x = np.ascontiguousarray(map_x, dtype=np.float32)
        self._map_y = np.ascontiguousarray(map_y, dtype=np.float32)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Frame (H, W[, 3]) -> panorama (rows, cols) float32 in [0, 1]."""
        expected = self.camera.image_shape
        if image.shape[:2] != expected:
            raise CameraModelError(
                f"frame is {image.shape[1]}x{image.shape[0]} but the camera model says "
                f"{expected[1]}x{expected[0]}"
            )
        grey = to_grey(image)
        sampled = cv2.remap(grey, self._map_x, self._map_y, cv2.INTER_LINEAR,
                            borderMode=self._border)
        f = self.factor
        if f == 1:
            return sampled
        rows, cols = self.size.rows, self.size.cols
        return sampled.reshape(rows, f, cols, f).mean(axis=(1, 3), dtype=np.float32)
