"""Find the mirror in a catadioptric ("donut") frame, for the CONVENTIONS camera model.

The mirror shows as a bright disc on a dark surround, with a dark hole in the middle (the
camera's own reflection). :func:`find_mirror` finds

1. the outer circle: ``cv2.HoughCircles`` on a blurred grey image (radius between a fifth of
   the shorter side and the longer half-side), falling back to the largest bright blob of an
   Otsu threshold and ``cv2.minEnclosingCircle``; then refined by a robust least-squares circle
   fit to the points, along rays from its centre, where the brightness falls most steeply;
2. the inner radius: where the mean brightness over all azimuths, as a function of the radius
   from the centre, rises most steeply inside the mirror.

Pixel coordinates have their origin at the centre of the top-left pixel (CONVENTIONS section 2).
"""

from __future__ import annotations

import logging
import math

from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import MAX_FRAME_PIXELS
from appmap.image.codec import image_file_size
from recorders.errors import RecorderError

__all__ = ["find_mirror", "format_camera_toml", "read_frame"]

log = logging.getLogger(__name__)


def _grey_u8(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[:, :, :3]
        if img.dtype != np.uint8:
            img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    elif img.ndim != 2:
        raise RecorderError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def _hough(blurred: np.ndarray, r_min: int, r_max: int) -> tuple[float, float, float] | None:
    h, w = blurred.shape
    high = float(cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[0])
    high = max(30.0, min(200.0, high))
    for accumulator in (0.2, 0.1, 0.05):
        # HOUGH_GRADIENT with the accumulator threshold relative to the smallest circumference
        circles = cv2.HoughCircles(blurred, cv2.HOUGH_GRADIENT, dp=1.5,
                                   minDist=max(h, w), param1=high,
                                   param2=max(10.0, accumulator * 2 * math.pi * r_min / 1.5),
                                   minRadius=r_min, maxRadius=r_max)
        if circles is not None and len(circles[0]):
            x, y, r = (float(v) for v in circles[0][0][:3])
            return x, y, r
    return None


def _threshold(blurred: np.ndarray) -> tuple[float, float, float] | None:
    _, binary = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    biggest = max(contours, key=cv2.contourArea)
    (x, y), r = cv2.minEnclosingCircle(biggest)
    return float(x), float(y), float(r)


def _fit_circle(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) least-squares circle through points."""
    a = np.column_stack([xs, ys, np.ones_like(xs)])
    b = xs * xs + ys * ys
    (p, q, s), *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = p / 2.0, q / 2.0
    return float(cx), float(cy), float(math.sqrt(max(s + cx * cx + cy * cy, 0.0)))


def _edge_points(blurred: np.ndarray, cx: float, cy: float, r: float, rays: int = 360
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Along rays from (cx, cy): where the brightness falls most steeply near radius ``r``."""
    h, w = blurred.shape
    angles = np.arange(rays) * (2 * math.pi / rays)
    radii = np.arange(0.75 * r, 1.25 * r, 0.5)
    xs = cx + radii[None, :] * np.cos(angles)[:, None]
    ys = cy + radii[None, :] * np.sin(angles)[:, None]
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    samples = cv2.remap(blurred.astype(np.float32), xs.astype(np.float32),
                        ys.astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    slope = np.diff(samples, axis=1)
    valid = inside[:, 1:] & inside[:, :-1]
    slope[~valid] = 0.0
    k = np.argmin(slope, axis=1)
    strength = -slope[np.arange(rays), k]
    good = strength > 0.25 * np.percentile(strength, 90)
    edge_r = (radii[k] + radii[k + 1]) / 2.0
    return (cx + edge_r * np.cos(angles))[good], (cy + edge_r * np.sin(angles))[good]


def _refine_outer(blurred: np.ndarray, circle: tuple[float, float, float]
                  ) -> tuple[float, float, float]:
    """Robust circle fit to the outer edge found along rays; repeated from the new centre."""
    cx, cy, r = circle
    for _ in range(3):
        xs, ys = _edge_points(blurred, cx, cy, r)
        if len(xs) < 12:
            break
        keep = np.ones(len(xs), dtype=bool)
        for _ in range(3):
            fx, fy, fr = _fit_circle(xs[keep], ys[keep])
            resid = np.abs(np.hypot(xs - fx, ys - fy) - fr)
            scale = max(1.0, 2.5 * 1.4826 * float(np.median(resid[keep])))
            new_keep = resid < scale
            if new_keep.sum() < 12 or (new_keep == keep).all():
                break
            keep = new_keep
        moved = math.hypot(fx - cx, fy - cy) + abs(fr - r)
        cx, cy, r = fx, fy, fr
        if moved < 0.05:
            break
    return cx, cy, r


def _radial_profile(grey: np.ndarray, cx: float, cy: float, r_max: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Mean brightness in half-pixel rings around (cx, cy), up to ``r_max``."""
    h, w = grey.shape
    yy, xx = np.mgrid[0:h, 0:w]
    dist = np.hypot(xx - cx, yy - cy)
    bins = np.floor(dist * 2.0).astype(np.int64)
    n = int(r_max * 2.0) + 1
    inside = bins < n
    sums = np.bincount(bins[inside], weights=grey[inside].astype(np.float64), minlength=n)
    counts = np.bincount(bins[inside], minlength=n)
    radii = (np.arange(n) + 0.5) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        profile = sums / counts
    good = counts > 0
    if good.any():
        profile = np.interp(radii, radii[good], profile[good])
    return radii, profile, counts


def _contrast(grey: np.ndarray, cx: float, cy: float, r_outer: float) -> float | None:
    """Mean brightness just inside the outer circle minus just outside (None: no outside)."""
    radii, profile, counts = _radial_profile(grey, cx, cy, 1.3 * r_outer)
    inside = (radii > 0.6 * r_outer) & (radii < 0.95 * r_outer) & (counts > 0)
    outside = (radii > 1.05 * r_outer) & (counts > 0)
    if counts[outside].sum() < 0.05 * max(1, counts[inside].sum()):
        return None
    mean_in = np.average(profile[inside], weights=counts[inside])
    mean_out = np.average(profile[outside], weights=counts[outside])
    return float(mean_in - mean_out)


def _inner_radius(grey: np.ndarray, cx: float, cy: float, r_outer: float) -> float:
    radii, profile, _ = _radial_profile(grey, cx, cy, r_outer)
    smooth = cv2.GaussianBlur(profile.reshape(1, -1).astype(np.float64), (0, 0), 1.5).ravel()
    rise = np.gradient(smooth, radii)
    lo, hi = 2.0, 0.85 * r_outer
    window = (radii >= lo) & (radii <= hi)
    if not window.any():
        return 0.0
    idx = np.flatnonzero(window)
    k = int(idx[np.argmax(rise[idx])])
    if rise[k] <= 0:
        return 0.0
    # sub-bin peak by a parabola through the neighbours
    if 0 < k < len(rise) - 1:
        a, b, c = rise[k - 1], rise[k], rise[k + 1]
        denom = a - 2 * b + c
        offset = 0.5 * (a - c) / denom if denom != 0 else 0.0
        return float(radii[k] + np.clip(offset, -1, 1) * 0.5)
    return float(radii[k])


def read_frame(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) RGB uint8, for :func:`find_mirror`.

    Its size is read from the file header first: an image over ``MAX_FRAME_PIXELS`` is
    refused (:class:`RecorderError`) without being decoded.
    """
    width, height = image_file_size(path)
    if width * height > MAX_FRAME_PIXELS:
        raise RecorderError(f"image {path} is {width}x{height}, over the limit of "
                            f"{MAX_FRAME_PIXELS} pixels (an 8K frame fits); not decoded: give "
                            "a frame of the camera at its own resolution")
    frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if frame is None:
        raise RecorderError(f"cannot read image {path}")
    return np.ascontiguousarray(frame[:, :, ::-1])


def find_mirror(image: np.ndarray) -> dict[str, float | int]:
    """Locate the mirror ring of a catadioptric frame.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        A frame (RGB or grey, uint8 or uint16) in which the mirror is the bright disc.

    Returns
    -------
    dict
        ``width``, ``height`` (int, pixels), ``center_x``, ``center_y`` (pixels, origin at the
        centre of the top-left pixel), ``radius_inner``, ``radius_outer`` (pixels): the keys
        of CONVENTIONS section 2 except the elevation range, which the image cannot tell.

    Raises
    ------
    RecorderError
        When no mirror-like disc is found.
    """
    grey = _grey_u8(image)
    h, w = grey.shape
    if min(h, w) < 16:
        raise RecorderError(f"image {w}x{h} is too small to find a mirror in")
    short = min(h, w)
    sigma = max(1.0, short / 300.0)
    blurred = cv2.GaussianBlur(grey, (0, 0), sigma)
    r_min = max(8, int(0.2 * short))
    r_max = int(0.5 * max(h, w) * 1.05)
    # Hough and threshold on a copy about 240 px high: fast, and the fit below restores accuracy
    scale = min(1.0, 240.0 / short)
    small = cv2.resize(blurred, (max(16, round(w * scale)), max(16, round(h * scale))),
                       interpolation=cv2.INTER_AREA) if scale < 1.0 else blurred
    sx, sy = w / small.shape[1], h / small.shape[0]

    def full(c: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if c is None:
            return None  # pixel centres: x_full = (x_small + 0.5) * s - 0.5
        return (c[0] + 0.5) * sx - 0.5, (c[1] + 0.5) * sy - 0.5, c[2] * (sx + sy) / 2.0

    found = full(_hough(small, max(4, int(r_min * scale)), int(r_max * scale)))
    method = "hough"
    fallback = full(_threshold(small))
    if found is None or (fallback is not None and fallback[2] > 1.15 * found[2]):
        # Hough failed, or locked onto an inner circle while a bigger bright disc is there
        found, method = fallback, "threshold"
    if found is None or found[2] < r_min * 0.5:
        raise RecorderError("no mirror found: expected a bright disc (the mirror) on a darker "
                            "surround; give the camera model with flags or --camera instead")
    cx, cy, r_outer = _refine_outer(blurred, found)
    off_centre = math.hypot(cx - (w - 1) / 2, cy - (h - 1) / 2)
    if r_outer > 0.49 * math.hypot(w, h) and off_centre < 0.05 * short:
        raise RecorderError("no mirror found: no circular edge inside the image (a blank or "
                            "uniformly textured frame?); give the camera model with flags or "
                            "--camera instead")
    contrast = _contrast(grey, cx, cy, r_outer)
    if contrast is not None and contrast < 10.0:
        raise RecorderError(f"no mirror found: the best circle (centre {cx:.0f}, {cy:.0f}, "
                            f"radius {r_outer:.0f} px) is not brighter inside than outside "
                            f"({contrast:+.1f} grey levels); give the camera model with flags "
                            "or --camera instead")
    r_inner = _inner_radius(grey, cx, cy, r_outer)
    log.info("mirror (%s): centre (%.1f, %.1f), radii %.1f..%.1f px", method, cx, cy,
             r_inner, r_outer)
    return {"width": int(w), "height": int(h), "center_x": round(cx, 2),
            "center_y": round(cy, 2), "radius_inner": round(r_inner, 2),
            "radius_outer": round(r_outer, 2)}


def format_camera_toml(values: dict[str, float | int], elevation_min_deg: float,
                       elevation_max_deg: float) -> str:
    """The camera model as TOML (CONVENTIONS section 2 keys), for ``--camera FILE``.

    Parameters
    ----------
    values : dict
        What :func:`find_mirror` returned (``width``, ``height``, ``center_x``, ``center_y``,
        ``radius_inner``, ``radius_outer``).
    elevation_min_deg, elevation_max_deg : float
        Elevation seen at the inner and at the outer radius (degrees): a property of the
        mirror, not of the image.
    """
    needed = ("width", "height", "center_x", "center_y", "radius_inner", "radius_outer")
    missing = [k for k in needed if k not in values]
    if missing:
        raise RecorderError(f"camera values lack {missing}")
    lines = [
        "# appmap camera model (CONVENTIONS section 2), found by appmap record find-mirror",
        'projection = "catadioptric"',
        f"width = {int(values['width'])}",
        f"height = {int(values['height'])}",
    ]
    for key in needed[2:]:
        lines.append(f"{key} = {float(values[key])!r}")
    lines += [
        "# elevation seen at radius_inner and at radius_outer (degrees)",
        f"elevation_min_deg = {float(elevation_min_deg)!r}",
        f"elevation_max_deg = {float(elevation_max_deg)!r}",
        'mirror = "equiangular"',
    ]
    return "\n".join(lines) + "\n"
