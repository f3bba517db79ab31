"""Sequence localization: a Bayes filter over the map's nodes, frame after frame.

The first seed closes with appearance-based Monte Carlo localization as future work; a robot
moves continuously, so where it was says where it can be now.  The state is the map node the
robot stands nearest to; the belief over the nodes is carried from frame to frame:

* **Candidates.**  The belief is held over a set of nodes per frame: the descriptor's
  :data:`GLOBAL` best nodes of the frame (where a lost or kidnapped robot may be), joined by the
  nodes near where the motion model takes the earlier belief (so that the belief can follow
  the robot where appearance alone would not look).  The earlier belief is carried by its most
  probable nodes holding all but :data:`PRUNE` of it (at most :data:`PROPOSALS`); the other
  nodes hold a negligible belief.
* **Motion model.**  With odometry, the step (forward, lateral) in the robot's frame is
  rotated into the map frame by the robot's heading at each earlier candidate (the node's
  heading in the map frame plus the relative heading the verifier measured there), which
  predicts a position; a candidate's transition weight is a Gaussian of its distance to the
  prediction, as wide as the map's typical node spacing (a belief over nodes is no sharper),
  divided by the Gaussian's mass over the nodes it covers (``2 pi (width / spacing)^2`` at the
  map's node density), so that each earlier node hands on its belief whole.
  Without odometry, or on a map without node headings: a random walk, twice as wide.
* **Lost or kidnapped.**  Every transition mixes in a jump, with probability ``jump``, to the
  frame's candidates alike (sensor resetting: a robot carried elsewhere reappears where the
  frame looks like the map, Lenser and Veloso 2000).  ``jump`` is at least :data:`KIDNAP` and
  rises when the motion model's prediction explains the frames worse than it has so far
  (augmented Monte Carlo localization, Thrun, Burgard and Fox 2005, 8.3.5): with ``fit`` the
  expected likelihood of the frame under the prediction, ``jump = max(KIDNAP, 1 -
  fast / slow)`` for a fast and a slow running mean of ``fit``.  The first frame has no
  prediction: the belief starts from the frame alone (global localization).
* **Measurement model.**  The verified distance ``d`` (:mod:`appmap.localize.verify`) as a
  likelihood ``exp(-(d - d_min) / tau)``, ``d_min`` the frame's best and ``tau`` a third of the
  spread from the best to the median candidate: calibrated per frame, so that what another
  light or camera adds to every distance of a frame drops out.  Every candidate's ``d`` is
  what :meth:`~appmap.localize.verify.SpectralVerifier.distances_many` gives with ``keep``:
  exact where the node may be among the frame's best, the rotation grid's upper bound
  elsewhere (within about 0.01 of exact, where ``tau`` is about 0.4) -- the shortlist's, which
  the single-frame localizer verified, and the motion model's, verified here beside the
  shortlist's best, alike.
* **Headings.**  The motion model needs the heading at every carrying node, to a fraction
  of the node spacing over one step: :func:`rough_headings`, on a grid of
  :data:`ROUGH_GRID` rotations (within 0.35 degrees).  The best node's is the verifier's
  (the single-frame localization's, when it measured that node); the other reported nodes'
  are the single-frame localization's where it measured them, the rough one otherwise.

:meth:`SequenceLocalizer.step` is the filter (one frame in, the belief out);
:func:`smooth` is the offline smoother (forward-backward over the stored frames).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from appmap.fft import irfft
from appmap.localize.localizer import Candidate, Localization
from appmap.localize.store import DescriptorStore
from appmap.records import Pose2D
from appmap.localize.verify import SHORTLIST, SpectralVerifier

__all__ = ["SequenceLocalizer", "SequenceEstimate", "smooth", "likelihood", "KIDNAP",
           "PROPOSALS", "PRUNE", "GLOBAL", "ROUGH_GRID", "rough_headings",
           "step_in_robot_frame"]

#: Least probability per frame that the robot was carried elsewhere.
KIDNAP = 1e-3
#: Weights of the fast and slow running means of the prediction's fit (augmented MCL).
FAST, SLOW = 0.5, 0.05
#: Most earlier nodes that carry the belief to the next frame.
PROPOSALS = 20
#: Belief left behind when the earlier nodes carry it (the smallest set holding the rest).
PRUNE = 1e-4
#: The descriptor's best nodes that join every frame's candidates: the single-frame localizer's
#: verified shortlist.
GLOBAL = SHORTLIST
#: Rotations of the grid the carriers' headings are found on (0.7 degrees apart; rough_headings).
ROUGH_GRID = 512


@dataclass(frozen=True)
class SequenceEstimate:
    """The belief after one frame.

    candidates : best first by posterior (rank from 1), with the verified distance and the
        heading relative to the node
    posterior : (k,) their posterior probabilities
    pose : the robot's pose in the map frame (posterior mean of the nodes near the best one;
        heading: the best node's heading plus the relative heading), None on a map without
        node headings
    nodes, belief : (m,) every node the frame was weighed at and its posterior probability
        (the rest of the map holds none), for the viewer
    """

    stamp_ns: int
    candidates: tuple[Candidate, ...]
    posterior: np.ndarray = field(repr=False)
    pose: Pose2D | None = None
    nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    belief: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


@dataclass(frozen=True)
class _Frame:
    """What the smoother keeps of one frame."""

    stamp_ns: int
    nodes: np.ndarray        # (m,) candidate nodes
    distance: np.ndarray     # (m,) verified distances
    heading: np.ndarray      # (m,) relative headings, rad (NaN where not measured)
    likelihood: np.ndarray   # (m,)
    transition: np.ndarray | None  # (c, m) from the previous frame's carrying nodes
    carriers: np.ndarray | None    # (c,) their indices among the previous frame's nodes
    jump: float                    # the probability of a jump into this frame
    forward: np.ndarray      # (m,) filtered belief
    record: np.ndarray = field(repr=False)


def step_in_robot_frame(before: Pose2D, after: Pose2D) -> tuple[float, float]:
    """(forward, lateral) metres of the move from ``before`` to ``after``, in the robot's
    frame at ``before``."""
    c, s = math.cos(before.yaw_rad), math.sin(before.yaw_rad)
    dx, dy = after.x - before.x, after.y - before.y
    return c * dx + s * dy, -s * dx + c * dy


def likelihood(distances: np.ndarray) -> np.ndarray:
    """The per-frame calibrated likelihood of verified distances (module docstring)."""
    d = np.asarray(distances, dtype=np.float64)
    best = float(d.min())
    half = len(d) // 2  # the median, as np.median takes it
    middle = np.partition(d, [half - 1, half] if len(d) % 2 == 0 else [half])
    median = 0.5 * (middle[half - 1] + middle[half]) if len(d) % 2 == 0 else middle[half]
    tau = max(float(median) - best, 1e-9) / 3.0
    return np.exp(-(d - best) / tau)


def rough_headings(verifier: SpectralVerifier, query: np.ndarray, records: np.ndarray,
                   nodes: np.ndarray) -> np.ndarray:
    """The query's heading relative to each of ``nodes`` (radians in (-pi, pi]), as
    the coarse stage of :meth:`SpectralVerifier.headings_rad` measures it (the maximiser of the
    whole panorama's correlation over the verifier's heading harmonics) but on a grid of
    :data:`ROUGH_GRID` rotations, without the Newton steps or the verifier's refinement over
    azimuth sectors (which corrects parallax and changed lighting by a degree or two).

    What the motion model needs: it rotates the odometry's step by the heading, and an error
    of half a grid step (0.35 degrees) moves a 10 cm step's prediction by 0.6 mm, far below the
    map's node spacing. Only the heading harmonics of each record are read.
    """
    h = verifier.heading_harmonics - 1
    refs = records[nodes, :h]                                   # (m, h, rows)
    # per harmonic: sum_rows r conj(q) = conj(sum_rows q conj(r)), what the inverse
    # transform of the correlation takes (as in SpectralVerifier.distances_many)
    q = np.conj(np.asarray(query[:h], dtype=np.complex64))[:, :, None]
    spectrum = np.zeros((len(refs), ROUGH_GRID // 2 + 1), dtype=np.complex64)
    spectrum[:, 1:h + 1] = np.matmul(refs.transpose(1, 0, 2), q)[:, :, 0].T
    values = irfft(spectrum, n=ROUGH_GRID, axis=1)
    theta = (2.0 * math.pi / ROUGH_GRID) * np.argmax(values, axis=1)
    return np.where(theta > math.pi, theta - 2.0 * math.pi, theta)


class SequenceLocalizer:
    """A Bayes filter over the nodes of a fixed map.

    Parameters
    ----------
    store : DescriptorStore
        The map's descriptors and verification records (as the single-frame localizer has).
    node_xy : (n, 2) node positions in the map frame
    node_headings : (n,) node headings in the map frame, rad (NaN where unknown)
    verifier : SpectralVerifier
    k : candidates reported per frame
    keep_history : keep what :func:`smooth` needs
    """

    def __init__(self, store: DescriptorStore, node_xy: np.ndarray, node_headings: np.ndarray,
                 verifier: SpectralVerifier, k: int = 3, keep_history: bool = False) -> None:
        if store.verify is None:
            raise ValueError("sequence localization needs a map with verification records")
        self.store = store
        self.xy = np.asarray(node_xy, dtype=np.float64).reshape(-1, 2)
        self.headings = np.asarray(node_headings, dtype=np.float64).reshape(-1)
        self.verifier = verifier
        self.k = k
        from scipy.spatial import cKDTree  # here: localizing without the filter never needs it
        self.tree = cKDTree(self.xy)
        n = len(self.xy)
        spacing = self.tree.query(self.xy, 2)[0][:, 1] if n > 1 else np.ones(1)
        self.spacing = float(np.median(spacing)) if n > 1 else 1.0
        self.metric = bool(np.all(np.isfinite(self.headings)))
        self.history: list[_Frame] | None = [] if keep_history else None
        # nodes, belief, heading
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._prev_odom: Pose2D | None = None
        self._carriers: np.ndarray | None = None
        self._fit: tuple[float, float] | None = None  # fast and slow means of the fit

    def _predicted(self, odom: Pose2D | None) -> tuple[np.ndarray, float]:
        """Predicted positions of the earlier candidates, and the transition width."""
        nodes, _, heading = self._prev
        if self.metric and odom is not None and self._prev_odom is not None:
            fwd, lat = step_in_robot_frame(self._prev_odom, odom)
            psi = self.headings[nodes] + heading
            c, s = np.cos(psi), np.sin(psi)
            predicted = self.xy[nodes]   # a copy
            predicted[:, 0] += c * fwd - s * lat
            predicted[:, 1] += s * fwd + c * lat
            return predicted, self.spacing
        return self.xy[nodes], 2.0 * self.spacing

    def step(self, stamp_ns: int, position: np.ndarray, record: np.ndarray,
             odom: Pose2D | None = None, single: Localization | None = None) -> SequenceEstimate:
        """One frame: its position descriptor, verification record and odometry pose.

        ``single``: the frame's single-frame localization against the same store, when there
        is one: the frame is then weighed at its verified shortlist (``GLOBAL`` nodes,
        :attr:`~appmap.localize.localizer.Localization.shortlist`) without verifying them again,
        and its candidates' headings are taken as they are; found here otherwise.
        """
        records = self.store.verify  # indexed where needed: a copy of all m would cost more
        keep = max(self.k, 2)
        if single is not None and single.shortlist is not None:
            base, base_distance = single.shortlist
            known = {c.node: c.heading_rad for c in single.candidates}
        else:  # as the single-frame localizer verifies its shortlist
            base, _ = self.store.nearest(position, GLOBAL)
            base_distance = self._distances(record, records, base, keep)
            known = {}
        base = np.asarray(base, dtype=np.int64)
        nodes = base
        transition = carriers = None
        if self._prev is not None:
            carriers = self._carriers
            predicted, width = self._predicted(odom)
            belief = self._prev[1]
            near = self.tree.query_ball_point(predicted, 1.5 * width)
            extra = np.fromiter(itertools.chain.from_iterable(near), dtype=np.int64)
            nodes = np.concatenate([nodes, extra])
        nodes = np.unique(nodes)
        at_base = np.searchsorted(nodes, base)
        if self._prev is not None:
            dx = self.xy[nodes, 0][None, :] - predicted[:, 0, None]
            dy = self.xy[nodes, 1][None, :] - predicted[:, 1, None]
            gap2 = dx * dx + dy * dy
            transition = np.exp(-0.5 / width ** 2 * gap2) * (
                self.spacing ** 2 / (2 * math.pi * width ** 2))
            # of the nodes the motion model adds, those that receive all but PRUNE of the
            # moved belief (the shortlist's are weighed anyway)
            moved = belief @ transition
            order = np.argsort(-moved, kind="stable")
            enough = int(np.searchsorted(np.cumsum(moved[order]), (1 - PRUNE) * moved.sum()))
            wanted = np.zeros(len(nodes), dtype=bool)
            wanted[order[: enough + 1]] = True
            wanted[at_base] = True
            nodes, transition = nodes[wanted], transition[:, wanted]
            moved = moved[wanted]
            at_base = np.searchsorted(nodes, base)
        distance = np.full(len(nodes), np.nan)
        distance[at_base] = base_distance
        todo = np.flatnonzero(np.isnan(distance))
        if len(todo):
            # the nodes the motion model added, verified beside the shortlist's best: exactly
            # where they may be among the frame's best, the rotation grid's upper bound
            # elsewhere, as the shortlist's own distances are (distances_many's keep)
            anchors = base[np.argsort(base_distance, kind="stable")[:keep]]
            both = np.concatenate([anchors, nodes[todo]])
            distance[todo] = self._distances(record, records, both, keep)[len(anchors):]
        like = likelihood(distance)
        jump = 1.0
        if transition is None:
            prior = np.full(len(nodes), 1.0 / len(nodes))
        else:
            fit = float(moved @ like / max(moved.sum(), 1e-300))
            fast, slow = self._fit or (fit, fit)
            fast += FAST * (fit - fast)
            slow += SLOW * (fit - slow)
            self._fit = (fast, slow)
            jump = min(max(KIDNAP, 1.0 - fast / slow if slow > 0 else 1.0), 1.0)
            prior = (1.0 - jump) * moved + jump / len(nodes)
        post = prior * like
        post /= post.sum()
        # the nodes that carry the belief on (the most probable, holding all but PRUNE of it;
        # the reported ones among them), and the headings the motion model needs there
        order = np.argsort(-post, kind="stable")
        held = int(np.searchsorted(np.cumsum(post[order]), 1 - PRUNE)) + 1
        carry = order[: max(min(PROPOSALS, held), self.k)]
        # headings as the verifier measures them (NaN elsewhere): the best node's, and the
        # other nodes' the single-frame localization measured; the rest of the carriers' on
        # a rough grid (rough_headings), which is what the motion model needs
        heading = np.full(len(nodes), np.nan)
        for i in carry[1:]:
            heading[i] = known.get(int(nodes[i]), math.nan)
        self._headings(heading, nodes, carry[:1], record, known)
        carried_heading = heading[carry]
        rough = np.flatnonzero(np.isnan(carried_heading))
        if len(rough):
            carried_heading[rough] = rough_headings(self.verifier, record, records,
                                                    nodes[carry[rough]])
        if self.history is not None:
            self.history.append(_Frame(stamp_ns, nodes, distance, heading, like, transition,
                                       carriers, jump, post, record))
        carried = post[carry] / post[carry].sum()
        self._prev, self._prev_odom = (nodes[carry], carried, carried_heading), odom
        self._carriers = carry
        shown = heading.copy()   # the other reported nodes' headings: within half a grid step
        shown[carry[: self.k]] = carried_heading[: self.k]
        return self._estimate(stamp_ns, nodes, post, distance, shown, record)

    def _headings(self, heading: np.ndarray, nodes: np.ndarray, which: np.ndarray,
                  record: np.ndarray, known: dict[int, float]) -> None:
        """Fill ``heading[which]`` as the verifier measures it: the single-frame localizer's
        where it has one for the node (``known``), measured here otherwise."""
        missing = []
        for i in which:
            h = known.get(int(nodes[i]))
            if h is None:
                missing.append(i)
            else:
                heading[i] = h
        if missing:
            heading[missing] = self.verifier.headings_gathered(
                record[None], self.store.verify, nodes[missing][None])[0]

    def _distances(self, record: np.ndarray, records: np.ndarray, nodes: np.ndarray,
                   keep: int) -> np.ndarray:
        """The verified distances of the frame to ``nodes`` (``distances_many`` with
        ``keep``), the nodes' records read in place."""
        cross = self.verifier.cross_gathered(record[None], records, np.asarray(nodes)[None])
        return self.verifier.distances_of_cross(cross, keep=keep)[0]

    def _estimate(self, stamp_ns: int, nodes: np.ndarray, post: np.ndarray,
                  distance: np.ndarray, heading: np.ndarray,
                  record: np.ndarray) -> SequenceEstimate:
        order = np.argsort(-post, kind="stable")
        if np.isnan(heading[order[: self.k]]).any():
            # the smoother may rank first a node whose heading the filter did not measure
            heading = heading.copy()
            which = order[: self.k]
            self._headings(heading, nodes, which[np.isnan(heading[which])], record, {})
        stamps = self.store.stamps_ns
        candidates = tuple(
            Candidate(rank, int(nodes[i]), int(stamps[nodes[i]]), float(distance[i]),
                      float(math.remainder(heading[i], 2 * math.pi)))
            for rank, i in enumerate(order[: self.k], start=1))
        pose = None
        best = order[0]
        if math.isfinite(self.headings[nodes[best]]):
            xy = self.xy[nodes]
            dx, dy = xy[:, 0] - xy[best, 0], xy[:, 1] - xy[best, 1]
            w = post * (dx * dx + dy * dy <= self.spacing ** 2)
            x, y = (w @ xy) / w.sum()
            yaw = math.remainder(self.headings[nodes[best]] + heading[best], 2 * math.pi)
            pose = Pose2D(float(x), float(y), yaw)
        return SequenceEstimate(stamp_ns, candidates, post[order[: self.k]], pose, nodes, post)


def smooth(localizer: SequenceLocalizer) -> list[SequenceEstimate]:
    """Forward-backward smoothing of every frame the localizer has seen (``keep_history``):
    each frame's belief given the whole log, not only the frames before it."""
    frames = localizer.history
    if frames is None:
        raise ValueError("the localizer kept no history: make it with keep_history=True")
    backward = [np.ones(len(frames[-1].nodes))] if frames else []
    for t in range(len(frames) - 1, 0, -1):
        nxt = frames[t]
        message = nxt.likelihood * backward[0]
        # p(future | node i at t-1) = sum_j p(j | i) e_j beta_j, with the filter's moves: the
        # jump anywhere from every node, the motion model from the nodes that carried it
        b = np.full(len(frames[t - 1].nodes), nxt.jump / len(nxt.nodes) * message.sum())
        b[nxt.carriers] += (1.0 - nxt.jump) * (nxt.transition @ message)
        backward.insert(0, b / b.max())
    out = []
    for frame, beta in zip(frames, backward):
        post = frame.forward * beta
        post /= post.sum()
        out.append(localizer._estimate(frame.stamp_ns, frame.nodes, post, frame.distance,
                                       frame.heading, frame.record))
    return out
