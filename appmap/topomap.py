"""The appearance-based topological map, built incrementally (first seed, section 3).

Each image becomes a node: a particle of the mass-spring-damper system of
:mod:`appmap.spring`. A new node gets *appearance springs* to its ``k`` nearest nodes in
descriptor space (those under a distance threshold), whose rest length is the descriptor
distance times a scale, and, when odometry is used, a *vector odometry spring* to the previous
node holding the odometry displacement. As in the seed, the new particle first relaxes with
every other particle fixed, then the system relaxes; here "the system" is a bounded
neighbourhood of the new node (a few graph hops, a capped number of nodes), and the whole map
relaxes in a *global pass* only every so often, so the cost of an insertion does not grow with
the map.

Without odometry a new node gets only ``short_k`` such springs, to its closest looking nodes,
plus *geodesic springs* to nodes a few hops away along them, whose rest length is the
graph-geodesic distance (the sum of the short descriptor distances along the shortest path):
real descriptor distances are only locally linear in metric distance and saturate beyond a
step or two, so, as in Isomap, longer distances are measured along chains of short ones, and
the stiffness falls with the rest length (the seed's distance-dependent elastic constants).

Scales, so that descriptors of any magnitude work:

- the appearance threshold is relative: ``threshold`` times the median distance from each new
  node to its nearest node, over the last ``scale_window`` insertions (``threshold_mode =
  "absolute"`` takes ``threshold`` in descriptor units instead);
- without odometry the layout is in descriptor units (spring length = descriptor distance, as
  in the seed); with odometry it is in metres: appearance springs convert descriptor distance
  to metres with a curve learnt online from pairs of frames up to ``calibration_span``
  odometry steps apart (over such spans odometry is accurate even when it drifts). Near a
  point the relation is about linear (the seed's Fig. 4), so the curve starts as the median
  ratio of odometry distance to descriptor distance; with more samples it also removes the
  floor that noise adds to descriptor distances and the flattening further out.

Odometry drifts in heading, so odometry displacements are not used in the odometry frame: each
odometry spring's rest displacement is the odometry step rotated by the local rotation from the
odometry frame to the map, estimated (least squares over a short window of nodes) from the
layout itself, so that only the locally accurate shape of the odometry path is imposed and the
appearance springs decide the rest. The rotations are re-estimated at every global pass, and so
is a constant heading bias per metre (a robot that drives back and forth shows it as opposite
bends), which is then removed from the odometry.

The map never holds NaN or inf: :func:`appmap.spring.relax` recovers from divergence, a
non-finite descriptor is refused with ``ValueError`` and a non-finite ``odom_xy`` counts as
missing.
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Any

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares
from scipy.sparse.linalg import spsolve

from appmap.errors import ConfigError
from appmap.landmarks import farthest_landmarks, landmark_mds
from appmap.records import readonly
from appmap.spring import (
    SpringParams,
    Springs,
    StiffnessLaw,
    detect_folds,
    energy,
    relax,
    stiffness,
)

__all__ = [
    "ThresholdMode",
    "InitLayout",
    "MapParams",
    "MapUpdate",
    "TopologicalMap",
    "appearance_springs",
    "build_batch",
    "refine",
]

_APPEARANCE, _ODOMETRY, _GEODESIC = 0, 1, 2


class ThresholdMode(Enum):
    """How :attr:`MapParams.threshold` is read."""

    RELATIVE = "relative"  #: times the running median nearest-neighbour distance
    ABSOLUTE = "absolute"  #: descriptor units


class InitLayout(Enum):
    """Start layout of :func:`build_batch`."""

    RANDOM = "random"  #: uniform in a square holding the nodes at their typical spacing
    PCA = "pca"  #: the descriptors' first two principal components


def _stage(s_tot: int, drag: float, tol: float) -> SpringParams:
    # Light relative damping and a drag near critical for the slow modes: the stability
    # bound, not xi, sets the step (limit_step), so large xi only means "as fast as stable".
    return SpringParams(xi=2.0, s_tot=s_tot, damping=0.1, drag=drag, limit_step=True,
                        step_safety=0.8, speed_tol=tol, force_tol=tol)


@dataclass(frozen=True, slots=True)
class MapParams:
    """Configuration of :class:`TopologicalMap` and :func:`build_batch`.

    Attributes
    ----------
    k : int
        Appearance springs per new node (to its ``k`` nearest nodes in descriptor space).
    threshold : float
        Appearance springs only to nodes closer than this (see ``threshold_mode``).
    threshold_mode : ThresholdMode
        ``relative``: ``threshold`` times the running median nearest-neighbour distance (no
        threshold before ``min_scale_samples`` nodes); ``absolute``: descriptor units.
    min_scale_samples : int
        Insertions before the running scales are trusted.
    scale_window : int
        Number of recent insertions the running medians look at.
    law : StiffnessLaw
        Stiffness of appearance springs against their descriptor distance, with the running
        nearest-neighbour median as the law's scale.
    k_appearance : float
        ``k0`` of appearance springs.
    k_odometry : float
        Stiffness of odometry springs (stronger than appearance ones: loop closures are
        weaker than the odometry chain).
    use_odometry : bool
        Use ``odom_xy`` when given; False builds from appearance alone, as the seed does.
    min_move : float
        Odometry displacements shorter than this (metres) do not enter the calibration.
    calibration_span : int
        The descriptor-distance-to-metres calibration learns from frame pairs up to this many
        odometry steps apart.
    heading_window : int
        Nodes over which the odometry-to-map rotation is estimated.
    heading_bias : bool
        Estimate a constant odometry heading bias (rad per metre) at each global pass and
        remove it from the odometry (see ``TopologicalMap._estimate_bias``).
    gate : float
        With odometry, drop an appearance spring whose length at the predicted position is
        more than ``gate`` times the larger of its rest length and the typical odometry step
        (``inf``: keep all): the odometry layout is locally right, so a match far from the
        prediction is a false one.
    loop_k : int
        With odometry, appearance springs per new node (the ``loop_k`` nearest in descriptor
        space that pass the gates); ``k`` is the appearance-only count.
    k_loop : float
        ``k0`` of those appearance springs: weak against the odometry springs, whose steps
        are right to a few per cent where a descriptor distance is right to a step at best;
        their main use is the heading-bias fit, which does not depend on their stiffness.
    loop_exclude : int
        With odometry, no appearance spring to the last ``loop_exclude`` nodes of the same
        odometry chain: the odometry springs already hold them, better than a descriptor
        distance that saturates within a few steps.
    linear_range : float
        With odometry, appearance springs only for descriptor distances below
        ``linear_range`` times the running median descriptor distance of one odometry step:
        real descriptor distances grow about linearly over a step or so and then saturate
        (seed Fig. 4), so only the closest looking nodes say how far apart they are; their
        rest lengths are capped at the running median step length (``inf``: no gate).
    bias_range : float
        Half-width (rad per metre) of the search of the odometry heading bias (see
        ``TopologicalMap._estimate_bias``).
    loop_floor : int
        With odometry, candidate descriptor-distance floors of loop closures that look closer
        than one typical odometry step, fitted with the heading bias at each global pass
        (0: none, the calibrated curve alone). The calibration learns from frame pairs one to
        ``calibration_span`` steps apart, so below one step its curve is a guess: a robot
        that revisits places off its grid (a random walk) closes loops at a fraction of a
        step, where descriptor distances keep a floor (noise, lighting) and the guess is too
        long. Candidate ``f`` (``0, 1 / loop_floor, ..., (loop_floor - 1) / loop_floor``)
        makes the rest length of a closure of descriptor distance ``D`` below the typical
        step distance ``D1`` at most ``step * (D - f D1) / (D1 - f D1)`` (0 below the floor);
        the fit keeps the calibrated curve unless a floor lets the corrected odometry keep
        the closures at their rest lengths better (see ``TopologicalMap._estimate_bias``).
    loop_lift : int
        With odometry, candidate minimum rest lengths of loop closures, fitted with the
        heading bias and the floor at each global pass (0: none): ``g = 1 / loop_lift, ...,
        1`` of the typical odometry step. The converse of ``loop_floor``: where descriptor
        distances of one step vary a lot along a drive (kitchen: 180-710 for 0.1 m) and
        saturate within a step, the calibration's extrapolation below its first bin is zero
        for about half of the true one-step closures; such rest lengths pull the rows of a
        serpentine together and the bias fit off (kitchen: 0.034 rad/m against the
        simulator's 0.017). Candidate ``g`` makes every closure's rest length at least
        ``g`` steps.
    lift_margin : float
        A lifted rest-length model is chosen only when its robust cost is below the best of
        the calibrated curve and the floors by more than this (Cauchy cost units, about one
        closure at its scale): on grids with a few slightly short closures the lift gains
        0.0-0.2 and only moves the bias within the heading noise; where the calibration is
        wrong it gains 5-40.
    heading_knot : float
        With odometry and ``heading_bias``, knot spacing (metres of travel) of a heading
        correction fitted on top of the constant bias at each global pass (0: the constant
        bias alone, as before). Odometry heading drifts by a bias per metre plus a random walk
        (simulator: 1 deg/m and 0.3 deg per step), which no constant bias undoes: a serpentine
        row a few degrees off puts its far end a step off its neighbour row. The correction
        is piecewise linear over travel; it and the bias are fitted by robust (Cauchy, scale
        ``heading_scale``) Gauss-Newton of the loop closures' lengths in the corrected
        odometry against their rest lengths, starting from the grid-searched bias, with a
        random-walk prior on the knot differences (``heading_walk``), so with few closures
        or little travel the correction stays near zero. At most 256 knots: on longer drives
        the spacing grows (the fit's cost stays about linear in the closures).
    heading_walk : float
        Standard deviation (rad) of the odometry heading random walk per odometry step: the
        prior of the difference of two adjacent knots of the heading correction has standard
        deviation ``heading_walk * sqrt(heading_knot / typical step)``.
    heading_scale : float
        Cauchy scale of the heading-correction fit, a fraction of the typical odometry step
        (the grid search of the bias and rest-length model uses half a step; the refinement
        needs the sharper scale, or the prior wins over the closures: on the simulator's grids
        the closures' rest lengths are right to a few millimetres).
    local_turns : bool
        Rotate each odometry step by the local odometry-to-map rotation estimated from the
        layout (lets strong appearance springs bend the odometry path); False keeps the steps
        in the (bias-corrected) odometry frame.
    geodesic_hops : int
        Appearance only: besides its ``k`` short springs, a new node gets springs to nodes up
        to this many hops away along the short springs, with rest length the graph-geodesic
        distance (the sum of the short descriptor distances along the shortest path, a
        Dijkstra bounded to ``geodesic_nodes`` nodes). Descriptor distances are only locally
        linear in metric distance (they saturate beyond a step or two), so, as in Isomap,
        long distances are measured along chains of short ones (0: no geodesic springs).
    short_k : int
        Appearance only with geodesic springs: short springs per new node (its ``short_k``
        nearest under the threshold; at most ``k``). Only the closest looking nodes say how
        far apart they are; the geodesic springs carry the longer distances.
    knn_graph : bool
        Appearance only: keep the short springs the symmetric ``short_k``-nearest-neighbour
        graph of all the nodes so far, as Isomap's graph of the whole set would be: a new node
        that becomes one of an earlier node's ``short_k`` nearest gets a spring to it, and the
        earlier node's spring to the neighbour it no longer counts is removed (unless that
        neighbour counts it, or it is the spring that first tied a node to the map, which keeps
        the graph connected). Without it a node keeps the springs to the nearest nodes that
        existed when it was inserted: for the first nodes of a drive these are nodes several
        steps away along it, whose saturated descriptor distances are too short (shortcuts).
    landmarks : int
        Appearance only: at each global pass the map is laid out again from the
        graph-geodesic distances along the short springs to this many landmarks (landmark
        MDS, :mod:`appmap.landmarks`), and every node gets springs to the landmarks with those
        distances as rest lengths and stiffness ``k_landmark * (s / L) ** 2`` (as the geodesic
        springs); the relaxation then starts from whichever of the current layout and the
        landmark layout has the lower spring energy (0: no landmarks).
    k_landmark : float
        See ``landmarks``.
    geodesic_active : int
        ``max_active`` for a node with geodesic springs (at most ``max_active``): its ball
        fills within fewer hops, and a smaller one measured as good and cheaper.
    geodesic_k : int
        Geodesic springs per new node, spread evenly over the geodesic distances reached.
    geodesic_nodes : int
        Nodes the bounded Dijkstra settles at most.
    k_geodesic, geodesic_power : float
        Stiffness of a geodesic spring of rest length ``L``: ``k_geodesic * (s / L) **
        geodesic_power`` with ``s`` the running nearest-neighbour distance (the weights of
        stress majorization for power 2: relative, not absolute, errors count).
    hops, max_active : int
        After an insertion the nodes within ``hops`` graph hops of the new node, at most
        ``max_active`` of them, relax; the nodes they are tied to stay fixed.
    global_period : int
        A global pass runs when at least ``max(global_period, global_growth * n)`` insertions
        were made since the last one (``global_period = 0``: never).
    global_growth : float
        See ``global_period``; makes the amortised cost of global passes constant.
    global_rounds : int
        Rounds of (re-estimate the odometry rotations, relax everything) per global pass.
    fold_check : bool
        Run :func:`appmap.spring.detect_folds` after each global pass.
    refine : bool
        Polish each global pass by least squares (:func:`refine`).
    place, local, whole : SpringParams
        Relaxation of the new particle alone, of the neighbourhood, and of the global pass.
    whole_odometry : SpringParams
        The global pass of a map with odometry: it starts from the corrected odometry, which
        is near rest already, so it needs fewer steps (300 measured the same maps to four
        decimals as 1000 on the logs of docs/mapping.md, for about 60 % of the cost).
    seed : int
        Seed of :func:`build_batch`'s random layout.
    """

    k: int = 8
    threshold: float = 1.8
    threshold_mode: ThresholdMode = ThresholdMode.RELATIVE
    min_scale_samples: int = 3
    scale_window: int = 256
    law: StiffnessLaw = StiffnessLaw.INVERSE
    k_appearance: float = 1.0
    k_odometry: float = 1.0
    use_odometry: bool = True
    min_move: float = 1e-3
    calibration_span: int = 3
    heading_window: int = 8
    heading_bias: bool = True
    gate: float = 1.5
    loop_k: int = 1
    k_loop: float = 0.01
    loop_exclude: int = 3
    linear_range: float = 1.5
    bias_range: float = 0.1
    loop_floor: int = 10
    loop_lift: int = 1
    lift_margin: float = 1.0
    heading_knot: float = 1.0
    heading_walk: float = 0.005
    heading_scale: float = 0.25
    local_turns: bool = False
    geodesic_hops: int = 0
    geodesic_active: int = 16
    short_k: int = 4
    knn_graph: bool = True
    landmarks: int = 32
    k_landmark: float = 1.0
    geodesic_k: int = 8
    geodesic_nodes: int = 128
    k_geodesic: float = 1.0
    geodesic_power: float = 2.0
    hops: int = 2
    max_active: int = 32
    global_period: int = 16
    global_growth: float = 0.25
    global_rounds: int = 1
    fold_check: bool = True
    refine: bool = False
    place: SpringParams = field(default_factory=lambda: _stage(60, 2.0, 3e-3))
    local: SpringParams = field(default_factory=lambda: _stage(100, 2.0, 3e-3))
    whole: SpringParams = field(default_factory=lambda: _stage(1000, 0.3, 1e-4))
    whole_odometry: SpringParams = field(default_factory=lambda: _stage(300, 0.3, 1e-4))
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold_mode", ThresholdMode(self.threshold_mode))
        object.__setattr__(self, "law", StiffnessLaw(self.law))
        for name in ("place", "local", "whole", "whole_odometry"):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, SpringParams.from_dict(value))
            elif not isinstance(value, SpringParams):
                raise ConfigError(f"map parameter {name} must be spring parameters, got {value!r}")
        if self.k < 1:
            raise ConfigError(f"map parameter k must be >= 1, got {self.k}")
        for name in ("threshold", "k_appearance", "k_odometry", "gate", "bias_range", "k_loop",
                     "linear_range", "k_landmark"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"map parameter {name} must be > 0, got {getattr(self, name)}")
        for name in ("min_scale_samples", "scale_window", "heading_window", "max_active",
                     "global_rounds", "calibration_span", "geodesic_nodes", "geodesic_active"):
            if getattr(self, name) < 1:
                raise ConfigError(f"map parameter {name} must be >= 1, got {getattr(self, name)}")
        if self.short_k < 1:
            raise ConfigError(f"map parameter short_k must be >= 1, got {self.short_k}")
        if self.geodesic_hops < 0 or self.geodesic_k < 0 or not self.k_geodesic > 0:
            raise ConfigError("map parameters geodesic_hops, geodesic_k must be >= 0 and "
                              f"k_geodesic > 0, got {self.geodesic_hops}, {self.geodesic_k}, "
                              f"{self.k_geodesic}")
        if self.landmarks < 0 or self.landmarks in (1, 2):
            raise ConfigError(f"map parameter landmarks must be 0 or >= 3, got {self.landmarks}")
        if self.loop_k < 0 or self.loop_exclude < 0 or self.loop_floor < 0:
            raise ConfigError(f"map parameters loop_k, loop_exclude and loop_floor must be >= 0, "
                              f"got {self.loop_k}, {self.loop_exclude}, {self.loop_floor}")
        if self.loop_lift < 0 or not self.lift_margin >= 0:
            raise ConfigError(f"map parameters loop_lift and lift_margin must be >= 0, "
                              f"got {self.loop_lift}, {self.lift_margin}")
        if not (0 <= self.heading_knot < math.inf and self.heading_walk > 0
                and self.heading_scale > 0):
            raise ConfigError("map parameters heading_knot must be >= 0, heading_walk and "
                              f"heading_scale > 0, got {self.heading_knot}, "
                              f"{self.heading_walk}, {self.heading_scale}")
        if self.hops < 0 or self.global_period < 0 or self.global_growth < 0 or self.min_move < 0:
            raise ConfigError("map parameters hops, global_period, global_growth and min_move "
                              f"must be >= 0, got {self.hops}, {self.global_period}, "
                              f"{self.global_growth}, {self.min_move}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MapParams:
        """Build from plain values (enums by name, spring stages as tables), refusing unknown
        keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown map parameters {unknown}; known: {sorted(known)}")
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad map parameters: {exc}") from None


@dataclass(frozen=True, slots=True)
class MapUpdate:
    """What one :meth:`TopologicalMap.update` did.

    Attributes
    ----------
    node : int
        Index of the new node.
    springs : Springs
        Springs added with it (global node indices; appearance rest lengths in map units at
        the time, odometry offsets as first set).
    steps : int
        Relaxation steps in all stages of this update.
    energy : (s + 1,) float64
        Energy trace of the neighbourhood relaxation (empty for the first node).
    global_pass : bool
        A global pass ran after the insertion.
    folded : bool
        Verdict of the latest fold check (after the latest global pass).
    diverged : bool
        Some stage had to recover from divergence.
    removed : (r, 2) int64
        Node pairs whose spring this update removed (``i < j``; see ``MapParams.knn_graph``).
    """

    node: int
    springs: Springs
    steps: int
    energy: np.ndarray = field(repr=False)
    global_pass: bool
    folded: bool
    diverged: bool
    removed: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64), repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "energy", readonly(np.asarray(self.energy, dtype=np.float64)))
        object.__setattr__(self, "removed", readonly(
            np.asarray(self.removed, dtype=np.int64).reshape(-1, 2)))


