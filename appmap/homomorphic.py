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
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import scipy.fft

from appmap.errors import ConfigError

__all__ = [
    "VerticalBoundary",
    "Normalisation",
    "HomomorphicParams",
    "HomomorphicFilter",
    "PAPER",
    "ROBUST",
    "OFF",
    "PRESETS",
    "DEFAULT_PRESET",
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
    """

    d0: float = 50.0
    n: int = 3
    alpha_h: float = 0.21
    alpha_l: float = 0.20
    eps: float = 1e-2
    vertical: VerticalBoundary = VerticalBoundary.MIRROR
    normalisation: Normalisation = Normalisation.MINMAX
    enabled: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.vertical, str):
            object.__setattr__(self, "vertical", _enum_value(VerticalBoundary, self.vertical))
        if isinstance(self.normalisation, str):
            object.__setattr__(
                self, "normalisation", _enum_value(Normalisation, self.normalisation)
            )
        if not (float(self.d0) > 0.0):
            raise ConfigError(f"homomorphic d0 must be > 0, got {self.d0!r}")
        if not isinstance(self.n, int) or self.n < 1:
            raise ConfigError(f"homomorphic order n must be an int >= 1, got {self.n!r}")
        if not (float(self.eps) > 0.0):
            raise ConfigError(f"homomorphic eps must be > 0, got {self.eps!r}")
        for name in ("alpha_h", "alpha_l"):
            if not np.isfinite(float(getattr(self, name))):
                raise ConfigError(f"homomorphic {name} must be finite, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> HomomorphicParams:
        """Build from a config mapping (enums by value); unknown keys raise ``ConfigError``.

        A ``"preset"`` key names a base preset of ``PRESETS`` that the other keys override.
        """
        values = dict(values or {})
        base = values.pop("preset", None)
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ConfigError(
                f"unknown homomorphic key(s) {unknown}; valid keys are {known + ['preset']}"
            )
        if base is not None:
            if base not in PRESETS:
                raise ConfigError(
                    f"unknown homomorphic preset {base!r}; valid presets are {sorted(PRESETS)}"
                )
            merged = {f.name: getattr(PRESETS[base], f.name) for f in fields(cls)}
            merged.update(values)
            values = merged
        return cls(**values)


def _enum_value(kind: type[enum.Enum], value: str) -> Any:
    try:
        return kind(value)
    except ValueError:
        raise ConfigError(
            f"unknown {kind.__name__} {value!r}; valid values are {[m.value for m in kind]}"
        ) from None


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
#: Presets by name, for ``--homomorphic NAME`` and config files.
PRESETS: dict[str, HomomorphicParams] = {"paper": PAPER, "robust": ROBUST, "off": OFF}
#: The preset the pipeline uses unless told otherwise (provisional until measured on the image sets).
DEFAULT_PRESET = "robust"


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
        """Eqs. 1-3 on a chunk: ``exp(IDFT(H * DFT(ln(eps + f))))`` (minus eps if not normalised)."""
        p = self.params
        eps = np.float32(p.eps)
        log_image = np.maximum(images, 0.0)
        log_image += eps
        np.log(log_image, out=log_image)
        cols = self.shape[1]
        if p.vertical is VerticalBoundary.MIRROR:
            spec = scipy.fft.rfft(scipy.fft.dct(log_image, type=2, axis=1, norm="ortho"), axis=2)
            spec *= self.transfer
            filtered = scipy.fft.idct(
                scipy.fft.irfft(spec, n=cols, axis=2), type=2, axis=1, norm="ortho", overwrite_x=True
            )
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
            result = self._filter_log(chunk) if p.enabled else chunk.copy()
            if p.normalisation is Normalisation.MINMAX:
                _minmax_inplace(result)
            elif p.normalisation is Normalisation.LOG_ZSCORE:
                _zscore_inplace(result)
            out[start : start + self._CHUNK] = result
        return out[0] if single else out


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
