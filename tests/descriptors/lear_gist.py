"""The test oracle's side of LEAR's Gist: ``compute_gist`` of ``lear_gist-1.2`` reimplemented.

Not library code: it reproduces LEAR's C program (``gist.c``) so that its output can be
compared with the files LEAR's program wrote (``tests/data/lear-gist``), and its Gabor bank
(``create_gabor``) with the library's :func:`appmap.descriptors.gist.gabor_bank`.

Per-channel ``log(1 + v)`` of 0..255 values, symmetric padding by 5, Gaussian whitening and
local contrast normalisation with ``fc = 4`` (the normaliser from the mean of the three
channels), ``create_gabor`` with ``len(orientations_per_scale)`` scales, filtering of the
unpadded image, ``|response| / (w h)``, ``down_N`` block means; output ordered channel,
filter, block column, block row.  Arithmetic is float32 like the C code, and its FFTW plan
``fftwf_plan_dft_2d(width, height, ...)`` on a row-major ``height x width`` buffer is mimicked
(it transforms the buffer reinterpreted as ``width x height``; the same as a 2-D DFT for the
square images it is normally given).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cv2
import numpy as np
import scipy.fft

_F32 = np.float32


def read_pnm(path: str | Path) -> np.ndarray:
    """Read a raw binary PPM (P6) or PGM (P5) with maxval 255, as ``compute_gist`` accepts.

    Returns
    -------
    (height, width, 3) or (height, width) uint8 ndarray
    """
    data = Path(path).read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] != b"\n":
                pos += 1
            continue
        end = pos
        while end < len(data) and not data[end : end + 1].isspace():
            end += 1
        if end == pos:
            raise ValueError(f"{path}: truncated PNM header")
        tokens.append(data[pos:end])
        pos = end
    magic, width, height, maxval = tokens[0], int(tokens[1]), int(tokens[2]), int(tokens[3])
    if magic not in (b"P5", b"P6") or maxval != 255:
        raise ValueError(f"{path}: not a raw PGM/PPM with maxval 255 (got {magic!r}, {maxval})")
    pos += 1  # the single whitespace after maxval
    channels = 3 if magic == b"P6" else 1
    size = width * height * channels
    pixels = np.frombuffer(data, dtype=np.uint8, count=size, offset=pos)
    if channels == 3:
        return pixels.reshape(height, width, channels)
    return pixels.reshape(height, width)


def _fftw_2d(array: np.ndarray, inverse: bool = False) -> np.ndarray:
    """LEAR's ``fftwf_plan_dft_2d(width, height, ...)`` on row-major ``(..., height, width)``.

    The plan's dimensions are swapped with respect to the buffer, so FFTW transforms the buffer
    read as ``(width, height)``; unnormalised in both directions, single precision.
    """
    height, width = array.shape[-2:]
    view = np.ascontiguousarray(array, dtype=np.complex64)
    view = view.reshape(array.shape[:-2] + (width, height))
    if inverse:
        out = scipy.fft.ifft2(view, axes=(-2, -1), norm="forward")
    else:
        out = scipy.fft.fft2(view, axes=(-2, -1))
    return out.reshape(array.shape)


def _lear_centred_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    fx = np.broadcast_to(np.arange(width, dtype=_F32) - _F32(width / 2.0), (height, width))
    fy = np.broadcast_to((np.arange(height, dtype=_F32) - _F32(height / 2.0))[:, None],
                         (height, width))
    return fx, fy


@functools.lru_cache(maxsize=8)
def lear_gabor_bank(orientations_per_scale: tuple[int, ...], width: int, height: int) -> np.ndarray:
    """LEAR's ``create_gabor`` (float32 like the C code).

    Parameters
    ----------
    orientations_per_scale : tuple of int
        One entry per scale.
    width, height : int
        Image size in pixels.

    Returns
    -------
    (sum(orientations_per_scale), height, width) float32 ndarray, read-only
    """
    fx, fy = _lear_centred_grid(width, height)
    radius = np.fft.fftshift(np.sqrt((fx * fx + fy * fy).astype(np.float64)).astype(_F32))
    angle = np.fft.fftshift(np.arctan2(fy.astype(np.float64), fx.astype(np.float64)).astype(_F32))
    filters = []
    for scale, count in enumerate(orientations_per_scale, start=1):
        p0 = _F32(0.35)
        p1 = _F32(0.3 / float(_F32(1.85)) ** (scale - 1))
        p2 = _F32(16 * count**2 / 32**2)
        for j in range(1, count + 1):
            p3 = _F32(math.pi / count * (j - 1))
            t = (angle + p3).astype(_F32)
            t64 = t.astype(np.float64)
            t = np.where(t64 < -math.pi, (t64 + 2.0 * math.pi).astype(_F32), t)
            t = np.where(t64 > math.pi, (t64 - 2.0 * math.pi).astype(_F32), t)
            a = radius / _F32(height) / p1 - _F32(1.0)
            b = radius / _F32(width) / p1 - _F32(1.0)
            radial = (_F32(-10.0) * p0 * a * b).astype(np.float64)
            angular = float(_F32(2.0) * p2) * math.pi * t.astype(np.float64) ** 2
            filters.append(np.exp(radial - angular).astype(_F32))
    bank = np.stack(filters)
    bank.flags.writeable = False
    return bank


def _lear_prefilt(channels: np.ndarray, fc: int = 4) -> np.ndarray:
    """LEAR's ``color_prefilt`` on ``(3, height, width)`` float32 values in 0..255."""
    logged = np.log(channels + _F32(1.0)).astype(_F32)
    pad = 5
    padded = np.pad(logged, ((0, 0), (pad, pad), (pad, pad)), mode="symmetric")
    height, width = padded.shape[1:]
    size = _F32(width * height)
    s1 = _F32(fc / math.sqrt(math.log(2.0)))
    fx, fy = _lear_centred_grid(width, height)
    gfc = np.exp(-((fx * fx + fy * fy) / (s1 * s1)).astype(np.float64)).astype(_F32)
    gfc = np.fft.fftshift(gfc)
    low = _fftw_2d(_fftw_2d(padded) * gfc, inverse=True)
    padded = (padded - low.real / size).astype(_F32)
    mean = (padded[0] + padded[1] + padded[2]) / _F32(3.0)
    local = _fftw_2d(_fftw_2d(mean * mean) * gfc, inverse=True)
    contrast = np.sqrt(np.abs(local) / size).astype(_F32)
    padded = (padded / (_F32(0.2) + contrast)).astype(_F32)
    return padded[:, pad:-pad, pad:-pad]


