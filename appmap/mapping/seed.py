"""The first seed's incremental map as published (section 3, eqs. 4-5).

Each image is a particle of the mass-spring-damper system of :mod:`appmap.mapping.spring`. A
new image gets springs to its ``k`` nearest images in descriptor space under the threshold
(``threshold`` times the running median nearest-neighbour distance), with rest length the
descriptor distance and stiffness by the law; it is placed on the ring around its best match
that best fits its springs, relaxes alone with every other particle fixed, and then its
neighbourhood relaxes (published: the whole system, ``hops`` and ``max_active`` larger than
any map). The layout is in descriptor units. ``configs/seed_map.toml`` selects it.

This is the code of the map before the rebuild, reduced to the seed's own path; the layout it
gives on ``tests/data/seed_map_office.npz`` is the one the former ``appmap/topomap.py`` gave
(``tests/test_mapping.py``).
"""

from __future__ import annotations

import math

import numpy as np

from appmap.mapping.folds import detect_folds
from appmap.mapping.params import SeedParams, SpringParams
from appmap.mapping.spring import Springs, relax, stiffness
from appmap.mapping.update import MapUpdate
from appmap.records import readonly

__all__ = ["RunningMedian", "SeedMap", "grow"]

_MIN_SCALE_SAMPLES = 3  # insertions before the running scale is trusted
_SCALE_WINDOW = 256  # insertions the running median looks at


class RunningMedian:
    """The median of the last ``size`` values of a stream."""

    __slots__ = ("_median", "count", "values")

    def __init__(self, size: int = _SCALE_WINDOW) -> None:
        self.values = np.zeros(size)
        self.count = 0
        self._median: float | None = None

    def push(self, value: float) -> None:
        self.values[self.count % self.values.shape[0]] = value
        self.count += 1
        self._median = None

    def median(self) -> float:
        if self._median is None:  # once per push
            self._median = float(np.median(self.values[: min(self.count,
                                                              self.values.shape[0])]))
        return self._median

    def scale(self) -> float | None:
        """The median once ``_MIN_SCALE_SAMPLES`` values came and it is > 0, else None."""
        if self.count < _MIN_SCALE_SAMPLES:
            return None
        value = self.median()
        return value if value > 0 else None


def grow(array: np.ndarray, size: int) -> np.ndarray:
    """``array`` with room for ``size`` rows (doubling), the first rows kept."""
    if size <= array.shape[0]:
        return array
    bigger = np.zeros((max(size, 2 * array.shape[0]),) + array.shape[1:], dtype=array.dtype)
    bigger[: array.shape[0]] = array
    return bigger


