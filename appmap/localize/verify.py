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

import math

import numpy as np

from appmap import fft

__all__ = ["HARMONICS", "HEADING_HARMONICS", "SHORTLIST", "SpectralVerifier"]

#: Harmonics of the record (k = 1 .. HARMONICS - 1).
HARMONICS = 64
#: Harmonics the heading is measured on (k = 1 .. HEADING_HARMONICS - 1).
HEADING_HARMONICS = 16
#: Candidates of the descriptor search that are verified.
SHORTLIST = 50
#: Points of the coarse search of the best rotation (0.7 degrees apart).
_GRID = 512
#: Points of the coarse search of the heading (0.18 degrees apart).
_HEADING_GRID = 2048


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
        spectrum = fft.rfft(images, axis=2)[:, :, 1:self.harmonics]
        norm = np.sqrt(np.einsum("nrk,nrk->n", spectrum.real, spectrum.real)
                       + np.einsum("nrk,nrk->n", spectrum.imag, spectrum.imag))
        norm[norm == 0] = 1.0
        spectrum /= norm[:, None, None]
        return np.ascontiguousarray(spectrum.transpose(0, 2, 1), dtype=np.complex64)

    def cross(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """(harmonics - 1, rows) query record, (m, harmonics - 1, rows) records ->
        (m, harmonics - 1) cross-spectra ``sum_rows q conj(r)``."""
        return self.cross_many(np.asarray(query)[None], np.asarray(candidates)[None])[0]

    def cross_many(self, queries: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """(b, harmonics - 1, rows) query records, (b, m, harmonics - 1, rows) records of each
        query's candidates -> (b, m, harmonics - 1) cross-spectra ``sum_rows q conj(r)``."""
        q = np.conj(np.asarray(queries, dtype=np.complex64))
        # per query and harmonic h: conj(r[:, h, :] @ conj(q[h, :])), one batched product
        # over strided views of the records (conjugating the few results, not the records)
        c = np.asarray(candidates, dtype=np.complex64).transpose(0, 2, 1, 3)
        return np.conj(np.matmul(c, q[:, :, :, None])[:, :, :, 0].transpose(0, 2, 1))

    def cross_gathered(self, queries: np.ndarray, records: np.ndarray,
                       picks: np.ndarray) -> np.ndarray:
        """:meth:`cross_many` of ``records[picks]``: (b, harmonics - 1, rows) query records,
        (n, harmonics - 1, rows) records, (b, m) indices of each query's candidates -> (b, m,
        harmonics - 1), every value as :meth:`cross_many` gives it. One query's candidates are
        gathered and multiplied at a time: they stay in the cache between the two (50
        candidates' records are 1.4 MB; a block's, gathered at once, were not)."""
        out = np.empty((*picks.shape, self.harmonics - 1), dtype=np.complex64)
        for i in range(len(picks)):
            out[i] = self.cross_many(queries[i:i + 1], records[picks[i:i + 1]])[0]
        return out

    def distances(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Verified distances ``2 - 2 max_theta c(theta)`` of the query to each candidate:
        the best of a coarse grid of rotations, refined by two Newton steps on ``c``."""
        return self.distances_many(np.asarray(query)[None], np.asarray(candidates)[None])[0]

    def distances_many(self, queries: np.ndarray, candidates: np.ndarray,
                       keep: int | None = None) -> np.ndarray:
        """:meth:`distances` of a block: (b, harmonics - 1, rows) queries, (b, m, harmonics - 1,
        rows) their candidates' records -> (b, m); every value as :meth:`distances` gives it.

        ``keep``: only each query's ``keep`` nearest candidates are wanted exactly. The
        refinement can raise ``c`` above its best grid value by at most
        ``sum_k k^2 |X_k| (pi / G)^2 / 2`` (half the curvature bound times the squared half
        grid step), so a candidate whose grid value plus that bound stays below the
        ``keep``-th best grid value cannot be among the nearest ``keep``: it is left at its
        grid value (its distance is then an upper bound, still beyond the ``keep`` nearest),
        and the ``keep`` nearest come out exactly as without ``keep``.
        """
        return self.distances_of_cross(self.cross_many(queries, candidates), keep)

    def distances_of_cross(self, cross: np.ndarray, keep: int | None = None) -> np.ndarray:
        """:meth:`distances_many` from the (b, m, harmonics - 1) cross-spectra of the queries
        with their candidates (:meth:`cross_many`, :meth:`cross_gathered`)."""
        b, m, h = cross.shape
        cross = cross.reshape(b * m, h)
        spectrum = np.zeros((b * m, _GRID // 2 + 1), dtype=np.complex64)
        spectrum[:, 1:h + 1] = np.conj(cross)
        # the real inverse transform (unscaled) of conj(X) is
        # 2 Re sum_k X_k exp(-j 2 pi k m / G) = 2 c(theta_m) at theta_m = 2 pi m / G
        values = fft.irfft(spectrum, n=_GRID, axis=1, norm="forward")
        values *= 0.5
        theta = 2.0 * np.pi * np.argmax(values, axis=1) / _GRID
        best = values.max(axis=1).astype(np.float64)
        k = np.arange(1, h + 1, dtype=np.float64)
        re, im = _parts(cross)
        value = best.copy()
        rows = np.arange(b * m)
        if keep is not None and keep < m:
            rise = 0.5 * (np.pi / _GRID) ** 2 * (np.sqrt(re * re + im * im) * (k * k)).sum(1)
            grid = best.reshape(b, m)
            kth = -np.partition(-grid, keep - 1, axis=1)[:, keep - 1]
            rows = np.flatnonzero((grid + rise.reshape(b, m)) >= kth[:, None])
            re, im, theta = re[rows], im[rows], theta[rows]
        for _ in range(2):
            first, second = _slopes(re, im, theta, k)
            step = np.where(second < 0, -first / np.where(second < 0, second, -1.0), 0.0)
            theta = theta + np.clip(step, -np.pi / _GRID, np.pi / _GRID)
        value[rows] = np.maximum(_value(re, im, theta, k), best[rows])
        return np.maximum(2.0 - 2.0 * value, 0.0).reshape(b, m)

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw, radians in (-pi, pi], from two records."""
        return float(self.headings_many(np.asarray(query)[None],
                                        np.asarray(reference)[None, None])[0, 0])

    def headings_rad(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """(harmonics - 1, rows) query record, (m, harmonics - 1, rows) records -> (m,) the
        query's heading relative to each, radians in (-pi, pi] (:meth:`headings_many`)."""
        return self.headings_many(np.asarray(query)[None], np.asarray(candidates)[None])[0]

    def headings_many(self, queries: np.ndarray, references: np.ndarray) -> np.ndarray:
        """:meth:`heading_rad` of a block: (b, harmonics - 1, rows) queries, (b, m,
        harmonics - 1, rows) references -> (b, m) radians in (-pi, pi].

        The maximiser of ``c(theta)`` over the first harmonics, as
        :func:`appmap.descriptors.maximise_trig_poly` finds it (the best of a 2048-point grid,
        then up to four Newton steps that stay within one grid step), for all pairs at once.
        """
        h = self.heading_harmonics - 1
        q = np.asarray(queries)[:, None, :h]
        r = np.asarray(references)[:, :, :h]
        qr, qi = _parts(q)
        rr, ri = _parts(r)
        # sum_rows q conj(r), in real arithmetic (see _parts)
        re = np.sum(qr * rr + qi * ri, axis=3)            # (b, m, h)
        im = np.sum(qi * rr - qr * ri, axis=3)
        cross = np.empty(re.shape, dtype=np.complex128)
        cross.real, cross.imag = re, im
        b, m = cross.shape[:2]
        cross = cross.reshape(b * m, h)
        spectrum = np.zeros((b * m, _HEADING_GRID // 2 + 1), dtype=np.complex128)
        spectrum[:, 1:h + 1] = np.conj(cross)
        values = fft.irfft(spectrum, n=_HEADING_GRID, axis=1, norm="forward")  # 2 c
        step = 2.0 * math.pi / _HEADING_GRID
        theta0 = step * np.argmax(values, axis=1)
        f = np.arange(1, h + 1, dtype=np.float64)
        theta = theta0.copy()
        active = np.ones(b * m, dtype=bool)
        re, im = re.reshape(b * m, h), im.reshape(b * m, h)
        for _ in range(4):
            first, second = _slopes(re, im, theta, f)
            safe = np.where(second < 0.0, second, -1.0)
            delta = -first / safe
            new = theta + delta
            move = active & (second < 0.0) & (np.abs(new - theta0) <= step)
            theta = np.where(move, new, theta)
            active = move & (np.abs(delta) >= 1e-12)
        theta = np.remainder(theta + math.pi, 2.0 * math.pi) - math.pi   # [-pi, pi)
        theta[theta == -math.pi] = math.pi
        theta[~np.any(cross, axis=1)] = 0.0
        return theta.reshape(b, m)


def _parts(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary parts of ``z`` as contiguous float64 arrays.

    The sums here are taken in real arithmetic: numpy multiplies complex arrays on more than
    one code path (with or without fused multiply-adds, chosen by the array's size, as when a
    large temporary is reused in place), so a complex product could differ in the last digit
    between a block of frames and a frame alone; a real product or sum is rounded once,
    whatever the path.
    """
    return (np.ascontiguousarray(z.real, dtype=np.float64),
            np.ascontiguousarray(z.imag, dtype=np.float64))


def _value(re: np.ndarray, im: np.ndarray, theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    """c(theta) = sum_k Re(X_k exp(-j k theta)) per row of (n, h) parts ``re``, ``im``."""
    angle = theta[:, None] * k[None, :]
    return (re * np.cos(angle) + im * np.sin(angle)).sum(axis=1)


def _slopes(re: np.ndarray, im: np.ndarray, theta: np.ndarray, k: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives of c(theta) (see :func:`_value`), per row."""
    angle = theta[:, None] * k[None, :]
    cos, sin = np.cos(angle), np.sin(angle)
    real = re * cos + im * sin          # Re(X_k exp(-j k theta))
    imag = im * cos - re * sin          # Im(X_k exp(-j k theta))
    return (imag * k).sum(axis=1), -(real * (k * k)).sum(axis=1)
