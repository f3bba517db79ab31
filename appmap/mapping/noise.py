"""The pose graph's noise model, learnt from the log itself (no user settings).

Every pair of nodes the appearance graph joins in one odometry chain is seen twice: by the
odometry (its relative pose over the travel ``L`` between them) and by the descriptors (the
relative heading the Fourier phase measures, the descriptor distance). The heading
innovation ``e = phi - dtheta_odo`` of every pair is modelled as

    e = w . Delta + bias L + noise,   var(noise) = s0^2 + (c d)^2 + q L,

a mixture with wrong matches (uniform on the circle), fitted by EM (:func:`fit_noise`):

- **parallax of the heading measurement.** Between two panoramas ``Delta`` apart the phase
  measures the true relative heading plus the change of the scene's apparent phase
  ``psi(p)``; to first order ``grad psi . Delta``, a systematic error (on the simulator's hall
  about 2 deg a step apart, always of one sign, so no number of closures averages it away).
  Its map-wide mean gradient ``w`` (rad/m) is fitted on the pairs of short travel
  (``SHORT`` steps, where the odometry is sure of the relative heading), and taken off every
  closure. What remains, ``s0^2 + (c d)^2`` at the separation ``d``, is the robust variance
  (median absolute value: heavy tails count, half of a bin may be wrong) in quantile bins of
  ``d`` over the short pairs, the odometry's share subtracted.
- **odometry heading drift** ``q`` (rad^2 per metre): from the revisits only (the travel at
  least ``REVISIT`` times the separation: along a drive parallax and drift grow alike and
  cannot be told apart), at most what the consecutive pairs allow (their comparison's
  variance is the drift's plus the measurement's). The odometry's heading ``bias`` per metre
  is a nuisance here (the pose graph fits its own with the poses).
- **range** (:func:`fit_range`): metres per descriptor unit and the range's std, first on the
  short pairs against the odometry, then (by the pose graph) on the map the heading closures
  make, where ``sigma_r^2 + a^2 L step`` over the revisits also gives the odometry's
  translation noise ``a``.
- ``outlier``, the mixture's share of wrong matches, and ``span``, the spread of a wrong
  match's distance, say how often a wrong match would pass the closure tests.

Until enough pairs exist the model is the nominal one (:meth:`NoiseModel.nominal`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

__all__ = ["REVISIT", "TRANSLATION_NOISE", "NoiseModel", "fit_noise", "fit_range"]

TRANSLATION_NOISE = 0.03  #: odometry translation std before it is learnt, fraction of a step
MIN_TRANSLATION = 0.01  #: the least translation noise a fit may give, fraction of a step
MIN_RANGE = 0.01  #: the least range std a fit may give, fraction of a step
_CAUCHY = 2.3849  # Cauchy weights of the range fit (95 % efficiency on normal errors)
_MAD = 1.4826  # std of a normal distribution per median absolute value
_MIN_HEADING = math.radians(0.05)
_W_PRIOR = 1.0  # std of the parallax gradient's ridge, rad/m (57 deg/m: nearby walls)
_BIAS_PRIOR = math.radians(10.0)  # std of the odometry heading bias's ridge, rad/m
_MIN_PAIRS = 8
NOMINAL_HEADING_DEG = 1.0  #: the nominal heading measurement: this, plus this per step apart
NOMINAL_RANGE = 1.0 / 3.0  #: the nominal range std, steps
SHORT = 3.0  #: pairs at most this many typical steps of travel apart calibrate the measurement
_BINS = 5
REVISIT = 2.0  #: a pair is a revisit when the travel between the two is twice their separation
_EM_ROUNDS = 30
_MIN_Q = math.radians(0.05) ** 2  # rad^2/m: below anything a heading measurement resolves


@dataclass(frozen=True, slots=True)
class NoiseModel:
    """What the graph knows about its measurements (all learnt, see the module text).

    Attributes
    ----------
    q : float
        Odometry heading random walk, rad^2 per metre driven.
    s0, c : float
        Heading measurement noise ``sqrt(s0^2 + (c d)^2)``: rad, rad per metre of separation.
    w : (2,) float64
        Mean parallax gradient of the heading measurement, rad per metre (map frame).
    bias : float
        The odometry's heading bias, rad per metre driven: the true heading change of a
        step is the odometry's plus ``bias`` times its length.
    ratio : float
        Metres per descriptor unit (one step's scale).
    sigma_r : float
        Range measurement std, metres.
    outlier : float
        Share of wrong matches among the pairs (the mixture's uniform part).
    a : float
        Odometry translation std, a fraction of each step (at least
        :data:`TRANSLATION_NOISE`; grown where the solution shows more).
    span : float
        Metres over which a wrong match's distance is taken to spread: the longest odometry
        distance among the short pairs within one step's descriptor distance (short, so a
        wrong range is taken to pass its test often: the conservative side).
    step_m : float
        Typical odometry step, metres.
    """

    q: float
    s0: float
    c: float
    w: np.ndarray
    bias: float
    ratio: float
    sigma_r: float
    step_m: float
    outlier: float = 0.1
    span: float = 1.0
    a: float = TRANSLATION_NOISE
    floor: float = 0.0

    @classmethod
    def nominal(cls, step_m: float, ratio: float) -> NoiseModel:
        """Before anything is learnt, and the prior every estimate is pulled towards: a
        measurement trusted little until the log shows otherwise (heading 3 deg plus 3 deg
        per step of separation, range half a step), 1 deg per square-root metre of heading
        drift."""
        step_m = max(step_m, 1e-6)
        return cls(q=math.radians(1.0) ** 2, s0=math.radians(NOMINAL_HEADING_DEG),
                   c=math.radians(NOMINAL_HEADING_DEG) / step_m, w=np.zeros(2), bias=0.0,
                   ratio=ratio, sigma_r=NOMINAL_RANGE * step_m, step_m=step_m,
                   span=10.0 * step_m)

    def heading_var(self, d_m: np.ndarray) -> np.ndarray:
        """Variance of the heading measurement at a separation of ``d_m`` metres, rad^2."""
        return self.s0 ** 2 + (self.c * np.asarray(d_m, dtype=np.float64)) ** 2

    def range_m(self, dist: np.ndarray) -> np.ndarray:
        """Metres between two nodes at descriptor distance ``dist``: ``ratio (dist - floor)``,
        at least 0."""
        return np.maximum(self.ratio * (np.asarray(dist, dtype=np.float64) - self.floor), 0.0)

    def drift_var(self, travel_m: np.ndarray) -> np.ndarray:
        """Odometry heading variance over a travel, rad^2."""
        return self.q * np.asarray(travel_m, dtype=np.float64)

    def position_var(self, travel_m: np.ndarray) -> np.ndarray:
        """Odometry position variance (one axis) over a travel, m^2: the translation noise
        of the steps plus the heading drift swept over the travel."""
        L = np.asarray(travel_m, dtype=np.float64)
        return self.a ** 2 * L * self.step_m + self.q * L ** 3 / 3.0

    def step_sigmas(self, step_m: float) -> tuple[float, float]:
        """(translation std m, heading std rad) of one odometry step."""
        floor = 0.25 * self.step_m
        return (self.a * step_m + 1e-3 * self.step_m,
                math.sqrt(self.q * max(step_m, floor)))


def _nnls_step(r2: np.ndarray, design: np.ndarray, known: np.ndarray, var: np.ndarray,
               weight: np.ndarray) -> np.ndarray:
    """One relative least-squares step for ``theta >= 0`` in ``var = known + design @ theta``
    (each pair weighted by ``weight / var^2``, as for a chi-square)."""
    sw = np.sqrt(weight) / var
    theta, _ = nnls(design * sw[:, None], (r2 - known) * sw)
    return theta


def _binned_variance(r: np.ndarray, sep: np.ndarray, known: np.ndarray, power: int = 2
                     ) -> np.ndarray | None:
    """``(s0^2, c^2)`` of ``s0^2 + c^2 d^power`` from residuals ``r`` at separations ``sep``:
    the robust variance (median absolute value, so up to half of a bin may be wrong matches,
    and heavy tails count) in quantile bins of the separation, less the median ``known``
    share, fitted non-negatively."""
    if r.size < _BINS * _MIN_PAIRS:
        return None
    edges = np.quantile(sep, np.linspace(0.0, 1.0, _BINS + 1))
    rows, rhs = [], []
    for lo, hi in itertools.pairwise(edges):
        m = (sep >= lo) & (sep <= hi)
        if m.sum() < _MIN_PAIRS:
            continue
        var = (_MAD * float(np.median(np.abs(r[m])))) ** 2 - float(np.median(known[m]))
        rows.append([1.0, float(np.median(sep[m])) ** power])
        rhs.append(max(var, 0.0))
    if len(rows) < 2:
        return None
    theta, _ = nnls(np.asarray(rows), np.asarray(rhs))
    return theta


def fit_range(got: np.ndarray, dist: np.ndarray, travel: np.ndarray, step_m: float,
              ratio: float, sigma_r: float, a: float, learn_a: bool = True,
              floor: float = 0.0, learn_floor: bool = False, subtract: bool = True
              ) -> tuple[float, float, float, float]:
    """The range calibration: distances ``got`` (metres, measured through odometry over
    ``travel`` metres) against ``ratio (dist - floor)`` of the descriptor distances ``dist``,
    with variance ``sigma_r^2 + a^2 L step``.

    Two frames at one place are never at descriptor distance 0 (image noise, the resampling
    of a rotation, parallax of the nearest objects), so the calibration is a line with an
    intercept, the ``floor``, where the descriptor distance says "here" (learnt with
    ``learn_floor`` where the distances spread beyond their own noise, else kept). Fitted by
    iteratively reweighted least squares with Cauchy weights (wrong matches count little) and
    a robust scale: the variance from the median absolute residual (in quantile bins of the
    travel when ``a`` is learnt, so that up to half of a bin may be wrong), which cannot
    collapse onto a few pairs that happen to fit (an EM mixture did). ``a`` only where the
    travels differ enough to tell it from ``sigma_r`` (else kept). With ``subtract`` the
    odometry's share ``a^2 L step`` is taken off the scatter; without, the range claims the
    whole scatter.

    Returns
    -------
    ratio, sigma_r, a, floor
    """
    m = dist > 0
    if m.sum() < _MIN_PAIRS:
        return ratio, sigma_r, a, floor
    got, dist, travel = got[m], dist[m], np.asarray(travel, dtype=np.float64)[m]
    least = (MIN_RANGE * step_m) ** 2
    spread = learn_a and travel.max() > 4.0 * max(float(np.median(travel)), step_m)
    for _ in range(_EM_ROUNDS):
        var = sigma_r ** 2 + a ** 2 * travel * step_m
        e = got - ratio * (dist - floor)
        weight = 1.0 / (1.0 + e * e / (var * _CAUCHY ** 2))
        if weight.sum() < 0.5 * _MIN_PAIRS:  # nothing fits the current model: keep it
            break
        wt = weight / var
        sw = float(np.sum(wt))
        mean_d = float(np.sum(wt * dist)) / sw
        var_d = float(np.sum(wt * (dist - mean_d) ** 2)) / sw
        fitted = False
        if learn_floor and var_d * ratio ** 2 > sigma_r ** 2:
            # the line through the pairs: slope and intercept (weighted least squares); a
            # floor below 0 (a place farther from itself than 0 m) is no floor: then 0
            mean_g = float(np.sum(wt * got)) / sw
            slope = float(np.sum(wt * (dist - mean_d) * (got - mean_g))) / (var_d * sw)
            if slope > 0 and mean_d - mean_g / slope >= 0:
                ratio, floor, fitted = slope, mean_d - mean_g / slope, True
            else:
                floor = 0.0
        if not fitted:
            x = dist - floor
            ratio = float(np.sum(wt * got * x) / max(float(np.sum(wt * x * x)), 1e-300))
        e = got - ratio * (dist - floor)
        if spread:
            got_var = _binned_variance(e, travel, np.zeros_like(e), power=1)
            if got_var is not None:
                a = max(math.sqrt(got_var[1] / step_m), MIN_TRANSLATION)
        # the scatter less the odometry's share (``subtract``); else all of it, where the
        # reference is the odometry over a revisit (a precision it cannot show is not claimed)
        known = a ** 2 * travel * step_m if subtract else np.zeros_like(travel)
        sigma_r = math.sqrt(max((_MAD * float(np.median(np.abs(e)))) ** 2
                                - float(np.median(known)), least))
    return ratio, sigma_r, a, floor


def fit_noise(prior: NoiseModel, pairs: dict[str, np.ndarray]) -> NoiseModel:
    """Learn the noise model from node pairs of one odometry chain.

    Parameters
    ----------
    prior : NoiseModel
        The current model (its ``step_m`` is kept; its values start the fits).
    pairs : dict of (m,) arrays
        ``e`` heading innovation against the odometry, ``phi - dtheta_odo`` (rad);
        ``delta`` (m, 2) displacement by the odometry, map frame (m); ``travel`` (m);
        ``dist`` descriptor distance; ``odo_m`` odometry distance between the two (m);
        ``ranged`` (bool) within one step's descriptor distance.

    Returns
    -------
    NoiseModel
        ``w``, ``s0``, ``c`` and ``q`` fitted together (each pair weighted by its variance
        ``s0^2 + (c d)^2 + q L``, so that a pair after a long travel says little about the
        measurement and much about the drift); the range's ``ratio`` and ``sigma_r`` from the
        pairs within one step's descriptor distance whose travel is at most two typical
        steps (the odometry's share of their variance subtracted).
    """
    e, delta, travel = pairs["e"], pairs["delta"], pairs["travel"]
    if e.size < _MIN_PAIRS:
        return prior
    sep = np.hypot(delta[:, 0], delta[:, 1])
    revisit = travel >= REVISIT * sep
    # the drift of one step is at most what its comparison with the heading measurement
    # shows (that comparison's variance is the drift's plus the measurement's)
    one = pairs["consecutive"]
    one_var = (_MAD * float(np.median(np.abs(e[one])))) ** 2 if one.sum() >= _MIN_PAIRS \
        else math.inf
    one_len = float(np.median(np.maximum(travel[one], 1e-9))) if one.any() else 1.0
    design = np.stack([np.ones_like(sep), sep * sep], axis=1)
    theta = np.array([prior.s0 ** 2, prior.c ** 2])
    q, w, bias = prior.q, prior.w, prior.bias
    # the mean of the innovations: the parallax (every pair) and the odometry's heading bias
    # per metre (from revisits only: along a drive it cannot be told from the parallax)
    trend = np.column_stack([delta, np.where(revisit, travel, 0.0)])
    ridge = np.diag([_W_PRIOR ** -2, _W_PRIOR ** -2, _BIAS_PRIOR ** -2])
    outlier = 0.1  # share of wrong matches, uniform over the circle
    short = travel <= SHORT * prior.step_m * 1.001
    for _ in range(_EM_ROUNDS):
        beta = np.array([w[0], w[1], bias])
        r = np.remainder(e - trend @ beta + math.pi, 2 * math.pi) - math.pi
        h_var = np.maximum(design @ theta, _MIN_HEADING ** 2)
        var = h_var + q * travel
        inlier = (1.0 - outlier) * np.exp(-0.5 * r * r / var) / np.sqrt(2 * math.pi * var)
        gamma = inlier / (inlier + outlier / (2 * math.pi))
        if gamma.sum() < 0.5 * _MIN_PAIRS:  # nothing fits the current model: keep it
            break
        outlier = float(np.clip(1.0 - gamma.mean(), 1e-3, 0.999))
        # the parallax where the odometry is certain (short travels), then the bias from
        # the revisits with the parallax taken off
        wt = gamma / var
        x = r + trend @ beta  # the innovations less the wrap, the trend put back
        ws = wt[short]
        a = (delta[short] * ws[:, None]).T @ delta[short] + ridge[:2, :2]
        w = np.linalg.solve(a, (delta[short] * ws[:, None]).T @ (x[short] - bias * trend[short, 2]))
        wr = wt[revisit]
        bias = float(np.sum(wr * trend[revisit, 2] * (x[revisit] - delta[revisit] @ w))
                     / (np.sum(wr * trend[revisit, 2] ** 2) + ridge[2, 2]))
        beta = np.array([w[0], w[1], bias])
        r = np.remainder(e - trend @ beta + math.pi, 2 * math.pi) - math.pi
        # the measurement's noise from every pair, the odometry's share over its travel out;
        # the drift only from revisits (at the separation of a step, parallax and drift
        # grow alike and cannot be told apart), at most what one step's pairs allow
        got = _binned_variance(r[short], sep[short], q * travel[short])
        if got is not None:
            theta = got
        h_var = np.maximum(design @ theta, _MIN_HEADING ** 2)
        if revisit.sum() >= _MIN_PAIRS:
            v = h_var[revisit] + q * travel[revisit]
            q = float(_nnls_step(r[revisit] ** 2, travel[revisit, None], h_var[revisit], v,
                                 gamma[revisit])[0])
        q = float(np.clip(q, _MIN_Q, one_var / one_len))
    s0 = max(math.sqrt(theta[0]), _MIN_HEADING)
    c = math.sqrt(theta[1])
    m = pairs["ranged"] & (travel <= SHORT * prior.step_m * 1.001)
    ratio, sigma_r, _, _ = fit_range(pairs["odo_m"][m], pairs["dist"][m], travel[m],
                                     prior.step_m, prior.ratio, prior.sigma_r, prior.a,
                                     floor=prior.floor)
    span = float(pairs["odo_m"][m].max()) if m.any() else prior.span
    return NoiseModel(q=q, s0=s0, c=c, w=w, bias=bias, ratio=ratio, sigma_r=sigma_r,
                      step_m=prior.step_m, outlier=outlier, span=max(span, prior.step_m),
                      a=prior.a, floor=prior.floor)
