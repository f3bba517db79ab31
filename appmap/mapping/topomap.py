"""The incremental map: one node per frame, :meth:`TopologicalMap.update` and
:meth:`TopologicalMap.finish` over the parts of :mod:`appmap.mapping`.

Which map a run builds is decided by its data, the same way for every command:

- ``method = "seed"``: the first seed's spring map as published (:mod:`~appmap.mapping.seed`);
- otherwise, when ``use_odometry`` and the first frame has odometry, or the log has odometry
  (``odometry = True``: the pipeline's log has an odometry track, which may start after the
  first frames or have gaps): the pose graph (:mod:`~appmap.mapping.posegraph`), metres (a
  frame without odometry is a node without a step, the next with odometry steps on from the
  latest that had it);
- otherwise (``use_odometry = false``, or a log without odometry): the appearance-only map
  (:mod:`~appmap.mapping.appearance`), descriptor units. A log without odometry therefore
  maps exactly as ``--no-odometry``. (The pipeline gives a drive without wheel odometry its
  visual odometry, :mod:`~appmap.mapping.visual`, as the odometry of a map made with
  ``use_odometry``: the pose graph, in steps.)

Both maps keep the appearance graph's neighbour index up to date at every insertion (the
pose graph takes its loop-closure candidates from it) and run a *global pass* every
``max(16, n / 4)`` insertions (the layout or the solve of the whole map), so an insertion costs
the same whatever the size of the map and the whole build grows about linearly; between
passes a new node is placed by its odometry step (pose graph) or at the mean of its nearest
nodes (appearance).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from appmap.mapping.appearance import (
    NeighbourIndex,
    isomap_layout,
    neighbour_graph,
    refine_layout,
)
from appmap.mapping.folds import detect_folds
from appmap.mapping.params import MapParams
from appmap.mapping.posegraph import PoseGraph
from appmap.mapping.quality import align_similarity
from appmap.mapping.seed import RunningMedian, SeedMap
from appmap.mapping.spring import Springs
from appmap.mapping.update import MapUpdate
from appmap.mapping.visual import follows
from appmap.records import readonly

__all__ = ["GLOBAL_PERIOD", "TopologicalMap"]

GLOBAL_PERIOD = 16  #: a global pass every max(GLOBAL_PERIOD, n / 4) insertions

#: ``heading_to(query_orientation, nodes) -> rad``: the query's yaw less each node's of the
#: ``(k,)`` int array ``nodes``, ``(k,)`` float, as the descriptor measures it
#: (``Descriptor.heading_rad`` against the nodes' orientation records)
HeadingFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``parallax_to(query_record, nodes) -> (k, 2)``: the query's rotational parallax against each
#: node of ``nodes`` (``SpectralVerifier.parallax_gathered`` against the nodes' verification
#: records), for the bearing of loop closures
ParallaxFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class TopologicalMap:
    """The map built one frame at a time.

    Parameters
    ----------
    params : MapParams
    heading : HeadingFn or None
        Relative heading of a new frame against an earlier node (loop closures of the pose
        graph carry it); None: closures without a heading measurement are not made.
    parallax : ParallaxFn or None
        Rotational parallax of a new frame against earlier nodes (the pose graph's range
        closures carry the bearing it gives); None: range closures without bearings.
    odometry : bool
        The log has odometry (with ``params.use_odometry``: the pose graph even where the
        first frames come before the odometry's first sample). False: decided by the first
        frame.
    measured_steps : bool
        The odometry measures its steps (wheels: the pose graph smooths their lengths,
        :mod:`appmap.mapping.speed`); False for a visual odometry's steps, which are its own
        guess of the pace.
    """

    def __init__(self, params: MapParams = MapParams(), heading: HeadingFn | None = None,
                 parallax: ParallaxFn | None = None, odometry: bool = False,
                 measured_steps: bool = True) -> None:
        self.params = params
        self._measured_steps = measured_steps
        self._odometry_log = odometry and params.use_odometry
        self._heading_fn = heading
        self._parallax_fn = parallax
        self._mode: str | None = "seed" if params.method == "seed" else None
        self._seed = SeedMap(params.seed) if self._mode == "seed" else None
        self._index = NeighbourIndex(max(params.appearance.max_k, params.odometry.closures))
        self._graph: PoseGraph | None = None
        self._xy = np.zeros((0, 2))  # appearance layout
        self._edges = np.zeros(0, np.int64)  # sorted codes i << 32 | j of the current edges
        self._pending: list[np.ndarray] = []  # codes of edges added since the latest pass
        self._stamps: list[int] = []
        self._order_pairs: list[tuple[int, int]] = []  # consecutive frames of one drive
        self._order_d: list[float] = []  # and their descriptor distances
        self._period = RunningMedian()
        self._scale = 1.0  # the nearest-neighbour distances' median at the latest pass
        self._last_orientation: np.ndarray | None = None
        self._since_global = 0
        self._folded = False
        self._stress = 0.0  # appearance layout: spring energy of the graph's edges

    # -- reading
    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def mode(self) -> str | None:
        """``seed``, ``posegraph`` or ``appearance`` (None before the first frame)."""
        return self._mode

    @property
    def pose_graph(self) -> PoseGraph | None:
        """The map with odometry's pose graph (None for the other maps)."""
        return self._graph if self._mode == "posegraph" else None

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) float64 node positions (metres with odometry, descriptor units without)."""
        if self._mode == "seed":
            return self._seed.positions
        if self._mode == "posegraph":
            return readonly(self._graph.poses[:, :2].copy())
        return readonly(self._xy[: len(self)].copy())

    @property
    def headings(self) -> np.ndarray:
        """(n,) float64 node headings in the map frame, rad in [-pi, pi); NaN without
        odometry (an appearance-only map's frame is arbitrary up to a rotation and a mirror)."""
        if self._mode == "posegraph":
            yaw = self._graph.poses[:, 2]
            return readonly(np.remainder(yaw + math.pi, 2 * math.pi) - math.pi)
        return readonly(np.full(len(self), math.nan))

    def heading(self, node: int) -> float:
        """The map heading of one node (as :attr:`headings`)."""
        if not 0 <= node < len(self):
            raise IndexError(f"node {node} is not in a map of {len(self)}")
        if self._mode == "posegraph":
            return float(math.remainder(self._graph.poses[node, 2], 2 * math.pi))
        return math.nan

    @property
    def edges(self) -> np.ndarray:
        """(m, 2) int64 distinct node pairs joined, ``i < j``, sorted: the springs (seed), the
        odometry steps and accepted loop closures (pose graph), or the appearance graph."""
        if self._mode == "seed":
            return self._seed.edges
        if self._mode == "posegraph":
            return readonly(_decode(_codes(np.vstack([self._graph.odometry_pairs(),
                                                      self._graph.closure_pairs()]))))
        if self._pending:
            self._edges = np.union1d(self._edges, np.concatenate(self._pending))
            self._pending = []
        return readonly(_decode(self._edges))

    @property
    def springs(self) -> Springs:
        """The edges as scalar springs of their current length (the seed's own springs in
        ``seed`` mode), for fold checks and viewers."""
        if self._mode == "seed":
            return self._seed.springs
        pairs = self.edges
        xy = self.positions
        length = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) if len(pairs) else np.zeros(0)
        return Springs.scalar(pairs[:, 0], pairs[:, 1], length, 1.0)

    @property
    def stamps_ns(self) -> np.ndarray:
        return readonly(np.asarray(self._stamps, dtype=np.int64))

    @property
    def descriptors(self) -> np.ndarray:
        """(n, d) float32 descriptors of the nodes."""
        if self._mode == "seed":
            return readonly(self._seed._desc[: len(self)].copy())
        return readonly(self._index.descriptors.copy())

    @property
    def folded(self) -> bool:
        """Verdict of the latest fold check (after the latest global pass)."""
        return self._seed.folded if self._mode == "seed" else self._folded

    # -- the verbs
    def update(self, descriptor: np.ndarray, odom_xy: np.ndarray | None = None,
               stamp_ns: int = 0, odom_yaw: float | None = None,
               orientation: np.ndarray | None = None,
               record: np.ndarray | None = None, new_chain: bool = False) -> MapUpdate:
        """Insert the node of one frame.

        Parameters
        ----------
        descriptor : (d,) float
            The frame's position descriptor (compared by Euclidean distance).
        odom_xy : (2,) float or None
            Odometry position, metres, odometry frame; ignored without ``use_odometry``.
        stamp_ns : int
            Log time of the frame.
        odom_yaw : float or None
            Odometry yaw, rad (a missing yaw counts as 0).
        orientation : array or None
            The frame's orientation record, for the heading of loop closures.
        record : array or None
            The frame's verification record, for the bearing of loop closures.
        new_chain : bool
            The odometry does not link this frame to the one before (:meth:`PoseGraph.add
            <appmap.mapping.posegraph.PoseGraph.add>`).

        Returns
        -------
        MapUpdate
        """
        odom = None
        if self.params.use_odometry and odom_xy is not None:
            o = np.asarray(odom_xy, dtype=np.float64).reshape(-1)
            if o.shape[0] != 2:
                raise ValueError(f"odom_xy must have 2 values, got {o.shape[0]}")
            if np.all(np.isfinite(o)):
                yaw = float(odom_yaw) if odom_yaw is not None and math.isfinite(odom_yaw) else 0.0
                odom = (float(o[0]), float(o[1]), yaw)
        if self._mode is None:
            self._mode = ("posegraph" if odom is not None or self._odometry_log
                          else "appearance")
            if self._mode == "posegraph":
                self._graph = PoseGraph(self.params.odometry, self._measured_steps)
        if self._mode == "seed":
            update = self._seed.update(descriptor, stamp_ns)
            self._stamps.append(int(stamp_ns))
            return update

        t = len(self)
        near, near_d = self._index.add(descriptor)
        self._stamps.append(int(stamp_ns))
        if t > 0:
            self._period.push(float(stamp_ns - self._stamps[t - 1]))
        prev_d = None
        if t > 0:
            prev_d = float(np.linalg.norm(self._index.descriptors[t].astype(np.float64)
                                          - self._index.descriptors[t - 1]))
        if self._mode == "posegraph":
            added = self._insert_pose(t, odom, prev_d, near, near_d, orientation, record,
                                      new_chain)
        else:
            added = self._insert_appearance(t, prev_d, near, near_d)
        self._last_orientation = orientation

        self._since_global += 1
        steps, removed = 0, np.zeros((0, 2), np.int64)
        global_pass = self._since_global >= max(GLOBAL_PERIOD, 0.25 * len(self))
        energy = [self._cost()]
        codes = _codes(np.asarray(added, dtype=np.int64).reshape(-1, 2))
        if self._mode == "appearance":
            self._pending.append(codes)
        if global_pass:
            before = self._edge_codes()
            steps = self._global_pass(final=False)
            after = self._edge_codes()
            removed = _decode(np.setdiff1d(before, after))
            codes = np.union1d(codes, np.setdiff1d(after, before))
            energy.append(self._cost())
        pairs = _decode(codes)
        xy = self.positions
        length = (np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) if len(pairs)
                  else np.zeros(0))
        return MapUpdate(node=t, springs=Springs.scalar(pairs[:, 0], pairs[:, 1], length, 1.0),
                         steps=steps, energy=np.asarray(energy), global_pass=global_pass,
                         folded=self._folded, diverged=False, removed=removed)

    def finish(self) -> MapUpdate | None:
        """End of the log: a last global pass (with the pose graph's final check) when nodes
        came since the last one. Returns None when there was nothing to do."""
        if self._mode == "seed":
            return self._seed.finish()
        if len(self) < 2 or (self._since_global == 0 and self._mode != "posegraph"):
            return None
        before = self._cost()
        steps = self._global_pass(final=True)
        return MapUpdate(node=len(self) - 1, springs=Springs.empty(), steps=steps,
                         energy=np.array([before, self._cost()]), global_pass=True,
                         folded=self._folded, diverged=False)

    # -- pieces
    def _insert_pose(self, t: int, odom, prev_d: float | None, near: np.ndarray,
                     near_d: np.ndarray, orientation: np.ndarray | None,
                     record: np.ndarray | None, new_chain: bool = False
                     ) -> list[tuple[int, int]]:
        heading_to = heading_prev = parallax_to = None
        if self._heading_fn is not None and orientation is not None:
            def heading_to(nodes: np.ndarray) -> np.ndarray:
                return self._heading_fn(orientation, nodes)
            if t > 0:
                heading_prev = float(heading_to(np.array([t - 1]))[0])
        if self._parallax_fn is not None and record is not None:
            def parallax_to(nodes: np.ndarray) -> np.ndarray:
                return self._parallax_fn(record, nodes)
        return self._graph.add(odom, prev_d, heading_prev, near, near_d, heading_to,
                               parallax_to, new_chain=new_chain)

    def _insert_appearance(self, t: int, prev_d: float | None, near: np.ndarray,
                           near_d: np.ndarray) -> list[tuple[int, int]]:
        p = self.params.appearance
        if p.order_prior and t > 0 and prev_d is not None and self._consecutive(t):
            self._order_pairs.append((t - 1, t))
            self._order_d.append(prev_d)
        if self._xy.shape[0] <= t:
            grown = np.zeros((max(2 * self._xy.shape[0], t + 1), 2))
            grown[: self._xy.shape[0]] = self._xy
            self._xy = grown
        k = min(p.min_k, near.shape[0])
        if k == 0:
            self._xy[t] = 0.0
            return []
        # between passes: at the mean of the nearest nodes, a little off their centre
        centre = self._xy[near[:k]].mean(axis=0)
        self._xy[t] = centre + 1e-3 * (float(near_d[0]) or 1.0) * np.array([1.0, 0.0])
        self._stress += _stress(self._xy[:t + 1], np.full(k, t), near[:k], near_d[:k],
                                self._nn_scale())
        return [(int(j), t) for j in near[:k]]

    def _consecutive(self, t: int) -> bool:
        """Frame ``t`` follows ``t - 1`` in one drive (:func:`~appmap.mapping.visual.follows`)."""
        return follows(self._stamps[t] - self._stamps[t - 1], self._period.median())

    def _cost(self) -> float:
        """The map's cost after the latest step, the per-frame energy trace: the pose
        graph's (GTSAM's error of all factors, robust kernels included) or the appearance
        layout's spring energy (rest length = descriptor distance, in units of the typical
        nearest-neighbour distance)."""
        if self._mode == "posegraph":
            return float(self._graph.cost)
        return float(self._stress)

    def _nn_scale(self) -> float:
        """The typical nearest-neighbour distance (the median over the nodes), measured at
        each global pass (between passes the latest; before the first, at every insertion)."""
        if len(self) <= GLOBAL_PERIOD:
            self._measure_scale()
        return self._scale

    def _measure_scale(self) -> None:
        d = self._index.neighbours(1)[1][:, 0]
        d = d[np.isfinite(d)]
        self._scale = float(np.median(d)) if d.size and np.median(d) > 0 else 1.0

    def _edge_codes(self) -> np.ndarray:
        return _codes(np.asarray(self.edges))

    def _global_pass(self, final: bool) -> int:
        self._since_global = 0
        if self._mode == "posegraph":
            steps = self._graph.solve(final=final)
        else:
            p = self.params.appearance
            order = np.asarray(self._order_pairs, dtype=np.int64).reshape(-1, 2)
            # a consecutive pair joins when it looks at least as alike as the later frame
            # and its max_k-th nearest do (with the neighbour lists as they are now)
            kth = self._index.neighbours(p.max_k)[1][:, -1]
            order = order[np.asarray(self._order_d).reshape(-1) <= kth[order[:, 1]]]
            graph, _ = neighbour_graph(self._index, p.min_k, p.max_k, order)
            layout = refine_layout(isomap_layout(graph), graph)
            n = len(self)
            if n >= 3:
                # rotated (or mirrored) and shifted onto the map as it was, not scaled, so that
                # the map does not jump between global passes
                layout = align_similarity(layout, self._xy[:n], allow_reflection=True,
                                          with_scale=False)[0]
            self._xy[:n] = layout
            coo = graph.tocoo()
            self._edges = np.unique((coo.row.astype(np.int64) << 32) | coo.col.astype(np.int64))
            self._measure_scale()
            self._stress = _stress(self._xy[:n], coo.row, coo.col, coo.data, self._nn_scale())
            self._pending = []
            steps = 1
        if len(self) >= 4:
            springs = self.springs
            hops = 3 if self._mode == "posegraph" else 2  # a chain plus a few closures
            self._folded = bool(detect_folds(self.positions, springs, hops=hops).folded)
        return steps


def _stress(xy: np.ndarray, i: np.ndarray, j: np.ndarray, rest: np.ndarray,
            scale: float) -> float:
    """``sum (|x_i - x_j| - rest)^2 / 2``, lengths in units of ``scale``."""
    i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
    if i.size == 0:
        return 0.0
    length = np.hypot(*(xy[i] - xy[j]).T)
    return float(0.5 * np.sum(((length - np.asarray(rest, dtype=np.float64)) / scale) ** 2))


def _codes(pairs: np.ndarray) -> np.ndarray:
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    a, b = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    return np.unique((a << 32) | b)


def _decode(codes: np.ndarray) -> np.ndarray:
    codes = np.asarray(codes, dtype=np.int64)
    return np.stack([codes >> 32, codes & 0xFFFFFFFF], axis=1).reshape(-1, 2)