def _lear_down_n(images: np.ndarray, blocks: int) -> np.ndarray:
    """LEAR's ``down_N``: block means, returned as ``(..., block_column, block_row)``."""
    height, width = images.shape[-2:]
    ny = [i * height // blocks for i in range(blocks + 1)]
    nx = [i * width // blocks for i in range(blocks + 1)]
    out = np.empty(images.shape[:-2] + (blocks, blocks), dtype=_F32)
    for l in range(blocks):  # noqa: E741 - the C code's names
        for k in range(blocks):
            block = images[..., ny[l] : ny[l + 1], nx[k] : nx[k + 1]]
            out[..., k, l] = block.mean(axis=(-2, -1), dtype=_F32)
    return out


def _resize_crop(image: np.ndarray, size: int) -> np.ndarray:
    """Scale so the shorter side is ``size`` (bilinear) and crop the centre square."""
    height, width = image.shape[:2]
    scale = size / min(height, width)
    new_w, new_h = max(size, round(width * scale)), max(size, round(height * scale))
    resized = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    top, left = (new_h - size) // 2, (new_w - size) // 2
    return resized[top : top + size, left : left + size]


def lear_gist(
    image: np.ndarray,
    nblocks: int = 4,
    orientations_per_scale: tuple[int, ...] = (8, 8, 4),
    image_size: int | None = None,
) -> np.ndarray:
    """The Gist descriptor exactly as LEAR's ``compute_gist`` prints it (before rounding).

    Parameters
    ----------
    image : (height, width, 3) or (height, width) array
        RGB (or grey, replicated to three channels like a PGM) values in 0..255; at least 8x8.
    nblocks : int
        ``-nblocks``: the image is split into ``nblocks x nblocks`` cells.
    orientations_per_scale : tuple of int
        ``-orientationsPerScale``: one entry per Gabor scale.
    image_size : int, optional
        Resize (shorter side, bilinear) and centre-crop to a square first, as callers of the C
        code usually do; ``compute_gist`` itself uses the image as given (None).

    Returns
    -------
    (3 * nblocks**2 * sum(orientations_per_scale),) float32 ndarray
        Ordered channel (R, G, B), filter (scale, orientation), block column, block row.
    """
    array = np.asarray(image)
    if array.ndim == 2:
        array = np.repeat(array[:, :, None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(
            f"image must be (height, width, 3) or (height, width), got {np.shape(image)}")
    if image_size is not None:
        array = _resize_crop(array.astype(np.float32), int(image_size))
    height, width = array.shape[:2]
    if height < 8 or width < 8:
        raise ValueError(f"image must be at least 8x8, got {width}x{height}")
    if nblocks < 1 or not orientations_per_scale or min(orientations_per_scale) < 1:
        raise ValueError(
            f"need nblocks >= 1 and positive orientations, got {nblocks}, {orientations_per_scale}"
        )
    channels = np.moveaxis(array.astype(_F32), 2, 0)
    bank = lear_gabor_bank(tuple(int(o) for o in orientations_per_scale), width, height)
    whitened = _lear_prefilt(channels)
    spectrum = _fftw_2d(whitened)
    size = _F32(width * height)
    out = np.empty((3, bank.shape[0], nblocks, nblocks), dtype=_F32)
    for k, gabor in enumerate(bank):
        magnitude = (np.abs(_fftw_2d(spectrum * gabor, inverse=True)) / size).astype(_F32)
        out[:, k] = _lear_down_n(magnitude, nblocks)
    return out.reshape(-1)
