"""Verification of candidate nodes by rotation-aligned comparison of the whole panorama.

A rotation-invariant descriptor (the Fourier signature's moduli, rotational PCA, Gist) throws
away where things are around the robot: two places that look alike in every direction but in
another arrangement get close descriptors.  Localization therefore ranks the map in two
stages: the descriptor finds the ``SHORTLIST`` nearest nodes, and this module re-ranks them by
the distance between the query and each node's panorama *after rotating the query onto the
node*, which uses the phases as well as the moduli.

The record of a panorama (after the illumination filter) is its azimuthal DFT, harmonics
``k = 1 .. HARMONICS - 1`` of every row, scaled to unit norm.  For records ``q`` and ``r``,

    c(theta) = sum_rows sum_k Re(q_k conj(r_k) exp(-j k theta))

is the correlation of the two band-limited panoramas with the query rotated by ``theta``; the
verified distance is ``2 - 2 max_theta c(theta)``: the squared distance of the two unit
panoramas at the best rotation, in [0, 4].  Why these choices (docs/generalization.md):

* *no DC*: the row means carry exposure, vignetting and lamp brightness, not place;
* *harmonics up to 63 of 256 columns*: fine enough to tell places 10 cm apart, coarse enough
  that two cameras' resampling and blur agree;
* *moduli as they are*: a square-root compression of the moduli (measured too) weights the
  fine detail more, which loses on coarse grids, where a query stands far from every node.

The heading is the maximiser of ``c`` over the first ``HEADING_HARMONICS - 1`` harmonics only,
refined by Newton steps: the low harmonics come from distant structure, which parallax moves
least when the query stands away from the node.
"""

from __future__ import annotations

import numpy as np
import scipy.fft


__all__ = ["SpectralVerifier", "HARMONICS", "HEADING_HARMONICS", "SHORTLIST"]

#: Harmonics of the record (k = 1 .. HARMONICS - 1).
HARMONICS = 64
#: Harmonics the heading is measured on (k = 1 .. HEADING_HARMONICS - 1).
HEADING_HARMONICS = 16
#: Candidates of the descriptor search that are verified.
SHORTLIST = 50
#: Points of the coarse search of the best rotation (1.4 degrees apart; Newton steps refine).
_GRID = 256


def _rotations(theta: np.ndarray, harmonics: int) -> np.ndarray:
    """(m,) angles -> (m, harmonics) ``exp(-i k theta)`` for k = 1 .. harmonics, as running
    products of ``exp(-i theta)`` (a complex exponential per element costs several times
    more; the products drift by ~1e-15)."""
    step = np.exp(-1j * np.asarray(theta, dtype=np.float64))
    return np.cumprod(np.broadcast_to(step[:, None], (len(step), harmonics)), axis=1)


