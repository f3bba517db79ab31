"""The robot's speed along its odometry: a random walk seen through noisy step lengths.

Wheel odometry measures each step's length with an error of its own (wheel and encoder
noise, a slipping wheel), nearly independent from step to step, while the robot's speed changes
slowly (it has mass, and is driven or stops smoothly). The local-level model says exactly that:
the speed ``v_t`` is a random walk (variance ``Q`` per step), each step's length ``s_t = v_t +
e_t`` with white noise (variance ``R``). Its smoothed speeds (the posterior mean given every
step) are each step's length with the noise of the steps around it averaged out, as far as the
speed's own variation allows; a drive at a steady pace gets nearly its mean step everywhere, a
varying one follows its pace.

Nothing is set by hand: ``Q / R`` is chosen by maximum likelihood (the steps' first differences
are a moving average of order one, ``Q + R (2, -1)`` tridiagonal, whose likelihood a banded
Cholesky factor gives in O(n)), ``R`` profiled out. Both the length errors and the speed's
changes enter behind Cauchy kernels (iteratively reweighted, each scale from the fit): a step
much longer than its neighbours is taken for the measurement error it is, and a stop (a change
of speed that stays) for a change of speed; a burst of slip over a few steps reads as a change
of speed too and stays (the lengths alone cannot tell it from the robot speeding up). With the
same weight for every step the smoothed lengths keep the steps' sum (the normal equations' sum
row: ``D 1 = 0``), and near enough with the weights: odometry paired with frames by the
nearest sample (a frame without a sample of its own takes a neighbour's: a zero step, then a
double one) is spread back over its steps. Where the likelihood prefers the steps as they are
(``Q`` large: a speed that changes from step to step), the smoothed speeds are the steps.

Why by hand: the smoother is a tridiagonal solve (scipy's banded solver), the likelihood a
banded Cholesky factor; what no library packages is the model and its robust fit (statsmodels'
``UnobservedComponents`` is the same model, without robust weights, fitted by numerical
optimisation of a Kalman filter, a heavy dependency for forty lines).

Measured (docs/mapping.md, "The odometry's speed"): over the simulator's 51 logs with odometry
and the devsets' 4, 20 maps better in disparity by more than a tenth, 6 worse (at most 0.0021 ->
0.0031); ../shared/devsets/a-grid 0.0030 / 0.904 -> 0.0019 / 0.935 in disparity /
4-neighbours, a-drive 0.0050 / 0.905 (its dead reckoning: no closure passes there) -> 0.0039 /
0.950; on ten logs rendered after it was chosen, 3 better, lab1's 0.3 m grid (whose only
closures are ranges) worse than its dead reckoning (0.0034 -> 0.0063 against 0.0049).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded, solveh_banded

__all__ = ["Speeds", "smooth_speeds"]

_CAUCHY = 2.3849  # Cauchy kernel scale (95 % efficiency on normal errors)
_ROUNDS = 5  # reweighting rounds at most
_LOG_Q = (-8.0, 3.0)  # the search range of log10(Q / R): from "steady" to "the steps as they are"
_MIN_STEPS = 8


def _loglik(ds: np.ndarray, inv_w: np.ndarray, inv_u: np.ndarray, q: float) -> float:
    """Profile log-likelihood of the first differences ``ds`` at ``Q / R = q``: the steps'
    noise variances ``R inv_w``, the speed's changes ``Q inv_u``."""
    lower = np.zeros((2, len(ds)))  # banded, lower form: the diagonal, then the one below
    lower[0] = q * inv_u + inv_w[1:] + inv_w[:-1]
    lower[1, :-1] = -inv_w[1:-1]
    try:
        chol = cholesky_banded(lower, lower=True)
    except np.linalg.LinAlgError:
        return -math.inf
    n = len(ds)
    r = float(ds @ cho_solve_banded((chol, True), ds)) / n
    if r <= 0.0:
        return -math.inf
    return -float(np.sum(np.log(chol[0]))) - 0.5 * n * math.log(r)


