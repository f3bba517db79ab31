"""Textures for the simulator: float32 RGB arrays ``(h, w, 3)`` in [0, 1].

Two kinds:

- photographs that scikit-image ships inside its package (``skimage/data``, no network);
  grey ones are tinted to RGB;
- procedural textures (noise, wood grain, tiles, checker, book spines, stripes), deterministic
  given a seed and periodic so that they tile without seams (except ``wood`` along its grain
  and ``books``, which tile at their edges as whole units).

Every function returns a read-only array; callers copy before changing one.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np

from appmap.errors import AppmapError
from appmap.records import readonly

__all__ = [
    "PHOTO_NAMES",
    "photo",
    "tint",
    "noise",
    "wood",
    "tiles",
    "checker",
    "books",
    "stripes",
    "plain",
]

#: Photographs available offline from scikit-image's package data.
PHOTO_NAMES = (
    "astronaut",
    "coffee",
    "chelsea",
    "rocket",
    "hubble_deep_field",
    "immunohistochemistry",
    "retina",
    "colorwheel",
    "logo",
    "brick",
    "grass",
    "gravel",
    "camera",
    "moon",
    "text",
    "page",
    "coins",
    "clock",
    "cell",
)

Colour = tuple[float, float, float]


def _as_float_rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype == bool:
        image = image.astype(np.float32)
    elif image.dtype == np.uint8:
        image = image.astype(np.float32) / 255.0
    else:
        image = image.astype(np.float32)
        image = (image - image.min()) / max(float(image.max() - image.min()), 1e-6)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.shape[2] == 4:
        alpha = image[:, :, 3:4]
        image = image[:, :, :3] * alpha + (1.0 - alpha)  # composite over white
    return np.ascontiguousarray(image[:, :, :3], dtype=np.float32)


@cache
def photo(name: str, max_side: int = 512) -> np.ndarray:
    """A photograph from scikit-image's package data.

    Parameters
    ----------
    name : str
        One of ``PHOTO_NAMES``.
    max_side : int
        The image is shrunk (area averaging) so that its longer side is at most this.

    Returns
    -------
    (h, w, 3) float32
        RGB in [0, 1]; grey images have three equal channels.
    """
    if name not in PHOTO_NAMES:
        raise AppmapError(f"unknown photo {name!r}; valid photos: {', '.join(PHOTO_NAMES)}")
    import skimage.data

    image = _as_float_rgb(getattr(skimage.data, name)())
    scale = max_side / max(image.shape[:2])
    if scale < 1.0:
        size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return readonly(image)


def tint(grey: np.ndarray, dark: Colour, light: Colour) -> np.ndarray:
    """Map a grey texture (any of its channels' mean) onto a ramp from ``dark`` to ``light``.

    Parameters
    ----------
    grey : (h, w) or (h, w, 3) float
        Values in [0, 1].
    dark, light : RGB triples in [0, 1]

    Returns
    -------
    (h, w, 3) float32
    """
    g = np.asarray(grey, dtype=np.float32)
    if g.ndim == 3:
        g = g.mean(axis=2)
    lo = np.asarray(dark, dtype=np.float32)
    hi = np.asarray(light, dtype=np.float32)
    return readonly(np.clip(lo + g[:, :, None] * (hi - lo), 0.0, 1.0).astype(np.float32))


def _periodic_noise(shape: tuple[int, int], seed: int, scale_px: float) -> np.ndarray:
    """Gaussian-filtered white noise, periodic in both axes, zero mean, unit std."""
    rng = np.random.default_rng(seed)
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    sigma = scale_px / 2.0
    gain = np.exp(-2.0 * (np.pi * sigma) ** 2 * (fx**2 + fy**2))
    field_ = np.fft.irfft2(np.fft.rfft2(white) * gain, s=shape)
    field_ -= field_.mean()
    return field_ / max(float(field_.std()), 1e-12)


def _fractal(shape: tuple[int, int], seed: int, scale_px: float, octaves: int) -> np.ndarray:
    total = np.zeros(shape)
    weight = 1.0
    for octave in range(octaves):
        total += weight * _periodic_noise(shape, seed * 101 + octave, scale_px / 2**octave)
        weight *= 0.5
    return total / max(float(total.std()), 1e-12)


def noise(
    shape: tuple[int, int],
    seed: int,
    colour: Colour = (0.7, 0.7, 0.7),
    contrast: float = 0.1,
    scale_px: float = 16.0,
    octaves: int = 3,
) -> np.ndarray:
    """Fractal noise around a base colour (plaster, carpet, concrete).

    Parameters
    ----------
    shape : (h, w)
    seed : int
    colour : RGB in [0, 1]
        Mean colour.
    contrast : float
        Standard deviation of the brightness factor.
    scale_px : float
        Size of the coarsest blobs, pixels.
    octaves : int

    Returns
    -------
    (h, w, 3) float32, periodic
    """
    f = 1.0 + contrast * _fractal(shape, seed, scale_px, octaves)
    rgb = np.asarray(colour, dtype=np.float32)[None, None, :] * f[:, :, None]
    return readonly(np.clip(rgb, 0.0, 1.0).astype(np.float32))


def wood(
    shape: tuple[int, int],
    seed: int,
    light: Colour = (0.72, 0.52, 0.32),
    dark: Colour = (0.45, 0.28, 0.14),
    rings: int = 12,
    planks: int = 1,
) -> np.ndarray:
    """Wood grain running along the width (x), optionally in planks of equal height.

    Parameters
    ----------
    shape : (h, w)
    seed : int
    light, dark : RGB in [0, 1]
    rings : int
        Number of growth rings across the height of one plank.
    planks : int
        Number of planks stacked along the height, each with its own phase and shade.

    Returns
    -------
    (h, w, 3) float32, periodic
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    y = np.arange(h)[:, None] / h
    x = np.arange(w)[None, :] / w
    warp = 0.15 * _periodic_noise(shape, seed, max(h, w) / 3.0) / rings
    fine = _periodic_noise(shape, seed + 7, 2.0)
    plank = np.floor(y * planks)
    phase = rng.uniform(0, 1, planks)[plank.astype(int)]
    shade = rng.uniform(0.85, 1.1, planks)[plank.astype(int)]
    ring = 0.5 + 0.5 * np.sin(2 * np.pi * (rings * planks * (y + warp) + phase + 0.3 * x))
    ring = ring**3
    t = np.clip(0.75 * ring + 0.08 * fine, 0, 1)
    lo = np.asarray(dark, dtype=np.float32)
    hi = np.asarray(light, dtype=np.float32)
    rgb = (hi + t[:, :, None] * (lo - hi)) * shade[:, :, None]
    if planks > 1:
        seam = (np.abs(y * planks - np.round(y * planks)) * h / planks) < 1.0
        rgb[np.broadcast_to(seam, (h, w))] *= 0.55
    return readonly(np.clip(rgb, 0, 1).astype(np.float32))


def tiles(
    shape: tuple[int, int],
    seed: int,
    n_tiles: tuple[int, int] = (4, 4),
    colour: Colour = (0.75, 0.75, 0.72),
    grout: Colour = (0.35, 0.35, 0.33),
    grout_px: int = 2,
    jitter: float = 0.08,
) -> np.ndarray:
    """Square tiles with grout lines and a per-tile brightness jitter.

    Parameters
    ----------
    shape : (h, w)
    seed : int
    n_tiles : (rows, cols)
        Tiles in one texture repeat.
    colour, grout : RGB in [0, 1]
    grout_px : int
        Grout line width, pixels.
    jitter : float
        Standard deviation of each tile's brightness factor.

    Returns
    -------
    (h, w, 3) float32, periodic
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    ty = (np.arange(h) * n_tiles[0]) // h
    tx = (np.arange(w) * n_tiles[1]) // w
    gain = 1.0 + jitter * rng.standard_normal(n_tiles)
    tile_gain = gain[ty[:, None], tx[None, :]]
    speckle = 1.0 + 0.04 * _periodic_noise(shape, seed + 3, 3.0)
    rgb = np.asarray(colour, dtype=np.float32) * (tile_gain * speckle)[:, :, None]
    ly = (np.arange(h) * n_tiles[0]) % h
    lx = (np.arange(w) * n_tiles[1]) % w
    edge_y = ly < grout_px * n_tiles[0]
    edge_x = lx < grout_px * n_tiles[1]
    rgb[edge_y[:, None] | edge_x[None, :]] = grout
    return readonly(np.clip(rgb, 0, 1).astype(np.float32))


def checker(
    shape: tuple[int, int],
    squares: tuple[int, int] = (2, 2),
    c0: Colour = (0.9, 0.9, 0.88),
    c1: Colour = (0.15, 0.15, 0.17),
) -> np.ndarray:
    """A checkerboard with ``squares`` (rows, cols) squares per repeat (even counts tile).

    Returns
    -------
    (h, w, 3) float32
    """
    h, w = shape
    sy = (np.arange(h) * squares[0]) // h
    sx = (np.arange(w) * squares[1]) // w
    odd = (sy[:, None] + sx[None, :]) % 2 == 1
    rgb = np.where(odd[:, :, None], np.float32(c1), np.float32(c0)).astype(np.float32)
    return readonly(rgb)


def books(shape: tuple[int, int], seed: int, shelves: int = 4) -> np.ndarray:
    """The front of a bookshelf: rows of book spines of random width, height and colour.

    Parameters
    ----------
    shape : (h, w)
        Row 0 is the top shelf.
    seed : int
    shelves : int

    Returns
    -------
    (h, w, 3) float32
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    board = np.float32((0.45, 0.32, 0.2))
    rgb = np.empty((h, w, 3), dtype=np.float32)
    rgb[:] = board * 0.5
    shelf_h = h / shelves
    for s in range(shelves):
        top = int(round(s * shelf_h))
        bottom = int(round((s + 1) * shelf_h))
        rgb[bottom - max(1, h // 60) : bottom] = board
        x = 0
        while x < w:
            width = int(rng.integers(max(2, w // 60), max(3, w // 18)))
            if rng.random() < 0.1:  # a gap on the shelf
                x += width
                continue
            height = int((bottom - top) * rng.uniform(0.55, 0.9))
            colour = rng.uniform(0.1, 0.85, 3).astype(np.float32)
            spine = rgb[bottom - max(1, h // 60) - height : bottom - max(1, h // 60), x : x + width]
            spine[:] = colour
            spine[:, :1] *= 0.6
            x += width
    return readonly(rgb)


def stripes(
    shape: tuple[int, int],
    n: int,
    c0: Colour,
    c1: Colour,
    vertical: bool = True,
) -> np.ndarray:
    """Equal stripes alternating between ``c0`` and ``c1`` (radiators, blinds, fabric).

    Returns
    -------
    (h, w, 3) float32, periodic for even ``n``
    """
    h, w = shape
    coord = (np.arange(w) * n) // w if vertical else (np.arange(h) * n) // h
    odd = coord % 2 == 1
    mask = np.broadcast_to(odd[None, :] if vertical else odd[:, None], (h, w))
    rgb = np.where(mask[:, :, None], np.float32(c1), np.float32(c0)).astype(np.float32)
    return readonly(rgb)


def plain(colour: Colour) -> np.ndarray:
    """A single colour as a (2, 2, 3) texture."""
    return readonly(np.broadcast_to(np.float32(colour), (2, 2, 3)).copy())