class SeedMap:
    """The seed's incremental spring map; one verb, :meth:`update`.

    Parameters
    ----------
    params : SeedParams
    """

    def __init__(self, params: SeedParams = SeedParams()) -> None:
        self.params = params
        self._n = 0
        self._d = -1
        self._desc = np.zeros((0, 0), np.float32)
        self._sq = np.zeros(0, np.float32)
        self._pos = np.zeros(0, np.complex128)
        self._local = np.zeros(0, np.int64)
        self._m = 0
        self._si = np.zeros(0, np.int64)
        self._sj = np.zeros(0, np.int64)
        self._k = np.zeros(0)
        self._dist = np.zeros(0)
        self._adj: list[list[int]] = []
        self._inc: list[list[int]] = []
        self._nn = RunningMedian()
        self._since_global = 0
        self._folded = False

    def __len__(self) -> int:
        return self._n

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) float64 node positions, descriptor units."""
        return readonly(self._pos[: self._n].copy().view(np.float64).reshape(self._n, 2))

    @property
    def springs(self) -> Springs:
        return self._springs(np.arange(self._m))

    @property
    def edges(self) -> np.ndarray:
        """(m, 2) int64 distinct node pairs joined by a spring, ``i < j``, sorted."""
        if self._m == 0:
            return readonly(np.zeros((0, 2), np.int64))
        a, b = self._si[: self._m], self._sj[: self._m]
        return readonly(np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1),
                                  axis=0))

    @property
    def folded(self) -> bool:
        return self._folded

    def _springs(self, ids: np.ndarray) -> Springs:
        return Springs._trusted(self._si[ids], self._sj[ids], self._dist[ids].copy(),
                                self._k[ids], np.zeros((ids.shape[0], 2)))

    def update(self, descriptor: np.ndarray, stamp_ns: int = 0) -> MapUpdate:
        """Insert the node of one frame and relax the map around it (``stamp_ns`` unused:
        the seed's map knows nothing of time)."""
        p = self.params
        q = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if self._d < 0:
            self._d = q.shape[0]
            self._desc = np.zeros((0, self._d), np.float32)
        if q.shape[0] != self._d:
            raise ValueError(f"descriptor has {q.shape[0]} values, the map's have {self._d}")
        if not np.all(np.isfinite(q)):
            raise ValueError("descriptor has non-finite values")
        t = self._n
        if t + 1 > self._pos.shape[0]:
            for name in ("_desc", "_sq", "_pos", "_local"):
                setattr(self, name, grow(getattr(self, name), t + 1))
        self._desc[t] = q
        q64 = q.astype(np.float64)
        self._sq[t] = float(q64 @ q64)

        near, near_d = self._nearest(t, q, q64)
        scale = self._nn.scale()
        threshold = math.inf if scale is None else p.threshold * scale
        keep = near_d < threshold
        js = [int(j) for j in near[keep][: p.k]]
        ds = [float(d) for d in near_d[keep][: p.k]]
        if not js and near.size:
            js, ds = [int(near[0])], [float(near_d[0])]  # keep the graph connected
        if near_d.size and near_d[0] > 0:  # exact repeats say nothing about the spacing
            self._nn.push(float(near_d[0]))
        law_scale = self._nn.scale() or (float(near_d[0]) if near_d.size and near_d[0] > 0
                                         else 1.0)
        ks = list(stiffness(np.asarray(ds), p.law, 1.0, law_scale)) if ds else []
        if t == 0:
            z0 = 0j
        else:
            far = ~np.isin(near, js)
            z0 = self._ring_search(js, np.asarray(ds), np.asarray(ks), near[far], near_d[far])
        self._pos[t] = z0
        self._n = t + 1
        added = self._add_springs(t, js, ks, ds)

        total_steps, diverged, trace = 0, False, np.zeros(0)
        if js:
            result = self._relax_nodes([t], p.place)  # the new particle alone
            total_steps += result.steps
            diverged |= result.diverged
            result = self._relax_nodes(self._ball(t, p.max_active), p.local)
            total_steps += result.steps
            diverged |= result.diverged
            trace = result.energy
        self._since_global += 1
        global_pass = bool(p.global_period) and self._since_global >= max(
            p.global_period, 0.25 * self._n)
        if global_pass:
            steps, div = self._global_pass()
            total_steps += steps
            diverged |= div
        return MapUpdate(node=t, springs=self._springs(added), steps=total_steps, energy=trace,
                         global_pass=global_pass, folded=self._folded, diverged=diverged)

    def finish(self) -> MapUpdate | None:
        """A last global pass when nodes came since the last one and global passes are on."""
        if self._n < 2 or self._since_global == 0 or not self.params.global_period:
            return None
        steps, diverged = self._global_pass()
        return MapUpdate(node=self._n - 1, springs=self._springs(np.zeros(0, np.int64)),
                         steps=steps, energy=np.zeros(0), global_pass=True,
                         folded=self._folded, diverged=diverged)

    # -- pieces
    def _nearest(self, t: int, q: np.ndarray, q64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The ``k + 8`` nearest existing nodes to ``q`` by exact distance, nearest first."""
        if t == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        approx = self._sq[:t] - 2.0 * (self._desc[:t] @ q)
        count = min(t, self.params.k + 8)
        cand = np.argpartition(approx, count - 1)[:count] if count < t else np.arange(t)
        exact = np.linalg.norm(self._desc[cand].astype(np.float64) - q64, axis=1)
        order = np.argsort(exact, kind="stable")
        return cand[order].astype(np.int64), exact[order]

    def _add_springs(self, i: int, js: list[int], ks: list[float],
                     dists: list[float]) -> np.ndarray:
        lo, hi = self._m, self._m + len(js)
        for name in ("_si", "_sj", "_k", "_dist"):
            setattr(self, name, grow(getattr(self, name), hi))
        self._si[lo:hi] = i
        self._sj[lo:hi] = js
        self._k[lo:hi] = ks
        self._dist[lo:hi] = dists
        self._adj.append(list(js))
        self._inc.append(list(range(lo, hi)))
        for s, j in zip(range(lo, hi), js):
            self._adj[j].append(i)
            self._inc[j].append(s)
        self._m = hi
        return np.arange(lo, hi)

    def _ring_search(self, js: list[int], rest: np.ndarray, ks: np.ndarray,
                     others: np.ndarray, others_rest: np.ndarray) -> complex:
        """The point of a ring around the best match that best fits the new springs while
        keeping the nodes it looks unlike at least their descriptor distance away."""
        centre = self._pos[js[0]]
        radius = rest[0] if rest[0] > 0 else 1e-6
        ring = centre + radius * np.exp(2j * np.pi * np.arange(24) / 24)
        stress = (ks * (np.abs(ring[:, None] - self._pos[js][None, :]) - rest) ** 2).sum(axis=1)
        if others.size:
            gap = others_rest[None, :] - np.abs(ring[:, None] - self._pos[others][None, :])
            stress = stress + (np.maximum(gap, 0.0) ** 2).sum(axis=1)
            stress = stress - 1e-6 * np.abs(ring[:, None] - self._pos[others][None, :]).min(
                axis=1) * radius
        return complex(ring[int(np.argmin(stress))])

    def _ball(self, t: int, cap: int) -> list[int]:
        """Nodes within ``hops`` spring hops of ``t``, breadth first, at most ``cap``."""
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
        si, sj = springs.i, springs.j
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

    def _global_pass(self) -> tuple[int, bool]:
        self._since_global = 0
        springs = self.springs
        start = self._pos[: self._n].view(np.float64).reshape(-1, 2)
        result = relax(start, springs, self.params.whole)
        self._pos[: self._n] = np.ascontiguousarray(result.positions).view(np.complex128)[:, 0]
        self._folded = detect_folds(result.positions, springs).folded
        return result.steps, result.diverged
