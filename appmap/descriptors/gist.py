"""Gist-Gabor descriptors: the panorama variant of seed 001 and a LEAR-compatible Gist.

Panorama variant (``GistGabor``, name ``"gist"``)
    A bank of ``scales x orientations`` Gabor filters built once per panorama shape in the
    frequency domain (the transfer functions of Oliva & Torralba's ``createGabor``, in cycles per
    pixel).  Each panorama is optionally prefiltered (log and local contrast normalisation, as in
    LEAR's ``prefilt``), filtered in the frequency domain and the magnitude of each response is
    averaged over cells:

    * *horizontal cells*: full-width bands of rows.  A rotation of the robot rolls the columns,
      which leaves every band mean unchanged: the ``position`` vector is rotation invariant.
    * *vertical cells*: full-height windows of ``vertical_cell_width`` columns starting every
      ``D = cols / vertical_cells`` columns (circularly).  A rotation by a multiple of ``D``
      columns rolls these cells; heading is found by circular shift matching (eq. 18, resolution
      ``D * 360 / cols`` degrees) refined by parabolic interpolation of the matching cost.

    The azimuth is periodic, so filtering is circular along the columns and needs no padding
    there; the rows are mirror-padded by ``vertical_padding`` so that the top and bottom of the
    panorama do not wrap onto each other.

LEAR-compatible Gist (``lear_gist``)
    Reproduces the ``compute_gist`` C program of LEAR's ``lear_gist-1.2`` (``gist.c``): per-channel
    ``log(1 + v)`` of 0..255 values, symmetric padding by 5, Gaussian whitening and local
    contrast normalisation with ``fc = 4`` (the normaliser from the mean of the three channels),
    ``create_gabor`` with ``len(orientations_per_scale)`` scales, filtering of the unpadded image,
    ``|response| / (w h)``, ``down_N`` block means; output ordered channel, filter, block column,
    block row.  Arithmetic is float32 like the C code, and its FFTW plan
    ``fftwf_plan_dft_2d(width, height, ...)`` on a row-major ``height x width`` buffer is mimicked
    (it transforms the buffer reinterpreted as ``width x height``; the same as a 2-D DFT for the
    square images it is normally given).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import scipy.fft

from appmap.descriptors.base import DescriptorBatch
from appmap.descriptors.fourier import check_panoramas, params_from_dict, wrap_angle_rad
from appmap.errors import ConfigError

__all__ = [
    "GistParams",
    "GistGabor",
    "gabor_bank",
    "lear_gist",
    "lear_gabor_bank",
    "read_pnm",
]

_F32 = np.float32


# --------------------------------------------------------------------------------------------
# Panorama variant
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GistParams:
    """Parameters of the panorama Gist-Gabor descriptor.

    scales : int
        Gabor scales; scale ``i`` (from 1) is centred on ``frequency / 1.85**(i-1)`` cycles
        per pixel.
    orientations : int
        Orientations per scale, spread evenly over [0, 180) degrees.
    horizontal_cells : int
        Full-width bands of rows for the position vector; ``<= rows``.
    vertical_cells : int
        Full-height windows for the heading; must divide ``cols``.  Spacing ``D = cols / this``.
    vertical_cell_width : int or None
        Width of each vertical window in columns; None means ``2 D`` (neighbouring windows
        overlap by half, which makes the matching cost smoother between whole-cell shifts and
        the parabolic refinement better: mean error ~1 degree against ~3 with width ``D`` on
        random integer rolls of 56x256 test panoramas).
    frequency : float
        Centre of the finest scale, cycles per pixel. LEAR's bank starts at 0.3, which on a
        56 x 256 working panorama is close to the pixel grid: there the same place seen through
        two cameras (a panoramic one and an unwarped catadioptric one) differs most, and
        cross-camera recall@1 on the sample logs is 0.13. Starting at 0.08 gives 0.98
        (measured with the robust homomorphic filter, without prefilter).
    prefilter : bool
        Log and local contrast normalisation before the Gabor bank (LEAR's ``prefilt``). Off by
        default: the pipeline's homomorphic filter already normalises the illumination, and
        the local contrast normalisation amplifies fine texture (cross-camera recall 0.77
        instead of 0.98 with ``frequency = 0.08``).
    prefilter_sigma : float
        Gaussian scale (pixels) of the local mean and contrast of the prefilter.
    vertical_padding : int
        Rows of mirror padding above and below for all frequency-domain filtering.
    """

    scales: int = 2
    orientations: int = 4
    horizontal_cells: int = 4
    vertical_cells: int = 16
    vertical_cell_width: int | None = None
    frequency: float = 0.08
    prefilter: bool = False
    prefilter_sigma: float = 4.0
    vertical_padding: int = 8

    def __post_init__(self) -> None:
        for name in ("scales", "orientations", "horizontal_cells", "vertical_cells"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"gist {name} must be a positive int, got {value!r}")
        width = self.vertical_cell_width
        if width is not None and (not isinstance(width, int) or width < 1):
            raise ConfigError(f"gist vertical_cell_width must be a positive int, got {width!r}")
        if not isinstance(self.vertical_padding, int) or self.vertical_padding < 0:
            raise ConfigError(
                f"gist vertical_padding must be an int >= 0, got {self.vertical_padding!r}"
            )
        if not 0.0 < float(self.frequency) <= 0.5:
            raise ConfigError(f"gist frequency must be in (0, 0.5] cycles/pixel, got "
                              f"{self.frequency!r}")
        if not (float(self.prefilter_sigma) > 0.0):
            raise ConfigError(f"gist prefilter_sigma must be > 0, got {self.prefilter_sigma!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> GistParams:
        """Build from a config mapping; unknown keys raise ``ConfigError``."""
        return params_from_dict(cls, values)

    @property
    def filters(self) -> int:
        """Number of Gabor filters, ``scales * orientations``."""
        return self.scales * self.orientations


def gabor_bank(scales: int, orientations: int, shape: tuple[int, int],
               frequency: float = 0.3) -> np.ndarray:
    """Gabor transfer functions on a DFT grid, in cycles per pixel.

    ``G(f, t) = exp(-10 a (|f| / f_i - 1)**2 - 2 pi c t**2)`` with ``a = 0.35``,
    ``f_i = frequency / 1.85**(i-1)``, ``c = 16 o**2 / 32**2`` and ``t`` the angle of ``f`` plus
    ``pi j / o`` wrapped to [-pi, pi] (Oliva & Torralba's ``createGabor`` without its
    square-image assumption).

    Parameters
    ----------
    scales, orientations : int
    shape : (height, width)
        DFT grid (unshifted, ``np.fft.fftfreq`` order).

    Returns
    -------
    (scales * orientations, height, width) float32 ndarray
    """
    height, width = shape
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    radius = np.hypot(fx, fy)
    angle = np.arctan2(fy, fx)
    bank = np.empty((scales * orientations, height, width), dtype=np.float32)
    c = 16.0 * orientations**2 / 32.0**2
    for i in range(scales):
        centre = frequency / 1.85**i
        for j in range(orientations):
            t = np.angle(np.exp(1j * (angle + math.pi * j / orientations)))
            bank[i * orientations + j] = np.exp(
                -10.0 * 0.35 * (radius / centre - 1.0) ** 2 - 2.0 * math.pi * c * t**2
            )
    return bank


class GistGabor:
    """Gist-Gabor descriptor of panoramas (name ``"gist"``).

    ``describe`` gives ``position`` (n, filters * horizontal_cells) float32, ordered filter-major
    (scale, then orientation), and ``orientation`` (n, filters, vertical_cells) float32.
    The Gabor bank is built on the first panorama shape seen and rebuilt if it changes.
    """

    name: ClassVar[str] = "gist"
    needs_fit: ClassVar[bool] = False

    #: Panoramas filtered together; small enough for the (chunk, filters, rows, cols) complex
    #: work array to stay in cache.
    _CHUNK = 4

    def __init__(self, params: GistParams | None = None) -> None:
        self.params = params or GistParams()
        self._shape: tuple[int, int] | None = None
        self._bank: np.ndarray | None = None
        self._blur: np.ndarray | None = None

    # The expensive setup, once per shape.
    def _prepare(self, rows: int, cols: int) -> None:
        if self._shape == (rows, cols):
            return
        p = self.params
        if cols % p.vertical_cells:
            raise ConfigError(
                f"gist vertical_cells {p.vertical_cells} must divide the panorama width {cols}"
            )
        if p.horizontal_cells > rows:
            raise ConfigError(
                f"gist horizontal_cells {p.horizontal_cells} exceed the panorama height {rows}"
            )
        if p.vertical_padding > rows:
            raise ConfigError(
                f"gist vertical_padding {p.vertical_padding} exceeds the panorama height {rows}"
            )
        height = rows + 2 * p.vertical_padding
        self._bank = gabor_bank(p.scales, p.orientations, (height, cols), p.frequency)
        fy = np.fft.fftfreq(height)[:, None]
        fx = np.fft.rfftfreq(cols)[None, :]
        sigma = float(p.prefilter_sigma)
        self._blur = np.exp(-2.0 * math.pi**2 * sigma**2 * (fx**2 + fy**2)).astype(np.float32)
        self._shape = (rows, cols)

    @property
    def spacing(self) -> int:
        """Column spacing ``D`` of the vertical cells (valid after the first ``describe``)."""
        if self._shape is None:
            raise RuntimeError("spacing is known once a panorama shape has been seen")
        return self._shape[1] // self.params.vertical_cells

    def _pad(self, images: np.ndarray) -> np.ndarray:
        pad = self.params.vertical_padding
        if pad == 0:
            return images
        return np.pad(images, ((0, 0), (pad, pad), (0, 0)), mode="symmetric")

    def _prefilter(self, padded: np.ndarray) -> np.ndarray:
        """Log, subtract the local mean, divide by the local contrast (on the padded grid)."""
        axes = (1, 2)
        # LEAR's log(1 + v) on 0..255 values; negative pixels (ringing) would give NaN.
        log_image = np.log1p(np.maximum(padded, 0.0) * _F32(255.0))
        shape = padded.shape[1:]
        spectrum = scipy.fft.rfft2(log_image, axes=axes) * self._blur
        centred = log_image - scipy.fft.irfft2(spectrum, s=shape, axes=axes)
        spectrum = scipy.fft.rfft2(centred * centred, axes=axes) * self._blur
        power = scipy.fft.irfft2(spectrum, s=shape, axes=axes)
        return (centred / (_F32(0.2) + np.sqrt(np.abs(power)))).astype(np.float32)

    def _chunks(self, images: np.ndarray):
        """Yield ``(start, magnitudes)`` with magnitudes (chunk, filters, rows, cols) float32."""
        n, rows, cols = images.shape
        self._prepare(rows, cols)
        pad = self.params.vertical_padding
        chunk = self._CHUNK
        work = np.empty((min(chunk, n),) + self._bank.shape, dtype=np.complex64)
        magnitude = np.empty((min(chunk, n), self.params.filters, rows, cols), dtype=np.float32)
        for start in range(0, n, chunk):
            padded = self._pad(images[start : start + chunk])
            if self.params.prefilter:
                padded = self._prefilter(padded)
            spectrum = scipy.fft.fft2(padded, axes=(1, 2))
            count = spectrum.shape[0]
            np.multiply(spectrum[:, None], self._bank[None], out=work[:count])
            filtered = scipy.fft.ifft2(work[:count], axes=(2, 3), overwrite_x=True)
            np.abs(filtered[:, :, pad : pad + rows], out=magnitude[:count])
            yield start, magnitude[:count]

    def responses(self, panoramas: np.ndarray) -> np.ndarray:
        """Magnitudes of the Gabor responses.

        Parameters
        ----------
        panoramas : (n, rows, cols) float32

        Returns
        -------
        (n, filters, rows, cols) float32 ndarray
        """
        images = check_panoramas(panoramas)
        n, rows, cols = images.shape
        out = np.empty((n, self.params.filters, rows, cols), dtype=np.float32)
        for start, magnitude in self._chunks(images):
            out[start : start + magnitude.shape[0]] = magnitude
        return out

    def describe(self, panoramas: np.ndarray) -> DescriptorBatch:
        """Describe panoramas.

        Parameters
        ----------
        panoramas : (n, rows, cols) float32
            Grey panoramas (intensities, or the homomorphic filter's standardised log
            image), CONVENTIONS orientation.

        Returns
        -------
        DescriptorBatch
            ``position`` (n, filters * horizontal_cells) float32 (band means),
            ``orientation`` (n, filters, vertical_cells) float32 (window means).
        """
        images = check_panoramas(panoramas)
        n, rows, cols = images.shape
        p = self.params
        filters = p.filters
        row_means = np.empty((n, filters, rows), dtype=np.float64)
        column_means = np.empty((n, filters, cols), dtype=np.float64)
        for start, magnitude in self._chunks(images):
            stop = start + magnitude.shape[0]
            row_means[start:stop] = magnitude.mean(axis=3)
            column_means[start:stop] = magnitude.mean(axis=2)
        edges = [i * rows // p.horizontal_cells for i in range(p.horizontal_cells + 1)]
        bands = np.stack(
            [row_means[:, :, a:b].mean(axis=2) for a, b in zip(edges[:-1], edges[1:])], axis=2
        )
        spacing = cols // p.vertical_cells
        width = p.vertical_cell_width or 2 * spacing
        # Circular window sums via a cumulative sum over the columns extended by whole turns.
        reps = -(-width // cols) + 1
        extended = np.concatenate([column_means] * reps, axis=2)
        cumulative = np.concatenate(
            [np.zeros((n, filters, 1)), np.cumsum(extended, axis=2)], axis=2
        )
        starts = np.arange(p.vertical_cells) * spacing
        cells = (cumulative[:, :, starts + width] - cumulative[:, :, starts]) / width
        return DescriptorBatch(
            position=bands.reshape(n, filters * p.horizontal_cells).astype(np.float32),
            orientation=cells.astype(np.float32),
        )

    def fit(self, panoramas: np.ndarray) -> None:
        """No-op: the Gabor bank is fixed."""

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw by circular shift matching of vertical cells.

        Parameters
        ----------
        query, reference : (filters, vertical_cells) float
            Orientation rows of two descriptors.

        Returns
        -------
        float
            Heading in radians in (-pi, pi]; resolution ``2 pi / vertical_cells`` refined by
            parabolic interpolation of the squared-distance curve.
        """
        q = np.asarray(query, dtype=np.float64)
        r = np.asarray(reference, dtype=np.float64)
        if q.shape != r.shape or q.ndim != 2:
            raise ValueError(
                f"orientation shapes {q.shape} and {r.shape} must be equal (filters, cells)"
            )
        cells = q.shape[1]
        # A CCW turn by m cells makes query cell c equal reference cell c + m.
        cost = np.array([np.sum((q - np.roll(r, -m, axis=1)) ** 2) for m in range(cells)])
        best = int(np.argmin(cost))
        before, here, after = cost[(best - 1) % cells], cost[best], cost[(best + 1) % cells]
        curvature = before - 2.0 * here + after
        offset = 0.5 * (before - after) / curvature if curvature > 0 else 0.0
        offset = float(np.clip(offset, -0.5, 0.5))
        return wrap_angle_rad(2.0 * math.pi * (best + offset) / cells)

    def state(self) -> dict[str, np.ndarray]:
        """Empty: nothing is learned."""
        return {}

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Accept only an empty state."""
        if arrays:
            raise ValueError(f"gist descriptor has no state, got keys {sorted(arrays)}")


# --------------------------------------------------------------------------------------------
# LEAR-compatible Gist
# --------------------------------------------------------------------------------------------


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
    return pixels.reshape(height, width, channels) if channels == 3 else pixels.reshape(height, width)


def _fftw_2d(array: np.ndarray, inverse: bool = False) -> np.ndarray:
    """LEAR's ``fftwf_plan_dft_2d(width, height, ...)`` on row-major ``(..., height, width)``.

    The plan's dimensions are swapped with respect to the buffer, so FFTW transforms the buffer
    read as ``(width, height)``; unnormalised in both directions, single precision.
    """
    height, width = array.shape[-2:]
    view = np.ascontiguousarray(array, dtype=np.complex64).reshape(array.shape[:-2] + (width, height))
    if inverse:
        out = scipy.fft.ifft2(view, axes=(-2, -1), norm="forward")
    else:
        out = scipy.fft.fft2(view, axes=(-2, -1))
    return out.reshape(array.shape)


def _lear_centred_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    fx = np.broadcast_to(np.arange(width, dtype=_F32) - _F32(width / 2.0), (height, width))
    fy = np.broadcast_to((np.arange(height, dtype=_F32) - _F32(height / 2.0))[:, None], (height, width))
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
        raise ValueError(f"image must be (height, width, 3) or (height, width), got {np.shape(image)}")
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
