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
import threading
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

    def headings_gathered(self, queries: np.ndarray, records: np.ndarray,
                          picks: np.ndarray) -> np.ndarray:
        """:meth:`headings_many` of ``records[picks]``: (b, harmonics - 1, rows) queries,
        (n, harmonics - 1, rows) records, (b, m) indices of each query's references -> (b, m),
        every value as :meth:`headings_many` gives it; the references gathered a few queries
        at a time (a chunk's, not the whole block's)."""
        picks = np.asarray(picks)
        return self._headings(queries, picks.shape[:2], lambda part: records[picks[part]])

    def heading_and_parallax(self, query: np.ndarray, records: np.ndarray,
                             nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The query's heading relative to each of ``records[nodes]`` (as :meth:`heading_rad`
        gives it) and its rotational parallax against each (:meth:`parallax_gathered`), from
        one fit: (harmonics - 1, rows) query record, (n, harmonics - 1, rows) records, (m,)
        indices -> (m,) radians, (m, 2)."""
        nodes = np.asarray(nodes, dtype=np.int64)
        theta, parallax = self._headings(np.asarray(query)[None], (1, len(nodes)),
                                         lambda part: records[nodes[None][part]],
                                         with_parallax=True)
        return theta[0], parallax[0]

    def parallax_gathered(self, query: np.ndarray, records: np.ndarray,
                          nodes: np.ndarray) -> np.ndarray:
        """The query's rotational parallax against each of ``records[nodes]``: (harmonics -
        1, rows) query record, (n, harmonics - 1, rows) records, (m,) indices -> (m, 2), the
        sine and cosine terms ``(a, b)`` of the sectors' fit ``t(phi) = theta + a sin(phi) +
        b cos(phi)`` (:meth:`headings_many`), radians; NaN where the pair has too few sectors
        with a rotation of their own.

        A translation ``(dx, dy)`` of the query from the reference, in the query's frame,
        turns a point at azimuth ``phi`` and horizontal distance ``r`` by ``(dx sin(phi) -
        dy cos(phi)) / r`` to first order: ``(a, b)`` is ``(dx, -dy)`` times the scene's
        inverse depth (a mean over the sectors) and up to the azimuth's sense, so it gives the
        direction of the displacement between two frames without their depth
        (:mod:`appmap.mapping.posegraph`'s bearings).
        """
        return self.heading_and_parallax(query, records, nodes)[1]

    def headings_many(self, queries: np.ndarray, references: np.ndarray) -> np.ndarray:
        """:meth:`heading_rad` of a block: (b, harmonics - 1, rows) queries, (b, m,
        harmonics - 1, rows) references -> (b, m) radians in (-pi, pi].

        Two stages, for all pairs at once (each pair's value is the same alone or in a block):

        1. *coarse*: the maximiser of ``c(theta)`` over the first ``heading_harmonics - 1``
           harmonics (the best of a 2048-point grid, then up to four Newton steps that stay
           within one grid step, as :func:`appmap.descriptors.maximise_trig_poly` finds it);
        2. *sectors* (:func:`_chunk_headings`): the query's panorama is cut into ``SECTORS``
           azimuth sectors by Gaussian windows; each sector's own best rotation near the coarse
           one is found, and the heading is the constant term of a least-absolute-deviations fit
           ``t(phi) = theta + a sin(phi) + b cos(phi)`` of the sectors' rotations ``t`` against
           their azimuths ``phi``. A sector whose content the other lighting changed (a lamp, a
           dark window, a shadow) is an outlier the fit ignores, where the whole-panorama
           correlation is pulled towards it; and a small translation of the query from the
           node turns near things by ``a sin(phi) + b cos(phi)`` to first order (parallax),
           which the fit absorbs instead of reading it as heading.

        Records are complex64 (:meth:`records`); others are rounded to it first.
        """
        references = np.asarray(references, dtype=np.complex64)
        return self._headings(queries, references.shape[:2], lambda part: references[part])

    def _headings(self, queries: np.ndarray, shape: tuple[int, int], references,
                  with_parallax: bool = False):
        """:meth:`headings_many` of the queries against the (b, m) = ``shape`` references,
        ``references(part)`` those of the queries ``part`` (a slice); ``with_parallax``: and
        the (b, m, 2) parallax (:meth:`parallax_gathered`) of the same fit."""
        h = self.heading_harmonics - 1
        q = np.asarray(queries, dtype=np.complex64)[:, :h]
        b, m = shape
        if b == 0 or m == 0:
            return (np.zeros((b, m)), np.zeros((b, m, 2))) if with_parallax else np.zeros((b, m))
        tables = _sector_tables(h)
        theta = np.empty((b, m))
        blank = np.empty((b, m), dtype=bool)
        t = np.empty((b, m, SECTORS))
        use = np.empty((b, m, SECTORS), dtype=bool)
        # a few queries at a time, so that the pairs' arrays stay in the cache (and are reused)
        chunk = max(1, _SECTOR_CHUNK // m)
        for start in range(0, b, chunk):
            part = slice(start, min(b, start + chunk))
            r = np.asarray(references(part), dtype=np.complex64)[:, :, :h]
            theta[part], blank[part], t[part], use[part] = _chunk_headings(q[part], r, tables)
        n = b * m
        use = use.reshape(n, SECTORS)
        coef = _lad_fit(t.reshape(n, SECTORS), use, *tables.lad)
        theta = theta.reshape(n) + coef[:, 0]
        theta = np.remainder(theta + math.pi, 2.0 * math.pi) - math.pi   # [-pi, pi)
        theta[theta == -math.pi] = math.pi
        blank = blank.reshape(n)
        theta[blank] = 0.0
        if not with_parallax:
            return theta.reshape(b, m)
        parallax = np.full((n, 2), np.nan)
        good = ~blank & (use.sum(axis=1) >= _MIN_SECTORS)
        parallax[good] = coef[good, 1:]
        return theta.reshape(b, m), parallax.reshape(b, m, 2)


#: Pairs of records whose headings are found together (their arrays stay in the cache).
_SECTOR_CHUNK = 24


class _SectorTables(NamedTuple):
    """What :meth:`SpectralVerifier.headings_many` computes once per number of harmonics
    ``h``."""

    neg: int                 # the query's negative harmonics -1 .. -neg enter (conj(q))
    band: np.ndarray         # (2, lags, h) where P_l[k] lies in a pair's flattened gram
    band_w: np.ndarray       # (2, lags, 1): g_l, -g_l (for Re, Im of P_l from the gram's)
    folds: tuple             # (into m, from lags, add) slices: F_m = sum_{l = m mod S}
    k: np.ndarray            # (h,) harmonics 1 .. h
    trig: np.ndarray         # (2 h, grid): cos(k t), sin(k t) interleaved on the grid of t
    t_grid: np.ndarray       # (grid,) the rotations searched, less theta0
    limit: float             # their spacing
    centres: np.ndarray      # (S,) the sectors' azimuths
    lad: tuple               # _lad_tables(centres)


@functools.cache
def _sector_tables(h: int) -> _SectorTables:
    spacing = 2.0 * math.pi / SECTORS
    sigma = spacing / _SECTOR_WIDTH
    reach = int(math.ceil(3.5 / sigma))               # g_l < 0.3 % beyond
    lags = np.arange(-reach, reach + 1)
    g = np.exp(-0.5 * (lags * sigma) ** 2)
    centres = spacing * np.arange(SECTORS)
    neg = min(reach - 1, h)
    # X_s[k] = sum_l g_l exp(-j 2 pi l s / S) P_l[k] is the S-point DFT over m of
    # F_m[k] = sum_{l = m mod S} g_l P_l[k]. P_l[k] is gathered from the gram, whose columns
    # are Re sum_rows q[a] conj(r[k]) (0 .. h - 1) and its negated imaginary part
    # (h .. 2h - 1), row a + neg for harmonic a = k - l (harmonic 0: a row of zeros)
    harmonic = np.arange(1, h + 1)[None, :] - lags[:, None]      # a = k - l, (lags, h)
    inside = (harmonic >= -neg) & (harmonic <= h)
    row = np.where(inside, harmonic + neg, neg)
    column = np.broadcast_to(np.arange(h), row.shape)
    band = np.stack([row * 2 * h + column, row * 2 * h + column + h])   # (2, lags, h)
    band_w = np.stack([g, -g])[:, :, None]                              # Re P, Im P
    # lag l adds into m = l mod S: the lags 0 .. reach, then -reach .. -1, as slices
    if not reach < SECTORS <= 2 * reach + 1:
        raise ValueError(f"{SECTORS} sectors need lags up to {SECTORS - 1} (reach {reach})")
    wrap = SECTORS - reach                               # m of lag -reach
    folds = ((slice(0, reach + 1), slice(reach, None), False),
             (slice(wrap, reach + 1), slice(0, reach + 1 - wrap), True),
             (slice(reach + 1, None), slice(reach + 1 - wrap, reach), False))
    limit = 2.0 * math.pi / _SECTOR_GRID
    steps = int(spacing / limit)
    t_grid = limit * np.arange(-steps, steps + 1)
    k = np.arange(1, h + 1, dtype=np.float64)
    angle = np.outer(k, t_grid)
    trig = np.empty((2 * h, len(t_grid)))
    trig[0::2], trig[1::2] = np.cos(angle), np.sin(angle)
    return _SectorTables(neg, band, band_w, folds, k, trig, t_grid, limit, centres,
                         _lad_tables(centres))


def _chunk_headings(queries: np.ndarray, references: np.ndarray, tables: _SectorTables
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Of (b, h, rows) complex64 query records against (b, m, h, rows) references each: the
    coarse headings ``theta0`` (b, m), whether the pair has no cross-spectrum (b, m), the
    sectors' rotations less ``theta0`` and whether each has one of its own (b, m, S) each.

    Sector ``s`` is the query's panorama times ``w_s(phi) = exp(-(phi - phi_s)^2 / 2 sigma^2)``
    (``phi_s = 2 pi s / SECTORS``, ``sigma`` the spacing ``/ _SECTOR_WIDTH``, wrapped); in the
    spectrum that is a convolution with ``g_l exp(-j l phi_s)``, ``g_l = exp(-(l sigma)^2 / 2)``,
    so its cross-spectrum with the reference is

        X_s[k] = sum_l g_l exp(-j l phi_s) P_l[k],   P_l[k] = sum_rows q[k - l] conj(r[k])

    (``q[-k] = conj(q[k])``, ``q[0] = 0``, no harmonic above the record's): the ``SECTORS``-point
    DFT over ``m`` of ``F_m[k] = sum_{l = m mod SECTORS} g_l P_l[k]``. Each sector's
    correlation ``c_s(theta) = Re sum_k X_s[k] exp(-j k theta)`` is searched within one
    spacing of ``theta0`` for its largest *magnitude* (a 1024-point grid, then the vertex of
    the parabola through the best point and its neighbours): a surface lit from the other side
    reverses its contrast (the simulator's night against a day map: sectors correlated -0.7 at
    the true heading), and its rotation is then where the correlation is most negative; the
    most positive one lies where an edge of the other polarity lines up, degrees away. A
    sector whose extremum lies on the edge of the range has no rotation of its own. The
    heading is then ``theta0`` plus the constant term of the sectors' fit
    (:func:`_lad_fit`).

    Every product is one per pair (stacked, never one over rows of several pairs: OpenBLAS
    rounds a product's tile edges by its size), so that a pair's values are the same alone or
    in a block. The large arrays are the thread's scratch (:data:`_SCRATCH`).
    """
    b, m, h, rows = references.shape
    n = b * m
    scratch = _SCRATCH.array
    qv = _floats(queries)                          # (b, h, 2 rows): qr, qi interleaved
    rv = _floats(references)                       # (b, m, h, 2 rows): rr, ri interleaved
    # 1. coarse. sum_rows q conj(r) in float64 (a product of two float32 is exact in it): per
    # pair and harmonic, the product of [[qr, qi], [qi, -qr]] (interleaved, 2 rows) by
    # [rr, ri] (interleaved, the records' own layout)
    pair = scratch("pair", (b, 1, h, 2, 2 * rows), np.float64)
    pair[:, 0, :, 0] = qv
    pair[:, 0, :, 1, 0::2] = qv[..., 1::2]
    np.negative(qv[..., 0::2], out=pair[:, 0, :, 1, 1::2])
    wide = scratch("wide", (b, m, h, 2 * rows, 1), np.float64)
    np.copyto(wide[..., 0], rv)
    cross = np.matmul(pair, wide, out=scratch("cross", (b, m, h, 2, 1), np.float64))
    cross = cross.reshape(n, h, 2)
    re, im = cross[..., 0], cross[..., 1]             # (n, h)
    spectrum = scratch("spectrum", (n, _HEADING_GRID // 2 + 1), np.complex128)
    spectrum[:, 0] = 0.0
    spectrum[:, h + 1:] = 0.0
    spectrum.real[:, 1:h + 1] = re
    np.negative(im, out=spectrum.imag[:, 1:h + 1])   # conj(cross)
    values = fft.irfft(spectrum, n=_HEADING_GRID, axis=1, norm="forward",
                       out=scratch("coarse", (n, _HEADING_GRID), np.float64))   # 2 c
    step = 2.0 * math.pi / _HEADING_GRID
    theta0 = step * np.argmax(values, axis=1)
    f = tables.k
    theta = theta0.copy()
    active = np.ones(n, dtype=bool)
    # c'(theta) and -c''(theta) (as _slopes) as one product per pair of [cos, sin](k theta)
    # by [[k im, -k re], [k^2 re, k^2 im]]
    slopes = np.empty((n, 2, 2 * h))
    np.multiply(im, f, out=slopes[:, 0, :h])
    np.multiply(re, -f, out=slopes[:, 0, h:])
    np.multiply(re, f * f, out=slopes[:, 1, :h])
    np.multiply(im, f * f, out=slopes[:, 1, h:])
    trig = np.empty((n, 2 * h, 1))
    for _ in range(4):
        angle = np.multiply(theta[:, None], f)
        np.cos(angle, out=trig[:, :h, 0])
        np.sin(angle, out=trig[:, h:, 0])
        both = np.matmul(slopes, trig)
        first, curve = both[:, 0, 0], both[:, 1, 0]       # c', -c''
        peak = curve > 0.0
        delta = first / np.where(peak, curve, 1.0)        # the Newton step -c' / c''
        new = theta + delta
        move = active & peak & (np.abs(new - theta0) <= step)
        theta = np.where(move, new, theta)
        active = move & (np.abs(delta) >= 1e-12)
        if not active.any():             # no pair moves again
            break
    blank = ~np.any(cross.reshape(n, 2 * h), axis=1)
    # 2. sectors. The query's harmonics -neg .. h (row a + neg for harmonic a), the real parts
    # beside the imaginary ones, so that one real product per pair gives sum_rows q conj(r)
    # (in float32, as the first implementation: the same products in the same order)
    neg = tables.neg
    ext = np.empty((b, 1, neg + h + 1, 2 * rows), dtype=np.float32)
    ext[:, 0, neg] = 0.0                                           # harmonic 0
    ext[:, 0, neg + 1:].reshape(b, h, 2, rows)[...] = qv.reshape(b, h, rows, 2).swapaxes(2, 3)
    if neg:
        ext[:, 0, :neg, :rows] = ext[:, 0, 2 * neg:neg:-1, :rows]
        np.negative(ext[:, 0, 2 * neg:neg:-1, rows:], out=ext[:, 0, :neg, rows:])
    ref = scratch("ref", (b, m, 2 * h, 2 * rows), np.float32)   # [[rr, ri], [ri, -rr]]
    ref[:, :, :h].reshape(b, m, h, 2, rows)[...] = rv.reshape(b, m, h, rows, 2).swapaxes(3, 4)
    ref[:, :, h:, :rows] = rv[..., 1::2]
    np.negative(rv[..., 0::2], out=ref[:, :, h:, rows:])
    # (b, m, neg + h + 1, 2h): Re and -Im of sum_rows q[a] conj(r[k])
    gram = np.matmul(ext, ref.transpose(0, 1, 3, 2),
                     out=scratch("gram", (b, m, neg + h + 1, 2 * h), np.float32))
    # F_m[k] (see _sector_tables), turned by exp(-j k theta0), then its DFT over m: the
    # sectors' cross-spectra Y_s[k] = X_s[k] exp(-j k theta0)
    lags = tables.band.shape[1]
    band = np.take(gram.reshape(n, -1), tables.band, axis=1, mode="clip",   # valid indices
                   out=scratch("band", (n, 2, lags, h), np.float32))
    weighted = np.multiply(band, tables.band_w, out=scratch("weighted", band.shape, np.float64))
    y = scratch("y", (n, SECTORS, h), np.complex128)
    folded = y.view(np.float64).reshape(n, SECTORS, h, 2).transpose(0, 3, 1, 2)  # Re F, Im F
    for into, source, add in tables.folds:
        if add:
            folded[:, :, into] += weighted[:, :, source]
        else:
            folded[:, :, into] = weighted[:, :, source]
    # (one complex product per pair and sector over the harmonics, the same path for every
    # element whatever the block: the arrays' innermost axis is always the h harmonics)
    y *= np.exp(np.multiply.outer(theta, -1j * f))[:, None]
    y = fft.fft(y, axis=1, overwrite_x=True)
    # each sector's correlation at theta + t, t on a grid within one spacing of theta:
    # Re sum_k Y_s[k] exp(-j k t)
    grid = len(tables.t_grid)
    values = np.matmul(y.view(np.float64).reshape(n, SECTORS, 2 * h), tables.trig,
                       out=scratch("values", (n, SECTORS, grid), np.float64))
    best = np.argmax(np.abs(values, out=scratch("size", values.shape, np.float64)), axis=2)
    np.clip(best, 1, grid - 2, out=best)
    at = best + np.arange(0, n * SECTORS * grid, grid).reshape(n, SECTORS)
    near = np.take(values, at[..., None] + _NEIGHBOURS)               # (n, S, 3)
    near *= np.sign(near[..., 1:2])
    before, peak, after = near[..., 0], near[..., 1], near[..., 2]
    # an extremum on the edge of the range is none of the sector's own; inside, the vertex of
    # the parabola through the best grid point and its neighbours
    use = (peak > before) & (peak >= after) & (peak > 0.0)
    curve = before - 2.0 * peak + after
    vertex = np.where(curve < 0.0, 0.5 * (before - after) / np.where(curve < 0.0, curve, -1.0),
                      0.0)
    t = tables.t_grid[best] + tables.limit * np.clip(vertex, -0.5, 0.5)
    return (theta.reshape(b, m), blank.reshape(b, m), t.reshape(b, m, SECTORS),
            use.reshape(b, m, SECTORS))


class _Scratch(threading.local):
    """Arrays of the verification reused from one call to the next, per thread: allocated
    anew, their few MB of temporaries cost more than the arithmetic (the memory's pages are
    mapped and zeroed again each call). Each buffer grows to the largest block asked of it, up
    to ``_SCRATCH_BYTES`` (an array beyond is allocated as usual): for chunks of
    ``_SECTOR_CHUNK`` pairs, about 10 MB in all."""

    def __init__(self) -> None:
        self.buffers: dict[tuple[str, type], np.ndarray] = {}
        self.views: dict[tuple[str, tuple[int, ...], type], np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        """An uninitialised array of ``shape``: the buffer ``name`` of ``dtype``."""
        view = self.views.get((name, shape, dtype))
        if view is None:
            size = math.prod(shape)
            if size * np.dtype(dtype).itemsize > _SCRATCH_BYTES:
                return np.empty(shape, dtype)
            if len(self.views) > 512:        # shapes seen once: forget them
                self.views = {}
            buffer = self.buffers.get((name, dtype))
            if buffer is None or buffer.size < size:
                buffer = self.buffers[name, dtype] = np.empty(size, dtype)
                self.views = {key: v for key, v in self.views.items()
                              if key[0] != name or key[2] != dtype}
            view = self.views[name, shape, dtype] = buffer[:size].reshape(shape)
        return view


#: Largest array kept as scratch (bytes): a chunk's largest is 1.4 MB, the fit's of 192 pairs
#: 2.1 MB (one frame against many references gets its arrays anew).
_SCRATCH_BYTES = 9 << 18
_SCRATCH = _Scratch()


def _floats(z: np.ndarray) -> np.ndarray:
    """A complex64 array's real and imaginary parts interleaved along its last axis (float32,
    a view where it can be)."""
    if z.strides[-1] != z.itemsize:
        z = np.ascontiguousarray(z)
    return z.view(np.float32)


#: The best grid point's neighbours and itself.
_NEIGHBOURS = np.arange(-1, 2)


def _lad_fit(t: np.ndarray, use: np.ndarray, products: np.ndarray, basis: np.ndarray
             ) -> np.ndarray:
    """(n, 3) the coefficients (constant, sine, cosine) of the least-absolute-deviations fit of
    ``t`` (n, S) by ``[1, sin phi, cos phi]`` over the entries ``use`` (n, S) of each row
    (iteratively reweighted least squares); zero for a row of fewer than ``_MIN_SECTORS``
    entries. ``products``, ``basis``: :func:`_lad_tables` of the azimuths ``phi``."""
    n, sectors = t.shape
    # every product is one per row (stacked), so that a row's fit does not depend on the
    # other rows: the same alone or in a block. Few numpy calls a step: with a frame's few
    # pairs their overhead is the cost. Per row and sector, what the weighted sums are of:
    # the factors of the normal matrix N's cofactors, and beside each right side N's first row
    # (see _lad_tables), zero where the sector is not used
    t = np.where(use, t, 0.0)
    table = np.multiply(use[:, :, None], products,                      # (n, S, 42)
                        out=_SCRATCH.array("lad", (n, sectors, products.shape[1]), np.float64))
    np.multiply(t[:, :, None], basis.T, out=table[:, :, 36::2])          # rhs: t basis
    fitted = np.empty((n, 4, sectors))           # t over minus the basis: [1, fit] @ it
    fitted[:, 0], fitted[:, 1:] = t, -basis
    coef = np.zeros((n, 1, 4))                   # [1, fit]
    coef[:, 0, 0] = 1.0
    weights = np.ones((n, 1, sectors))
    for _ in range(_LAD_STEPS):
        sums = np.matmul(weights, table)[:, 0]                               # (n, 42)
        # the 3 x 3 systems solved by their cofactors, all nine at once: N[a] N[b] - N[c]
        # N[d]; the right sides beside the first row of N, so that one product gives
        # cof @ rhs = det fit and cof @ N[0] = (det, 0, 0) (cof and N are symmetric)
        quad = sums[:, :18] * sums[:, 18:36]
        cof = quad[:, :9] - quad[:, 9:]
        solved = np.matmul(cof.reshape(n, 3, 3), sums[:, 36:].reshape(n, 3, 2))
        det = solved[:, 0, 1]
        det = np.where(det <= 1e-12, np.inf, det)   # too few sectors: no fit (see below)
        np.divide(solved[:, :, 0], det[:, None], out=coef[:, 0, 1:])
        residual = np.abs(np.matmul(coef, fitted)[:, 0])
        np.maximum(residual, _LAD_FLOOR, out=residual)
        np.divide(1.0, residual, out=weights[:, 0])
    return np.where((use.sum(axis=1) >= _MIN_SECTORS)[:, None], coef[:, 0, 1:], 0.0)


def _lad_tables(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For :func:`_lad_fit` at the azimuths ``phi``: per sector, the factors of the
    cofactors (a product of two of the basis' rows each) and, at the odd columns from 37 on,
    the first row of the normal matrix (the even ones, for the right sides, are zero), (S, 42);
    the basis (3, S)."""
    phi = np.asarray(phi)
    basis = np.stack([np.ones_like(phi), np.sin(phi), np.cos(phi)])          # (3, S)
    terms = (basis[:, None, :] * basis[None, :, :]).reshape(9, -1)          # (9, S)
    # cofactor j = N[a] N[b] - N[c] N[d] for the columns (a, b, c, d) of ``factors``
    factors = np.array([[4, 8, 5, 7], [5, 6, 3, 8], [3, 7, 4, 6], [2, 7, 1, 8], [0, 8, 2, 6],
                        [1, 6, 0, 7], [1, 5, 2, 4], [2, 3, 0, 5], [0, 4, 1, 3]]).T
    # (a, c), (b, d), then (rhs_i, N[0, i]) for each row i
    pick = np.concatenate([factors[0], factors[2], factors[1], factors[3]])
    products = np.zeros((len(phi), 42))
    products[:, :36] = terms[pick].T
    products[:, 37::2] = terms[:3].T
    return products, basis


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
