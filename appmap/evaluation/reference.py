"""The plain reference every localization figure is reported beside.

What anyone could write in twenty lines: the first 16 DFT moduli of every row of the raw grey
panorama (an anti-aliased unwarp first for a catadioptric camera: the project's
:class:`~appmap.image.unwarp.Unwarper`, which area-averages sub-samples), the vector L2-normalised,
the nearest map frame by Euclidean distance, and the heading from the phases of the same 16
coefficients.  No filter, no verification: it is the yardstick, not a method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appmap.descriptors import maximise_trig_poly
from appmap.log.replay import Replay
from appmap.image.unwarp import Unwarper, WorkingSize

__all__ = ["PlainResult", "plain_signatures", "plain_localize", "COEFFICIENTS"]

COEFFICIENTS = 16


@dataclass(frozen=True)
class PlainResult:
    """rank1 (q,) map frame index per query; heading_rad (q,) query yaw minus map-frame yaw;
    map_truth (n, 3) and query_truth (q, 3) x, y, yaw (NaN where unknown)."""

    rank1: np.ndarray
    heading_rad: np.ndarray
    map_truth: np.ndarray
    query_truth: np.ndarray


def plain_signatures(log: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit moduli (n, rows*16), coefficients (n, rows, 16), truth (n, 3)) of a log's frames."""
    replay = Replay(log)
    unwarp = Unwarper(replay.camera, WorkingSize())
    panoramas, truth = [], []
    for frame in replay:
        panoramas.append(unwarp(frame.image))
        t = frame.truth
        truth.append((t.x, t.y, t.yaw_rad) if t is not None else (math.nan,) * 3)
    coeffs = np.fft.rfft(np.stack(panoramas).astype(np.float64), axis=2)[:, :, :COEFFICIENTS]
    moduli = np.abs(coeffs).reshape(len(coeffs), -1)
    moduli /= np.maximum(np.linalg.norm(moduli, axis=1, keepdims=True), 1e-12)
    return moduli, coeffs, np.array(truth, dtype=np.float64).reshape(-1, 3)


def plain_localize(map_log: str | Path, query_log: str | Path) -> PlainResult:
    """Each query frame's nearest map frame by the plain signature, and its heading."""
    map_vec, map_coeffs, map_truth = plain_signatures(map_log)
    q_vec, q_coeffs, q_truth = plain_signatures(query_log)
    d2 = (q_vec ** 2).sum(1)[:, None] - 2.0 * q_vec @ map_vec.T + (map_vec ** 2).sum(1)[None]
    rank1 = np.argmin(d2, axis=1)
    freqs = np.arange(1, COEFFICIENTS)
    heading = np.array([
        maximise_trig_poly(np.sum(q_coeffs[i, :, 1:] * np.conj(map_coeffs[j, :, 1:]), axis=0),
                           freqs, 2048)
        for i, j in enumerate(rank1)])
    return PlainResult(rank1, heading, map_truth, q_truth)