class _Ring:
    """The last ``size`` values of a stream, for running medians."""

    __slots__ = ("values", "count")

    def __init__(self, size: int) -> None:
        self.values = np.zeros(size)
        self.count = 0

    def push(self, value: float) -> None:
        self.values[self.count % self.values.shape[0]] = value
        self.count += 1

    def median(self) -> float:
        return float(np.median(self.values[: min(self.count, self.values.shape[0])]))


class _Calibration:
    """Descriptor distance to metres, learnt from pairs of frames a few odometry steps apart
    (over such short spans odometry is accurate even when it drifts).

    Piecewise linear through the medians of equal-count bins of descriptor distance, made
    non-decreasing. Below the first bin it follows ``r**2 = a D**2 + b`` through the first two
    bins: descriptor distance does not fall to 0 at the same place (noise, lighting), and this
    removes that floor. Beyond the last bin it keeps the last slope. With one bin it is the
    median ratio ``r / D``; with no samples, the identity.
    """

    __slots__ = ("d", "r", "count", "bins", "_fitted", "_kd", "_kr", "_a", "_b", "_slope")

    def __init__(self, size: int, bins: int = 8) -> None:
        self.d = np.zeros(size)
        self.r = np.zeros(size)
        self.count = 0
        self.bins = bins
        self._fitted = -1
        self._kd = self._kr = np.ones(1)
        self._a, self._b, self._slope = 1.0, 0.0, 1.0

    def push(self, distance: float, metres: float) -> None:
        at = self.count % self.d.shape[0]
        self.d[at], self.r[at] = distance, metres
        self.count += 1

    def _fit(self) -> None:
        self._fitted = self.count
        m = min(self.count, self.d.shape[0])
        order = np.argsort(self.d[:m], kind="stable")
        d, r = self.d[:m][order], self.r[:m][order]
        bins = max(1, min(self.bins, m // 6))
        size = m // bins
        kd = np.median(d[: bins * size].reshape(bins, size), axis=1)
        kr = np.maximum.accumulate(np.median(r[: bins * size].reshape(bins, size), axis=1))
        keep = np.concatenate([[True], np.diff(kd) > 0])
        kd, kr = kd[keep], kr[keep]
        self._kd, self._kr = kd, kr
        ratio = kr[0] / max(kd[0], 1e-300)
        self._a, self._b, self._slope = ratio ** 2, 0.0, ratio
        if kd.shape[0] >= 2:
            a = (kr[1] ** 2 - kr[0] ** 2) / (kd[1] ** 2 - kd[0] ** 2)
            if a > 0:
                self._a, self._b = a, kr[0] ** 2 - a * kd[0] ** 2
            self._slope = (kr[-1] - kr[-2]) / (kd[-1] - kd[-2])

    def __call__(self, distance: np.ndarray) -> np.ndarray:
        """Metres for descriptor distances ``distance`` (any shape)."""
        d = np.asarray(distance, dtype=np.float64)
        if self.count == 0:
            return d.copy()
        if self._fitted != self.count and (
                self._fitted < 0 or self.count < 64 or self.count - self._fitted >= 64):
            self._fit()
        kd, kr = self._kd, self._kr
        out = np.interp(d, kd, kr)
        low = d < kd[0]
        if low.any():
            out[low] = np.sqrt(np.maximum(self._a * d[low] ** 2 + self._b, 0.0))
        high = d > kd[-1]
        if high.any():
            out[high] = kr[-1] + max(self._slope, 0.0) * (d[high] - kd[-1])
        return out


def _align_rigid(layout: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``layout`` rotated (or reflected) and shifted onto ``target`` by least squares, not
    scaled (both are in the same units)."""
    a = layout - layout.mean(axis=0)
    b = target - target.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    return a @ (u @ vt) + target.mean(axis=0)


def _join(a: Springs, b: Springs) -> Springs:
    """Both spring sets as one."""
    return Springs._trusted(np.concatenate([a.i, b.i]), np.concatenate([a.j, b.j]),
                            np.concatenate([a.rest, b.rest]),
                            np.concatenate([a.stiffness, b.stiffness]),
                            np.concatenate([a.offset, b.offset]))


def _grow(array: np.ndarray, size: int) -> np.ndarray:
    if size <= array.shape[0]:
        return array
    bigger = np.zeros((max(size, 2 * array.shape[0]),) + array.shape[1:], dtype=array.dtype)
    bigger[: array.shape[0]] = array
    return bigger


def _rotation(odom: np.ndarray, layout: np.ndarray) -> complex | None:
    """Unit complex rotating odometry points onto layout points (least squares), or None."""
    o = odom - odom.mean()
    p = layout - layout.mean()
    c = complex(np.vdot(o, p))
    if abs(c) <= 1e-12 * float(np.vdot(o, o).real) or abs(c) == 0:
        return None
    return c / abs(c)


class TopologicalMap:
    """An incrementally built topological map; one verb, :meth:`update`.

    An update (1) finds the ``k`` nearest nodes to the new descriptor (one matrix-vector
    product over a preallocated float32 matrix, then exact distances for a few candidates),
    (2) places the new particle at the odometry prediction, or, without odometry, on the
    ring around its best match that best fits its springs, (3) adds its springs, (4) relaxes
    the new particle with every other particle fixed, (5) relaxes the nodes within ``hops``
    graph hops (at most ``max_active``) with the nodes they are tied to fixed, and (6) every
    ``max(global_period, global_growth * n)`` insertions runs a global pass: re-estimate the
    odometry heading bias and rotations, relax the whole map, check it for folds. Steps 1-5
    cost about the same whatever the size of the map; step 6 is linear in it but rarer as the
    map grows, so the total cost grows about linearly.

    Parameters
    ----------
    params : MapParams
    """

    def __init__(self, params: MapParams = MapParams()) -> None:
        self.params = params
        self._n = 0
        self._d = -1
        self._desc = np.zeros((0, 0), np.float32)
        self._sq = np.zeros(0, np.float32)
        self._pos = np.zeros(0, np.complex128)
        self._odom = np.zeros(0, np.complex128)  # odometry as given (NaN: none)
        self._yaw = np.zeros(0)  # odometry yaw as given, rad (NaN: none)
        self._codom = np.zeros(0, np.complex128)  # odometry with the heading bias removed
        self._travel = np.zeros(0)  # odometry path length from the start of t's chain
        self._bias = 0.0  # estimated odometry heading bias, rad per metre
        self._curve = np.zeros(0)  # heading correction on top of the bias at the latest pass
        self._floor = -1.0  # fitted loop-closure floor, fraction of a step's distance (<0: none)
        self._lift = 0.0  # fitted loop-closure minimum rest length, fraction of a step (0: none)
        self._stamps = np.zeros(0, np.int64)
        self._link = np.zeros(0, bool)  # node t has an odometry spring to t - 1
        self._chain = np.zeros(0, np.int64)  # first node of t's odometry chain
        self._local = np.zeros(0, np.int64)  # scratch: node -> index in a local relaxation
        self._odo_spring = np.zeros(0, np.int64)  # node t's odometry spring to t - 1, or -1
        self._m = 0
        self._si = np.zeros(0, np.int64)
        self._sj = np.zeros(0, np.int64)
        self._kind = np.zeros(0, np.int8)
        self._k = np.zeros(0)
        self._dist = np.zeros(0)  # descriptor distance (appearance springs)
        self._step = np.zeros(0, np.complex128)  # odometry displacement (odometry springs)
        self._turn = np.zeros(0, np.complex128)  # odometry-to-map rotation (odometry springs)
        self._adj: list[list[int]] = []
        self._short: list[list[tuple[int, float]]] = []  # appearance springs: (node, distance)
        self._inc: list[list[int]] = []
        self._alive = np.zeros(0, bool)  # springs not removed (see MapParams.knn_graph)
        self._knn: list[list[tuple[float, int]]] = []  # knn_graph: (distance, node), nearest first
        self._kth = np.zeros(0)  # knn_graph: distance to a node's short_k-th nearest (inf: fewer)
        self._pair: dict[int, int] = {}  # knn_graph: i << 32 | j (i < j) -> its short spring
        self._anchor: set[int] = set()  # knn_graph: springs that first tied a node to the map
        self._lm_nodes = np.zeros(0, np.int64)  # landmarks of the latest global pass
        self._lm_rest = np.zeros((0, 0))  # (nodes then, landmarks) rest lengths
        self._lm_k = np.zeros((0, 0))  # and stiffnesses (0: none)
        self._nn = _Ring(params.scale_window)
        self._nn_cached: tuple[int, float | None] = (-1, None)
        self._step_cached: tuple[tuple[int, int], tuple[float, float] | None] = ((-1, -1), None)
        self._calib = _Calibration(params.scale_window * params.calibration_span)
        self._d_step = _Ring(params.scale_window)  # descriptor distance of one odometry step
        self._m_step = _Ring(params.scale_window)  # length of one odometry step, metres
        self._heading = 1.0 + 0.0j
        self._since_global = 0
        self._folded = False

    # -- read-only views
    def __len__(self) -> int:
        return self._n

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) float64 node positions in the map frame (metres with odometry, descriptor
        units without)."""
        return readonly(self._pos[: self._n].copy().view(np.float64).reshape(self._n, 2))

    @property
    def edges(self) -> np.ndarray:
        """(m, 2) int64 distinct node pairs joined by a spring, ``i < j``, sorted."""
        alive = np.flatnonzero(self._alive[: self._m])
        if alive.size == 0:
            return readonly(np.zeros((0, 2), np.int64))
        a, b = self._si[alive], self._sj[alive]
        pairs = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1), axis=0)
        return readonly(pairs)

    @property
    def headings(self) -> np.ndarray:
        """(n,) float64 node headings in the map frame, rad in [-pi, pi): the odometry yaw
        less the heading correction over the node's travel along its chain (bias and curve:
        the map lays the nodes out in the corrected odometry frame, see
        :meth:`_estimate_bias`; with
        ``local_turns`` also turned by the rotation of the node's odometry spring). NaN where
        unknown: no odometry position or yaw (an appearance-only map's frame is arbitrary up
        to a rotation and a reflection), or with ``local_turns`` no odometry spring. Computed
        from the current bias when asked."""
        return readonly(self._headings(np.arange(self._n)))

    def heading(self, node: int) -> float:
        """The map heading of one node (as :attr:`headings`, without computing them all)."""
        if not 0 <= node < self._n:
            raise IndexError(f"node {node} is not in a map of {self._n}")
        return float(self._headings(np.array([node]))[0])

    def _headings(self, ids: np.ndarray) -> np.ndarray:
        """Map headings of the nodes ``ids`` (see :attr:`headings`)."""
        size = self._curve.size  # nodes inserted since the latest fit keep its last value
        curve = self._curve[np.minimum(ids, size - 1)] if size else 0.0
        yaw = self._yaw[ids] - self._bias * self._travel[ids] - curve
        if self.params.local_turns:
            spring = self._odo_spring[ids]
            turn = np.full(ids.shape[0], math.nan)
            turn[spring >= 0] = np.angle(self._turn[spring[spring >= 0]])
            yaw = yaw + turn
        return np.remainder(yaw + math.pi, 2 * math.pi) - math.pi

    @property
    def stamps_ns(self) -> np.ndarray:
        """(n,) int64 stamps of the nodes' frames."""
        return readonly(self._stamps[: self._n].copy())

    @property
    def descriptors(self) -> np.ndarray:
        """(n, d) float32 descriptors of the nodes."""
        return readonly(self._desc[: self._n].copy())

    @property
    def springs(self) -> Springs:
        """Every spring of the map with its current rest length and offset (not the landmark
        springs of the latest global pass: :attr:`landmark_springs`)."""
        return self._springs(np.flatnonzero(self._alive[: self._m]))

    @property
    def landmark_springs(self) -> Springs:
        """The springs to the landmarks of the latest global pass (``MapParams.landmarks``)."""
        return self._landmark_springs(np.arange(self._lm_rest.shape[0]))

    @property
    def folded(self) -> bool:
        """Verdict of the latest fold check."""
        return self._folded

    # -- scales
    def _nn_scale(self) -> float | None:
        """Running median nearest-neighbour distance (descriptor units), None while unknown;
        computed once per insertion."""
        if self._nn_cached[0] != self._nn.count:
            value = None
            if self._nn.count >= self.params.min_scale_samples:
                median = self._nn.median()
                value = median if median > 0 else None
            self._nn_cached = (self._nn.count, value)
        return self._nn_cached[1]

    def _metres(self, distance) -> np.ndarray:
        """Map length of appearance springs of descriptor distance ``distance``."""
        return self._calib(distance)

    def _step_scale(self) -> tuple[float, float] | None:
        """(descriptor distance, metres) of a typical odometry step, None while unknown;
        computed once per odometry step pushed."""
        key = (self._d_step.count, self._m_step.count)
        if self._step_cached[0] != key:
            value = None
            if self._m_step.count >= self.params.min_scale_samples:
                d, m = self._d_step.median(), self._m_step.median()
                value = (d, m) if d > 0 and m > 0 else None
            self._step_cached = (key, value)
        return self._step_cached[1]

    def _rest(self, distance, floor: float | None = None,
              lift: float | None = None) -> np.ndarray:
        """Rest length of appearance springs: the calibrated metres, capped at one typical
        step when ``linear_range`` gates them (the curve is only trusted that far), and below
        one step at most the line from the loop-closure floor (``floor``, a fraction of the
        typical step's descriptor distance; the fitted one when None, negative: none) to the
        typical step, and then at least ``lift`` typical steps (the fitted one when None, 0:
        none; see ``MapParams.loop_lift``)."""
        out = self._metres(distance)
        scale = self._step_scale()
        if scale is not None and math.isfinite(self.params.linear_range):
            out = np.minimum(out, scale[1])
            floor = self._floor if floor is None else floor
            if floor >= 0:
                out = np.minimum(out, self._floor_line(distance, floor, scale))
            lift = self._lift if lift is None else lift
            if lift > 0:
                out = np.maximum(out, lift * scale[1])
        return out

    @staticmethod
    def _floor_line(distance, floor: float, scale: tuple[float, float]) -> np.ndarray:
        """Metres on the line from descriptor distance ``floor * d1`` (0 m) to the typical
        step ``scale = (d1, m1)``, clipped to ``[0, m1]``."""
        d1, m1 = scale
        d0 = floor * d1
        return m1 * np.clip((np.asarray(distance, dtype=np.float64) - d0) / (d1 - d0), 0.0, 1.0)

    def _threshold(self) -> float:
        p = self.params
        if p.threshold_mode is ThresholdMode.ABSOLUTE:
            return p.threshold
        scale = self._nn_scale()
        return math.inf if scale is None else p.threshold * scale

    # -- springs
    def _springs(self, ids: np.ndarray) -> Springs:
        kind = self._kind[ids]
        app = kind != _ODOMETRY
        rest = np.where(app, self._rest(self._dist[ids]), 0.0)
        offset = np.where(app, 0.0, self._step[ids] * self._turn[ids])
        return Springs._trusted(self._si[ids], self._sj[ids], rest, self._k[ids],
                                offset.view(np.float64).reshape(-1, 2))

    def _add_springs(self, i: int, js: list[int], kinds: list[int], ks: list[float],
                     dists: list[float], steps: list[complex], turns: list[complex]) -> np.ndarray:
        count = len(js)
        lo, hi = self._m, self._m + count
        for name in ("_si", "_sj", "_kind", "_k", "_dist", "_step", "_turn", "_alive"):
            setattr(self, name, _grow(getattr(self, name), hi))
        self._alive[lo:hi] = True
        self._si[lo:hi] = i
        self._sj[lo:hi] = js
        self._kind[lo:hi] = kinds
        self._k[lo:hi] = ks
        self._dist[lo:hi] = dists
        self._step[lo:hi] = steps
        self._turn[lo:hi] = turns
        self._adj.append(list(js))
        self._inc.append(list(range(lo, hi)))
        self._short.append([])
        for s, j, kind, d in zip(range(lo, hi), js, kinds, dists):
            self._adj[j].append(i)
            self._inc[j].append(s)
            if kind == _APPEARANCE:
                self._short[i].append((j, d))
                self._short[j].append((i, d))
        self._m = hi
        return np.arange(lo, hi)

    def _remove_spring(self, s: int) -> None:
        """Take spring ``s`` out of the map (its slot stays, dead)."""
        i, j = int(self._si[s]), int(self._sj[s])
        self._alive[s] = False
        self._k[s] = 0.0
        for a, b in ((i, j), (j, i)):
            self._inc[a].remove(s)
            self._adj[a].remove(b)
            self._short[a] = [(v, d) for v, d in self._short[a] if v != b]
        self._pair.pop((min(i, j) << 32) | max(i, j), None)

    def _landmark_springs(self, nodes: np.ndarray) -> Springs:
        """The landmark springs of ``nodes`` (those that existed at the latest global pass)."""
        nodes = np.asarray(nodes, dtype=np.int64)
        nodes = nodes[nodes < self._lm_rest.shape[0]]
        k = self._lm_k[nodes].reshape(nodes.shape[0], self._lm_nodes.shape[0])
        keep = k > 0
        i = np.broadcast_to(nodes[:, None], k.shape)[keep]
        j = np.broadcast_to(self._lm_nodes[None, :], k.shape)[keep]
        return Springs._trusted(i, j, self._lm_rest[nodes][keep], k[keep],
                                np.zeros((i.shape[0], 2)))

    # -- the verb
    def update(self, descriptor: np.ndarray, odom_xy: np.ndarray | None = None,
               stamp_ns: int = 0, odom_yaw: float | None = None) -> MapUpdate:
        """Insert the node of one frame and relax the map around it.

        Parameters
        ----------
        descriptor : (d,) float
            The frame's position descriptor (compared by Euclidean distance).
        odom_xy : (2,) float or None
            Odometry position of the frame, metres, in the odometry frame; ignored when
            ``params.use_odometry`` is False.
        stamp_ns : int
            Log time of the frame, nanoseconds.
        odom_yaw : float or None
            Odometry yaw of the frame, rad, in the odometry frame (only for :attr:`headings`;
            ignored without ``odom_xy``).

        Returns
        -------
        MapUpdate
        """
        p = self.params
        q = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if self._d < 0:
            self._d = q.shape[0]
            self._desc = np.zeros((0, self._d), np.float32)
        if q.shape[0] != self._d:
            raise ValueError(f"descriptor has {q.shape[0]} values, the map's have {self._d}")
        if not np.all(np.isfinite(q)):
            raise ValueError("descriptor has non-finite values")
        odom = None
        if p.use_odometry and odom_xy is not None:
            o = np.asarray(odom_xy, dtype=np.float64).reshape(-1)
            if o.shape[0] != 2:
                raise ValueError(f"odom_xy must have 2 values, got {o.shape[0]}")
            if np.all(np.isfinite(o)):
                odom = complex(o[0], o[1])

        t = self._n
        self._grow_nodes(t + 1)
        self._desc[t] = q
        q64 = q.astype(np.float64)
        self._sq[t] = float(q64 @ q64)
        self._stamps[t] = int(stamp_ns)
        self._odom[t] = complex(math.nan, math.nan) if odom is None else odom
        self._yaw[t] = (float(odom_yaw) if odom is not None and odom_yaw is not None
                        else math.nan)

        # nearest nodes in descriptor space
        knn = not p.use_odometry and p.knn_graph
        near, near_d, approx = self._nearest(t, q, q64)
        threshold = self._threshold()
        linked = odom is not None and t > 0 and not math.isnan(self._odom[t - 1].real)
        step = 0j
        if linked:
            raw = odom - self._odom[t - 1]
            self._travel[t] = self._travel[t - 1] + abs(raw)
            angle = self._bias * self._travel[t] + (self._curve[-1] if self._curve.size else 0.0)
            step = raw * complex(math.cos(angle), -math.sin(angle))
            self._codom[t] = self._codom[t - 1] + step
        else:
            self._travel[t] = 0.0
            self._codom[t] = self._odom[t]
        prev_d = 0.0
        if linked:
            self._link[t] = True
            self._chain[t] = self._chain[t - 1]
            back = np.arange(t - 1, max(int(self._chain[t]), t - p.calibration_span) - 1, -1)
            spans = np.linalg.norm(self._desc[back].astype(np.float64) - q64, axis=1)
            prev_d = float(spans[0])
            if abs(raw) > p.min_move and prev_d > 0:
                self._d_step.push(prev_d)
                self._m_step.push(abs(raw))
            for d_back, o_back in zip(spans, self._odom[back]):
                if abs(odom - o_back) > p.min_move and d_back > 0:
                    self._calib.push(float(d_back), abs(odom - o_back))
        else:
            self._chain[t] = t
        if near_d.size and near_d[0] > 0:  # exact repeats say nothing about the spacing
            self._nn.push(float(near_d[0]))

        if linked:
            # loop closures only: not the recent nodes of this chain (the odometry holds
            # them), and only as far as descriptor distance still measures metres
            keep = ~((self._chain[near] == self._chain[t]) & (t - near <= p.loop_exclude))
            scale = self._step_scale()
            if scale is not None and math.isfinite(p.linear_range):
                keep &= near_d <= p.linear_range * scale[0]
            else:
                keep &= near_d < threshold
            count = p.loop_k
        else:
            keep = near_d < threshold
            count = (min(p.k, p.short_k)
                     if odom is None and (p.geodesic_hops > 0 or knn) else p.k)
        js = [int(j) for j in near[keep][:count]]
        ds = [float(d) for d in near_d[keep][:count]]
        if knn:  # and the earlier nodes that now count the new one among their nearest
            rev, rev_d = self._counted_by(t, q64, approx)
            for j, d in zip(rev, rev_d):
                if d < threshold and j not in js:
                    js.append(int(j))
                    ds.append(float(d))
        if not js and not linked and near.size:
            js, ds = [int(near[0])], [float(near_d[0])]  # keep the graph connected
        if linked and (t - 1) in js:  # the odometry spring stands for this pair
            at = js.index(t - 1)
            del js[at], ds[at]

        law_scale = self._nn_scale() or (float(near_d[0]) if near_d.size and near_d[0] > 0
                                         else 1.0)
        k0 = p.k_loop if linked else p.k_appearance
        ks = list(stiffness(np.asarray(ds), p.law, k0, law_scale)) if ds else []

        kinds = [_APPEARANCE] * len(js)
        if not linked and odom is None and p.geodesic_hops > 0 and p.geodesic_k > 0 and js:
            gj, gd = self._geodesic(js, ds)
            if gj:
                js, ds = js + gj, ds + gd
                ks += list(p.k_geodesic * (law_scale / np.asarray(gd)) ** p.geodesic_power)
                kinds += [_GEODESIC] * len(gj)

        # placement
        if linked:
            turn = self._trailing_turn(t) if p.local_turns else 1.0 + 0.0j
            z0 = self._pos[t - 1] + turn * step
            if math.isfinite(p.gate) and js:
                scale = self._step_scale()
                typical = scale[1] if scale is not None else abs(step)
                length = np.abs(z0 - self._pos[js])
                ok = length <= p.gate * np.maximum(self._rest(np.asarray(ds)), typical)
                js = [j for j, good in zip(js, ok) if good]
                ks = [k for k, good in zip(ks, ok) if good]
                ds = [d for d, good in zip(ds, ok) if good]
                kinds = [c for c, good in zip(kinds, ok) if good]
        else:
            turn = 1.0 + 0.0j
            if t == 0:
                z0 = odom if odom is not None else 0j
            else:
                far = ~np.isin(near, js)
                z0 = self._ring_search(js, self._metres(np.asarray(ds)), np.asarray(ks),
                                       near[far], self._metres(near_d[far]))
        self._pos[t] = z0
        self._n = t + 1

        steps_ = [0j] * len(js)
        turns = [1.0 + 0.0j] * len(js)
        if linked:
            js.append(t - 1)
            kinds.append(_ODOMETRY)
            ks.append(p.k_odometry)
            ds.append(prev_d)
            steps_.append(step)
            turns.append(turn)
        added = self._add_springs(t, js, kinds, ks, ds, steps_, turns)
        self._odo_spring[t] = added[-1] if linked else -1
        removed: list[tuple[int, int]] = []
        if knn:
            removed = self._update_knn(t, near[:count], near_d[:count], rev, rev_d, added)

        total_steps, diverged, trace = 0, False, np.zeros(0)
        if js:
            # the new particle alone, everything else fixed
            result = self._relax_nodes([t], p.place)
            total_steps += result.steps
            diverged |= result.diverged
            # then its neighbourhood
            cap = (min(p.max_active, p.geodesic_active) if _GEODESIC in kinds
                   else p.max_active)
            result = self._relax_nodes(self._ball(t, cap), p.local)
            total_steps += result.steps
            diverged |= result.diverged
            trace = result.energy
        if linked:
            self._heading = turn

        self._since_global += 1
        global_pass = bool(p.global_period) and self._since_global >= max(
            p.global_period, p.global_growth * self._n)
        if global_pass:
            steps_g, div_g = self._global_pass()
            total_steps += steps_g
            diverged |= div_g

        return MapUpdate(node=t, springs=self._springs(added), steps=total_steps, energy=trace,
                         global_pass=global_pass, folded=self._folded, diverged=diverged,
                         removed=np.asarray(removed, np.int64).reshape(-1, 2))

    # -- pieces of an update
    def _grow_nodes(self, size: int) -> None:
        if size <= self._pos.shape[0]:
            return
        for name in ("_desc", "_sq", "_pos", "_odom", "_codom", "_travel", "_stamps", "_link",
                     "_chain", "_local", "_odo_spring", "_kth", "_yaw"):
            setattr(self, name, _grow(getattr(self, name), size))

    def _nearest(self, t: int, q: np.ndarray, q64: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nearest existing nodes to ``q`` by exact distance, nearest first, and the
        float32 squared distances to all of them less ``|q|^2``."""
        if t == 0:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.float32)
        approx = self._sq[:t] - 2.0 * (self._desc[:t] @ q)
        count = min(t, self.params.k + 8)
        cand = (np.argpartition(approx, count - 1)[:count] if count < t
                else np.arange(t))
        exact = np.linalg.norm(self._desc[cand].astype(np.float64) - q64, axis=1)
        order = np.argsort(exact, kind="stable")
        return cand[order].astype(np.int64), exact[order], approx

    def _counted_by(self, t: int, q64: np.ndarray, approx: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The earlier nodes that have the new node ``t`` closer than their ``short_k``-th
        nearest (any node with fewer), and their exact distances to it."""
        if t == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        kth = self._kth[:t]
        # float32 squared distances are off by far less than 10 %
        cand = np.flatnonzero(approx + float(q64 @ q64) <= 1.1 * kth * kth)
        exact = np.linalg.norm(self._desc[cand].astype(np.float64) - q64, axis=1)
        ok = exact < kth[cand]
        return cand[ok].astype(np.int64), exact[ok]

    def _update_knn(self, t: int, near: np.ndarray, near_d: np.ndarray, rev: np.ndarray,
                    rev_d: np.ndarray, added: np.ndarray) -> list[tuple[int, int]]:
        """Record node ``t``'s nearest nodes and its springs, insert ``t`` among the nearest
        of the nodes ``rev``, and remove the springs to the nodes they no longer count (see
        ``MapParams.knn_graph``); returns the removed pairs."""
        count = min(self.params.k, self.params.short_k)
        short = [int(s) for s in added if self._kind[s] == _APPEARANCE]
        for s in short:
            i, j = int(self._si[s]), int(self._sj[s])
            self._pair[(min(i, j) << 32) | max(i, j)] = s
        if short:  # the closest of them ties t to the map for good: the graph stays connected
            self._anchor.add(min(short, key=lambda s: self._dist[s]))
        self._knn.append([(float(d), int(u)) for d, u in zip(near_d, near)])
        self._kth[t] = near_d[count - 1] if near_d.shape[0] >= count else math.inf
        removed = []
        for j, d in zip(rev.tolist(), rev_d.tolist()):
            mine = self._knn[j]
            bisect.insort(mine, (d, t))
            if len(mine) > count:
                _, u = mine.pop()
                code = (min(j, u) << 32) | max(j, u)
                s = self._pair.get(code)
                if (s is not None and s not in self._anchor
                        and all(v != j for _, v in self._knn[u])):
                    self._remove_spring(s)
                    removed.append((min(j, u), max(j, u)))
            if len(mine) >= count:
                self._kth[j] = mine[count - 1][0]
        return removed

    def _geodesic(self, js: list[int], ds: list[float]) -> tuple[list[int], list[float]]:
        """Nodes 2 to ``geodesic_hops`` hops from a new node tied to ``js`` at descriptor
        distances ``ds``, and their graph-geodesic distances along the appearance springs (a
        Dijkstra that settles at most ``geodesic_nodes`` nodes); ``geodesic_k`` of them,
        spread evenly over the distances reached."""
        p = self.params
        best: dict[int, float] = {}
        hops: dict[int, int] = {}
        heap = [(d, 1, j) for j, d in zip(js, ds)]
        heapq.heapify(heap)
        done: dict[int, float] = {}
        while heap and len(done) < p.geodesic_nodes:
            d, h, u = heapq.heappop(heap)
            if u in done:
                continue
            done[u] = d
            hops[u] = h
            if h >= p.geodesic_hops:
                continue
            for v, w in self._short[u]:
                nd = d + w
                if v not in done and nd < best.get(v, math.inf):
                    best[v] = nd
                    heapq.heappush(heap, (nd, h + 1, v))
        direct = set(js)
        far = sorted((d, u) for u, d in done.items() if u not in direct and hops[u] >= 2)
        if not far:
            return [], []
        count = min(p.geodesic_k, len(far))
        picks = np.unique(np.round(np.linspace(len(far) - 1, 0, count)).astype(int))
        return [far[i][1] for i in picks], [float(far[i][0]) for i in picks]

    def _trailing_turn(self, t: int) -> complex:
        """Rotation from the odometry frame to the map over the last nodes of t's chain."""
        lo = max(int(self._chain[t]), t - self.params.heading_window)
        if t - lo < 2:
            return self._heading
        turn = _rotation(self._codom[lo:t], self._pos[lo:t])
        return self._heading if turn is None else turn

    def _ring_search(self, js: list[int], rest: np.ndarray, ks: np.ndarray,
                     others: np.ndarray, others_rest: np.ndarray) -> complex:
        """A start position for an appearance-only node: the point of a ring around its best
        match that best fits its springs while keeping the nodes it looks unlike (``others``,
        with their descriptor distances in map units) at least that far away."""
        centre = self._pos[js[0]]
        radius = rest[0] if rest[0] > 0 else 1e-6
        ring = centre + radius * np.exp(2j * np.pi * np.arange(24) / 24)
        stress = (ks * (np.abs(ring[:, None] - self._pos[js][None, :]) - rest) ** 2).sum(axis=1)
        if others.size:
            gap = others_rest[None, :] - np.abs(ring[:, None] - self._pos[others][None, :])
            stress = stress + (np.maximum(gap, 0.0) ** 2).sum(axis=1)
            # among equally good points, the one furthest from the unlike nodes
            stress = stress - 1e-6 * np.abs(ring[:, None] - self._pos[others][None, :]).min(
                axis=1) * radius
        return complex(ring[int(np.argmin(stress))])

    def _ball(self, t: int, cap: int) -> list[int]:
        """Nodes within ``hops`` graph hops of ``t``, breadth first, at most ``cap``."""
        seen = {t}
        order = [t]
        frontier = [t]
        for _ in range(self.params.hops):
            if not frontier:
                break
            nxt = []
            for u in frontier:
                for v in self._adj[u]:
                    if v not in seen:
                        seen.add(v)
                        order.append(v)
                        nxt.append(v)
                        if len(order) >= cap:
                            return order
            frontier = nxt
        return order

    def _relax_nodes(self, active: list[int], params: SpringParams):
        """Relax the ``active`` nodes with every node they are tied to held fixed."""
        ids = np.unique(np.fromiter((s for u in active for s in self._inc[u]), np.int64))
        act = np.asarray(active, dtype=np.int64)
        springs = self._springs(ids)
        if self._lm_nodes.size:
            springs = _join(springs, self._landmark_springs(act))
        si, sj = springs.i, springs.j
        # local numbering: the active nodes first, then the fixed ones they are tied to
        local = self._local
        local[np.concatenate([si, sj])] = -1
        local[act] = np.arange(act.shape[0])
        others = np.unique(np.concatenate([si[local[si] < 0], sj[local[sj] < 0]]))
        local[others] = np.arange(act.shape[0], act.shape[0] + others.shape[0])
        nodes = np.concatenate([act, others])
        springs = Springs._trusted(local[si], local[sj], springs.rest, springs.stiffness,
                                   springs.offset)
        fixed = np.zeros(nodes.shape[0], dtype=bool)
        fixed[act.shape[0]:] = True
        start = self._pos[nodes].view(np.float64).reshape(-1, 2)
        result = relax(start, springs, params, fixed=fixed)
        self._pos[act] = result.positions[: act.shape[0]].view(np.complex128)[:, 0]
        return result

    def _reestimate_turns(self, first: int = 0, last: int | None = None) -> None:
        """Odometry-to-map rotation of the odometry springs of nodes ``first..last`` from the
        layout, each over a window of ``heading_window`` nodes of its chain centred on it."""
        n = self._n
        last = n - 1 if last is None else min(last, n - 1)
        half = max(1, self.params.heading_window // 2)
        a, b = max(0, first - half), min(n, last + half + 1)
        link = self._link[a:b]
        if not link[max(first, 0) - a:].any():
            return
        first = max(first, 0)
        x = np.arange(first, last + 1)
        # a chain ends before the next node without an odometry spring (or at the slice end)
        breaks = a + np.flatnonzero(~link)
        breaks = np.append(breaks[breaks > a], b)
        end = breaks[np.searchsorted(breaks, x, side="right")] - 1
        lo = np.maximum(np.maximum(x - half, self._chain[x]), a) - a
        hi = np.minimum(x + half, end) - a
        odom = self._codom[a:b]
        known = ~np.isnan(odom.real)
        o = np.where(known, odom - (odom[known][0] if known.any() else 0j), 0j)
        z = self._pos[a:b] - self._pos[a]
        zero = np.zeros(1, np.complex128)
        c_oz, c_o, c_z = (np.concatenate([zero, np.cumsum(v)]) for v in (np.conj(o) * z, o, z))
        c_oo = np.concatenate([[0.0], np.cumsum(np.abs(o) ** 2)])
        count = (hi - lo + 1).astype(np.float64)
        s_o, s_z = c_o[hi + 1] - c_o[lo], c_z[hi + 1] - c_z[lo]
        cross = (c_oz[hi + 1] - c_oz[lo]) - np.conj(s_o) * s_z / count
        spread = (c_oo[hi + 1] - c_oo[lo]) - np.abs(s_o) ** 2 / count
        spring = self._odo_spring[x]
        good = ((spring >= 0) & (count >= 3)
                & (np.abs(cross) > 1e-9 * np.maximum(spread, 1e-300)))
        self._turn[spring[good]] = cross[good] / np.abs(cross[good])

    def _estimate_bias(self) -> None:
        """Update the odometry heading bias (rad per metre) from the appearance springs.

        A bias turns the odometry path by the same angle per metre whichever way the robot
        drives, so a serpentine drive comes out as rows bent alternately and fanned apart.
        The bias is the one that best lets the appearance springs of each odometry chain
        (loop closures: places seen again a row or a revisit later) keep their rest lengths
        in the corrected odometry: a robust (Cauchy) fit over a grid of biases in
        ``[-bias_range, bias_range]``, then a finer grid around the best. A wrong rest length
        moves every pair of two passes by about the same amount, which the bias cannot
        explain, so the fit follows how the pair lengths change along the passes.

        With ``loop_floor`` the same fit also chooses the rest lengths of the closures that
        look closer than one typical step (see :attr:`MapParams.loop_floor`): the calibrated
        curve, or the line from one of the candidate floors, whichever (jointly with the
        bias) costs least; ties keep the calibrated curve. On a grid every closure is a step
        long and the calibrated curve wins; on a random walk the closures are revisits at a
        fraction of a step, and rest lengths that are too long would make the fit prefer a
        bias that spreads revisits apart.

        With ``loop_lift`` the candidates also include rest lengths of at least ``g`` typical
        steps (see :attr:`MapParams.loop_lift`), chosen only when they cost ``lift_margin``
        less than the best of the others: where the calibrated curve makes true one-step
        closures zero long, no bias keeps them at their rest lengths, they cost about as much
        whatever the bias (flattening the cost) and pull the fit towards the bias that brings
        adjacent passes closest.

        With ``heading_knot`` the bias is then refined jointly with a heading correction that
        is piecewise linear over travel (see :meth:`_fit_curve`), for the chosen rest-length
        model, from two starts (the constant bias, and the latest correction) keeping the one
        of lower cost: the odometry's heading also random-walks, which no constant bias undoes.

        With fewer than ten loop closures the bias, floor, lift and correction are left as
        they are (new nodes keep the correction's last value). Then the
        corrected odometry and the odometry springs' steps are recomputed (without
        ``heading_bias`` only the floor and lift are fitted, and nothing else changes).
        """
        n, p = self._n, self.params
        link = self._link[:n]
        raw = np.where(link, self._odom[:n] - np.roll(self._odom[:n], 1), 0j)
        m = self._m
        app = np.flatnonzero(self._kind[:m] == _APPEARANCE)
        i, j = self._si[app], self._sj[app]
        same = self._chain[i] == self._chain[j]
        i, j = i[same], j[same]
        scale = self._step_scale()
        if i.size >= 10 and scale is not None:
            dist = self._dist[app[same]]
            floors = np.concatenate([[-1.0], np.arange(p.loop_floor) / max(p.loop_floor, 1),
                                     np.full(p.loop_lift, -1.0)])
            lifts = np.concatenate([np.zeros(1 + p.loop_floor),
                                    np.arange(1, p.loop_lift + 1) / max(p.loop_lift, 1)])
            rests = np.stack([self._rest(dist, floor=float(f), lift=float(g))
                              for f, g in zip(floors, lifts)])
            penalty = np.where(lifts > 0, p.lift_margin, 0.0)
            sigma = 0.5 * scale[1]
            lo = int(min(i.min(), j.min()))
            travel = self._travel[lo:n]
            steps = raw[lo:n].copy()
            steps[0] = 0.0  # pairs lie in one chain: positions relative to node lo suffice
            ii, jj = i - lo, j - lo

            def cost(biases: np.ndarray) -> np.ndarray:
                """(floors, biases) robust cost."""
                path = np.cumsum(steps[None, :] * np.exp(-1j * biases[:, None] * travel[None, :]),
                                 axis=1)
                length = np.abs(path[:, ii] - path[:, jj])
                r = (length[None, :, :] - rests[:, None, :]) / sigma
                return np.log1p(r * r).sum(axis=2)

            def best(biases: np.ndarray) -> tuple[float, float]:
                c = cost(biases) + penalty[:, None]  # model-major: on a tie the calibrated
                at = np.unravel_index(int(np.argmin(c)), c.shape)  # curve, the lower floor win
                return at[0], float(biases[at[1]])

            if p.heading_bias:
                grid = np.linspace(-p.bias_range, p.bias_range, 41)
                grid = np.append(grid, self._bias)
                _, bias = best(grid)
                fine = bias + np.linspace(-1.0, 1.0, 21) * (2.0 * p.bias_range / 40)
                grid = np.append(fine, bias)
            else:
                grid = np.array([self._bias])
            before = self._bias * travel + self._pad_curve(n)[lo:n]  # the latest correction
            model, self._bias = best(grid)
            self._floor, self._lift = float(floors[model]), float(lifts[model])
            if p.heading_bias and p.heading_knot > 0:
                base = steps * np.exp(-1j * self._bias * travel)
                # from the constant bias and from the latest correction: the cost has local
                # minima, and either start alone falls into one on some drives
                fits = [self._fit_curve(base, travel, ii, jj, rests[model],
                                        p.heading_scale * scale[1], scale[1], init)
                        for init in (None, before - self._bias * travel)]
                curve, extra, _ = min(fits, key=lambda fit: fit[2])
                self._bias += extra
                self._curve = np.concatenate([np.full(lo, curve[0]), curve])
        if not p.heading_bias:
            return
        self._curve = self._pad_curve(n)
        # corrected odometry: each chain restarts at its first odometry position
        angle = self._bias * self._travel[:n] + self._curve[:n]
        inc = np.where(link, raw * np.exp(-1j * angle),
                       np.where(np.isnan(self._odom[:n].real), 0j, self._odom[:n]))
        total = np.cumsum(inc)
        chain = self._chain[:n]
        base = np.where(chain > 0, total[np.maximum(chain - 1, 0)], 0j)
        self._codom[:n] = np.where(np.isnan(self._odom[:n].real), self._odom[:n], total - base)
        odo = np.flatnonzero(self._kind[: self._m] == _ODOMETRY)
        node = self._si[odo]
        self._step[odo] = self._codom[node] - self._codom[node - 1]
        if not p.local_turns:
            # the layout restarts from the corrected odometry, each chain from where its
            # first node lies (the slow modes of a long chain would take long to get there)
            known = ~np.isnan(self._codom[:n].real)
            shift = self._pos[chain] - self._codom[chain]
            self._pos[:n] = np.where(known, self._codom[:n] + shift, self._pos[:n])

    def _pad_curve(self, n: int) -> np.ndarray:
        """The heading correction of the latest fit for nodes ``0..n-1``: nodes inserted
        since keep its last value."""
        if self._curve.size >= n:
            return self._curve[:n]
        last = self._curve[-1] if self._curve.size else 0.0
        return np.concatenate([self._curve, np.full(n - self._curve.size, last)])

    def _fit_curve(self, steps: np.ndarray, travel: np.ndarray, ii: np.ndarray, jj: np.ndarray,
                   rest: np.ndarray, sigma: float, step_m: float,
                   init: np.ndarray | None = None,
                   iterations: int = 12) -> tuple[np.ndarray, float, float]:
        """Heading correction (rad, per node) on top of the constant bias, and a change of
        the bias (rad per metre): the correction is piecewise linear over travel with knots
        every ``heading_knot`` metres; both are fitted by robust (Cauchy, scale ``sigma``)
        Gauss-Newton of the loop-closure lengths ``|p_i - p_j|`` against ``rest``, where ``p``
        integrates ``steps`` (already corrected for the bias; ``steps[0]`` is the origin),
        each rotated by minus the correction plus the bias change times ``travel``, with a
        random-walk prior on the knot differences (standard deviation ``heading_walk *
        sqrt(heading_knot / step_m)``) and none on the bias change. Without closures the
        prior keeps the correction at zero (or at ``init``, the starting correction per
        node). Returns the correction per node, the bias change and the final cost.

        The Jacobian is sparse: closure ``(a, b)`` depends on the knots of the steps
        ``a+1..b`` only, and its derivatives are differences of prefix sums over each
        knot's steps, so an iteration costs O(nodes + closures x knots spanned)."""
        p = self.params
        s = np.cumsum(np.abs(steps))
        s -= s[0]
        h = max(p.heading_knot, float(s[-1]) / _MAX_KNOTS)  # bounded cost on long drives
        knot = np.minimum(np.floor(s / h).astype(np.int64), int(s[-1] // h))
        frac = s / h - knot
        count = int(knot[-1]) + 2
        a, b = np.minimum(ii, jj), np.maximum(ii, jj)
        # closure p involves the steps a+1..b, i.e. knots knot[a+1]..knot[b]+1
        first = knot[np.minimum(a + 1, b)]
        width = knot[b] + 2 - first
        row = np.repeat(np.arange(a.size), width)
        col = np.repeat(first, width) + (np.arange(row.size)
                                         - np.repeat(np.cumsum(width) - width, width))
        start = np.searchsorted(knot, np.arange(count + 1), side="left")  # first step of knot m
        a1, b1 = a[row] + 1, b[row] + 1
        lo_a, hi_a = start[col], start[col + 1]  # steps whose left knot is col
        lo_b, hi_b = start[np.maximum(col - 1, 0)], np.where(col > 0, start[col], 0)
        walk = p.heading_walk * math.sqrt(h / step_m)
        diff = sparse.diags([-np.ones(count - 1), np.ones(count - 1)], [0, 1],
                            shape=(count - 1, count))
        prior = (diff.T @ diff) / walk**2 + sparse.identity(count) * (1e-6 / walk**2)
        prior = sparse.block_diag([prior, sparse.identity(1) * 1e-6]).tocsc()  # bias: ~free

        def evaluate(w: np.ndarray):
            theta = (1.0 - frac) * w[knot] + frac * w[knot + 1] + w[count] * travel
            q = steps * np.exp(-1j * theta)
            path = np.cumsum(q)
            d = path[b] - path[a]
            length = np.abs(d)
            r = (length - rest) / sigma
            f = float(np.log1p(r * r).sum() + 0.5 * w @ (prior @ w))
            return f, q, d, length, r

        def sums(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
            c = np.concatenate([[0j], np.cumsum(x)])  # c[k] = sum of x[:k]
            return c[np.clip(b1, lo, hi)] - c[np.clip(a1, lo, hi)]

        w = np.zeros(count + 1)
        if init is not None:
            w[:count] = np.interp(np.arange(count) * h, s, init)
        f, q, d, length, r = evaluate(w)
        for _ in range(iterations):
            e = -1j * q
            dd = sums(e * (1.0 - frac), lo_a, hi_a) + sums(e * frac, lo_b, hi_b)
            u = d / np.maximum(length, 1e-12)
            c = np.concatenate([[0j], np.cumsum(e * travel)])
            jac = sparse.csr_matrix(
                (np.concatenate([np.real(np.conj(u[row]) * dd),
                                 np.real(np.conj(u) * (c[b + 1] - c[a + 1]))]),
                 (np.concatenate([row, np.arange(a.size)]),
                  np.concatenate([col, np.full(a.size, count)]))),
                shape=(a.size, count + 1)) / sigma
            weight = 1.0 / (1.0 + r * r)
            # Gauss-Newton of sum log(1 + r^2) ~ sum weight * r^2 (IRLS), plus the prior
            normal = (jac.T @ sparse.diags(2.0 * weight) @ jac + prior).tocsc()
            grad = jac.T @ (2.0 * weight * r) + prior @ w
            delta = spsolve(normal, -grad)
            for _ in range(8):
                trial = evaluate(w + delta)
                if trial[0] <= f:
                    break
                delta *= 0.5
            else:
                break
            w = w + delta
            converged = f - trial[0] < 1e-6 * max(f, 1.0)
            f, q, d, length, r = trial
            if converged:
                break
        return (1.0 - frac) * w[knot] + frac * w[knot + 1], float(w[count]), f

    def _landmark_layout(self) -> None:
        """Renew the landmark springs from the graph-geodesic distances along the short
        springs, and restart the layout from their landmark MDS layout when that has the
        lower spring energy (see ``MapParams.landmarks``)."""
        n = self._n
        if n < 4:
            return
        m = self._m
        short = np.flatnonzero((self._kind[:m] == _APPEARANCE) & self._alive[:m])
        if short.size == 0:
            return
        length = self._rest(self._dist[short])
        floor = 1e-9 * max(float(length.max()), 1e-300)  # a zero would drop the edge
        graph = sparse.csr_matrix((np.maximum(length, floor), (self._si[short],
                                                               self._sj[short])), shape=(n, n))
        marks = farthest_landmarks(graph, self.params.landmarks)
        rest = marks.distances.T  # (n, L)
        scale = self._nn_scale() or float(np.median(length))
        usable = np.isfinite(rest) & (rest > 0)
        safe = np.where(usable, rest, 1.0)
        self._lm_nodes = marks.nodes
        self._lm_rest = np.where(usable, rest, 0.0)
        self._lm_k = np.where(usable, self.params.k_landmark * (scale / safe) ** 2, 0.0)
        layout = landmark_mds(marks)
        if layout is None:
            return
        current = self._pos[:n].view(np.float64).reshape(-1, 2)
        layout = _align_rigid(layout, current)
        springs = _join(self.springs, self.landmark_springs)
        if energy(layout, None, springs) < energy(current, None, springs):
            self._pos[:n] = np.ascontiguousarray(layout).view(np.complex128)[:, 0]

    def finish(self) -> MapUpdate | None:
        """Run a global pass when nodes were inserted since the last one (at the end of a
        log: the map then reflects every node as a global pass would). Returns None when
        there was nothing to do."""
        if self._n < 2 or self._since_global == 0 or not self.params.global_period:
            return None
        steps, diverged = self._global_pass()
        return MapUpdate(node=self._n - 1, springs=self._springs(np.zeros(0, np.int64)),
                         steps=steps, energy=np.zeros(0), global_pass=True,
                         folded=self._folded, diverged=diverged)

    def _global_pass(self) -> tuple[int, bool]:
        self._since_global = 0
        steps, diverged = 0, False
        if ((self.params.heading_bias or self.params.loop_floor or self.params.loop_lift)
                and self._link[: self._n].any()):
            self._estimate_bias()
        if not self.params.use_odometry and self.params.landmarks:
            self._landmark_layout()
        for _ in range(self.params.global_rounds):
            if self.params.local_turns:
                self._reestimate_turns()
            springs = self.springs
            every = _join(springs, self.landmark_springs)
            start = self._pos[: self._n].view(np.float64).reshape(-1, 2)
            stage = (self.params.whole_odometry if self._link[: self._n].any()
                     else self.params.whole)
            result = relax(start, every, stage)
            steps += result.steps
            diverged |= result.diverged
            self._pos[: self._n] = np.ascontiguousarray(result.positions).view(
                np.complex128)[:, 0]
        positions = result.positions
        if self.params.refine:
            positions = refine(positions, every)
        self._pos[: self._n] = np.ascontiguousarray(positions).view(np.complex128)[:, 0]
        if self.params.fold_check:
            # with odometry the graph is a chain plus loop_k loop closures per node: sparse
            sparse_graph = bool(self._link[: self._n].any()) and self.params.loop_k < 3
            self._folded = detect_folds(positions, springs, hops=3 if sparse_graph else 2).folded
        return steps, diverged


_MAX_KNOTS = 256  # knots of the heading correction at most (MapParams.heading_knot)


# -- least squares polish --------------------------------------------------------------------

def refine(positions: np.ndarray, springs: Springs, fixed: np.ndarray | None = None,
           max_nfev: int = 50) -> np.ndarray:
    """Minimise the spring potential ``sum k |rho|^2 / 2`` of a layout by least squares.

    The same graph as :func:`appmap.spring.relax`, solved by
    :func:`scipy.optimize.least_squares` (trust region, sparse Jacobian) instead of by
    integrating the motion: it reaches the minimum near ``positions`` in a few iterations
    where the damped motion crawls along the slow modes. It finds the same minimum only when
    started near it; start it from a relaxed layout.

    Parameters
    ----------
    positions : (n, 2) float
        Start layout.
    springs : Springs
    fixed : (n,) bool or None
        Nodes held in place.
    max_nfev : int
        Iteration budget.

    Returns
    -------
    (n, 2) float64
        The refined layout; ``positions`` itself (as a copy) when the solver fails or does not
        lower the potential.
    """
    pos = np.array(positions, dtype=np.float64, copy=True).reshape(-1, 2)
    n, m = pos.shape[0], len(springs)
    if m == 0 or n < 2:
        return pos
    fixed_mask = np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool).reshape(-1)
    free = np.flatnonzero(~fixed_mask)
    if free.size == 0:
        return pos
    column = np.full(n, -1)
    column[free] = np.arange(free.size)
    sk = np.sqrt(springs.stiffness)
    si, sj, l0, off = springs.i, springs.j, springs.rest, springs.offset

    def layout(x: np.ndarray) -> np.ndarray:
        out = pos.copy()
        out[free] = x.reshape(-1, 2)
        return out

    def geometry(x: np.ndarray):
        r = layout(x)
        e = r[si] - r[sj]
        length = np.hypot(e[:, 0], e[:, 1])
        safe = np.where(length > 0, length, 1.0)
        u = np.where(length[:, None] > 0, e / safe[:, None], [1.0, 0.0])
        return e, length, safe, u

    def residuals(x: np.ndarray) -> np.ndarray:
        e, _, _, u = geometry(x)
        rho = e - off - l0[:, None] * u
        return (sk[:, None] * rho).reshape(-1)

    # Jacobian pattern: residual rows (2s, 2s+1) against the coordinates of i and j.
    rows = np.repeat(np.arange(2 * m), 4)

    def jacobian(x: np.ndarray) -> sparse.csr_matrix:
        _, _, safe, u = geometry(x)
        a = (l0 / safe)[:, None, None]
        eye = np.eye(2)[None]
        je = sk[:, None, None] * (eye - a * (eye - u[:, :, None] * u[:, None, :]))  # (m, 2, 2)
        values, cols = [], []
        for end, sign in ((si, 1.0), (sj, -1.0)):
            c = column[end]
            values.append(sign * je)
            cols.append(np.stack([2 * c, 2 * c + 1], axis=1))  # (m, 2)
        # entries per residual row: [i_x, i_y, j_x, j_y]
        val = np.concatenate([values[0], values[1]], axis=2).reshape(-1)
        col = np.concatenate([np.repeat(cols[0][:, None, :], 2, axis=1),
                              np.repeat(cols[1][:, None, :], 2, axis=1)], axis=2).reshape(-1)
        keep = col >= 0
        return sparse.csr_matrix((val[keep], (rows[keep], col[keep])),
                                 shape=(2 * m, 2 * free.size))

    x0 = pos[free].reshape(-1)
    cost0 = 0.5 * float(np.sum(residuals(x0) ** 2))
    try:
        solution = least_squares(residuals, x0, jac=jacobian, method="trf", tr_solver="lsmr",
                                 max_nfev=max_nfev, x_scale=1.0)
    except (ValueError, np.linalg.LinAlgError):
        return pos
    if not (np.all(np.isfinite(solution.x)) and solution.cost <= cost0):
        return pos
    return layout(solution.x)


# -- the seed's batch construction -----------------------------------------------------------

def appearance_springs(descriptors: np.ndarray, params: MapParams = MapParams()) -> Springs:
    """Appearance springs among all images at once (the seed's non-incremental map).

    Each image is tied to its ``params.k`` nearest images under the threshold (relative to the
    median nearest-neighbour distance of the whole set in ``relative`` mode); a pair chosen
    from both sides gives one spring. Rest length = descriptor distance.

    Parameters
    ----------
    descriptors : (n, d) float
    params : MapParams

    Returns
    -------
    Springs
        ``i < j``, sorted by ``(i, j)``.
    """
    x = np.asarray(descriptors, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"descriptors must be (n >= 2, d), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("descriptors have non-finite values")
    n = x.shape[0]
    sq = np.einsum("ij,ij->i", x, x)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * (x @ x.T), 0.0))
    np.fill_diagonal(dist, np.inf)
    k = min(params.k, n - 1)
    near = np.argpartition(dist, k - 1, axis=1)[:, :k]
    near_d = np.take_along_axis(dist, near, axis=1)
    nn = near_d.min(axis=1)
    scale = float(np.median(nn)) if np.median(nn) > 0 else 1.0
    threshold = (params.threshold * scale if params.threshold_mode is ThresholdMode.RELATIVE
                 else params.threshold)
    rows = np.repeat(np.arange(n), k)
    cols = near.reshape(-1)
    keep = near_d.reshape(-1) < threshold
    keep[np.arange(n) * k + np.argmin(near_d, axis=1)] = True  # every image keeps one spring
    a, b = np.minimum(rows[keep], cols[keep]), np.maximum(rows[keep], cols[keep])
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    d = dist[pairs[:, 0], pairs[:, 1]]
    return Springs.scalar(pairs[:, 0], pairs[:, 1], d,
                          stiffness(d, params.law, params.k_appearance, scale))


def build_batch(descriptors: np.ndarray, params: MapParams = MapParams(),
                init: InitLayout = InitLayout.RANDOM, spring: SpringParams | None = None,
                seed: int | None = None) -> np.ndarray:
    """Build the map from all images at once and relax it in one go (seed section 2.2).

    Parameters
    ----------
    descriptors : (n, d) float
    params : MapParams
        Neighbours, threshold, stiffness law.
    init : InitLayout
        Start layout: random (the seed lets the system "evolve freely") or PCA.
    spring : SpringParams or None
        Relaxation parameters; ``params.whole`` when None.
    seed : int or None
        Seed of the random layout; ``params.seed`` when None.

    Returns
    -------
    (n, 2) float64
        Node positions, descriptor units.
    """
    springs = appearance_springs(descriptors, params)
    x = np.asarray(descriptors, dtype=np.float64)
    n = x.shape[0]
    init = InitLayout(init)
    if init is InitLayout.PCA:
        centred = x - x.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        start = centred @ vt[:2].T
        if start.shape[1] < 2:
            start = np.column_stack([start, np.zeros(n)])
    else:
        rng = np.random.default_rng(params.seed if seed is None else seed)
        spacing = float(np.median(springs.rest)) if len(springs) else 1.0
        start = rng.uniform(0.0, spacing * math.sqrt(n), size=(n, 2))
    result = relax(start, springs, params.whole if spring is None else spring)
    return np.array(result.positions)

