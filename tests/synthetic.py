"""Seeded synthetic data shared by the tests and the benchmarks: panoramas, drives over a
grid or at random, and descriptors of positions."""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage

__all__ = ["smooth_panorama", "smooth_panoramas", "serpentine", "random_walk",
           "position_features"]


def smooth_panorama(rows: int = 56, cols: int = 256, seed: int = 0) -> np.ndarray:
    """A random smooth panorama, periodic in azimuth: (rows, cols) uint8 in 40..220."""
    rng = np.random.default_rng(seed)
    r = np.linspace(0, 1, rows)[:, None]
    c = np.arange(cols)[None, :] * 2 * math.pi / cols
    img = np.zeros((rows, cols))
    for k in range(1, 12):
        a, b, f = rng.normal(size=3)
        img += (a * np.cos(k * c + 3 * b) + f * np.sin(k * c)) * np.cos(math.pi * k * r * b) / k
    img = (img - img.min()) / (np.ptp(img) + 1e-9)
    return (40 + 180 * img).astype(np.uint8)


def smooth_panoramas(count: int, rows: int = 56, cols: int = 256, seed: int = 0) -> np.ndarray:
    """Random smooth panoramas with fine detail: (count, rows, cols) float32 in [0, 1]."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(count, rows, cols))
    coarse = scipy.ndimage.gaussian_filter(noise, sigma=(0, 4, 8),
                                           mode=("nearest", "nearest", "wrap"))
    fine = scipy.ndimage.gaussian_filter(noise, sigma=(0, 1, 1),
                                         mode=("nearest", "nearest", "wrap"))
    return np.clip(0.5 + 2.0 * coarse + 0.1 * fine, 0.0, 1.0).astype(np.float32)


def serpentine(nx: int, ny: int, step: float) -> np.ndarray:
    """(nx * ny, 2) positions (metres) of a serpentine drive over a grid, row by row."""
    rows = []
    for iy in range(ny):
        xs = np.arange(nx) if iy % 2 == 0 else np.arange(nx)[::-1]
        rows.append(np.column_stack([xs * step, np.full(nx, iy * step)]))
    return np.vstack(rows)


def random_walk(n: int, step: float, size: float, seed: int = 0) -> np.ndarray:
    """(n, 2) positions of a walk of fixed step length with a wandering heading, kept in a
    ``size`` square by turning back at the walls."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, 2))
    heading = 0.0
    for t in range(1, n):
        heading += rng.normal(0.0, 0.3)
        nxt = pts[t - 1] + step * np.array([math.cos(heading), math.sin(heading)])
        if np.any(nxt < 0) or np.any(nxt > size):
            heading += math.pi
            nxt = pts[t - 1] + step * np.array([math.cos(heading), math.sin(heading)])
        pts[t] = nxt
    return pts


def position_features(xy: np.ndarray, d: int = 896, sigma_m: float = 1.0,
                      noise: float = 0.01, seed: int = 0) -> np.ndarray:
    """(n, d) float32 random Fourier features of positions plus Gaussian noise: a descriptor
    whose distance grows about linearly near a point and saturates far away (the first
    seed's Fig. 4)."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 1.0 / sigma_m, (2, d))
    b = rng.uniform(0.0, 2 * math.pi, d)
    out = np.empty((xy.shape[0], d), np.float32)
    for lo in range(0, xy.shape[0], 4096):   # the noise is one stream, drawn in chunks
        chunk = xy[lo:lo + 4096]
        out[lo:lo + 4096] = (math.sqrt(2.0 / d) * np.cos(chunk @ w + b)
                             + noise * rng.normal(size=(chunk.shape[0], d)))
    return out
