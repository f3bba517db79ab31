"""Equirectangular 360-degree frames to the CONVENTIONS cylindrical panorama.

Input geometry (what consumer 360 cameras - Ricoh Theta, Insta360, GoPro MAX - write): an
equirectangular image of ``width`` x ``height`` pixels, longitude -180..180 degrees across the
width and latitude +90..-90 degrees down the height, pixel ``(u, v)`` (origin at the centre of
the top-left pixel) at

    longitude = -180 + (u + 0.5) * 360 / width,    latitude = 90 - (v + 0.5) * 180 / height.

The camera's forward direction is longitude 0, the centre of the image (between columns
``width/2 - 1`` and ``width/2``), and longitude grows to the right, which is clockwise seen from
above: towards the robot's right. (A camera mounted turned by some angle, or writing the other
sense, is handled by ``forward_lon_deg`` / ``lon_clockwise``.)

Output (CONVENTIONS section 2, ``projection=panoramic``): ``rows`` x ``cols``, column ``c``
centred on azimuth ``c * 360 / cols`` counter-clockwise from forward (column 0 forward, towards
the robot's left as ``c`` grows), row 0 at ``elevation_max_deg`` and the last row at
``elevation_min_deg``, rows evenly spaced in elevation. Hence longitude = -azimuth.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from appmap.image.camera import CameraModel
from recorders.errors import RecorderError

__all__ = ["EquirectConverter"]


class EquirectConverter:
    """Resamples equirectangular frames to panoramas; the ``cv2.remap`` maps are built once.

    Parameters
    ----------
    width, height : int
        Size of the equirectangular input frames (pixels), normally ``width = 2 * height``.
    rows, cols : int
        Size of the output panorama.
    elevation_min_deg, elevation_max_deg : float
        Elevation of the last and the first output row (degrees, -90..90).
    forward_lon_deg : float
        Longitude of the robot's forward axis in the input (0: the centre column).
    lon_clockwise : bool
        Longitude grows clockwise seen from above (to the robot's right), as in common
        360-camera output. False for images whose longitude grows counter-clockwise.
    antialias : bool
        Shrink the input with area averaging first when it is much finer than the output,
        so the panorama is not aliased (the geometry is unchanged).

    Notes
    -----
    Calling the converter on an (H, W) or (H, W, C) array of any dtype OpenCV remaps (uint8,
    uint16, float32) gives a (rows, cols) or (rows, cols, C) array of the same dtype.
    """

    def __init__(self, width: int, height: int, rows: int, cols: int,
                 elevation_min_deg: float, elevation_max_deg: float, *,
                 forward_lon_deg: float = 0.0, lon_clockwise: bool = True,
                 antialias: bool = True) -> None:
        if width < 8 or height < 4:
            raise RecorderError(f"equirectangular frame {width}x{height} is too small")
        self.width, self.height = int(width), int(height)
        self.camera = CameraModel.panoramic(rows, cols, elevation_min_deg, elevation_max_deg)
        self.rows, self.cols = int(rows), int(cols)
        span = elevation_max_deg - elevation_min_deg
        # intermediate (area-averaged) input size: about two input pixels per output pixel
        work_w, work_h = self.width, self.height
        if antialias:
            want_w = 2 * self.cols
            want_h = math.ceil(2 * (self.rows - 1) * 180.0 / span) if self.rows > 1 else 2
            work_w = min(self.width, max(8, want_w))
            work_h = min(self.height, max(4, want_h))
        self._work_size = (work_w, work_h)
        azimuth_deg = np.arange(self.cols, dtype=np.float64) * 360.0 / self.cols
        sense = -1.0 if lon_clockwise else 1.0
        lon = np.mod(sense * azimuth_deg + forward_lon_deg + 180.0, 360.0) - 180.0
        down = np.arange(self.rows, dtype=np.float64) / (self.rows - 1)
        lat = elevation_max_deg - down * span
        src_u = np.mod((lon + 180.0) / 360.0 * work_w - 0.5, work_w)
        src_v = np.clip((90.0 - lat) / 180.0 * work_h - 0.5, 0.0, work_h - 1.0)
        self._map_x = np.ascontiguousarray(
            np.broadcast_to(src_u[None, :], (self.rows, self.cols)), dtype=np.float32)
        self._map_y = np.ascontiguousarray(
            np.broadcast_to(src_v[:, None], (self.rows, self.cols)), dtype=np.float32)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Equirectangular (height, width[, C]) -> panorama (rows, cols[, C]), same dtype."""
        if image.shape[:2] != (self.height, self.width):
            raise RecorderError(f"equirectangular frame is {image.shape[1]}x{image.shape[0]}, "
                                f"the converter was built for {self.width}x{self.height}")
        if self._work_size != (self.width, self.height):
            image = cv2.resize(image, self._work_size, interpolation=cv2.INTER_AREA)
        # columns wrap around (longitude is periodic); rows are clamped in the maps
        return cv2.remap(image, self._map_x, self._map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_WRAP)
