"""The map with odometry: a pose graph over (x, y, heading), solved with GTSAM.

Nodes are the frames' poses; factors:

- *odometry*: a between-factor per odometry step behind a Cauchy kernel (a burst of wheel
  slip that the closures contradict is taken as the outlier it is), the step's length the
  robot's speed there as the whole odometry shows it (:mod:`appmap.mapping.speed`, refitted at
  every global pass; its direction and turn as given; a visual odometry's steps as they are,
  ``measured_steps``; the gates, the final check and its dead reckoning use this odometry),
  a step that no wheel could have measured (an odometry restarted mid-log;
  :meth:`PoseGraph._broken`) taken from the panoramas instead: translation std ``a`` times
  the step, heading the learnt random walk ``q`` (:mod:`appmap.mapping.noise`), the
  step's heading corrected by the odometry's heading bias per metre, which is fitted with the
  poses (below); a frame without odometry is a node without an odometry step, and the next
  one with odometry steps on from the latest that had it (the step across the gap, from the
  running odometry pose, kept as it is: the speed smooths the steps of one period only; a
  restart within the gap is found and mended as one between two frames is, from the gap's
  own phase turns, :meth:`PoseGraph._gap_step`); each frame of the gap, and the one after
  it, is tied to the frame before by the step the panoramas give (its phase turn at the pace
  around it, :meth:`PoseGraph._visual_steps`); a break of a visual odometry
  (``new_chain``) starts a new chain at its frame, tied loosely;
- *loop closures*: pairs of nodes the appearance graph joins (each new node and its
  ``closures`` nearest earlier nodes in descriptor space, within ``LINEAR_RANGE`` one-step
  descriptor distances): the relative heading the Fourier phase measures, the learnt parallax
  ``w . Delta`` taken off (a between-factor on the heading alone, std
  ``sqrt(s0^2 + (c d)^2)`` at the separation ``d``), and, within one step's descriptor
  distance, the descriptor distance in metres (a range factor) with, where the verifier's
  records give it, the bearing of the earlier node from the later one that their rotational
  parallax measures (:func:`bearings`; a bearing-range factor), behind Cauchy kernels. A range
  to the next row of a grid barely sees the rows shifted along themselves (a second-order
  change of the distance); the bearing sees it to first order.

Which pairs are closures is decided by what they can add, not by a frame count. A pair is a
closure for its heading when it is a revisit (the travel between the two nodes is at least
``REVISIT`` times their separation: along a drive, the parallax and the odometry's drift
grow alike and the pair cannot tell them apart) and the odometry's heading drift over that
travel has a larger variance than the measurement (``q L > s0^2 + (c d)^2``); for its range
when the odometry's position variance over the travel exceeds the range's. Every pair, closure
or not, feeds the noise model, which is refitted at every global pass.

Verification, so that the map is one the odometry can have driven:

1. *the odometry-only prediction*: each closure's heading and range must agree with the
   odometry alone between its two nodes, within the odometry's covariance over that travel
   plus the measurement's (chi-square, one degree of freedom, 99 %);
2. *verified*: a wrong match (its heading uniform on the circle, its distance spread over the
   matches' span) must pass those tests so rarely that among the passing pairs the share of
   wrong matches, with the mixture's estimate of how many candidates are wrong, stays below
   ``WRONG`` (1 %). Where the heading measurement is too poor, or the drift too large, to
   tell a wrong match from a right one, nothing is added (office's 0.5 m grid, kitchen);
3. *the robust kernels* in every solve, and after it every closure whose residual is beyond
   ``VERIFY`` standard deviations of its measurement is dropped for good and the graph
   solved again;
4. *the final check* (:meth:`PoseGraph.solve` with ``final``): the solution's odometry
   residuals, whitened by the learnt odometry noise, must be a plausible draw of it (their
   chi-square below its 99.9 % quantile); otherwise the closures with the largest residuals
   go, in halves, down to dead reckoning (the odometry as given). A test of the solution
   against the odometry's noise model (a wrong closure bends the odometry beyond it), not a
   tuning; it cannot see a bend within that model.

Each global pass: refit the noise model; solve with the heading closures (verified), refit
the range's scale and scatter and the odometry's translation noise on that map (the
closures' own geometry: descriptor distances are anisotropic and alias), decide the range
closures again and solve with all (verified); at the final pass, grow the closure noise to
the spread of its residuals when wider (``INFLATE_ROUNDS``); then fit the odometry's heading
bias with the poses (two solves at most, secant steps on the cost minimised over the poses,
a prior of ``BIAS_PRIOR``). Between passes a new pose is the last one composed with its
odometry step.

Solver: GTSAM's Levenberg-Marquardt over the whole graph at every pass (the schedule of the
appearance map: every ``max(16, n / 4)`` insertions, and at the end). iSAM2 was measured
against it (``python -m benchmarks.bench_mapping --only solver``; docs/mapping.md): the noise
model changes at every pass, so every factor would be removed and added again, and fed node by
node iSAM2 took 138 s over 10,000 nodes (median 4.9 ms an update) against 1.1 s for one warm
Levenberg-Marquardt solve of the whole graph.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from scipy.special import gammaincinv

from appmap.mapping.noise import (
    REVISIT,
    TRANSLATION_NOISE,
    NoiseModel,
    fit_noise,
    fit_range,
)
from appmap.mapping.params import OdometryParams
from appmap.mapping.seed import RunningMedian, grow
from appmap.mapping.speed import smooth_speeds
from appmap.mapping.visual import PHASES, motion_direction

__all__ = ["GATE", "PoseGraph", "range_factor"]


def _chi2_quantile(p: float, dof: int) -> float:
    """``scipy.stats.chi2.ppf(p, dof)`` by its own formula, without importing scipy.stats
    (about a second of every process that maps)."""
    return float(2.0 * gammaincinv(0.5 * dof, p))


GATE = _chi2_quantile(0.99, 1)  #: a closure agrees with the odometry within this chi-square
INFLATE_ROUNDS = 2  #: re-solves with the closure noise grown to the residuals, per pass
_MIN_GROUP = 8
WRONG = 0.01  #: at most this share of wrong matches among the closures that pass the tests
BIAS_ROUNDS = 3  #: re-solves with the odometry's heading bias updated, per global pass
BIAS_PRIOR = math.radians(1.0)  #: std of the odometry's heading bias, rad/m
VERIFY = 3.0  #: a closure is dropped beyond this many standard deviations after a solve
CAUCHY = 2.3849  #: Cauchy kernel scale (95 % efficiency on normal errors)
LINEAR_RANGE = 1.5  #: a pair is a candidate within this many one-step descriptor distances
_LOOSE = 1e3  # std of what a factor does not constrain (m)
_CHAIN_PRIOR = (10.0, 10.0, math.pi)  # a new chain's prior at the last pose (m, m, rad)


class PoseGraph:
    """Poses, odometry factors and verified loop closures.

    Parameters
    ----------
    params : OdometryParams
    """

    def __init__(self, params: OdometryParams = OdometryParams(),
                 measured_steps: bool = True) -> None:
        self.params = params
        #: the odometry measures its steps' lengths (wheels), which :func:`smooth_speeds`
        #: then smooths; a visual odometry's are its own guess, used as they are
        self.measured_steps = measured_steps
        self.n = 0
        self._pose = np.zeros((0, 3))  # current estimate (x, y, yaw)
        self._raw = np.zeros((0, 3))  # odometry pose as given (NaN: none)
        # the odometry as the graph takes it: the steps as given, their lengths smoothed at
        # every global pass (_smooth_steps), composed from each chain's first pose as given
        self._odom = np.zeros((0, 3))
        self._chain = np.zeros(0, np.int64)  # first node of the node's odometry chain
        self._travel = np.zeros(0)  # odometry path length from the start of the chain
        self._step = np.zeros((0, 3))  # odometry step into the node (x, y, yaw in _from's frame)
        # the node the odometry step comes from: t - 1, or the latest node before it with
        # odometry where frames between had none (the odometry is a running pose)
        self._from = np.zeros(0, np.int64)
        self._last_odom = -1  # the latest node with odometry (-1: none yet)
        # the Fourier phase's turn from the frame before (NaN: none), and that pair's index
        # among the pairs (-1: none): what a broken odometry step is replaced with
        self._phase_turn = np.zeros(0)
        self._cons = np.zeros(0, np.int64)
        self._seen_sigma = np.zeros((0, 2))  # a seen step's (translation, heading) std (NaN: none)
        self._vo = np.zeros((0, 5))  # a frame without odometry: its step from the one before, std
        # node pairs the appearance graph joins: (j, t), measured heading, descriptor distance
        self._pj = np.zeros(0, np.int64)
        self._pt = np.zeros(0, np.int64)
        self._phi = np.zeros(0)
        self._dist = np.zeros(0)
        self._ab = np.zeros((0, 2))  # rotational parallax of t against j (NaN: none)
        self._rejected = np.zeros(0, bool)  # dropped by verification, for good
        self._m = 0
        self._heading_on = np.zeros(0, bool)  # in the graph after the latest solve
        self._range_on = np.zeros(0, bool)
        # each pair's bearing of j from t in t's frame and its std (NaN: none), as the
        # latest noise fit calibrates the parallax (_learn)
        self._bearing = np.zeros((0, 2))
        self._d_step = RunningMedian()
        self._m_step = RunningMedian()
        self._ratio = RunningMedian()
        self.noise: NoiseModel | None = None
        self.bias = 0.0  # the odometry's heading bias, rad/m, as the latest solution shows it
        self._bias_fitted = False  # ...fitted there with heading closures in the graph
        self.cost = 0.0  # the graph's cost (robust, GTSAM's error) at the current estimate
        self.check_failed = False  # the latest final check fell back (see module text)
        #: nodes whose odometry step no wheel could have measured (:meth:`_broken`), taken
        #: from the panoramas at the latest global pass
        self.broken_steps = np.zeros(0, np.int64)
        # factors built for the current noise model and estimate (``_graph``); ``_version``
        # counts the writes of the estimate the factors are made from
        self._version = 0
        self._odometry_cache: tuple | None = None
        self._closure_cache: dict = {}

    # -- reading
    @property
    def without_odometry(self) -> int:
        """How many of the nodes have no odometry pose of their own."""
        return int(np.isnan(self._raw[: self.n, 0]).sum())

    @property
    def poses(self) -> np.ndarray:
        """(n, 3) float64 (x m, y m, yaw rad)."""
        return self._pose[: self.n]

    def closure_pairs(self) -> np.ndarray:
        """(c, 2) int64 loop closures in the graph (j < t)."""
        on = self._heading_on[: self._m] | self._range_on[: self._m]
        return np.stack([self._pj[: self._m][on], self._pt[: self._m][on]], axis=1)

    def odometry_pairs(self) -> np.ndarray:
        """(m, 2) int64 odometry steps (from, t): from is t - 1 but where frames between had no
        odometry."""
        t = self._linked()
        return np.stack([self._from[t], t], axis=1)

    def _linked(self) -> np.ndarray:
        """The nodes an odometry step leads into (every node but the chains' first)."""
        return np.flatnonzero(self._chain[1: self.n] != np.arange(1, self.n)) + 1

    # -- insertion
    def add(self, odom: tuple[float, float, float] | None, distance_prev: float | None,
            heading_prev: float | None, near: np.ndarray, near_d: np.ndarray,
            heading_to, parallax_to=None, new_chain: bool = False) -> list[tuple[int, int]]:
        """Insert the next pose.

        Parameters
        ----------
        odom : (x m, y m, yaw rad) or None
            The frame's odometry pose; None: a node without an odometry step (a chain of its
            own, tied by its closures), the next frame with odometry stepping on from the
            latest that had it (the odometry is a running pose).
        distance_prev : float or None
            Descriptor distance to the previous frame.
        heading_prev : float or None
            Heading measured from the descriptors, this frame's yaw less the previous one's.
        near, near_d : (c,) int, (c,) float
            Nearest earlier nodes in descriptor space and their distances, nearest first.
        heading_to : callable((k,) int) -> (k,) float, or None
            This frame's yaw less that of each of the nodes given, as the descriptor measures
            it (NaN: no measurement; None: no heading measurements at all).
        parallax_to : callable((k,) int) -> (k, 2) float, or None
            This frame's rotational parallax against each of the nodes given
            (``SpectralVerifier.parallax_gathered``; None: no bearings).
        new_chain : bool
            The odometry does not link this frame to the one before (its pose is the start of
            a new chain: a visual odometry that lost the thread here).

        Returns
        -------
        list of (i, j)
            Edges added: the odometry step and the closures the current model accepts.
        """
        t = self.n
        for name in ("_pose", "_raw", "_odom", "_chain", "_travel", "_step", "_from",
                     "_phase_turn", "_cons", "_seen_sigma", "_vo"):
            setattr(self, name, grow(getattr(self, name), t + 1))
        self.n = t + 1
        o = np.full(3, math.nan) if odom is None else np.asarray(odom, dtype=np.float64)
        self._raw[t] = self._odom[t] = o
        self._phase_turn[t] = math.nan if heading_prev is None or t == 0 else heading_prev
        self._cons[t] = -1
        self._seen_sigma[t] = math.nan
        self._vo[t] = math.nan
        prev = self._last_odom
        linked = odom is not None and not new_chain and prev >= 0
        edges: list[tuple[int, int]] = []
        parallax: list[int] = []  # pairs whose parallax is measured (in one call, below)
        if linked:
            rel = _between(self._raw[prev], self._raw[t])
            self._step[t], self._from[t] = rel, prev
            self._odom[t] = _compose(self._odom[prev], rel)
            step = math.hypot(rel[0], rel[1])
            self._chain[t] = self._chain[prev]
            self._travel[t] = self._travel[prev] + step
            self._pose[t] = _compose(self._pose[prev], rel)
            edges.append((prev, t))
            if (prev == t - 1 and distance_prev is not None and distance_prev > 0
                    and step > 1e-9):
                self._d_step.push(distance_prev)
                self._m_step.push(step)
                self._ratio.push(step / distance_prev)
                if heading_prev is not None and math.isfinite(heading_prev):
                    self._cons[t] = self._add_pair(t - 1, t, heading_prev, distance_prev)
                    parallax.append(int(self._cons[t]))
        else:
            self._chain[t] = t
            self._travel[t] = 0.0
            self._pose[t] = self._pose[t - 1] if t > 0 else (o if odom is not None else 0.0)
        if odom is not None:
            self._last_odom = t
        d1 = self._d_step.scale()
        if d1 is None or self.params.closures == 0 or heading_to is None:
            self._measure_parallax(parallax, parallax_to)
            return edges
        if self.noise is None:
            self.noise = NoiseModel.nominal(self._m_step.scale(), self._ratio.median())
        taken = []
        for j, dj in zip(np.asarray(near).tolist(), np.asarray(near_d).tolist()):
            if len(taken) >= self.params.closures:
                break
            if j == t - 1 or dj > LINEAR_RANGE * d1:
                continue
            taken.append((int(j), float(dj)))
        phis = (np.asarray(heading_to(np.array([j for j, _ in taken], dtype=np.int64)),
                           dtype=np.float64).tolist() if taken else [])
        added = [self._add_pair(j, t, phi, dj) for (j, dj), phi in zip(taken, phis)
                 if math.isfinite(phi)]
        self._measure_parallax(parallax + added, parallax_to)
        if added:
            idx = np.asarray(added)
            heading, ranged = self._decide(idx)
            for k, h, r in zip(added, heading.tolist(), ranged.tolist()):
                if h or r:
                    edges.append((int(self._pj[k]), t))
                    self._heading_on[k], self._range_on[k] = h, r
                    self.cost += self._pair_cost(k)
        return edges

    def _measure_parallax(self, pairs: list[int], parallax_to) -> None:
        """The rotational parallax of the pairs ``pairs`` (all of the new node's), measured."""
        if pairs and parallax_to is not None:
            self._ab[pairs] = parallax_to(self._pj[pairs])

    def _add_pair(self, j: int, t: int, phi: float, dist: float) -> int:
        k = self._m
        if k >= self._pj.shape[0]:
            for name in ("_pj", "_pt", "_phi", "_dist", "_ab", "_bearing", "_rejected",
                         "_heading_on", "_range_on"):
                setattr(self, name, grow(getattr(self, name), k + 1))
        self._pj[k], self._pt[k], self._phi[k], self._dist[k] = j, t, phi, dist
        self._rejected[k] = self._heading_on[k] = self._range_on[k] = False
        self._ab[k] = self._bearing[k] = math.nan
        self._m = k + 1
        return k

    # -- the pairs as the odometry and the current estimate see them
    def _pair_data(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        j, t = self._pj[idx], self._pt[idx]
        same = self._chain[j] == self._chain[t]
        rel = _between_many(self._odom[j], self._odom[t])
        heading_j = self._pose[j, 2]
        c, s = np.cos(heading_j), np.sin(heading_j)
        # the odometry's displacement, turned into the map frame at node j's estimate
        delta = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], axis=1)
        est = self._pose[t, :2] - self._pose[j, :2]
        d1 = self._d_step.scale() or 1.0
        return {"same": same, "rel": rel, "delta": np.where(same[:, None], delta, est),
                "est": est, "travel": np.where(same, self._travel[t] - self._travel[j], np.inf),
                "e": _wrap(self._phi[idx] - rel[:, 2]), "dist": self._dist[idx],
                "odo_m": np.hypot(rel[:, 0], rel[:, 1]), "ranged": self._dist[idx] <= d1,
                "consecutive": t - j == 1}

    def _decide(self, idx: np.ndarray, data: dict | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Which of the pairs ``idx`` are closures for their heading and for their range,
        under the current noise model: more informative than the odometry, and agreeing with
        the odometry alone within its covariance plus the measurement's."""
        nm = self.noise
        data = self._pair_data(idx) if data is None else data
        consecutive = data["consecutive"]
        same, travel = data["same"], data["travel"]
        sep = np.hypot(data["est"][:, 0], data["est"][:, 1])
        h_var = nm.heading_var(sep)
        drift = np.where(same, nm.drift_var(np.where(same, travel, 0.0)), math.inf)
        pos = np.where(same, nm.position_var(np.where(same, travel, 0.0)), math.inf)
        r_var = nm.sigma_r ** 2
        ok = ~self._rejected[idx] & ~consecutive
        # the odometry-only prediction (other chains: the current estimate, loosely), with the
        # odometry's heading bias as best known: the solution's once a solve with heading
        # closures has fitted it, before that the noise model's (fitted on the revisits):
        # tested against an unbiased odometry, a biased one's revisits would never pass to fit
        # it (a drive's visual odometry drifts 5 degrees over a lap of loop kitchen: 0.0048 /
        # 0.077 -> 0.0012 / 0.974 appearance only)
        bias = self.bias if self._bias_fitted else nm.bias
        e_h = _wrap(self._phi[idx] - data["delta"] @ nm.w
                    - np.where(same, data["rel"][:, 2] + bias * np.where(same, travel, 0.0),
                               self._pose[self._pt[idx], 2] - self._pose[self._pj[idx], 2]))
        with np.errstate(invalid="ignore"):
            agree_h = np.where(same, e_h ** 2 <= GATE * (h_var + drift), True)
            length = np.where(same, data["odo_m"], sep)
            e_r = length - nm.range_m(data["dist"])
            agree_r = np.where(same, e_r ** 2 <= GATE * (r_var + 2.0 * pos), True)
            agree = agree_h & np.where(data["ranged"], agree_r, True)
            # verified: a wrong match (its heading uniform on the circle, its distance over
            # the span of the matches) passes these tests so rarely that, among the pairs
            # that pass, the share of wrong matches stays below WRONG
            false_h = np.minimum(np.sqrt(GATE * (h_var + drift)) / math.pi, 1.0)
            false_r = np.where(data["ranged"], np.minimum(
                2.0 * np.sqrt(GATE * (r_var + 2.0 * pos)) / nm.span, 1.0), 1.0)
            wrong = nm.outlier * false_h * false_r
            verified = np.where(same, wrong <= WRONG * (wrong + (1.0 - nm.outlier) * 0.99),
                                True)
        revisit = travel >= REVISIT * sep  # (other chains: inf)
        heading = ok & agree & verified & revisit & (drift > h_var)
        ranged = ok & agree & verified & data["ranged"] & (pos > r_var)
        return heading, ranged

    def _pair_cost(self, k: int) -> float:
        nm = self.noise
        cost = 0.0
        i, t = self._pj[k], self._pt[k]
        d = self._pose[t, :2] - self._pose[i, :2]
        if self._heading_on[k]:
            e = _wrap(self._pose[t, 2] - self._pose[i, 2] - self._phi[k] + d @ nm.w)
            cost += _cauchy(e * e / nm.heading_var(math.hypot(*d)))
        if self._range_on[k]:
            e = math.hypot(*d) - float(nm.range_m(self._dist[k]))
            cost += _cauchy(e * e / nm.sigma_r ** 2)
            bearing, sigma = self._bearing[k]
            if math.isfinite(bearing):
                e = _bearing_error(self._pose[t], self._pose[i, :2], bearing)
                cost += _cauchy(e * e / sigma ** 2)
        return float(cost)

    # -- solving
    def _learn(self) -> None:
        """Refit the noise model on every pair of one chain not dropped by verification."""
        if self._m == 0 or self._d_step.scale() is None:
            return
        if self.noise is None:
            self.noise = NoiseModel.nominal(self._m_step.scale(), self._ratio.median())
        idx = np.arange(self._m)
        data = self._pair_data(idx)
        keep = data["same"] & ~self._rejected[idx]
        sub = {key: value[keep] for key, value in data.items()}
        self.noise = fit_noise(NoiseModel(**{**_fields(self.noise),
                                             "step_m": self._m_step.scale(),
                                             "a": TRANSLATION_NOISE}), sub)
        self._bearing[: self._m] = bearings(self._ab[: self._m], data["rel"],
                                            data["consecutive"] & keep,
                                            self.noise.range_m(self._dist[: self._m]))

    def _graph(self, heading: np.ndarray, ranged: np.ndarray) -> gtsam.NonlinearFactorGraph:
        """The factor graph with the closures ``heading`` and ``ranged``: the odometry's
        factors and each closure's built once for the noise model, bias and estimate they
        were made from (the solves of a pass differ mostly in the closure set alone), added
        in the same order as ever."""
        nm = self.noise or NoiseModel.nominal(
            self._m_step.scale() or 1.0, self._ratio.median() if self._ratio.count else 1.0)
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(self._odometry_graph(nm))
        key = (self._version,)
        cache = self._closure_cache
        if cache.get("noise") is not nm or cache.get("key") != key:
            cache.clear()
            cache.update(noise=nm, key=key, h={}, r={})
        hf, rf = cache["h"], cache["r"]
        live = np.flatnonzero(heading | ranged)
        new = np.array([(heading[k] and k not in hf) or (ranged[k] and k not in rf)
                        for k in live.tolist()], dtype=bool)
        if new.any():
            self._closure_factors(nm, live[new], heading, ranged, hf, rf)
        for k, h, r in zip(live.tolist(), heading[live].tolist(), ranged[live].tolist()):
            if h:
                graph.add(hf[k])
            if r:
                graph.add(rf[k])
        return graph

    def _odometry_graph(self, nm: NoiseModel) -> gtsam.NonlinearFactorGraph:
        """The prior on the first pose, each chain's loose prior and the odometry's
        between-factors, kept while the noise model, the bias and the estimate stay."""
        key = (self.bias, self.n, self._version)
        cached = self._odometry_cache
        if cached is not None and cached[0] is nm and cached[1] == key:
            return cached[2]
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*self._pose[0]),
                                         gtsam.noiseModel.Diagonal.Sigmas([1e-3, 1e-3, 1e-4])))
        loose = gtsam.noiseModel.Diagonal.Sigmas(list(_CHAIN_PRIOR))
        cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY)
        # (plain floats: the same arithmetic as on the arrays, without numpy's per-element cost)
        chain, steps = self._chain[: self.n].tolist(), self._step[: self.n].tolist()
        seen = self._seen_sigma[: self.n].tolist()
        start = self._from[: self.n].tolist()
        bias, diagonal, robust = self.bias, gtsam.noiseModel.Diagonal.Sigmas, \
            gtsam.noiseModel.Robust.Create
        for t in range(1, self.n):
            if chain[t] == t:
                graph.add(gtsam.PriorFactorPose2(t, gtsam.Pose2(*self._pose[t].tolist()), loose))
                continue
            dx, dy, dth = steps[t]
            length = math.hypot(dx, dy)
            sx, sth = nm.step_sigmas(length)
            if seen[t][0] == seen[t][0]:  # a seen step across a gap (not NaN)
                sx, sth = seen[t]
            graph.add(gtsam.BetweenFactorPose2(start[t], t,
                                               gtsam.Pose2(dx, dy, dth + bias * length),
                                               robust(cauchy, diagonal([sx, sx, sth]))))
        for g in np.flatnonzero(np.isfinite(self._vo[: self.n, 0])).tolist():
            x, y, yaw, sx, sth = self._vo[g].tolist()
            graph.add(gtsam.BetweenFactorPose2(g - 1, g, gtsam.Pose2(x, y, yaw),
                                               robust(cauchy, diagonal([sx, sx, sth]))))
        self._odometry_cache = (nm, key, graph)
        return graph

    def _closure_factors(self, nm: NoiseModel, idx: np.ndarray, heading: np.ndarray,
                         ranged: np.ndarray, hf: dict, rf: dict) -> None:
        """Build the heading and range factors of the closures ``idx`` into ``hf``, ``rf``."""
        cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY)
        diagonal, robust = gtsam.noiseModel.Diagonal.Sigmas, gtsam.noiseModel.Robust.Create
        range_model = robust(cauchy, gtsam.noiseModel.Isotropic.Sigma(1, nm.sigma_r))
        same_model = robust(cauchy, diagonal([nm.sigma_r, nm.sigma_r, _LOOSE]))
        pj, pt = self._pj[idx], self._pt[idx]
        d = self._pose[pt, :2] - self._pose[pj, :2]
        sep = np.array([math.hypot(x, y) for x, y in d.tolist()])
        sigma = np.sqrt(nm.heading_var(sep))
        turn = self._phi[idx] - (d[:, 0] * nm.w[0] + d[:, 1] * nm.w[1])
        metres = nm.range_m(self._dist[idx])
        for k, i, t, h, r, sig, phi, m in zip(idx.tolist(), pj.tolist(), pt.tolist(),
                                              heading[idx].tolist(), ranged[idx].tolist(),
                                              sigma.tolist(), turn.tolist(), metres.tolist()):
            if h and k not in hf:
                model = robust(cauchy, diagonal([_LOOSE, _LOOSE, sig]))
                hf[k] = gtsam.BetweenFactorPose2(i, t, gtsam.Pose2(0.0, 0.0, phi), model)
            if r and k not in rf:
                bearing, sig_b = self._bearing[k]
                if math.isfinite(bearing) and m >= nm.sigma_r:
                    rf[k] = gtsam.BearingRangeFactorPose2(
                        t, i, gtsam.Rot2(bearing), m,
                        robust(cauchy, diagonal([sig_b, nm.sigma_r])))
                else:
                    rf[k] = range_factor(i, t, m, phi, nm.sigma_r, range_model, same_model)

    def _values(self, poses: np.ndarray) -> gtsam.Values:
        values = gtsam.Values()
        for t, (x, y, yaw) in enumerate(np.asarray(poses)[: self.n].tolist()):
            values.insert(t, gtsam.Pose2(x, y, yaw))
        return values

    def _solve(self, heading: np.ndarray, ranged: np.ndarray, start: np.ndarray
               ) -> tuple[np.ndarray, int, float]:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        graph = self._graph(heading, ranged)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, self._values(start), params)
        result = optimizer.optimize()
        out = np.array(gtsam.utilities.extractPose2(result), dtype=np.float64).reshape(-1, 3)
        return out, int(optimizer.iterations()), float(graph.error(result))

    def _residuals(self, poses: np.ndarray, heading: np.ndarray, ranged: np.ndarray
                   ) -> np.ndarray:
        """(m,) the larger of each closure's heading and range residual, in its measurement's
        standard deviation (0 for pairs that are no closure)."""
        nm = self.noise
        j, t = self._pj[: self._m], self._pt[: self._m]
        d = poses[t, :2] - poses[j, :2]
        sep = np.hypot(d[:, 0], d[:, 1])
        e_h = np.abs(_wrap(poses[t, 2] - poses[j, 2] - self._phi[: self._m] + d @ nm.w))
        e_h = e_h / np.sqrt(nm.heading_var(sep))
        e_r = np.abs(sep - nm.range_m(self._dist[: self._m])) / nm.sigma_r
        # (not the bearings: a bearing's error has a bias, from the scene's depth anisotropy,
        # that its noise does not show; its Cauchy kernel discounts it, and dropping the
        # closure for it would drop its range too: loop living-room walk 0.0001 -> 0.0007)
        return np.maximum(np.where(heading, e_h, 0.0), np.where(ranged, e_r, 0.0))

    def _fit_bias(self, heading: np.ndarray, ranged: np.ndarray, poses: np.ndarray,
                  cost: float) -> tuple[np.ndarray, int, float]:
        """From ``poses`` solved at the current bias: a Newton step with the poses held,
        a solve there, a secant step through the two and a solve there; the best of the
        three by the cost with the bias's prior."""
        iterations = 0
        tried = [(self.bias, poses, cost + 0.5 * (self.bias / BIAS_PRIOR) ** 2,
                  self._bias_slope(poses)[0])]
        g, h = self._bias_slope(poses)
        span = max(float(self._travel[: self.n].max()), 1e-9)
        b = self.bias - g / h
        for _k in range(2):
            if abs(b - tried[-1][0]) * span < math.radians(0.05):
                break
            self.bias = b
            got, more, c = self._solve(heading, ranged, tried[-1][1])
            iterations += more
            tried.append((b, got, c + 0.5 * (b / BIAS_PRIOR) ** 2, self._bias_slope(got)[0]))
            (b0, _, _, g0), (b1, _, _, g1) = tried[-2], tried[-1]
            if g1 == g0:
                break
            b = b1 - g1 * (b1 - b0) / (g1 - g0)
        best = min(tried, key=lambda x: x[2])
        self.bias, poses = best[0], best[1]
        self._bias_fitted = bool(heading.any())
        return poses, iterations, best[2] - 0.5 * (best[0] / BIAS_PRIOR) ** 2

    def _bias_slope(self, poses: np.ndarray) -> tuple[float, float]:
        """Slope of the graph's cost in the heading bias at ``poses`` (by the envelope
        theorem, that of the cost minimised over the poses) and its curvature with the poses
        held."""
        nm = self.noise
        t = self._linked()
        if t.size == 0 or nm is None:
            return 0.0, 1.0
        f = self._from[t]
        rel = _between_many(self._odom[f], self._odom[t])
        length = np.hypot(rel[:, 0], rel[:, 1])
        var = self._sigmas(t, length)[:, 1] ** 2
        u = _wrap(_between_many(poses[f], poses[t])[:, 2] - rel[:, 2] - self.bias * length)
        slope = -float(np.sum(u * length / var)) + self.bias / BIAS_PRIOR ** 2
        return slope, float(np.sum(length * length / var)) + 1.0 / BIAS_PRIOR ** 2

    def _sigmas(self, t: np.ndarray, length: np.ndarray) -> np.ndarray:
        """(k, 2) the (translation, heading) std of the odometry steps into nodes ``t`` of
        ``length`` metres: the noise model's, a seen step's own across a gap."""
        nm = self.noise
        out = np.array([nm.step_sigmas(x) for x in length.tolist()]).reshape(-1, 2)
        seen = self._seen_sigma[t]
        return np.where(np.isfinite(seen), seen, out)

    def _odometry_chi2(self, poses: np.ndarray) -> tuple[float, int]:
        t = self._linked()
        if t.size == 0:
            return 0.0, 0
        f = self._from[t]
        rel = _between_many(self._odom[f], self._odom[t])
        rel[:, 2] += self.bias * np.hypot(rel[:, 0], rel[:, 1])
        got = _between_many(poses[f], poses[t])
        e = got - rel
        e[:, 2] = _wrap(e[:, 2])
        sig = self._sigmas(t, np.hypot(rel[:, 0], rel[:, 1]))
        total = float(np.sum((e[:, :2] / sig[:, :1]) ** 2) + np.sum((e[:, 2] / sig[:, 1]) ** 2))
        return total, 3 * t.size

    def solve(self, final: bool = False) -> int:
        """Learn the noise model, solve the whole graph, verify the closures (and, when
        ``final``, check the solution against the odometry); returns the solver iterations."""
        if self.n < 2:
            return 0
        self._smooth_steps()
        self._learn()
        m = self._m
        if self.noise is not None and m:
            heading, ranged = self._decide(np.arange(m))
        else:
            heading = ranged = np.zeros(m, bool)
        poses, iterations = self._pose[: self.n].copy(), 0
        if ranged.any() and heading.any():
            # the ranges are calibrated on the map the headings and the odometry make
            # (the closures' own geometry: descriptor distances are anisotropic and alias)
            poses, more, cost, heading, _ = self._verified(heading, np.zeros(m, bool), poses)
            iterations += more
            self._calibrate_ranges(poses)
            ranged = self._decide(np.arange(m))[1]
        poses, more, cost, heading, ranged = self._verified(heading, ranged, poses)
        iterations += more
        for _ in range(INFLATE_ROUNDS if final else 0):
            # a closure group whose residuals in the solution spread wider than its
            # calibration says is noisier on the closures' geometry: its std grows to match
            if not self._inflate(poses, heading, ranged):
                break
            poses, more, cost = self._solve(heading, ranged, poses)
            iterations += more
        # the odometry's heading bias with the poses: the poses are about affine in it, so
        # the graph's cost minimised over the poses is about quadratic in it, and a secant
        # step between two solves (slopes from the residuals, by the envelope theorem)
        # lands on its minimum
        poses, more, cost = self._fit_bias(heading, ranged, poses, cost)
        iterations += more
        if final:
            poses, more, cost, heading, ranged = self._final_check(poses, heading, ranged, cost)
            iterations += more
        self._pose[: self.n] = poses
        self._version += 1
        self._heading_on[: m], self._range_on[: m] = heading, ranged
        self.cost = cost
        return iterations

    def _smooth_steps(self) -> None:
        """The odometry's step lengths smoothed (:func:`~appmap.mapping.speed.smooth_speeds`,
        on the steps of one frame period), their directions and turns as given but for broken
        steps (:meth:`_broken`); the graph's odometry composed again from them along each
        chain, from its first pose as given. A step across frames without odometry (a gap)
        is the odometry's displacement over the gap, kept as it is: the robot may have turned
        on the way, so its length is no pace (a serpentine's row end crossed in a gap is 0.1 m
        of displacement for 0.5 m driven); its travel is the pace around it times the gap's
        periods (at least the displacement)."""
        if not self.measured_steps:
            return
        t = self._linked()
        if t.size == 0:
            return
        f = self._from[t]
        raw = _between_many(self._raw[f], self._raw[t])
        length = np.hypot(raw[:, 0], raw[:, 1])
        periods = (t - f).astype(np.float64)
        single = periods == 1.0
        smooth, travel, z2 = length.copy(), length.copy(), np.zeros(len(t))
        driven = length.copy()
        if single.any():
            # (how the robot turns within a step, for the steps taken from the panoramas)
            phase = _turn_phase(raw[single & (length > 0.0)])
            speeds = smooth_speeds(length[single])
            smooth[single] = travel[single] = driven[single] = speeds.lengths
            z2[single] = speeds.z2
            gap = ~single
            if gap.any():
                # the pace around a gap (the smoothed speed of the nearest steps); a
                # displacement longer than the robot can have driven in the gap is tested
                # as a step's length is (one-sided: a turn on the way only shortens it)
                driven[gap] = np.interp(t[gap], t[single], speeds.lengths) * periods[gap]
                travel[gap] = np.maximum(driven[gap], length[gap])
                excess = np.maximum(length[gap] - driven[gap], 0.0)
                z2[gap] = excess ** 2 / np.maximum(periods[gap] * speeds.noise, 1e-300)
            self._visual_steps(t[single], speeds, phase)
        moved = length > 0.0
        step = raw.copy()
        scale = np.where(moved & single, smooth / np.where(moved, length, 1.0), 1.0)
        step[:, :2] *= scale[:, None]
        # a step the odometry saw as none (a frame given a neighbour's sample) has no direction
        # of its own: forward, as a wheeled robot moves
        zero = ~moved & single
        step[zero, 0] = smooth[zero]
        self._seen_sigma[: self.n] = math.nan
        broken = self._broken(t, f, raw, driven, z2)
        self.broken_steps = t[broken]
        if broken.any():
            travel[broken] = driven[broken]  # (not the broken step's own length)
            step[broken] = self._seen_steps(t[broken], f[broken], travel[broken])
            across = broken & ~single
            if across.any():
                # across a gap: composed of the gap's frames' own phase turns (_gap_step)
                for i in np.flatnonzero(across).tolist():
                    step[i], self._seen_sigma[t[i]] = self._gap_step(
                        int(f[i]), int(t[i]), travel[i], speeds.noise, phase)
        self._step[t] = step
        chain = self._chain[t]
        for c in np.unique(chain).tolist():
            on = chain == c
            yaw = self._raw[c, 2] + np.cumsum(step[on, 2])
            before = np.concatenate([[self._raw[c, 2]], yaw[:-1]])
            cos, sin = np.cos(before), np.sin(before)
            world = np.column_stack([cos * step[on, 0] - sin * step[on, 1],
                                     sin * step[on, 0] + cos * step[on, 1]])
            self._odom[t[on], :2] = self._raw[c, :2] + np.cumsum(world, axis=0)
            self._odom[t[on], 2] = yaw
            self._travel[t[on]] = np.cumsum(travel[on])
        self._odometry_cache = None

    def _visual_steps(self, t: np.ndarray, speeds, phase: float) -> None:
        """For every frame without odometry, and the first with it after such frames, its
        step from the frame before as the panoramas give it (``_vo``: x, y, yaw, and the
        translation and heading std): the Fourier phase's turn, a step at the pace around it
        (the smoothed speeds of the steps ``t``) in the direction the odometry's steps take
        within their turns (``phase``), the learnt parallax taken off the turn, as uncertain
        as :meth:`_gap_step` says one period is."""
        n = self.n
        self._vo[:n] = math.nan
        if self.noise is None or n < 2:
            return
        has = np.isfinite(self._raw[:n, 0])
        wanted = np.flatnonzero(~has[1:] | ~has[:-1]) + 1
        turn = self._phase_turn[wanted]
        wanted, turn = wanted[np.isfinite(turn)], turn[np.isfinite(turn)]
        if wanted.size == 0:
            return
        pace = np.interp(wanted, t, speeds.lengths)
        nm = self.noise
        d = (1.0 - phase) * turn
        world = self._pose[wanted - 1, 2] + d  # the step in the map frame: its parallax off
        w = pace * (np.cos(world) * nm.w[0] + np.sin(world) * nm.w[1])
        var_xy = (pace * turn) ** 2 / 12.0 + speeds.noise + (nm.a * pace) ** 2
        var_h = nm.heading_var(pace) + nm.drift_var(pace)
        self._vo[wanted] = np.column_stack([pace * np.cos(d), pace * np.sin(d), turn - w,
                                            np.sqrt(var_xy), np.sqrt(var_h)])

    def _gap_step(self, f: int, t: int, travel: float, noise: float, phase: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The step ``f -> t`` across frames without a usable odometry, from the panoramas:
        composed of the gap's consecutive phase turns, each period a step at the pace around
        the gap (``travel`` over the periods) in the direction the odometry's own steps take
        within their turns (``phase``, :func:`_turn_phase`), the learnt parallax taken off
        the turn; and its (translation, heading) std: where in each period the robot turned
        (``|turn| / sqrt(12)`` of the step, as if anywhere within it), the pace's noise
        ``noise`` per period and the summed phase's."""
        nm = self.noise
        periods = t - f
        pace = travel / periods
        turns = self._phase_turn[f + 1: t + 1]
        yaw = np.concatenate([[0.0], np.cumsum(turns)])
        chord = yaw[:-1] + (1.0 - phase) * turns
        x, y = float(np.sum(pace * np.cos(chord))), float(np.sum(pace * np.sin(chord)))
        w = nm.w @ np.array([math.cos(self._pose[f, 2]) * x - math.sin(self._pose[f, 2]) * y,
                             math.sin(self._pose[f, 2]) * x + math.cos(self._pose[f, 2]) * y])
        var_xy = float(np.sum((pace * turns) ** 2) / 12.0) + periods * noise \
            + (nm.a * travel) ** 2
        var_h = float(self._phase_var(np.array([float(periods)]), np.array([travel]))[0])
        return (np.array([x, y, float(yaw[-1]) - w]),
                np.array([math.sqrt(var_xy), math.sqrt(var_h)]))

    def _phase_turns(self, t: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The turn ``f -> t`` the Fourier phase measures: the sum of the consecutive frames'
        phase turns over ``(f, t]`` (NaN where one of them is missing)."""
        pt = self._phase_turn[: self.n]
        finite = np.isfinite(pt)
        total = np.concatenate([[0.0], np.cumsum(np.where(finite, pt, 0.0))])
        missing = np.concatenate([[0], np.cumsum(~finite)])
        return np.where(missing[t + 1] == missing[f + 1], total[t + 1] - total[f + 1], math.nan)

    def _phase_var(self, periods: np.ndarray, travel: np.ndarray) -> np.ndarray:
        """Variance of a summed phase turn over ``periods`` consecutive pairs spread over
        ``travel`` metres, with the odometry's heading drift over that travel."""
        nm = self.noise
        return periods * nm.heading_var(travel / periods) + nm.drift_var(travel)

    def _broken(self, t: np.ndarray, f: np.ndarray, raw: np.ndarray, travel: np.ndarray,
                z2: np.ndarray) -> np.ndarray:
        """The odometry steps no wheel could have measured: a length far from the speed's
        (its squared error ``z2`` in the speed fit's noise; across a gap, how far the
        displacement exceeds what the pace can have driven) and a turn far from the one the
        Fourier phase measures between the two frames (summed over a gap's frames; in the
        noise model's heading noise over the ``travel``), both beyond the test of every step
        of the log at once (Bonferroni: at most a 1 % chance that a step of a log with
        nothing broken fails both parts). What breaks a step so: an odometry that restarts
        from zero mid-log (the driver restarted: its pose jumps back to the origin, in one
        frame period or across the frames it missed), a log spliced from two runs.
        A burst of wheel slip fails the length part, not the turn's (its turn error is a
        fraction of a degree a step), and stays a step."""
        nm = self.noise
        if nm is None:
            return np.zeros(len(t), bool)
        family = _chi2_quantile(1.0 - 0.01 / len(t), 1)
        phase = self._phase_turns(t, f)
        e = _wrap(phase - raw[:, 2] - self.bias * travel)
        periods = (t - f).astype(np.float64)
        with np.errstate(invalid="ignore"):
            turn_off = e * e > family * self._phase_var(periods, travel)
        return (z2 > family) & turn_off & np.isfinite(phase)

    def _seen_steps(self, t: np.ndarray, f: np.ndarray, length: np.ndarray) -> np.ndarray:
        """(k, 3) steps ``f -> t`` from what the panoramas and the speed say: the smoothed
        length (across a gap, the distance driven), the Fourier phase's turn less the learnt
        rotational parallax, and the direction the pair's rotational parallax shows in the
        later frame (:func:`~appmap.mapping.visual.motion_direction`; forward where it has
        none, and across a gap)."""
        nm = self.noise
        yaw = self._pose[f, 2]  # the step about forward from the current estimate of f
        d = length[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
        turn = self._phase_turns(t, f) - d @ nm.w
        k = np.where(t - f == 1, self._cons[t], -1)
        ab = np.where((k >= 0)[:, None], self._ab[np.maximum(k, 0)], math.nan)
        seen = motion_direction(ab)
        direction = np.where(np.isfinite(seen), turn + seen, 0.0)
        return np.column_stack([length * np.cos(direction), length * np.sin(direction), turn])

    def _verified(self, heading: np.ndarray, ranged: np.ndarray, poses: np.ndarray):
        """Solve; drop (for good) the closures beyond ``VERIFY`` standard deviations of their
        measurement and solve again. Returns poses, iterations, cost, heading, ranged."""
        poses, iterations, cost = self._solve(heading, ranged, poses)
        if heading.any() or ranged.any():
            bad = self._residuals(poses, heading, ranged) > VERIFY
            if bad.any():
                self._rejected[: self._m] |= bad
                heading, ranged = heading & ~bad, ranged & ~bad
                poses, more, cost = self._solve(heading, ranged, poses)
                iterations += more
        return poses, iterations, cost, heading, ranged

    def _inflate(self, poses: np.ndarray, heading: np.ndarray, ranged: np.ndarray) -> bool:
        """Scale the heading and the range noise up to the robust spread (median absolute
        value) of their closures' normalised residuals at ``poses``, never down: the
        calibration is the measurement at its best. True when either grew."""
        nm = self.noise
        j, t = self._pj[: self._m], self._pt[: self._m]
        d = poses[t, :2] - poses[j, :2]
        sep = np.hypot(d[:, 0], d[:, 1])
        grown, scale_h, scale_r = False, 1.0, 1.0
        if heading.sum() >= 2 * _MIN_GROUP:
            z = _wrap(poses[t, 2] - poses[j, 2] - self._phi[: self._m] + d @ nm.w)[heading]
            scale_h = max(1.0, 1.4826 * float(np.median(np.abs(z / np.sqrt(
                nm.heading_var(sep[heading]))))))
        if ranged.sum() >= 2 * _MIN_GROUP:
            z = (sep - nm.range_m(self._dist[: self._m]))[ranged] / nm.sigma_r
            scale_r = max(1.0, 1.4826 * float(np.median(np.abs(z))))
        grown = scale_h > 1.05 or scale_r > 1.05
        if grown:
            self.noise = NoiseModel(**{**_fields(nm), "s0": nm.s0 * scale_h,
                                       "c": nm.c * scale_h, "sigma_r": nm.sigma_r * scale_r})
        return grown

    def _calibrate_ranges(self, poses: np.ndarray) -> None:
        """Refit the odometry's translation noise, then the range's scale and scatter,
        against the distances of ``poses`` (the map of headings and odometry: its distance
        between two nodes is off by the translation noise over the travel between them).
        The noise from every pair within one step's descriptor distance (the travels must
        differ to tell it from the range's scatter); the scale and scatter from the revisits
        alone, the closures' own geometry (descriptor distances are anisotropic)."""
        idx = np.arange(self._m)
        data = self._pair_data(idx)
        d = poses[self._pt[idx], :2] - poses[self._pj[idx], :2]
        got = np.hypot(d[:, 0], d[:, 1])
        keep = data["same"] & ~self._rejected[idx] & data["ranged"]
        nm = self.noise
        _, _, a, _ = fit_range(got[keep], data["dist"][keep], data["travel"][keep], nm.step_m,
                               nm.ratio, nm.sigma_r, nm.a, floor=nm.floor)
        revisit = keep & (data["travel"] >= REVISIT * got)
        ratio, sigma_r, _, floor = fit_range(got[revisit], data["dist"][revisit],
                                             data["travel"][revisit], nm.step_m, nm.ratio,
                                             nm.sigma_r, a, learn_a=False, floor=nm.floor,
                                             learn_floor=True, subtract=False)
        self.noise = NoiseModel(**{**_fields(nm), "ratio": ratio, "sigma_r": sigma_r, "a": a,
                                   "floor": floor})

    def _final_check(self, poses, heading, ranged, cost):
        """Keep the closures only as far as the solution stays within the odometry's noise
        model (see the module text)."""
        self.check_failed = False
        iterations = 0
        while heading.any() or ranged.any():
            total, dof = self._odometry_chi2(poses)
            if dof == 0 or total <= _chi2_quantile(0.999, dof):
                return poses, iterations, cost, heading, ranged
            self.check_failed = True
            live = np.flatnonzero(heading | ranged)
            worst = live[np.argsort(-self._residuals(poses, heading, ranged)[live])]
            drop = worst[: max(1, (len(live) + 1) // 2)]
            heading, ranged = heading.copy(), ranged.copy()
            heading[drop] = ranged[drop] = False
            if not (heading.any() or ranged.any()):  # the odometry as given, no bias taken
                self.bias, self._bias_fitted = 0.0, False
                poses = self._odometry_layout()
                cost = float(self._graph(heading, ranged).error(self._values(poses)))
                break
            poses, more, cost = self._solve(heading, ranged, poses)
            iterations += more
        return poses, iterations, cost, heading, ranged

    def _odometry_layout(self) -> np.ndarray:
        """Dead reckoning: every chain composed from its first pose's current estimate."""
        out = self._pose[: self.n].copy()
        for t in range(1, self.n):
            if self._chain[t] != t:
                f = self._from[t]
                out[t] = _compose(out[f], _between(self._odom[f], self._odom[t]))
        return out


def range_factor(i: int, t: int, metres: float, turn: float, sigma_r: float, range_model,
                 same_model) -> gtsam.NonlinearFactor:
    """The factor of a range closure between poses ``i`` and ``t``: their distance is
    ``metres`` with std ``sigma_r`` (``range_model``), or, when ``metres`` is below its own
    noise, a zero-mean displacement with std ``sigma_r`` on each axis (``same_model``, its
    heading free). That is the range's likelihood in its limit: at 0 the two are the same,
    ``exp(-|Delta|^2 / 2 sigma_r^2)``; but near 0 the distance ``|Delta|`` has a cone, which
    a Gauss-Newton step cannot model, and with many such closures (a robot that passes the
    same places again and again) the solves crawl to their iteration limit and stop with the
    nodes still moving (docs/mapping.md, "Cost": on the 10,000-frame random log the map's
    4-neighbour preservation 0.43 with range factors alone, 0.97 with these, in 0.56 of the
    CPU time). The displacement factor is a between-factor whose rotation is the measured
    relative heading ``turn`` (free, std 1,000 rad): a between-factor's error is in the
    tangent space of the relative pose, whose translation part a rotation error would scale
    (by up to pi / 2 at half a turn); about the measured heading it is the displacement."""
    if metres < sigma_r:
        return gtsam.BetweenFactorPose2(i, t, gtsam.Pose2(0.0, 0.0, turn), same_model)
    return gtsam.RangeFactorPose2(i, t, metres, range_model)


#: Largest standard deviation of a bearing that closures carry (radians, about 30 degrees):
#: beyond it the error of a direction is no longer near-Gaussian on the circle, and a range
#: carries the closure as well alone.
BEARING_LIMIT = 0.5
#: Fewest consecutive pairs the parallax is calibrated on.
BEARING_PAIRS = 10


def bearings(parallax: np.ndarray, rel: np.ndarray, steps: np.ndarray,
             metres: np.ndarray) -> np.ndarray:
    """(m, 2) each pair's bearing of its earlier node j from its later one t, in t's frame,
    and that bearing's standard deviation (radians; NaN where there is none), from the
    rotational parallax ``(a, b)`` of t against j (``SpectralVerifier.parallax_gathered``).

    To first order ``(a, b) = g (dx, -dy)`` for t's displacement ``(dx, dy)`` from j in t's
    frame, ``g`` the scene's mean inverse depth (with the azimuth's sense). ``g`` and the
    parallax's noise are calibrated on the odometry's own steps (``steps``: pairs of
    consecutive frames, ``rel`` their odometry displacement in j's frame): ``g`` the median
    of ``a`` over the step forward, the noise the spread (MAD) of what the displacement does
    not explain; over a pair ``metres`` apart (its range), the bearing's standard deviation
    is that noise over ``|g| metres``. Taken where below :data:`BEARING_LIMIT`; nothing
    without :data:`BEARING_PAIRS` calibration steps.
    """
    out = np.full((len(parallax), 2), np.nan)
    idx = np.flatnonzero(steps & np.isfinite(parallax[:, 0]))
    if len(idx) < BEARING_PAIRS:
        return out
    c, s = np.cos(rel[idx, 2]), np.sin(rel[idx, 2])
    dx = c * rel[idx, 0] + s * rel[idx, 1]          # the step in t's frame
    dy = -s * rel[idx, 0] + c * rel[idx, 1]
    forward = dx > 0.5 * np.median(np.abs(dx))
    if forward.sum() < BEARING_PAIRS:
        return out
    gain = float(np.median(parallax[idx[forward], 0] / dx[forward]))
    if gain == 0.0:
        return out
    residual = np.concatenate([parallax[idx, 0] - gain * dx, parallax[idx, 1] + gain * dy])
    noise = 1.4826 * float(np.median(np.abs(residual - np.median(residual))))
    a, b = parallax[:, 0], parallax[:, 1]
    metres = np.maximum(np.asarray(metres, dtype=np.float64), 1e-9)
    sigma = noise / (abs(gain) * metres)
    ok = np.isfinite(a) & (sigma < BEARING_LIMIT)
    # j seen from t: minus t's displacement from j, (dx, dy) = (a, -b) / g
    out[ok, 0] = np.arctan2(b[ok] / gain, -a[ok] / gain)
    out[ok, 1] = sigma[ok]
    return out


def _bearing_error(pose_t: np.ndarray, xy_j: np.ndarray, bearing) -> np.ndarray:
    """The bearing of ``xy_j`` from ``pose_t`` (x, y, yaw) in its frame, less ``bearing``."""
    pose_t, xy_j = np.asarray(pose_t, dtype=np.float64), np.asarray(xy_j, dtype=np.float64)
    d = xy_j - pose_t[..., :2]
    return _wrap(np.arctan2(d[..., 1], d[..., 0]) - pose_t[..., 2] - bearing)


def _turn_phase(steps: np.ndarray) -> float:
    """When in its turn the robot moves, as the odometry's steps ``(k, 3)`` show it: the
    share of a step's turn still to come when it moved (:data:`~appmap.mapping.visual.PHASES`:
    an arc's chord, after the turn, before it) that explains the steps' directions best,
    each step voting with its turn (as the visual odometry votes with the parallax)."""
    turn = steps[:, 2]
    direction = np.arctan2(steps[:, 1], steps[:, 0])
    miss = np.stack([np.abs(_wrap(direction - (1.0 - p) * turn)) for p in PHASES])
    votes = np.bincount(np.argmin(miss, axis=0), weights=np.abs(turn), minlength=len(PHASES))
    return PHASES[int(np.argmax(votes))]


def _fields(model: NoiseModel) -> dict:
    return {name: getattr(model, name) for name in NoiseModel.__slots__}


def _cauchy(z2: float) -> float:
    return 0.5 * CAUCHY ** 2 * math.log1p(z2 / CAUCHY ** 2)


def _wrap(a):
    return np.remainder(np.asarray(a, dtype=np.float64) + math.pi, 2 * math.pi) - math.pi


def _compose(a: np.ndarray, rel: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * rel[0] - s * rel[1], a[1] + s * rel[0] + c * rel[1],
                     math.remainder(a[2] + rel[2], 2 * math.pi)])


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi)])


def _between_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, 3) pose of each ``b`` in the frame of its ``a``."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(b[:, 2] - a[:, 2])], axis=1)
