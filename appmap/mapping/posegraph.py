"""The map with odometry: a pose graph over (x, y, heading), solved with GTSAM.

Factors:

- *odometry*: a between-factor per odometry step, translation std ``translation_noise`` times
  the step length, heading std ``heading_noise_deg`` times the square root of it (a random
  walk); a frame without odometry starts a new chain, tied to the last pose by a loose prior;
- *loop closures*, from the node's ``closures`` nearest earlier nodes in descriptor space
  (not the last frames of its own chain, which the odometry holds better): the relative
  heading the descriptor measures (the Fourier signature's phase; a between-factor on the
  heading alone) and, with ``range_closures``, a range factor: the descriptor distance in
  metres by a calibration learnt online from the odometry steps (the median ratio of metres
  to descriptor distance over one step; only closures that look at most one step apart carry
  a range, as beyond that descriptor distances saturate). Both behind Cauchy kernels.

Every noise of a closure is learnt from the data, so any descriptor's units work: the range's
from the spread of the one-step calibration pairs (at least ``MIN_RANGE_SIGMA`` of a step),
the heading's from the residuals of the accepted heading closures after each solve (a
variance-component estimate, starting from the spread of the headings measured between
consecutive frames against the odometry's).

Verification, so that the map is one the odometry can have driven:

1. *gating* at insertion: a closure is accepted only when its heading and its range agree
   with the current estimate within ``gate`` standard deviations of the odometry's
   uncertainty between the two nodes (from the noise model and the travel between them) plus
   the measurement's;
2. *the robust kernel* in every solve, and after it every closure whose residual is beyond
   ``gate`` standard deviations is dropped and the graph solved again;
3. *the final check*: the solution must keep the odometry factors within their noise model
   (chi-square of all odometry residuals below its 99.9 % quantile); otherwise the closures
   with the largest residuals go, in halves, down to the odometry alone.

Solver: GTSAM's Levenberg-Marquardt over the whole graph at each global pass (the schedule of
the appearance map: every ``max(16, n / 4)`` insertions, and at :meth:`PoseGraph.finish`);
between passes a new pose is the last one composed with the odometry step. docs/mapping.md
says why batch rather than iSAM2 (measured).
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from scipy.stats import chi2

from appmap.mapping.params import OdometryParams
from appmap.mapping.seed import RunningMedian, grow

__all__ = ["EXCLUDE", "MIN_RANGE_SIGMA", "PoseGraph"]

MIN_RANGE_SIGMA = 0.3  #: floor of a range closure's std, typical odometry steps
EXCLUDE = 5  #: no closure to the last EXCLUDE frames of the node's own chain
_MIN_HEADING_SIGMA = math.radians(0.2)
_LOOSE = 1e3  # std of what a factor does not constrain (m, rad)
_CHAIN_PRIOR = (10.0, 10.0, math.pi)  # a new chain's prior at the last pose (m, m, rad)


def _mad(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return 0.0
    return 1.4826 * float(np.median(np.abs(values - np.median(values))))


class PoseGraph:
    """Poses, odometry factors and verified loop closures.

    Parameters
    ----------
    params : OdometryParams
    """

    def __init__(self, params: OdometryParams = OdometryParams()) -> None:
        self.params = params
        self.n = 0
        self._pose = np.zeros((0, 3))  # current estimate (x, y, yaw)
        self._odom = np.zeros((0, 3))  # odometry pose as given (NaN: none)
        self._chain = np.zeros(0, np.int64)  # first node of the node's odometry chain
        self._travel = np.zeros(0)  # odometry path length from the start of the chain
        # closures: (i, j, range m or NaN, heading rad or NaN, descriptor distance)
        self._closures: list[tuple[int, int, float, float]] = []
        self._alive: list[bool] = []
        self._d_step = RunningMedian()
        self._m_step = RunningMedian()
        self._ratio = RunningMedian()  # metres per descriptor unit over one step
        self._resid = RunningMedian()  # |metres - ratio * distance| of one-step pairs
        self._phi_step = RunningMedian()  # |measured heading - odometry heading| of one step
        self._phi_sigma: float | None = None  # from the closure residuals of the latest solve
        self.check_failed = False  # the latest final check fell back (see module text)

    # -- reading
    @property
    def poses(self) -> np.ndarray:
        """(n, 3) float64 (x m, y m, yaw rad)."""
        return self._pose[: self.n]

    def closure_pairs(self) -> np.ndarray:
        """(c, 2) int64 accepted loop closures (i < j)."""
        pairs = [(i, j) for (i, j, _, _), ok in zip(self._closures, self._alive) if ok]
        return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    def odometry_pairs(self) -> np.ndarray:
        """(m, 2) int64 odometry steps (t - 1, t)."""
        t = np.arange(1, self.n)
        linked = self._chain[1: self.n] != t
        return np.stack([t[linked] - 1, t[linked]], axis=1)

    # -- the noise model
    def _step_sigmas(self, step_m: float) -> tuple[float, float]:
        p = self.params
        return (p.translation_noise * step_m + 1e-4,
                math.radians(p.heading_noise_deg) * math.sqrt(max(step_m, 1e-4)))

    def _typical(self) -> tuple[float, float] | None:
        """(descriptor distance, metres) of a typical odometry step, None while unknown."""
        d, m = self._d_step.scale(), self._m_step.scale()
        return None if d is None or m is None else (d, m)

    def _range_sigma(self, step_m: float) -> float:
        spread = 1.4826 * self._resid.median() if self._resid.count else 0.0
        return max(spread, MIN_RANGE_SIGMA * step_m)

    def _heading_sigma(self) -> float:
        floor = 1.4826 * self._phi_step.median() if self._phi_step.count else 0.0
        return max(floor, self._phi_sigma or 0.0, _MIN_HEADING_SIGMA)

    # -- insertion
    def add(self, odom: tuple[float, float, float] | None, distance_prev: float | None,
            heading_prev: float | None, near: np.ndarray, near_d: np.ndarray,
            heading_to) -> list[tuple[int, int]]:
        """Insert the next pose.

        Parameters
        ----------
        odom : (x m, y m, yaw rad) or None
            The frame's odometry pose; None starts a new chain.
        distance_prev : float or None
            Descriptor distance to the previous frame.
        heading_prev : float or None
            Heading measured from the descriptors, this frame's yaw less the previous one's.
        near, near_d : (c,) int, (c,) float
            Nearest earlier nodes in descriptor space and their distances, nearest first.
        heading_to : callable(int) -> float or None
            This frame's yaw less node ``j``'s as the descriptor measures it (None: no heading
            measurement).

        Returns
        -------
        list of (i, j)
            Edges added: the odometry step and the accepted closures.
        """
        t = self.n
        for name in ("_pose", "_odom", "_chain", "_travel"):
            setattr(self, name, grow(getattr(self, name), t + 1))
        self.n = t + 1
        o = np.full(3, math.nan) if odom is None else np.asarray(odom, dtype=np.float64)
        self._odom[t] = o
        linked = t > 0 and odom is not None and not math.isnan(self._odom[t - 1, 0])
        edges: list[tuple[int, int]] = []
        if linked:
            rel = self._relative(t - 1, t)
            step = math.hypot(rel[0], rel[1])
            self._chain[t] = self._chain[t - 1]
            self._travel[t] = self._travel[t - 1] + step
            self._pose[t] = _compose(self._pose[t - 1], rel)
            edges.append((t - 1, t))
            if distance_prev is not None and distance_prev > 0 and step > 1e-6:
                self._d_step.push(distance_prev)
                self._m_step.push(step)
                self._ratio.push(step / distance_prev)
                self._resid.push(abs(step - self._ratio.median() * distance_prev))
                if heading_prev is not None:
                    self._phi_step.push(abs(math.remainder(heading_prev - rel[2], 2 * math.pi)))
        else:
            self._chain[t] = t
            self._travel[t] = 0.0
            self._pose[t] = self._pose[t - 1] if t > 0 else (o if odom is not None else 0.0)
        typical = self._typical()
        if typical is None or self.params.closures == 0 or heading_to is None:
            return edges
        d1, m1 = typical
        ratio = self._ratio.median()
        h = math.radians(self.params.heading_noise_deg)
        s_phi = self._heading_sigma()
        s_r = self._range_sigma(m1)
        gate2 = self.params.gate ** 2
        taken = 0
        for j, dj in zip(np.asarray(near).tolist(), np.asarray(near_d).tolist()):
            if taken >= self.params.closures:
                break
            if self._chain[j] == self._chain[t] and t - j <= EXCLUDE:
                continue
            if dj > 1.5 * d1:  # beyond the locally linear range: not the same place
                continue
            taken += 1
            phi = heading_to(j)
            if phi is None or not math.isfinite(phi):
                continue
            same_chain = self._chain[j] == self._chain[t]
            travel = (self._travel[t] - self._travel[j]) if same_chain else math.inf
            s_th = h * math.sqrt(travel) if math.isfinite(travel) else math.pi
            s_xy = (self.params.translation_noise * math.sqrt(travel * m1)
                    + s_th * travel / math.sqrt(3.0)) if math.isfinite(travel) else math.inf
            e_h = math.remainder(self._pose[t, 2] - self._pose[j, 2] - phi, 2 * math.pi)
            if e_h * e_h > gate2 * (s_th * s_th + s_phi * s_phi):
                continue
            rng = math.nan
            if self.params.range_closures and dj <= d1:
                rng = min(dj * ratio, m1)
                length = math.hypot(*(self._pose[t, :2] - self._pose[j, :2]))
                if math.isfinite(s_xy) and (length - rng) ** 2 > gate2 * (s_xy ** 2 + s_r ** 2):
                    continue
            self._closures.append((int(j), t, rng, phi))
            self._alive.append(True)
            edges.append((int(j), t))
        return edges

    def _relative(self, i: int, j: int) -> np.ndarray:
        """Odometry pose of ``j`` in the frame of ``i``'s: (dx, dy, dyaw)."""
        a, b = self._odom[i], self._odom[j]
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy,
                         math.remainder(b[2] - a[2], 2 * math.pi)])

    # -- solving
    def _graph(self, closures: list[int]) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*self._pose[0]),
                                         gtsam.noiseModel.Diagonal.Sigmas([1e-3, 1e-3, 1e-4])))
        loose = gtsam.noiseModel.Diagonal.Sigmas(list(_CHAIN_PRIOR))
        for t in range(1, self.n):
            if self._chain[t] == t:
                graph.add(gtsam.PriorFactorPose2(t, gtsam.Pose2(*self._pose[t]), loose))
                continue
            rel = self._relative(t - 1, t)
            sx, sth = self._step_sigmas(math.hypot(rel[0], rel[1]))
            graph.add(gtsam.BetweenFactorPose2(t - 1, t, gtsam.Pose2(*rel),
                                               gtsam.noiseModel.Diagonal.Sigmas([sx, sx, sth])))
        typical = self._typical()
        m1 = typical[1] if typical else 1.0
        cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(1.0)
        heading_model = gtsam.noiseModel.Robust.Create(cauchy, gtsam.noiseModel.Diagonal.Sigmas(
            [_LOOSE, _LOOSE, self._heading_sigma()]))
        range_model = gtsam.noiseModel.Robust.Create(
            cauchy, gtsam.noiseModel.Isotropic.Sigma(1, self._range_sigma(m1)))
        for c in closures:
            i, j, rng, phi = self._closures[c]
            graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(0.0, 0.0, phi), heading_model))
            if math.isfinite(rng):
                graph.add(gtsam.RangeFactorPose2(i, j, rng, range_model))
        return graph

    def _values(self, poses: np.ndarray) -> gtsam.Values:
        values = gtsam.Values()
        for t in range(self.n):
            values.insert(t, gtsam.Pose2(*poses[t]))
        return values

    def _solve(self, closures: list[int], start: np.ndarray) -> tuple[np.ndarray, int]:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        optimizer = gtsam.LevenbergMarquardtOptimizer(self._graph(closures), self._values(start),
                                                      params)
        result = optimizer.optimize()
        out = np.array([[p.x(), p.y(), p.theta()] for p in
                         (result.atPose2(t) for t in range(self.n))])
        return out, int(optimizer.iterations())

    def _residuals(self, poses: np.ndarray, closures: list[int]) -> np.ndarray:
        """(c,) the larger of each closure's heading and range residual, in its std."""
        typical = self._typical()
        s_r = self._range_sigma(typical[1] if typical else 1.0)
        s_phi = self._heading_sigma()
        out = np.zeros(len(closures))
        for k, c in enumerate(closures):
            i, j, rng, phi = self._closures[c]
            e = abs(math.remainder(poses[j, 2] - poses[i, 2] - phi, 2 * math.pi)) / s_phi
            if math.isfinite(rng):
                e = max(e, abs(math.hypot(*(poses[j, :2] - poses[i, :2])) - rng) / s_r)
            out[k] = e
        return out

    def _odometry_chi2(self, poses: np.ndarray) -> tuple[float, int]:
        total, count = 0.0, 0
        for t in range(1, self.n):
            if self._chain[t] == t:
                continue
            rel = self._relative(t - 1, t)
            sx, sth = self._step_sigmas(math.hypot(rel[0], rel[1]))
            got = _between(poses[t - 1], poses[t])
            e = got - rel
            e[2] = math.remainder(e[2], 2 * math.pi)
            total += (e[0] / sx) ** 2 + (e[1] / sx) ** 2 + (e[2] / sth) ** 2
            count += 3
        return total, count

    def solve(self, final: bool = False) -> int:
        """Solve the whole graph, verify the closures (and, when ``final``, check the
        solution against the odometry); returns the solver iterations."""
        if self.n < 2:
            return 0
        live = [c for c, ok in enumerate(self._alive) if ok]
        poses, iterations = self._solve(live, self._pose[: self.n])
        if live:
            bad = self._residuals(poses, live) > self.params.gate
            if bad.any():
                for c, b in zip(live, bad):
                    if b:
                        self._alive[c] = False
                live = [c for c, b in zip(live, bad) if not b]
                poses, more = self._solve(live, poses)
                iterations += more
            heading = [math.remainder(poses[self._closures[c][1], 2]
                                      - poses[self._closures[c][0], 2]
                                      - self._closures[c][3], 2 * math.pi) for c in live]
            if len(heading) >= 8:
                self._phi_sigma = _mad(np.asarray(heading))
        if final:
            poses, more = self._final_check(poses, live)
            iterations += more
        self._pose[: self.n] = poses
        return iterations

    def _final_check(self, poses: np.ndarray, live: list[int]) -> tuple[np.ndarray, int]:
        """Keep the closures only as far as the solution stays within the odometry's noise
        model (see the module text)."""
        self.check_failed = False
        iterations = 0
        while live:
            total, dof = self._odometry_chi2(poses)
            if dof == 0 or total <= chi2.ppf(0.999, dof):
                return poses, iterations
            self.check_failed = True
            worst = np.argsort(-self._residuals(poses, live))
            keep = sorted(live[int(k)] for k in worst[len(live) // 2:])
            for c in set(live) - set(keep):
                self._alive[c] = False
            live = keep
            start = self._odometry_layout() if not live else poses
            poses, more = self._solve(live, start)
            iterations += more
        return poses if live else self._odometry_layout(), iterations

    def _odometry_layout(self) -> np.ndarray:
        """Dead reckoning: every chain composed from its first pose's current estimate."""
        out = self._pose[: self.n].copy()
        for t in range(1, self.n):
            if self._chain[t] != t:
                out[t] = _compose(out[t - 1], self._relative(t - 1, t))
        return out


def _compose(a: np.ndarray, rel: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * rel[0] - s * rel[1], a[1] + s * rel[0] + c * rel[1],
                     math.remainder(a[2] + rel[2], 2 * math.pi)])


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi)])
