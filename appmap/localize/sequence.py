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
  light or camera adds to every distance of a frame drops out.

:meth:`SequenceLocalizer.step` is the filter (one frame in, the belief out);
:func:`smooth` is the offline smoother (forward-backward over the stored frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from appmap.localize.localizer import Candidate
from appmap.localize.store import DescriptorStore
from appmap.records import Pose2D
from appmap.localize.verify import SHORTLIST, SpectralVerifier

__all__ = ["SequenceLocalizer", "SequenceEstimate", "smooth", "likelihood", "KIDNAP",
           "PROPOSALS", "PRUNE", "GLOBAL", "step_in_robot_frame"]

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
    tau = max(float(np.median(d)) - best, 1e-9) / 3.0
    return np.exp(-(d - best) / tau)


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
            step = np.stack([c * fwd - s * lat, s * fwd + c * lat], axis=1)
            return self.xy[nodes] + step, self.spacing
        return self.xy[nodes], 2.0 * self.spacing

    def step(self, stamp_ns: int, position: np.ndarray, record: np.ndarray,
             odom: Pose2D | None = None,
             shortlist: tuple[np.ndarray, np.ndarray] | None = None) -> SequenceEstimate:
        """One frame: its position descriptor, verification record and odometry pose.

        ``shortlist``: the frame's ``GLOBAL`` nearest nodes by descriptor and their verified
        distances, when the single-frame localizer has them already
        (:attr:`~appmap.localize.localizer.Localization.shortlist`); found here otherwise.
        """
        if shortlist is None:
            base, _ = self.store.nearest(position, GLOBAL)
            base_distance = None
        else:
            base, base_distance = shortlist
        base = np.asarray(base, dtype=np.int64)
        nodes = base
        transition = carriers = None
        if self._prev is not None:
            carriers = self._carriers
            predicted, width = self._predicted(odom)
            belief = self._prev[1]
            near = self.tree.query_ball_point(predicted, 1.5 * width)
            extra = np.fromiter((j for group in near for j in group), dtype=np.int64)
            nodes = np.concatenate([nodes, extra])
        nodes = np.unique(nodes)
        if self._prev is not None:
            gap = np.linalg.norm(self.xy[nodes][None, :, :] - predicted[:, None, :], axis=2)
            transition = np.exp(-0.5 * (gap / width) ** 2) / (2 * math.pi
                                                              * (width / self.spacing) ** 2)
            # of the nodes the motion model adds, those that receive all but PRUNE of the
            # moved belief (the shortlist's are weighed anyway)
            moved = belief @ transition
            order = np.argsort(-moved, kind="stable")
            enough = int(np.searchsorted(np.cumsum(moved[order]), (1 - PRUNE) * moved.sum()))
            wanted = np.zeros(len(nodes), dtype=bool)
            wanted[order[: enough + 1]] = True
            wanted[np.searchsorted(nodes, base)] = True
            nodes, transition = nodes[wanted], transition[:, wanted]
        records = self.store.verify  # indexed where needed: a copy of all m would cost more
        if base_distance is None:
            distance = self.verifier.distances(record, records[nodes])
        else:  # verify only the nodes the motion model added
            distance = np.full(len(nodes), np.nan)
            distance[np.searchsorted(nodes, base)] = base_distance
            todo = np.isnan(distance)
            if todo.any():
                distance[todo] = self.verifier.distances(record, records[nodes[todo]])
        like = likelihood(distance)
        jump = 1.0
        if transition is None:
            prior = np.full(len(nodes), 1.0 / len(nodes))
        else:
            moved = belief @ transition
            fit = float(moved @ like / max(moved.sum(), 1e-300))
            fast, slow = self._fit or (fit, fit)
            fast += FAST * (fit - fast)
            slow += SLOW * (fit - slow)
            self._fit = (fast, slow)
            jump = min(max(KIDNAP, 1.0 - fast / slow if slow > 0 else 1.0), 1.0)
            prior = (1.0 - jump) * moved + jump / len(nodes)
        post = prior * like
        post /= post.sum()
        # the nodes that carry the belief on, and the headings the motion model needs there
        order = np.argsort(-post, kind="stable")
        keep = order[: min(PROPOSALS, int(np.searchsorted(np.cumsum(post[order]), 1 - PRUNE)) + 1)]
        keep = np.union1d(keep, order[: self.k])
        heading = np.full(len(nodes), np.nan)
        heading[keep] = self.verifier.headings_rad(record, records[nodes[keep]])
        if self.history is not None:
            self.history.append(_Frame(stamp_ns, nodes, distance, heading, like, transition,
                                       carriers, jump, post, record))
        carried = post[keep] / post[keep].sum()
        self._prev, self._prev_odom = (nodes[keep], carried, heading[keep]), odom
        self._carriers = keep
        return self._estimate(stamp_ns, nodes, post, distance, heading, record)

    def _estimate(self, stamp_ns: int, nodes: np.ndarray, post: np.ndarray,
                  distance: np.ndarray, heading: np.ndarray,
                  record: np.ndarray) -> SequenceEstimate:
        order = np.argsort(-post, kind="stable")
        missing = [i for i in order[: self.k] if not np.isfinite(heading[i])]
        if missing:  # the smoother may rank first a node the filter did not carry
            heading = heading.copy()
            heading[missing] = self.verifier.headings_rad(record, self.store.verify[nodes[missing]])
        stamps = self.store.stamps_ns
        candidates = tuple(
            Candidate(rank, int(nodes[i]), int(stamps[nodes[i]]), float(distance[i]),
                      float(math.remainder(heading[i], 2 * math.pi)))
            for rank, i in enumerate(order[: self.k], start=1))
        pose = None
        best = order[0]
        if math.isfinite(self.headings[nodes[best]]):
            near = np.linalg.norm(self.xy[nodes] - self.xy[nodes[best]], axis=1) <= self.spacing
            w = post * near
            x, y = (w[:, None] * self.xy[nodes]).sum(axis=0) / w.sum()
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
