"""Local contrast normalisation of panoramas: the default illumination normalisation.

Each pixel is expressed in units of its neighbourhood's contrast::

    h = f - G * f                 (the panorama less its local mean)
    c = h / sqrt(G * h**2 + eps**2)   (divided by its local standard deviation)

with ``G`` a Gaussian of width ``sigma_deg`` degrees, circular in azimuth and mirrored at the
top and bottom rows.  Why this, and not a homomorphic filter, is the default (measured in
docs/generalization.md):

* **What a camera or a lamp changes locally is an affine map of the intensities.**  Exposure,
  gain, gamma near a working point, vignetting (a slow gain over the image), a lamp that lights
  one wall more than another: within a neighbourhood of ``sigma_deg`` these are ``a f + b`` with
  ``a`` and ``b`` slowly varying, and ``c`` is invariant to them.  A homomorphic filter removes
  only a multiplicative field, and only at the frequencies its cut-off selects.
* **It works on the intensities, not their logarithm**: the log of dark, noisy pixels dominates
  a log-domain filter (measured: taking the log drops recall in the devsets' rooms).
* **Its scale is an angle**, so panoramas of any resolution or elevation span are normalised
  alike (``sigma_deg = 8.44``: 6 columns of the 256-column working panorama, chosen on the
  simulator between 4 and 12 columns).  Below that scale
  detail is kept (it is what tells neighbouring places apart); above it the illumination goes.
* ``eps`` (10 % of full scale) is a contrast floor: regions whose local contrast is above it are
  normalised to unit contrast, regions below it keep their own (scaled by ``1 / eps``).  It sets
  where the filter sits between the raw image (``eps`` large: everything a camera or lamp
  changes is kept, and so is the detail of unchanged scenes) and full normalisation (``eps``
  small: amplified noise and dim shading in flat regions).  Measured on the simulator
  (docs/generalization.md): 0.01 localizes best under other lamps, 0.1 is the smallest floor at
  which no simulated condition falls below the raw-image reference; 0.1 was taken.

Plain functions on arrays; :class:`LocalContrast` precomputes the kernels for one shape.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["LocalContrast", "local_contrast", "SIGMA_DEG", "EPS"]

#: Width of the neighbourhood, degrees of view (both axes).
SIGMA_DEG = 6 * 360.0 / 256
#: Contrast floor, in intensity units of [0, 1] images.
EPS = 0.1


def _kernel(sigma_px: float) -> np.ndarray:
    radius = max(1, math.ceil(3.0 * sigma_px))
    return cv2.getGaussianKernel(2 * radius + 1, sigma_px).astype(np.float32)


class LocalContrast:
    """Local contrast normalisation for panoramas of one shape.

    Parameters
    ----------
    shape : (rows, cols)
        Panorama shape.
    elevation_span_deg : float
        Elevation covered from the centre of the first row to that of the last (sets the
        vertical pixel pitch, so that the neighbourhood is round in degrees).
    sigma_deg, eps : float
        See the module docstring.
    """

    def __init__(self, shape: tuple[int, int], elevation_span_deg: float = 70.0,
                 sigma_deg: float = SIGMA_DEG, eps: float = EPS) -> None:
        rows, cols = (int(s) for s in shape)
        if rows < 2 or cols < 8:
            raise ValueError(f"panorama shape must be at least (2, 8), got {shape}")
        self.shape = (rows, cols)
        sigma_cols = sigma_deg * cols / 360.0
        sigma_rows = sigma_deg * (rows - 1) / max(float(elevation_span_deg), 1e-6)
        self._kx = _kernel(sigma_cols)
        self._ky = _kernel(sigma_rows)
        # columns wrapped on either side, enough for two blurs in a row to be exact
        self._margin = min(len(self._kx) - 1, 4 * cols)
        self._wrap = np.arange(-self._margin, cols + self._margin) % cols
        self._eps2 = np.float32(eps * eps)

    def _blur(self, image: np.ndarray) -> np.ndarray:
        return cv2.sepFilter2D(image, -1, self._kx, self._ky, borderType=cv2.BORDER_REFLECT)

    def one(self, panorama: np.ndarray) -> np.ndarray:
        """(rows, cols) float panorama -> (rows, cols) float32 local contrast."""
        out = np.empty(self.shape, dtype=np.float32)
        self._into(np.asarray(panorama, dtype=np.float32), out)
        return out

    def _into(self, panorama: np.ndarray, out: np.ndarray) -> None:
        """:meth:`one` of a float32 panorama, written into ``out``."""
        m, cols = self._margin, self.shape[1]
        if m <= cols:   # the columns wrapped on either side, as three copies
            padded = np.concatenate((panorama[:, cols - m:], panorama, panorama[:, :m]), axis=1)
        else:
            padded = np.ascontiguousarray(panorama[:, self._wrap])
        high = padded - self._blur(padded)
        var = self._blur(high * high)
        var += self._eps2
        np.sqrt(var[:, m:m + cols], out=out)
        np.divide(high[:, m:m + cols], out, out=out)

    def __call__(self, panoramas: np.ndarray) -> np.ndarray:
        """(n, rows, cols) or (rows, cols) float panoramas -> float32 of the same shape."""
        images = np.asarray(panoramas, dtype=np.float32)
        if images.shape[-2:] != self.shape:
            raise ValueError(f"built for panoramas {self.shape}, got shape {images.shape}")
        if images.ndim == 2:
            return self.one(images)
        out = np.empty(images.shape, dtype=np.float32)
        for i, image in enumerate(images):
            self._into(image, out[i])
        return out


def local_contrast(panoramas: np.ndarray, elevation_span_deg: float = 70.0,
                   sigma_deg: float = SIGMA_DEG, eps: float = EPS) -> np.ndarray:
    """One-shot ``LocalContrast(shape, ...)(panoramas)``."""
    shape = np.shape(panoramas)[-2:]
    return LocalContrast(shape, elevation_span_deg, sigma_deg, eps)(panoramas)
