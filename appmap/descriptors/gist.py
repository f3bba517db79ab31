"""Gist-Gabor descriptor: the panorama variant of seed 001.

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

The Gabor transfer functions are those of LEAR's ``create_gabor`` (``lear_gist-1.2``), checked
against LEAR's own output in ``tests/descriptors/test_gist.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from appmap.descriptors._shared import check_panoramas, wrap_angle_rad
from appmap.descriptors.base import DescriptorBatch
from appmap.errors import ConfigError

__all__ = ["GistParams", "GistGabor", "gabor_bank"]

_F32 = np.float32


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
        import scipy.fft  # here, not with the registry: a run without Gist never needs it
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
        import scipy.fft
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

    def describe(self, panoramas: np.ndarray) -> DescriptorBatch:
        """Describe panoramas by their Gabor magnitudes averaged over horizontal bands
        (position) and over circular vertical windows (orientation).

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
