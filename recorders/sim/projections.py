"""The rays of the simulated cameras: a panoramic (cylindrical) one and a catadioptric one
(an equiangular mirror seen from below), each pixel's sub-sample rays with their azimuth,
elevation and angular footprint, kept sorted by azimuth so that a box is tested only against
the rays inside the azimuth interval it covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appmap.errors import AppmapError

__all__ = ["Rays", "panorama_rays", "catadioptric_rays", "azimuth_slices", "box_azimuths"]


@dataclass(frozen=True)
class Rays:
    """Camera rays in the robot frame, sorted by azimuth in [0, 2 pi).

    azimuth : (n,) float64, radians.
    cos_az, sin_az, cos_el, sin_el, alpha : (n,) float32; alpha is the angular footprint (rad).
    pixel : (n,) int64 flat output pixel of each ray; ``samples`` rays per pixel at most.
    """

    azimuth: np.ndarray
    cos_az: np.ndarray
    sin_az: np.ndarray
    cos_el: np.ndarray
    sin_el: np.ndarray
    alpha: np.ndarray
    pixel: np.ndarray
    shape: tuple[int, int]
    samples: int


def _make_rays(azimuth, elevation, alpha, pixel, shape, samples) -> Rays:
    azimuth = np.mod(azimuth, 2 * np.pi)
    order = np.argsort(azimuth, kind="stable")
    el = elevation[order]
    az = azimuth[order].astype(np.float64)
    return Rays(az, np.cos(az).astype(np.float32), np.sin(az).astype(np.float32),
                 np.cos(el).astype(np.float32),
                 np.sin(el).astype(np.float32), alpha[order].astype(np.float32),
                 pixel[order].astype(np.int64), shape, samples)


def _offsets(ss: int) -> np.ndarray:
    return (np.arange(ss) + 0.5) / ss - 0.5


def panorama_rays(rows: int, cols: int, emin_deg: float, emax_deg: float, ss: int) -> Rays:
    if rows < 2 or cols < 1:
        raise AppmapError(f"panorama needs at least 2 rows and 1 column, got {rows}x{cols}")
    emin, emax = math.radians(emin_deg), math.radians(emax_deg)
    off = _offsets(ss)
    r = (np.arange(rows)[:, None] + off[None, :]).reshape(-1)  # rows*ss sub-rows
    c = (np.arange(cols)[:, None] + off[None, :]).reshape(-1)
    el = emax + (emin - emax) * r / (rows - 1)
    az = 2 * np.pi * c / cols
    pixel = (np.arange(rows).repeat(ss)[None, :] * cols
             + np.arange(cols).repeat(ss)[:, None])  # (cols*ss, rows*ss)
    el_grid = np.broadcast_to(el[None, :], pixel.shape)
    az_grid = np.broadcast_to(az[:, None], pixel.shape)
    d_el = abs(emax - emin) / (rows - 1) / ss
    alpha = np.sqrt(d_el * np.maximum(2 * np.pi / cols / ss * np.cos(el_grid), 1e-4 * d_el))
    return _make_rays(az_grid.reshape(-1), el_grid.reshape(-1), alpha.reshape(-1),
                      pixel.reshape(-1), (rows, cols), ss * ss)


def catadioptric_rays(width: int, height: int, cx: float, cy: float, r_in: float,
                       r_out: float, emin_deg: float, emax_deg: float, ss: int) -> Rays:
    if not 0 <= r_in < r_out:
        raise AppmapError(
            f"catadioptric radii must satisfy 0 <= inner < outer, got {r_in}, {r_out}")
    emin, emax = math.radians(emin_deg), math.radians(emax_deg)
    off = _offsets(ss)
    u = (np.arange(width)[:, None] + off[None, :]).reshape(-1)
    v = (np.arange(height)[:, None] + off[None, :]).reshape(-1)
    uu, vv = np.meshgrid(u, v)  # (height*ss, width*ss)
    pixel = (np.arange(height).repeat(ss)[:, None] * width + np.arange(width).repeat(ss)[None, :])
    dx, dy = uu - cx, -(vv - cy)
    rho = np.hypot(dx, dy)
    ring = (rho >= r_in) & (rho <= r_out)
    az = np.arctan2(dy[ring], dx[ring])
    el = emin + (emax - emin) * (rho[ring] - r_in) / (r_out - r_in)
    d_el = abs(emax - emin) / (r_out - r_in) / ss
    d_az = np.cos(el) / np.maximum(rho[ring], 0.5) / ss
    alpha = np.sqrt(d_el * np.maximum(d_az, 1e-4 * d_el))
    return _make_rays(az, el, alpha, pixel[ring], (height, width), ss * ss)


def azimuth_slices(rays: Rays, start: float, length: float) -> list[slice]:
    """Index ranges of the rays with robot-frame azimuth in ``[start, start + length]``."""
    n = len(rays.azimuth)
    if length >= 2 * np.pi:
        return [slice(0, n)]
    s = start % (2 * np.pi)
    e = s + length
    a = int(np.searchsorted(rays.azimuth, s, side="left"))
    if e <= 2 * np.pi:
        return [slice(a, int(np.searchsorted(rays.azimuth, e, side="right")))]
    b = int(np.searchsorted(rays.azimuth, e - 2 * np.pi, side="right"))
    return [slice(a, n), slice(0, b)]


def box_azimuths(lo, hi, x: float, y: float) -> tuple[float, float]:
    """World azimuth interval (start, length) of a box seen from (x, y)."""
    if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
        return 0.0, 4 * np.pi
    corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
    mid = math.atan2(0.5 * (lo[1] + hi[1]) - y, 0.5 * (lo[0] + hi[0]) - x)
    ang = np.arctan2(corners[:, 1] - y, corners[:, 0] - x) - mid
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    return mid + float(ang.min()) - 1e-4, float(ang.max() - ang.min()) + 2e-4
