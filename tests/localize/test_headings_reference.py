"""The verifier's headings against the implementation they were first written as (kept here
as the reference, commit 3920d02): the same to 1e-6 rad on seeded synthetic pairs, and each
pair's value the same alone as in blocks of any size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap import fft
from appmap.localize.verify import (
    _LAD_FLOOR,
    _LAD_STEPS,
    _MIN_SECTORS,
    _SECTOR_GRID,
    _SECTOR_WIDTH,
    _HEADING_GRID,
    SECTORS,
    SpectralVerifier,
)
from benchmarks.bench_headings import pairs


def reference_headings(verifier: SpectralVerifier, queries: np.ndarray,
                       references: np.ndarray) -> np.ndarray:
    """SpectralVerifier.headings_many as it was (commit 3920d02)."""
    h = verifier.heading_harmonics - 1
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
    shape = (b * m, h, qr.shape[-1])
    theta = theta + _reference_sector_refine(
        np.broadcast_to(qr, (b, m) + qr.shape[2:]).reshape(shape),
        np.broadcast_to(qi, (b, m) + qi.shape[2:]).reshape(shape),
        rr.reshape(shape), ri.reshape(shape), theta)
    theta = np.remainder(theta + math.pi, 2.0 * math.pi) - math.pi   # [-pi, pi)
    theta[theta == -math.pi] = math.pi
    theta[~np.any(cross, axis=1)] = 0.0
    return theta.reshape(b, m)


def _reference_sector_refine(qr: np.ndarray, qi: np.ndarray, rr: np.ndarray, ri: np.ndarray,
                   theta0: np.ndarray) -> np.ndarray:
    """verify._sector_refine as it was (commit 3920d02)."""
    n, h, rows = qr.shape
    if n == 0:
        return np.zeros(0)
    spacing = 2.0 * math.pi / SECTORS
    sigma = spacing / _SECTOR_WIDTH
    reach = int(math.ceil(3.5 / sigma))               # g_l < 0.3 % beyond
    lags = np.arange(-reach, reach + 1)
    g = np.exp(-0.5 * (lags * sigma) ** 2)
    # the query's harmonics 1 - reach .. h + reach (index a + reach - 1 for harmonic a), the
    # real parts beside the imaginary ones, so that one real product gives sum_rows q conj(r)
    span = h + 2 * reach
    ext = np.zeros((n, span, 2 * rows), dtype=np.float32)
    ext[:, reach:reach + h, :rows], ext[:, reach:reach + h, rows:] = qr, qi
    neg = min(reach - 1, h)                             # harmonics -1 .. -neg: conj(q)
    if neg:
        ext[:, reach - 1 - neg:reach - 1, :rows] = qr[:, neg - 1::-1]
        ext[:, reach - 1 - neg:reach - 1, rows:] = -qi[:, neg - 1::-1]
    ref = np.empty((n, 2 * rows, 2 * h), dtype=np.float32)   # [[rr, ri], [ri, -rr]]^T
    ref[:, :rows, :h], ref[:, rows:, :h] = rr.transpose(0, 2, 1), ri.transpose(0, 2, 1)
    ref[:, :rows, h:], ref[:, rows:, h:] = ri.transpose(0, 2, 1), -rr.transpose(0, 2, 1)
    # (n, span, 2h): Re and Im of sum_rows q[a] conj(r[k]) (Im = sum qi rr - qr ri)
    gram = np.matmul(ext, ref).astype(np.float64)
    # P_l[k] = gram[k - l + reach - 1, k], real and imaginary parts
    index = (np.arange(1, h + 1)[None, :] - lags[:, None] + reach - 1)        # (lags, h)
    column = np.broadcast_to(np.arange(h), index.shape)
    p_re, p_im = gram[:, index, column], -gram[:, index, column + h]          # (n, lags, h)
    centres = spacing * np.arange(SECTORS)
    e_re = g * np.cos(np.outer(centres, lags))          # (S, lags): g_l exp(-j l phi_s)
    e_im = -g * np.sin(np.outer(centres, lags))
    x_re = np.matmul(e_re, p_re) - np.matmul(e_im, p_im)   # (n, S, h)
    x_im = np.matmul(e_re, p_im) + np.matmul(e_im, p_re)
    # each sector's correlation at theta0 + t, t on a grid within one spacing of theta0:
    # Re sum_k Y_s[k] exp(-j k t), Y_s[k] = X_s[k] exp(-j k theta0)
    k = np.arange(1, h + 1, dtype=np.float64)
    c0, s0 = np.cos(np.outer(theta0, k))[:, None], np.sin(np.outer(theta0, k))[:, None]
    y_re, y_im = x_re * c0 + x_im * s0, x_im * c0 - x_re * s0
    limit = 2.0 * math.pi / _SECTOR_GRID
    steps = int(spacing / limit)
    t_grid = limit * np.arange(-steps, steps + 1)
    angle = np.outer(k, t_grid)
    values = np.matmul(y_re, np.cos(angle)) + np.matmul(y_im, np.sin(angle))  # (n, S, grid)
    best = np.clip(np.argmax(np.abs(values), axis=2), 1, len(t_grid) - 2)
    sign = np.sign(np.take_along_axis(values, best[..., None], axis=2))
    peak = sign[..., 0] * np.take_along_axis(values, best[..., None], axis=2)[..., 0]
    before = sign[..., 0] * np.take_along_axis(values, best[..., None] - 1, axis=2)[..., 0]
    after = sign[..., 0] * np.take_along_axis(values, best[..., None] + 1, axis=2)[..., 0]
    # an extremum on the edge of the range is none of the sector's own; inside, the vertex of
    # the parabola through the best grid point and its neighbours
    use = (peak > before) & (peak >= after) & (peak > 0.0)
    curve = before - 2.0 * peak + after
    vertex = np.where(curve < 0.0, 0.5 * (before - after) / np.where(curve < 0.0, curve, -1.0),
                      0.0)
    t = t_grid[best] + limit * np.clip(vertex, -0.5, 0.5)
    return _reference_lad_constant(centres, t, use)


def _reference_lad_constant(phi: np.ndarray, t: np.ndarray, use: np.ndarray) -> np.ndarray:
    """verify._lad_constant as it was (commit 3920d02)."""
    basis = np.stack([np.ones_like(phi), np.sin(phi), np.cos(phi)])          # (3, S)
    outer = (basis[:, None, :] * basis[None, :, :]).reshape(9, -1).T         # (S, 9)
    weight = use.astype(np.float64)
    t = np.where(use, t, 0.0)
    fit = np.zeros((len(t), 3))
    # every product is one per row ((1, S) by (S, .)), so that a row's fit does not depend on
    # the other rows: the same alone or in a block. The 3 x 3 systems are solved by their
    # cofactors, all nine of a flattened (row-major) matrix N at once: N[a] N[b] - N[c] N[d]
    # for the columns (a, b, c, d) of ``i``
    i = np.array([[4, 8, 5, 7], [5, 6, 3, 8], [3, 7, 4, 6], [2, 7, 1, 8], [0, 8, 2, 6],
                  [1, 6, 0, 7], [1, 5, 2, 4], [2, 3, 0, 5], [0, 4, 1, 3]]).T
    for _ in range(_LAD_STEPS):
        normal = np.matmul(weight[:, None], outer)[:, 0]                      # (n, 9)
        rhs = np.matmul((weight * t)[:, None], basis.T)                       # (n, 1, 3)
        cof = normal[:, i[0]] * normal[:, i[1]] - normal[:, i[2]] * normal[:, i[3]]
        det = np.sum(normal[:, :3] * cof[:, :3], axis=1)
        det[det <= 1e-12] = np.inf          # too few sectors: no fit (see below)
        fit = np.matmul(rhs, cof.reshape(-1, 3, 3))[:, 0] / det[:, None]     # (n, 3)
        residual = np.abs(t - np.matmul(fit[:, None], basis)[:, 0])
        weight = use / np.maximum(residual, _LAD_FLOOR)
    return np.where(use.sum(axis=1) >= _MIN_SECTORS, fit[:, 0], 0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_headings_agree_with_the_reference(seed: int) -> None:
    verifier = SpectralVerifier()
    q, r = pairs(40, 3, seed=seed)
    expected = reference_headings(verifier, q, r)
    got = verifier.headings_many(q, r)
    assert got.shape == expected.shape == (40, 3)
    difference = np.abs(np.remainder(got - expected + math.pi, 2 * math.pi) - math.pi)
    assert difference.max() < 1e-6
    # each query's first reference is its own panorama turned by -shift columns
    shifts = np.random.default_rng(seed).integers(0, 256, size=40)
    error = np.remainder(expected[:, 0] + 2 * math.pi * shifts / 256 + math.pi, 2 * math.pi)
    assert np.abs(error - math.pi).max() < math.radians(0.5)


def test_headings_of_changed_lighting_agree_with_the_reference() -> None:
    """Pairs where sectors are outliers (a part of the query negated or replaced) and where a
    reference is blank (no heading): the same values as the reference's."""
    verifier = SpectralVerifier()
    q, r = pairs(12, 2, seed=3)
    q = q.copy()
    q[::3] *= -1.0
    r = r.copy()
    r[5, 1] = 0.0
    expected = reference_headings(verifier, q, r)
    got = verifier.headings_many(q, r)
    assert got[5, 1] == expected[5, 1] == 0.0
    difference = np.abs(np.remainder(got - expected + math.pi, 2 * math.pi) - math.pi)
    assert difference.max() < 1e-6


def test_a_pair_has_the_same_heading_alone_as_in_blocks() -> None:
    verifier = SpectralVerifier()
    q, r = pairs(24, 3, seed=2)
    block = verifier.headings_many(q, r)
    for size in (1, 5, 24):
        for start in range(0, 24, size):
            part = verifier.headings_many(q[start:start + size], r[start:start + size])
            np.testing.assert_array_equal(part, block[start:start + size])
    for i in (0, 7, 23):
        for j in range(3):
            assert verifier.heading_rad(q[i], r[i, j]) == block[i, j]


def _parts(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.ascontiguousarray(z.real, dtype=np.float64),
            np.ascontiguousarray(z.imag, dtype=np.float64))


def _slopes(re: np.ndarray, im: np.ndarray, theta: np.ndarray, k: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    angle = theta[:, None] * k[None, :]
    cos, sin = np.cos(angle), np.sin(angle)
    real = re * cos + im * sin
    imag = im * cos - re * sin
    return (imag * k).sum(axis=1), -(real * (k * k)).sum(axis=1)
