"""Homomorphic filtering of panoramas against illumination changes (seed 000, section 2.1).

An image is modelled as illumination times reflectance, ``f = i * r``.  In the log domain the
two add, ``ln f = ln i + ln r``; illumination is smooth (low spatial frequencies), reflectance
carries the detail.  A Butterworth-derived high-emphasis filter (eq. 3)

    D(u, v)    = sqrt(u**2 + v**2)
    H_lp(u, v) = 1 / (1 + (D / D0) ** (2 n))
    H(u, v)    = (alpha_h - alpha_l) * (1 - H_lp(u, v)) + alpha_l

scales the low frequencies by ``alpha_l`` and the high ones by ``alpha_h``; ``exp`` returns to
intensities (eqs. 1-2).

Choices made here (the paper leaves them open):

* **Frequency units.**  ``u`` and ``v`` are DFT frequency indices of the *unpadded*
  ``rows x cols`` panorama, centred/wrapped (``0, 1, ..., -1``): cycles per panorama height and
  cycles per turn.  The paper's "D0 of 50 Hz" on a 56x256 image is read as ``D0 = 50`` index
  units: above every vertical frequency (at most 28), inside the horizontal band (up to 128).
* **Azimuth is periodic** (a panorama closes on itself), so the filter is circular along the
  columns and commutes exactly with rolling them.
* **Elevation is not periodic.**  A plain 2-D DFT would wrap the top row onto the bottom one and
  smear sky into floor.  By default the rows are mirrored (half-sample symmetric extension to
  ``2 * rows``), implemented without padding as a DCT-II along the rows, whose bin ``k`` is
  ``k / 2`` cycles per panorama height.  ``VerticalBoundary.PERIODIC`` gives the plain DFT.
* **Gain.**  With the paper's alphas (0.21, 0.20) the filter is almost flat at ~0.2: it is
  roughly ``f ** 0.2`` (a strong gamma compression).  ``Normalisation.MINMAX`` rescales each
  output to [0, 1], which also removes any global gain (``g * f`` gives the same output).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

from appmap.errors import ConfigError

__all__ = [
    "VerticalBoundary",
    "Normalisation",
    "HomomorphicParams",
    "HomomorphicFilter",
    "PAPER",
    "ROBUST",
    "OFF",
    "NIGHT",
    "PRESETS",
    "homomorphic_filter",
]


class VerticalBoundary(enum.Enum):
    """How the non-periodic elevation axis is extended for the DFT."""

    #: Half-sample mirror (DCT-II along rows): no wrap between the top and bottom rows.
    MIRROR = "mirror"
    #: Plain DFT: the top row wraps onto the bottom row.
    PERIODIC = "periodic"


class Normalisation(enum.Enum):
    """What is done to each filtered panorama after ``exp``."""

    #: Subtract ``eps`` again and return the raw filtered intensities.
    NONE = "none"
    #: Rescale each panorama to [0, 1] (a constant panorama becomes all zeros).
    MINMAX = "minmax"
    #: Stay in the log domain (no ``exp``) and standardise each panorama to zero mean and
    #: unit variance: a global gain and contrast drop out, and no single bright or dark pixel
    #: sets the scale (as the min and max do).
    LOG_ZSCORE = "log-zscore"
    #: No Butterworth step: a local contrast normalisation of the log image (subtract a
    #: Gaussian local mean, divide by the Gaussian local std, both of width ``local_sigma``
    #: px, after a ``presmooth`` px Gaussian) averaged with the gradient magnitude of the log
    #: image (smoothed by ``gradient_sigma`` px), each standardised per panorama, and the sum
    #: standardised again.  A global gain and a smooth illumination field drop out locally,
    #: not only at the lowest frequencies (the ``"night"`` preset; docs/filter.md).
    LOCAL_CONTRAST = "local-contrast"


@dataclass(frozen=True, slots=True)
class HomomorphicParams:
    """Parameters of the homomorphic filter.

    d0 : float
        Cut-off ``D0`` of the Butterworth low-pass, in DFT index units of the unpadded panorama
        (cycles per panorama height / cycles per turn); > 0.
    n : int
        Butterworth order; >= 1.
    alpha_h, alpha_l : float
        Gains of the high and low frequencies of the log image (eq. 3).
    eps : float
        Offset inside the logarithm, ``ln(eps + f)``, so that black pixels stay finite.
    vertical : VerticalBoundary
        Extension of the elevation axis (default mirror).
    normalisation : Normalisation
        Post-processing of each output panorama (default min-max to [0, 1]).
    enabled : bool
        False makes the filter the identity (the ``"off"`` preset).
    local_sigma, presmooth, gradient_sigma : float
        Gaussian widths in px of ``Normalisation.LOCAL_CONTRAST`` (local mean and std window,
        pre-smoothing, gradient smoothing); ignored by the other normalisations.  The
        Gaussians are circular along the columns and mirrored at the top and bottom rows.
    """

    d0: float = 50.0
    n: int = 3
    alpha_h: float = 0.21
    alpha_l: float = 0.20
    eps: float = 1e-2
    vertical: VerticalBoundary = VerticalBoundary.MIRROR
    normalisation: Normalisation = Normalisation.MINMAX
    enabled: bool = True
    local_sigma: float = 2.0
    presmooth: float = 0.7
    gradient_sigma: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.vertical, VerticalBoundary):
            raise ConfigError(f"homomorphic vertical must be a VerticalBoundary, got "
                              f"{self.vertical!r}")
        if not isinstance(self.normalisation, Normalisation):
            raise ConfigError(f"homomorphic normalisation must be a Normalisation, got "
                              f"{self.normalisation!r}")
        if not (float(self.d0) > 0.0):
            raise ConfigError(f"homomorphic d0 must be > 0, got {self.d0!r}")
        if not isinstance(self.n, int) or self.n < 1:
            raise ConfigError(f"homomorphic order n must be an int >= 1, got {self.n!r}")
        if not (float(self.eps) > 0.0):
            raise ConfigError(f"homomorphic eps must be > 0, got {self.eps!r}")
        if not (float(self.local_sigma) > 0.0):
            raise ConfigError(f"homomorphic local_sigma must be > 0, got {self.local_sigma!r}")
        for name in ("presmooth", "gradient_sigma"):
            if not (float(getattr(self, name)) >= 0.0):
                raise ConfigError(f"homomorphic {name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("alpha_h", "alpha_l"):
            if not np.isfinite(float(getattr(self, name))):
                raise ConfigError(f"homomorphic {name} must be finite, got {getattr(self, name)!r}")


#: The seed paper's parameters (D0 = 50, n = 3, alpha_h = 0.21, alpha_l = 0.20): nearly flat.
PAPER = HomomorphicParams(d0=50.0, n=3, alpha_h=0.21, alpha_l=0.20)
#: A filter that removes smooth illumination: a pure Butterworth high-pass (alpha_l = 0) on the
#: log image with D0 = 10, the result standardised in the log domain. Chosen by measurement
#: (docs/filter.md): recall of day-lit maps queried under other light and through a
#: catadioptric camera.
ROBUST = HomomorphicParams(d0=10.0, n=2, alpha_h=1.0, alpha_l=0.0,
                           normalisation=Normalisation.LOG_ZSCORE)
#: The identity.
OFF = HomomorphicParams(enabled=False, normalisation=Normalisation.NONE)
#: For night (other lamps, no window light): local contrast normalisation of the log image
#: (presmooth 0.7 px, local mean and std over a 2 px Gaussian) averaged with its gradient
#: magnitude (1 px Gaussian).  Measured in docs/filter.md ("Night"): night recall@1 0.65-0.94
#: on office/kitchen/corridor1 instead of robust's 0.20-0.50, the other conditions within 0.01
#: of robust; on the held-out sets hall/lab1 night 0.49/0.84 instead of 0.06/0.21, dim 0.02 and
#: 0.01 lower.  About 1.7x robust's cost.  Not the default: tuned on the sets it is reported on.
NIGHT = HomomorphicParams(normalisation=Normalisation.LOCAL_CONTRAST,
                          local_sigma=2.0, presmooth=0.7, gradient_sigma=1.0)
#: Presets by name, for ``--filter NAME`` and config files.
PRESETS: dict[str, HomomorphicParams] = {"paper": PAPER, "robust": ROBUST, "off": OFF,
                                         "night": NIGHT}


class HomomorphicFilter:
    """A homomorphic filter built once for one panorama shape.

    Parameters
    ----------
    params : HomomorphicParams
    shape : (rows, cols) tuple of int
        Panorama shape the transfer function is built for.

    Attributes
    ----------
    transfer : (rows, cols // 2 + 1) float32 ndarray
        ``H`` on the (DCT-rows or DFT-rows) x rfft-columns grid that ``apply`` multiplies.
    """

    def __init__(self, params: HomomorphicParams, shape: tuple[int, int]) -> None:
        rows, cols = (int(s) for s in shape)
        if rows < 1 or cols < 2:
            raise ValueError(f"panorama shape must be (rows >= 1, cols >= 2), got {shape}")
        self.params = params
        self.shape = (rows, cols)
        if params.vertical is VerticalBoundary.MIRROR:
            # DCT-II bin k of the 2*rows mirror extension is k / 2 cycles per panorama height.
            u = np.arange(rows) / 2.0
        else:
            u = np.fft.fftfreq(rows, 1.0 / rows)
        v = np.fft.rfftfreq(cols, 1.0 / cols)
        distance = np.hypot(u[:, None], v[None, :])
        low = 1.0 / (1.0 + (distance / params.d0) ** (2 * params.n))
        transfer = (params.alpha_h - params.alpha_l) * (1.0 - low) + params.alpha_l
        self.transfer = transfer.astype(np.float32)
        self.transfer.flags.writeable = False

    #: Panoramas transformed together; keeps the working set in cache.
    _CHUNK = 16

    def _filter_log(self, images: np.ndarray) -> np.ndarray:
        """Eqs. 1-3 on a chunk: ``exp(IDFT(H * DFT(ln(eps + f))))`` (minus eps if not
        normalised)."""
        import scipy.fft  # here, not with the filter registry: the default filter never needs it
        p = self.params
        eps = np.float32(p.eps)
        log_image = np.maximum(images, 0.0)
        log_image += eps
        np.log(log_image, out=log_image)
        cols = self.shape[1]
        if p.vertical is VerticalBoundary.MIRROR:
            spec = scipy.fft.rfft(scipy.fft.dct(log_image, type=2, axis=1, norm="ortho"), axis=2)
            spec *= self.transfer
            filtered = scipy.fft.idct(scipy.fft.irfft(spec, n=cols, axis=2), type=2, axis=1,
                                      norm="ortho", overwrite_x=True)
        else:
            spec = scipy.fft.rfft2(log_image, axes=(1, 2))
            spec *= self.transfer
            filtered = scipy.fft.irfft2(spec, s=self.shape, axes=(1, 2))
        if p.normalisation is Normalisation.LOG_ZSCORE:
            return filtered
        np.exp(filtered, out=filtered)
        if p.normalisation is Normalisation.NONE:
            filtered -= eps
        return filtered

    def _local_contrast(self, images: np.ndarray) -> np.ndarray:
        """``Normalisation.LOCAL_CONTRAST`` on a chunk (each panorama standardised).

        One panorama at a time: ``cv2`` blurs a single-channel image several times faster than
        a multi-channel one or ``scipy.ndimage`` a batch.
        """
        out = np.empty_like(images)
        for index, image in enumerate(images):
            out[index] = self._local_contrast_one(image)
        return out

    def _local_contrast_one(self, image: np.ndarray) -> np.ndarray:
        """``Normalisation.LOCAL_CONTRAST`` of one ``(rows, cols)`` panorama.

        The panorama is padded once with ``margin`` wrapped columns on either side (circular
        azimuth): each blur below is exact farther than the sum of the kernel radii before it
        from the padded edges, and only the original columns are kept.
        """
        p = self.params
        cols = self.shape[1]
        r_pre, r_local, r_grad = (_radius(s) for s in (p.presmooth, p.local_sigma,
                                                        p.gradient_sigma))
        margin = max(r_pre + 2 * r_local, r_grad + 1)
        wrap = np.arange(-margin, cols + margin) % cols  # any number of turns
        log_image = np.maximum(image[:, wrap], 0.0)
        log_image += np.float32(p.eps)
        np.log(log_image, out=log_image)
        keep = slice(margin, margin + cols)
        # Local contrast: (L - local mean) / local std, in a window of local_sigma px.
        smooth = _gauss(log_image, p.presmooth)
        high = smooth - _gauss(smooth, p.local_sigma)
        local_std = _gauss(high * high, p.local_sigma)[:, keep]
        local_std += np.float32(1e-6)
        np.sqrt(local_std, out=local_std)
        contrast = high[:, keep] / local_std
        _zscore_one(contrast)
        # Gradient magnitude of the smoothed log image: the azimuthal difference L[c+1] - L[c-1]
        # and the elevation gradient (L[r+1] - L[r-1]) / 2 (one-sided at the top and bottom, as
        # np.gradient), i.e. azimuth weighted twice, as measured (docs/filter.md).
        smooth = _gauss(log_image, p.gradient_sigma)
        grad_cols = (smooth[:, margin + 1 : margin + cols + 1]
                     - smooth[:, margin - 1 : margin + cols - 1])
        smooth = smooth[:, keep]
        grad_rows = np.zeros_like(grad_cols)
        if self.shape[0] > 1:
            np.subtract(smooth[2:], smooth[:-2], out=grad_rows[1:-1])
            grad_rows[1:-1] *= np.float32(0.5)
            np.subtract(smooth[1], smooth[0], out=grad_rows[0])
            np.subtract(smooth[-1], smooth[-2], out=grad_rows[-1])
        grad_cols *= grad_cols
        grad_rows *= grad_rows
        grad_cols += grad_rows
        magnitude = np.sqrt(grad_cols, out=grad_cols)
        _zscore_one(magnitude)
        contrast += magnitude
        _zscore_one(contrast)
        return contrast

    def __call__(self, panoramas: np.ndarray) -> np.ndarray:
        return self.apply(panoramas)

    def apply(self, panoramas: np.ndarray) -> np.ndarray:
        """Filter panoramas.

        Parameters
        ----------
        panoramas : (n, rows, cols) or (rows, cols) float
            Grey intensities, nominally in [0, 1].

        Returns
        -------
        ndarray, float32, same shape as the input
            Filtered panoramas; in [0, 1] with ``Normalisation.MINMAX``.
        """
        images = np.asarray(panoramas, dtype=np.float32)
        single = images.ndim == 2
        if single:
            images = images[None]
        if images.ndim != 3 or images.shape[1:] != self.shape:
            raise ValueError(
                f"filter built for panoramas {self.shape}, got array of shape {np.shape(panoramas)}"
            )
        p = self.params
        out = np.empty_like(images)
        for start in range(0, images.shape[0], self._CHUNK):
            chunk = images[start : start + self._CHUNK]
            if not p.enabled:
                result = chunk.copy()
            elif p.normalisation is Normalisation.LOCAL_CONTRAST:
                result = self._local_contrast(chunk)
            else:
                result = self._filter_log(chunk)
            if p.normalisation is Normalisation.MINMAX:
                _minmax_inplace(result)
            elif p.normalisation is Normalisation.LOG_ZSCORE:
                _zscore_inplace(result)
            out[start : start + self._CHUNK] = result
        return out[0] if single else out


def _radius(sigma: float) -> int:
    """Radius of a Gaussian kernel truncated at ``4 sigma`` (as ``scipy.ndimage``)."""
    return math.ceil(4.0 * sigma) if sigma > 0 else 0


def _gauss(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of one ``(rows, cols)`` float32 panorama, mirrored at all four edges.

    ``cv2`` has no wrap border for filters: callers pad the columns circularly beforehand.
    The kernel is truncated at ``4 sigma``, as ``scipy.ndimage.gaussian_filter``.
    """
    if sigma <= 0:
        return image.copy()
    size = 2 * _radius(sigma) + 1
    return cv2.GaussianBlur(image, (size, size), sigma, sigmaY=sigma,
                            borderType=cv2.BORDER_REFLECT)


def _zscore_one(image: np.ndarray) -> None:
    """Standardise one panorama in place to zero mean, unit std; a constant one becomes 0."""
    image -= image.mean()
    std = float(np.sqrt(np.vdot(image, image) / image.size))
    if std > 0:
        image /= np.float32(std)


def _minmax_inplace(images: np.ndarray) -> None:
    """Rescale each ``(rows, cols)`` panorama of ``images`` to [0, 1]; constant ones become 0."""
    low = images.min(axis=(1, 2), keepdims=True)
    span = images.max(axis=(1, 2), keepdims=True) - low
    images -= low
    flat = span[:, 0, 0] <= 0
    span[flat] = 1.0
    images /= span
    images[flat] = 0.0


def _zscore_inplace(images: np.ndarray) -> None:
    """Standardise each ``(rows, cols)`` panorama to zero mean, unit std; constant ones become 0."""
    images -= images.mean(axis=(1, 2), keepdims=True)
    std = images.std(axis=(1, 2), keepdims=True)
    std[std <= 0] = 1.0
    images /= std


def homomorphic_filter(panoramas: np.ndarray, params: HomomorphicParams = PAPER) -> np.ndarray:
    """One-shot ``HomomorphicFilter(params, shape).apply(panoramas)``.

    Parameters
    ----------
    panoramas : (n, rows, cols) or (rows, cols) float
    params : HomomorphicParams

    Returns
    -------
    ndarray, float32, same shape as ``panoramas``
    """
    shape = np.shape(panoramas)[-2:]
    return HomomorphicFilter(params, shape).apply(panoramas)
