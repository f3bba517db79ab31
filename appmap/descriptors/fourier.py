"""Fourier Signature (Menegatti et al. 2004): the first DFT coefficients of every panorama row.

Rotating the robot shifts the panorama's columns, which multiplies every row's ``k``-th DFT
coefficient by a phase ``exp(j k theta)`` and leaves its modulus alone: the moduli are the
rotation-invariant *position* vector, the complex coefficients the *orientation* record.

The position vector, by default: the moduli of ``k = 1 .. K-1`` (the row means, ``k = 0``,
carry exposure, vignetting and lamp brightness rather than place), each square-rooted (a
variance-stabilising compression: the strong low harmonics no longer outweigh the rest), the
vector scaled to unit norm (a global gain drops out).  Measured in docs/generalization.md;
``paper = true`` gives the seed's vector, the raw moduli of ``k = 0 .. K-1``.

Heading convention (CONVENTIONS): if the robot turns counter-clockwise by ``theta`` a fixed world
feature moves to lower column indices, ``query[:, c] = reference[:, c + s]`` with
``s = theta * cols / (2 pi)``.  Then ``Q_k = R_k exp(+j 2 pi k s / cols) = R_k exp(+j k theta)``,
so the circular cross-correlation

    c(theta) = sum_rows sum_k w_k Re(Q_k conj(R_k) exp(-j k theta))

peaks at the heading.  It is a trigonometric polynomial of degree ``K - 1``; it is searched on a
fine grid (one zero-padded FFT of the cross-spectrum) and the best grid point refined by Newton
steps on the analytic polynomial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
import scipy.fft

from appmap.descriptors.base import DescriptorBatch
from appmap.errors import ConfigError

__all__ = [
    "FourierParams",
    "FourierSignature",
    "check_panoramas",
    "params_from_dict",
    "maximise_trig_poly",
    "wrap_angle_rad",
]


def check_panoramas(panoramas: np.ndarray) -> np.ndarray:
    """Coerce panoramas to a C-contiguous float32 ``(n, rows, cols)`` array.

    Parameters
    ----------
    panoramas : (n, rows, cols) or (rows, cols) array_like
        Grey panoramas, floating point (intensities in [0, 1] or the homomorphic filter's
        standardised log image); a single 2-D panorama becomes a batch of one.

    Returns
    -------
    (n, rows, cols) float32 ndarray
    """
    array = np.asarray(panoramas)
    if array.ndim == 2:
        array = array[None]
    if array.ndim != 3 or 0 in array.shape:
        raise ValueError(f"panoramas must be (n, rows, cols), got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise ValueError(f"panoramas must be floating point, got dtype {array.dtype}")
    return np.ascontiguousarray(array, dtype=np.float32)


def params_from_dict(cls: type, values: dict[str, Any] | None) -> Any:
    """Build the frozen params dataclass ``cls`` from ``values``, refusing unknown keys."""
    values = dict(values or {})
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown {cls.__name__} key(s) {unknown}; valid keys are {known}"
        )
    try:
        return cls(**values)
    except TypeError as exc:  # e.g. a list where a number was expected
        raise ConfigError(f"invalid {cls.__name__} values {values}: {exc}") from exc


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def maximise_trig_poly(
    cross: np.ndarray,
    frequencies: np.ndarray,
    grid: int,
    newton_steps: int = 4,
    start_rad: float | None = None,
    max_move_rad: float | None = None,
) -> float:
    """Maximise ``c(theta) = sum_i Re(cross_i exp(-j f_i theta))`` over theta.

    Parameters
    ----------
    cross : (m,) complex ndarray
        Weighted cross-spectrum terms ``w_i Q_i conj(R_i)``.
    frequencies : (m,) int ndarray
        Non-negative integer frequency of each term (cycles per turn).
    grid : int
        Number of points of the coarse search over a full turn (zero-padded FFT); ignored when
        ``start_rad`` is given.
    newton_steps : int
        Newton iterations on the analytic polynomial from the best grid point.
    start_rad : float, optional
        Start the refinement here instead of at the best grid point.
    max_move_rad : float, optional
        Refinement may move at most this far from the start (default: one grid step).

    Returns
    -------
    float
        The maximising angle in radians, in (-pi, pi].
    """
    cross = np.asarray(cross, dtype=np.complex128)
    freqs = np.asarray(frequencies, dtype=np.int64)
    if start_rad is None:
        top = int(freqs.max(initial=0))
        size = max(int(grid), 2 * top + 2)
        spectrum = np.zeros(size, dtype=np.complex128)
        np.add.at(spectrum, freqs % size, cross)
        # fft computes sum_f X_f exp(-j 2 pi f m / size) = c(theta_m), theta_m = 2 pi m / size.
        values = scipy.fft.fft(spectrum).real
        best = int(np.argmax(values))
        theta0 = 2.0 * math.pi * best / size
        step = 2.0 * math.pi / size
    else:
        theta0 = float(start_rad)
        step = 2.0 * math.pi / max(int(grid), 1)
    limit = step if max_move_rad is None else max_move_rad
    f = freqs.astype(np.float64)
    theta = theta0
    for _ in range(newton_steps):
        phasor = cross * np.exp(-1j * f * theta)
        first = float(np.sum((phasor * (-1j * f)).real))
        second = float(np.sum((phasor * (-(f**2))).real))
        if second >= 0.0:  # not at a maximum: keep the grid point
            break
        delta = -first / second
        theta_new = theta + delta
        if abs(theta_new - theta0) > limit:
            break
        theta = theta_new
        if abs(delta) < 1e-12:
            break
    return wrap_angle_rad(theta)


@dataclass(frozen=True, slots=True)
class FourierParams:
    """Parameters of the Fourier Signature.

    coefficients : int
        ``K``, DFT coefficients kept per row (k = 0 .. K-1); ``1 <= K <= cols // 2 + 1``.
    heading_grid : int
        Points of the coarse heading search over a full turn (the zero-padded FFT length).
    newton_steps : int
        Newton refinements of the heading after the coarse search.
    paper : bool
        True: the position vector of the seeds (raw moduli of ``k = 0 .. K-1``); False (the
        default): square-rooted moduli of ``k = 1 .. K-1`` scaled to unit norm.
    """

    coefficients: int = 16
    heading_grid: int = 2048
    newton_steps: int = 4
    paper: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.coefficients, int) or self.coefficients < 1:
            raise ConfigError(f"fourier coefficients must be a positive int, got {self.coefficients!r}")
        if not isinstance(self.heading_grid, int) or self.heading_grid < 8:
            raise ConfigError(f"fourier heading_grid must be an int >= 8, got {self.heading_grid!r}")
        if not isinstance(self.newton_steps, int) or self.newton_steps < 0:
            raise ConfigError(f"fourier newton_steps must be an int >= 0, got {self.newton_steps!r}")
        if not isinstance(self.paper, bool):
            raise ConfigError(f"fourier paper must be true or false, got {self.paper!r}")
        if not self.paper and self.coefficients < 2:
            raise ConfigError("fourier coefficients must be >= 2 (k = 0 is not used unless "
                              "paper = true)")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> FourierParams:
        """Build from a config mapping; unknown keys raise ``ConfigError``."""
        return params_from_dict(cls, values)


class FourierSignature:
    """Fourier Signature descriptor (name ``"fourier"``).

    ``describe`` gives ``position`` (n, rows*(K-1)) float32 (square-rooted moduli of
    ``k = 1 .. K-1``, row-major, unit norm; with ``paper``: (n, rows*K), the raw moduli) and
    ``orientation`` (n, rows, K) complex64 (the coefficients, unnormalised DFT of pixel values).

    The DFT of the first ``K`` bins is one matrix product with a precomputed float32
    ``(cols, 2K)`` cos/-sin matrix whose interleaved output is read as complex64 without a copy;
    for ``K << cols`` that is about twice as fast as an FFT per row.
    """

    name: ClassVar[str] = "fourier"
    needs_fit: ClassVar[bool] = False

    #: Panoramas per matrix product; keeps the working set in cache.
    _CHUNK = 256

    def __init__(self, params: FourierParams | None = None) -> None:
        self.params = params or FourierParams()
        self._basis: np.ndarray | None = None
        self._cols: int | None = None

    def _dft_matrix(self, cols: int) -> np.ndarray:
        if self._basis is None or self._cols != cols:
            k = self.params.coefficients
            if k > cols // 2 + 1:
                raise ConfigError(
                    f"fourier coefficients {k} exceed cols // 2 + 1 = {cols // 2 + 1} "
                    f"for {cols} columns"
                )
            angle = 2.0 * np.pi * np.outer(np.arange(cols), np.arange(k)) / cols
            basis = np.empty((cols, 2 * k), dtype=np.float32)
            basis[:, 0::2] = np.cos(angle)
            basis[:, 1::2] = -np.sin(angle)
            self._basis, self._cols = basis, cols
        return self._basis

    def fit(self, panoramas: np.ndarray) -> None:
        """No-op: the Fourier Signature needs no training."""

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
            ``position`` (n, rows*K) float32, ``orientation`` (n, rows, K) complex64.
        """
        images = check_panoramas(panoramas)
        n, rows, cols = images.shape
        k = self.params.coefficients
        basis = self._dft_matrix(cols)
        flat = images.reshape(n * rows, cols)
        coeffs = np.empty((n * rows, 2 * k), dtype=np.float32)
        moduli = np.empty((n * rows, k), dtype=np.float32)
        step = self._CHUNK * rows
        for start in range(0, n * rows, step):
            out = np.matmul(flat[start : start + step], basis, out=coeffs[start : start + step])
            mod = moduli[start : start + step]
            np.multiply(out[:, 0::2], out[:, 0::2], out=mod)
            mod += out[:, 1::2] * out[:, 1::2]
            np.sqrt(mod, out=mod)
        orientation = coeffs.view(np.complex64).reshape(n, rows, k)
        if self.params.paper:
            return DescriptorBatch(position=moduli.reshape(n, rows * k), orientation=orientation)
        position = np.sqrt(moduli.reshape(n, rows, k)[:, :, 1:]).reshape(n, rows * (k - 1))
        norm = np.sqrt(np.einsum("ij,ij->i", position, position))
        norm[norm == 0] = 1.0
        position /= norm[:, None]
        return DescriptorBatch(position=position, orientation=orientation)

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw from two orientation records.

        Parameters
        ----------
        query, reference : (rows, K) complex
            Orientation rows of two descriptors of panoramas of the same shape.

        Returns
        -------
        float
            Heading in radians, counter-clockwise positive, in (-pi, pi].
        """
        q = np.asarray(query)
        r = np.asarray(reference)
        if q.shape != r.shape or q.ndim != 2:
            raise ValueError(f"orientation shapes {q.shape} and {r.shape} must be equal (rows, K)")
        # k = 0 carries no phase; the conjugate bins -k add the same real part again.
        cross = np.sum(q[:, 1:].astype(np.complex128) * np.conj(r[:, 1:]), axis=0)
        freqs = np.arange(1, q.shape[1])
        if freqs.size == 0 or not np.any(cross):
            return 0.0
        return maximise_trig_poly(
            cross, freqs, self.params.heading_grid, newton_steps=self.params.newton_steps
        )

    def state(self) -> dict[str, np.ndarray]:
        """Empty: nothing is learned."""
        return {}

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Accept only an empty state."""
        if arrays:
            raise ValueError(f"fourier descriptor has no state, got keys {sorted(arrays)}")
