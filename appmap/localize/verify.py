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

The heading (:meth:`SpectralVerifier.headings_many`) is found in two stages: the maximiser of
``c`` over all the record's harmonics, then a refinement over azimuth sectors. The query's
panorama is cut into ``SECTORS`` overlapping sectors; each sector's own best rotation near the
first one is measured, and the heading is the constant term of a least-absolute-deviations
fit ``t(phi) = theta + a sin(phi) + b cos(phi)`` of the sectors' rotations against their
azimuths. Why (docs/generalization.md, "Heading"):

* *a query away from its node sees near things turned* by parallax, ``a sin + b cos`` of the
  azimuth to first order; the whole panorama's correlation reads part of that as heading (on
  the simulator's 50 cm grid: 8 % of the correct matches off by more than 2 degrees), the fit
  takes it out;
* *under other lighting some sectors change* (a lit lamp, a dark window, a shadow): the whole
  panorama's correlation is pulled towards them, or to a wrong peak entirely when its low
  harmonics are dominated by the light (the simulator's night: 25-60 % within 2 degrees); in
  the fit they are outliers. A surface lit from the other side reverses its contrast: its
  sector is aligned where its correlation is most negative.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from appmap import fft

__all__ = ["HARMONICS", "HEADING_HARMONICS", "SECTORS", "SHORTLIST", "SpectralVerifier"]

#: Harmonics of the record (k = 1 .. HARMONICS - 1).
HARMONICS = 64
#: Harmonics the heading is measured on (k = 1 .. HEADING_HARMONICS - 1): all of the record's.
HEADING_HARMONICS = HARMONICS
#: Candidates of the descriptor search that are verified.
SHORTLIST = 50
#: Points of the coarse search of the best rotation (0.7 degrees apart).
_GRID = 512
#: Points of the coarse search of the heading (0.18 degrees apart).
_HEADING_GRID = 2048
#: Azimuth sectors the heading is refined over (11.25 degrees apart; docs/generalization.md).
SECTORS = 32
#: Sector spacing over the standard deviation of a sector's Gaussian window.
_SECTOR_WIDTH = 1.2
#: Points of the search of each sector's rotation (0.35 degrees apart).
_SECTOR_GRID = 1024
#: Fewest sectors with a rotation of their own for the fit (it has three parameters).
_MIN_SECTORS = 4
#: Reweighting steps of the least-absolute-deviations fit.
_LAD_STEPS = 10
#: Smallest residual the reweighting divides by (radians: 0.006 degrees).
_LAD_FLOOR = 1e-4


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

        Two stages, for all pairs at once (each pair's value is the same alone or in a block):

        1. *coarse*: the maximiser of ``c(theta)`` over the first ``heading_harmonics - 1``
           harmonics (the best of a 2048-point grid, then up to four Newton steps that stay
           within one grid step, as :func:`appmap.descriptors.maximise_trig_poly` finds it);
        2. *sectors* (:func:`_sector_refine`): the query's panorama is cut into ``SECTORS``
           azimuth sectors by Gaussian windows; each sector's own best rotation near the coarse
           one is found, and the heading is the constant term of a least-absolute-deviations fit
           ``t(phi) = theta + a sin(phi) + b cos(phi)`` of the sectors' rotations ``t`` against
           their azimuths ``phi``. A sector whose content the other lighting changed (a lamp, a
           dark window, a shadow) is an outlier the fit ignores, where the whole-panorama
           correlation is pulled towards it; and a small translation of the query from the
           node turns near things by ``a sin(phi) + b cos(phi)`` to first order (parallax),
           which the fit absorbs instead of reading it as heading.
        """
        h = self.heading_harmonics - 1
        q = np.asarray(queries)[:, :h]
        r = np.asarray(references)[:, :, :h]
        b, m, _, rows = r.shape
        # sum_rows q conj(r), in real arithmetic (see _parts): per pair and harmonic, the
        # product of [[qr, qi], [qi, -qr]] (2, 2 rows) by [rr, ri] (2 rows,), one per pair
        # and harmonic (stacked), so the same alone or in a block
        pair = np.empty((b, 1, h, 2, 2 * rows))
        pair[:, 0, :, 0, :rows], pair[:, 0, :, 0, rows:] = q.real, q.imag
        pair[:, 0, :, 1, :rows], pair[:, 0, :, 1, rows:] = q.imag, -q.real
        ref = np.empty((b, m, h, 2 * rows, 1))
        ref[..., :rows, 0], ref[..., rows:, 0] = r.real, r.imag
        cross = np.matmul(pair, ref).reshape(b * m, h, 2)
        re, im = cross[..., 0], cross[..., 1]             # (b m, h)
        spectrum = np.zeros((b * m, _HEADING_GRID // 2 + 1), dtype=np.complex128)
        spectrum.real[:, 1:h + 1], spectrum.imag[:, 1:h + 1] = re, -im      # conj(cross)
        values = fft.irfft(spectrum, n=_HEADING_GRID, axis=1, norm="forward")  # 2 c
        step = 2.0 * math.pi / _HEADING_GRID
        theta0 = step * np.argmax(values, axis=1)
        f = np.arange(1, h + 1, dtype=np.float64)
        theta = theta0.copy()
        active = np.ones(b * m, dtype=bool)
        # c'(theta) and c''(theta) (as _slopes) as one product per pair of [cos, sin](k theta)
        # by [[k im, -k re], [-k^2 re, -k^2 im]]
        slopes = np.empty((b * m, 2, 2 * h))
        np.multiply(im, f, out=slopes[:, 0, :h])
        np.multiply(re, -f, out=slopes[:, 0, h:])
        np.multiply(re, -f * f, out=slopes[:, 1, :h])
        np.multiply(im, -f * f, out=slopes[:, 1, h:])
        trig = np.empty((b * m, 2 * h, 1))
        for _ in range(4):
            angle = np.multiply(theta[:, None], f)
            np.cos(angle, out=trig[:, :h, 0])
            np.sin(angle, out=trig[:, h:, 0])
            both = np.matmul(slopes, trig)
            first, second = both[:, 0, 0], both[:, 1, 0]
            safe = np.where(second < 0.0, second, -1.0)
            delta = -first / safe
            new = theta + delta
            move = active & (second < 0.0) & (np.abs(new - theta0) <= step)
            theta = np.where(move, new, theta)
            active = move & (np.abs(delta) >= 1e-12)
        theta = theta + _sector_refine(q, r, theta.reshape(b, m)).reshape(b * m)
        theta = np.remainder(theta + math.pi, 2.0 * math.pi) - math.pi   # [-pi, pi)
        theta[theta == -math.pi] = math.pi
        theta[~(np.any(re, axis=1) | np.any(im, axis=1))] = 0.0
        return theta.reshape(b, m)


def _sector_refine(queries: np.ndarray, references: np.ndarray, theta0: np.ndarray
                   ) -> np.ndarray:
    """The corrections (b, m) to add to the coarse headings ``theta0`` (b, m) of b query
    records (b, h, rows) against m references each (b, m, h, rows), from the rotations of
    azimuth sectors.

    Sector ``s`` is the query's panorama times ``w_s(phi) = exp(-(phi - phi_s)^2 / 2 sigma^2)``
    (``phi_s = 2 pi s / SECTORS``, ``sigma`` the spacing ``/ _SECTOR_WIDTH``, wrapped); in the
    spectrum that is a convolution with ``g_l exp(-j l phi_s)``, ``g_l = exp(-(l sigma)^2 / 2)``,
    so its cross-spectrum with the reference is

        X_s[k] = sum_l g_l exp(-j l phi_s) P_l[k],   P_l[k] = sum_rows q[k - l] conj(r[k])

    (``q[-k] = conj(q[k])``, ``q[0] = 0``, no harmonic above the record's). Each sector's
    correlation ``c_s(theta) = Re sum_k X_s[k] exp(-j k theta)`` is searched within one
    spacing of ``theta0`` for its largest *magnitude* (a 1024-point grid, then the vertex of
    the parabola through the best point and its neighbours): a surface lit from the other side
    reverses its contrast (the simulator's night against a day map: sectors correlated -0.7 at
    the true heading), and its rotation is then where the correlation is most negative; the
    most positive one lies where an edge of the other polarity lines up, degrees away. A
    sector whose extremum lies on the edge of the range has no rotation of its own and is left
    out. The correction is the constant term of the least-absolute-deviations
    fit (iteratively reweighted least squares) of the sectors' rotations less ``theta0`` by
    ``[1, sin phi_s, cos phi_s]``; with fewer than ``_MIN_SECTORS`` sectors, none.

    Every product is one per pair (stacked, never one over rows of several pairs: OpenBLAS
    rounds a product's tile edges by its size), so that a pair's value is the same alone or in
    a block; the pairs are taken a few queries at a time, so that their products stay in the
    cache.
    """
    b, m, h, rows = references.shape
    if b == 0 or m == 0:
        return np.zeros((b, m))
    tables = _sector_tables(h)
    chunk = max(1, _SECTOR_CHUNK // m)
    t = np.empty((b, m, SECTORS))
    use = np.empty((b, m, SECTORS), dtype=bool)
    for start in range(0, b, chunk):
        stop = min(b, start + chunk)
        t[start:stop], use[start:stop] = _sector_chunk(
            queries[start:stop], references[start:stop], theta0[start:stop], tables)
    return _lad_constant(tables.centres, t.reshape(b * m, SECTORS),
                         use.reshape(b * m, SECTORS)).reshape(b, m)


#: Pairs of records whose sectors are refined together (their products stay in the cache).
_SECTOR_CHUNK = 24


class _SectorTables(NamedTuple):
    """What :func:`_sector_refine` computes once per number of harmonics ``h``."""

    neg: int                 # the query's negative harmonics -1 .. -neg enter (conj(q))
    band: np.ndarray         # (2 lags, h) where P_l[k] lies in a pair's flattened gram
    mix: np.ndarray          # (2 S, 2 lags): [[Re E, -Im E], [-Im E, -Re E]] of g_l e^-j l phi_s
    k: np.ndarray            # (h,) harmonics 1 .. h
    trig: np.ndarray         # (2 h, grid): [cos(k t); sin(k t)] on the rotations searched
    t_grid: np.ndarray       # (grid,) the rotations searched, less theta0
    limit: float             # their spacing
    centres: np.ndarray      # (S,) the sectors' azimuths


@functools.cache
def _sector_tables(h: int) -> _SectorTables:
    spacing = 2.0 * math.pi / SECTORS
    sigma = spacing / _SECTOR_WIDTH
    reach = int(math.ceil(3.5 / sigma))               # g_l < 0.3 % beyond
    lags = np.arange(-reach, reach + 1)
    g = np.exp(-0.5 * (lags * sigma) ** 2)
    centres = spacing * np.arange(SECTORS)
    e_re = g * np.cos(np.outer(centres, lags))          # (S, lags): g_l exp(-j l phi_s)
    e_im = -g * np.sin(np.outer(centres, lags))
    # the gram's columns are Re sum_rows q[a] conj(r[k]) (0 .. h - 1) and its negated
    # imaginary part (h .. 2h - 1): X_re = e_re P_re - e_im P_im, X_im = e_re P_im + e_im P_re
    mix = np.block([[e_re, e_im], [e_im, -e_re]])
    neg = min(reach - 1, h)
    harmonic = np.arange(1, h + 1)[None, :] - lags[:, None]      # a = k - l, (lags, h)
    inside = (harmonic >= -neg) & (harmonic <= h)
    row = np.where(inside, harmonic + neg, neg)                  # harmonic 0: a row of zeros
    column = np.broadcast_to(np.arange(h), row.shape)
    band = np.concatenate([row * 2 * h + column, row * 2 * h + column + h])
    limit = 2.0 * math.pi / _SECTOR_GRID
    steps = int(spacing / limit)
    t_grid = limit * np.arange(-steps, steps + 1)
    k = np.arange(1, h + 1, dtype=np.float64)
    angle = np.outer(k, t_grid)
    trig = np.concatenate([np.cos(angle), np.sin(angle)])
    return _SectorTables(neg, band, mix, k, trig, t_grid, limit, centres)


def _sector_chunk(queries: np.ndarray, references: np.ndarray, theta0: np.ndarray,
                  tables: _SectorTables) -> tuple[np.ndarray, np.ndarray]:
    """The sectors' rotations less ``theta0`` and whether each has one of its own, (b, m, S)
    each, of (b, h, rows) queries against (b, m, h, rows) references."""
    b, m, h, rows = references.shape
    neg = tables.neg
    # the query's harmonics -neg .. h (row a + neg for harmonic a), the real parts beside the
    # imaginary ones, so that one real product gives sum_rows q conj(r)
    ext = np.zeros((b, 1, neg + h + 1, 2 * rows), dtype=np.float32)
    ext[:, 0, neg + 1:, :rows], ext[:, 0, neg + 1:, rows:] = queries.real, queries.imag
    if neg:
        ext[:, 0, :neg, :rows] = queries.real[:, neg - 1::-1]
        ext[:, 0, :neg, rows:] = -queries.imag[:, neg - 1::-1]
    ref = np.empty((b, m, 2 * h, 2 * rows), dtype=np.float32)  # [[rr, ri], [ri, -rr]]
    ref[:, :, :h, :rows], ref[:, :, :h, rows:] = references.real, references.imag
    ref[:, :, h:, :rows], ref[:, :, h:, rows:] = references.imag, -references.real
    # (b, m, neg + h + 1, 2h): Re and -Im of sum_rows q[a] conj(r[k])
    gram = np.matmul(ext, ref.transpose(0, 1, 3, 2))
    n = b * m
    band = np.take(gram.reshape(n, -1), tables.band, axis=1).astype(np.float64)
    x = np.matmul(tables.mix, band)                          # (n, 2S, h): X_re over X_im
    x_re, x_im = x[:, :SECTORS], x[:, SECTORS:]
    # each sector's correlation at theta0 + t, t on a grid within one spacing of theta0:
    # Re sum_k Y_s[k] exp(-j k t), Y_s[k] = X_s[k] exp(-j k theta0)
    angle = np.outer(theta0.reshape(n), tables.k)
    c0, s0 = np.cos(angle)[:, None], np.sin(angle)[:, None]
    y = np.empty((n, SECTORS, 2 * h))
    y[..., :h] = x_re * c0 + x_im * s0
    y[..., h:] = x_im * c0 - x_re * s0
    values = np.matmul(y, tables.trig)                       # (n, S, grid)
    grid = len(tables.t_grid)
    best = np.clip(np.argmax(np.abs(values), axis=2), 1, grid - 2)
    near = np.take_along_axis(values, best[..., None] + np.arange(-1, 2), axis=2)
    near *= np.sign(near[..., 1:2])
    before, peak, after = near[..., 0], near[..., 1], near[..., 2]
    # an extremum on the edge of the range is none of the sector's own; inside, the vertex of
    # the parabola through the best grid point and its neighbours
    use = (peak > before) & (peak >= after) & (peak > 0.0)
    curve = before - 2.0 * peak + after
    vertex = np.where(curve < 0.0, 0.5 * (before - after) / np.where(curve < 0.0, curve, -1.0),
                      0.0)
    t = tables.t_grid[best] + tables.limit * np.clip(vertex, -0.5, 0.5)
    return t.reshape(b, m, SECTORS), use.reshape(b, m, SECTORS)


def _lad_constant(phi: np.ndarray, t: np.ndarray, use: np.ndarray) -> np.ndarray:
    """The constant term of the least-absolute-deviations fit of ``t`` (n, S) by
    ``[1, sin phi, cos phi]`` over the entries ``use`` (n, S) of each row (iteratively
    reweighted least squares); 0 for a row of fewer than ``_MIN_SECTORS`` entries."""
    products, pick, basis = _lad_tables(tuple(phi))
    n, sectors = t.shape
    # every product is one per row (stacked), so that a row's fit does not depend on the
    # other rows: the same alone or in a block. Few numpy calls a step: with a frame's few
    # pairs their overhead is the cost
    weights = np.empty((n, 2, sectors))          # the weights, the weights times t
    weights[:, 0] = use
    t = np.where(use, t, 0.0)
    fitted = np.empty((n, 4, sectors))           # t over the basis: [1, -fit] @ it = residual
    fitted[:, 0], fitted[:, 1:] = t, basis
    coef = np.zeros((n, 1, 4))                   # [1, -fit]
    coef[:, 0, 0] = 1.0
    for _ in range(_LAD_STEPS):
        np.multiply(weights[:, 0], t, out=weights[:, 1])
        # (n, 24): the normal matrix N (row-major) and sum w t basis, and beside them
        sums = np.matmul(weights, products).reshape(n, 24)
        # the 3 x 3 systems are solved by their cofactors, all nine at once: N[a] N[b] -
        # N[c] N[d]; the right sides beside the first row of N, so that one product gives
        # cof @ rhs = det fit and cof @ N[0] = (det, 0, 0) (cof and N are symmetric)
        picked = sums[:, pick]                                               # (n, 42)
        quad = picked[:, :18] * picked[:, 18:36]
        cof = quad[:, :9] - quad[:, 9:]
        solved = np.matmul(cof.reshape(n, 3, 3), picked[:, 36:].reshape(n, 3, 2))
        det = solved[:, 0, 1]
        det = np.where(det <= 1e-12, np.inf, det)   # too few sectors: no fit (see below)
        np.divide(solved[:, :, 0], -det[:, None], out=coef[:, 0, 1:])
        residual = np.abs(np.matmul(coef, fitted)[:, 0])
        np.maximum(residual, _LAD_FLOOR, out=residual)
        np.divide(use, residual, out=weights[:, 0])
    return np.where(use.sum(axis=1) >= _MIN_SECTORS, -coef[:, 0, 1], 0.0)


@functools.cache
def _lad_tables(phi: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For :func:`_lad_constant` at the azimuths ``phi``: the products of the basis' rows
    (row-major) beside the basis, (S, 12); where the cofactors' factors and the right sides
    lie in the sums of its weights with them, (42,); the basis (3, S)."""
    phi = np.asarray(phi)
    basis = np.stack([np.ones_like(phi), np.sin(phi), np.cos(phi)])          # (3, S)
    terms = (basis[:, None, :] * basis[None, :, :]).reshape(9, -1)          # (9, S)
    products = np.ascontiguousarray(np.concatenate([terms, basis]).T)       # (S, 12)
    # cofactor j = N[a] N[b] - N[c] N[d] for the columns (a, b, c, d) of ``factors``
    factors = np.array([[4, 8, 5, 7], [5, 6, 3, 8], [3, 7, 4, 6], [2, 7, 1, 8], [0, 8, 2, 6],
                        [1, 6, 0, 7], [1, 5, 2, 4], [2, 3, 0, 5], [0, 4, 1, 3]]).T
    # (a, c), (b, d), then (rhs_i, N[0, i]) for each row i (rhs: sums 21 .. 23 of the row of
    # the weights times t)
    pick = np.concatenate([factors[0], factors[2], factors[1], factors[3],
                           [21, 0, 22, 1, 23, 2]])
    return products, pick, basis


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