def _best_q(ds: np.ndarray, inv_w: np.ndarray, inv_u: np.ndarray,
            near: float | None = None) -> float:
    """``Q / R`` of the largest likelihood: a coarse grid over ``_LOG_Q`` (or, given the
    previous round's ``near``, a decade either side of it), then a golden-section refinement
    around the grid's best point, to a hundredth of a decade."""
    if near is None:
        grid = np.linspace(*_LOG_Q, 23)
    else:
        grid = math.log10(near) + np.linspace(-1.0, 1.0, 5)
    ll = [_loglik(ds, inv_w, inv_u, 10.0 ** g) for g in grid]
    k = int(np.argmax(ll))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
    fa, fb = _loglik(ds, inv_w, inv_u, 10.0 ** a), _loglik(ds, inv_w, inv_u, 10.0 ** b)
    while hi - lo > 0.01:
        if fa >= fb:
            hi, b, fb = b, a, fa
            a = hi - golden * (hi - lo)
            fa = _loglik(ds, inv_w, inv_u, 10.0 ** a)
        else:
            lo, a, fa = a, b, fb
            b = lo + golden * (hi - lo)
            fb = _loglik(ds, inv_w, inv_u, 10.0 ** b)
    return 10.0 ** (0.5 * (lo + hi))


def _smooth(s: np.ndarray, w: np.ndarray, u: np.ndarray, q: float) -> np.ndarray:
    """The posterior mean of the speeds: ``(W + D' U D / q) v = W s``, tridiagonal."""
    ab = np.zeros((2, len(s)))  # banded, upper form: the one above the diagonal, the diagonal
    ab[1] = w
    ab[1, :-1] += u / q
    ab[1, 1:] += u / q
    ab[0, 1:] = -u / q
    return solveh_banded(ab, w * s)


@dataclass(frozen=True)
class Speeds:
    """A drive's smoothed step lengths and how far each measured one lies from them."""

    #: (n,) the smoothed step lengths (m)
    lengths: np.ndarray
    #: (n,) each measured length's squared error in the fit's noise (``(s - v)^2 / R``; 0 where
    #: nothing was fitted)
    z2: np.ndarray
    #: the fitted length noise ``R`` (m^2; 0 where nothing was fitted)
    noise: float = 0.0


def smooth_speeds(lengths: np.ndarray) -> Speeds:
    """The smoothed step lengths of a drive's consecutive steps ``lengths`` (m, in order; see
    the module text). Fewer than ``_MIN_STEPS`` steps, or steps that do not vary: returned as
    they are."""
    s = np.asarray(lengths, dtype=np.float64)
    if len(s) < _MIN_STEPS or not np.all(np.isfinite(s)) or np.ptp(s) == 0.0:
        return Speeds(s.copy(), np.zeros(len(s)))
    w, u = np.ones(len(s)), np.ones(len(s) - 1)  # Cauchy weights: the steps, the changes
    v, q, scale = s, None, 0.0
    for _ in range(_ROUNDS):
        inv_w = 1.0 / w
        q = _best_q(np.diff(s), inv_w, 1.0 / u, q)
        v = _smooth(s, 1.0 / inv_w, u, q)
        # the two variances from the residuals, then Cauchy weights on each
        r2 = (s - v) ** 2
        c2 = np.diff(v) ** 2
        scale = float(np.sum(w * r2) / len(s))
        if scale <= 0.0:
            break
        change = max(float(np.sum(u * c2) / len(c2)), q * scale)
        new_w = 1.0 / (1.0 + r2 / (scale * _CAUCHY ** 2))
        new_u = 1.0 / (1.0 + c2 / (change * _CAUCHY ** 2))
        if max(np.max(np.abs(new_w - w)), np.max(np.abs(new_u - u))) < 1e-3:
            break
        w, u = new_w, new_u
    z2 = (s - v) ** 2 / scale if scale > 0.0 else np.zeros(len(s))
    return Speeds(v, z2, max(scale, 0.0))