class SpectralVerifier:
    """Builds verification records and compares a query record with candidates' records.

    Records are ``(n, harmonics, rows)`` complex64 (harmonic-major, so that the per-harmonic
    sums over rows of a comparison are one batched matrix product).
    """

    name = "spectral"

    def __init__(self, harmonics: int = HARMONICS,
                 heading_harmonics: int = HEADING_HARMONICS) -> None:
        if harmonics < 2 or not 2 <= heading_harmonics <= harmonics:
            raise ValueError(f"bad harmonics {harmonics} / heading harmonics {heading_harmonics}")
        self.harmonics = harmonics
        self.heading_harmonics = heading_harmonics

    def record_shape(self, rows: int) -> tuple[int, int]:
        return (self.harmonics - 1, rows)

    def records(self, panoramas: np.ndarray) -> np.ndarray:
        """(n, rows, cols) filtered panoramas -> (n, harmonics - 1, rows) complex64 records."""
        images = np.asarray(panoramas, dtype=np.float32)
        if images.ndim == 2:
            images = images[None]
        cols = images.shape[2]
        if self.harmonics > cols // 2:
            raise ValueError(f"{self.harmonics} harmonics need at least {2 * self.harmonics} "
                             f"columns, the panoramas have {cols}")
        spectrum = scipy.fft.rfft(images, axis=2)[:, :, 1:self.harmonics]
        norm = np.sqrt(np.einsum("nrk,nrk->n", spectrum.real, spectrum.real)
                       + np.einsum("nrk,nrk->n", spectrum.imag, spectrum.imag))
        norm[norm == 0] = 1.0
        spectrum /= norm[:, None, None]
        return np.ascontiguousarray(spectrum.transpose(0, 2, 1), dtype=np.complex64)

    def cross(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """(harmonics - 1, rows) query record, (m, harmonics - 1, rows) records ->
        (m, harmonics - 1) cross-spectra ``sum_rows q conj(r)``."""
        q = np.conj(np.asarray(query, dtype=np.complex64))
        # sum_r q conj(r) = conj(sum_r r conj(q)); einsum's BLAS path needs r as stored
        return np.conj(np.einsum("mhr,hr->mh", np.asarray(candidates, dtype=np.complex64), q,
                                 optimize=True))

    def distances(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Verified distances ``2 - 2 max_theta c(theta)`` of the query to each candidate:
        the best of a coarse grid of rotations, refined by two Newton steps on ``c``."""
        cross = self.cross(query, candidates)
        spectrum = np.zeros((len(cross), _GRID), dtype=np.complex64)
        spectrum[:, 1:cross.shape[1] + 1] = cross
        # fft gives sum_k X_k exp(-j 2 pi k m / G) = c(theta_m) at theta_m = 2 pi m / G
        values = scipy.fft.fft(spectrum, axis=1).real
        theta = 2.0 * np.pi * np.argmax(values, axis=1) / _GRID
        best = values.max(axis=1).astype(np.float64)
        k = np.arange(1, cross.shape[1] + 1, dtype=np.float64)
        c = cross.astype(np.complex128)
        for _ in range(2):
            phasor = c * _rotations(theta, cross.shape[1])
            first = phasor.imag @ k              # d/dtheta of sum_k Re(c_k e^{-ik theta})
            second = -(phasor.real @ (k * k))    # and its second derivative
            step = np.where(second < 0, -first / np.where(second < 0, second, -1.0), 0.0)
            theta = theta + np.clip(step, -np.pi / _GRID, np.pi / _GRID)
        refined = (c * _rotations(theta, cross.shape[1])).real.sum(axis=1)
        return np.maximum(2.0 - 2.0 * np.maximum(refined, best), 0.0)

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw, radians in (-pi, pi], from two records."""
        return float(self.headings_rad(query, np.asarray(reference)[None])[0])

    def headings_rad(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The heading of the query relative to each of ``(m, ...)`` candidate records, radians
        in (-pi, pi]: the maximiser of the correlation over harmonics 1 .. HEADING_HARMONICS - 1,
        from the best of a 256-point grid, refined by Newton steps that stay within one grid
        step (as :func:`~appmap.descriptors.maximise_trig_poly`)."""
        h = self.heading_harmonics - 1
        q = np.asarray(query[:h], dtype=np.complex128)
        cross = np.einsum("hr,mhr->mh", q, np.conj(np.asarray(candidates)[:, :h]))
        grid = 256
        spectrum = np.zeros((len(cross), grid), dtype=np.complex128)
        spectrum[:, 1:h + 1] = cross
        theta0 = 2.0 * np.pi * np.argmax(scipy.fft.fft(spectrum, axis=1).real, axis=1) / grid
        k = np.arange(1, h + 1, dtype=np.float64)
        theta = theta0.copy()
        for _ in range(4):
            phasor = cross * np.exp(-1j * np.outer(theta, k))
            first = (phasor * (-1j * k)).real.sum(axis=1)
            second = (phasor * -(k * k)).real.sum(axis=1)
            ok = second < 0
            new = np.where(ok, theta - first / np.where(ok, second, -1.0), theta)
            theta = np.where(np.abs(new - theta0) <= 2.0 * np.pi / grid, new, theta)
        return np.remainder(theta + np.pi, 2.0 * np.pi) - np.pi
