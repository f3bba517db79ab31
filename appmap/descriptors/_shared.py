"""Helpers the descriptors share: panorama batches checked at the boundary, angles wrapped, and
the maximisation of a trigonometric polynomial (the heading search of the Fourier signature
and rotational PCA, and of the verification of :mod:`appmap.localize.verify`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_panoramas", "wrap_angle_rad", "maximise_trig_poly", "maximise_trig_polys"]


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
        import scipy.fft  # here: the descriptors' module imports stay free of scipy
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


def maximise_trig_polys(cross: np.ndarray, frequencies: np.ndarray, grid: int,
                        newton_steps: int = 4) -> np.ndarray:
    """:func:`maximise_trig_poly` of every row of ``cross`` at once, with the same arithmetic
    (the same angles to the last bit; tested).

    Parameters
    ----------
    cross : (n, m) complex ndarray
        One polynomial's cross-spectrum terms per row.
    frequencies : (m,) int ndarray
        Non-negative integer frequency of each term, shared by the rows.
    grid, newton_steps : int
        As :func:`maximise_trig_poly`.

    Returns
    -------
    (n,) float64 ndarray
        The maximising angles in radians, in (-pi, pi].
    """
    cross = np.asarray(cross, dtype=np.complex128)
    freqs = np.asarray(frequencies, dtype=np.int64)
    n = cross.shape[0]
    top = int(freqs.max(initial=0))
    size = max(int(grid), 2 * top + 2)
    spectrum = np.zeros((n, size), dtype=np.complex128)
    np.add.at(spectrum, (slice(None), freqs % size), cross)
    import scipy.fft  # here: the descriptors' module imports stay free of scipy
    best = np.argmax(scipy.fft.fft(spectrum, axis=1).real, axis=1)
    theta0 = 2.0 * math.pi * best / size
    limit = 2.0 * math.pi / size
    f = freqs.astype(np.float64)
    theta = theta0.copy()
    active = np.ones(n, dtype=bool)
    for _ in range(newton_steps):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        phasor = cross[rows] * np.exp(-1j * f * theta[rows, None])
        first = np.sum((phasor * (-1j * f)).real, axis=1)
        second = np.sum((phasor * (-(f**2))).real, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = -first / second
        theta_new = theta[rows] + delta
        move = ~(second >= 0.0) & ~(np.abs(theta_new - theta0[rows]) > limit)
        theta[rows[move]] = theta_new[move]
        active[rows[~move]] = False
        active[rows[move & (np.abs(delta) < 1e-12)]] = False
    return np.array([wrap_angle_rad(x) for x in theta.tolist()], dtype=np.float64)
