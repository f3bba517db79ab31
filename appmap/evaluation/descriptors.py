"""The descriptor comparison of the second seed: maps on sub-grids A-D, every image of the set
as a query in several orientations, recall and precision at the first neighbours, heading
errors, and the time and memory each descriptor needs.

What counts as a correct match
------------------------------
For a query image at true position ``p`` the *correct nodes* are the map nodes nearest to
``p`` by ground truth: every node whose true distance to ``p`` is within 1 cm of the smallest
one (a query half way between two nodes of a coarse grid has two correct nodes). The
localizer ranks the map nodes by descriptor distance (Euclidean distance of the
rotation-invariant position vectors, ties by node order). Then, at the ``k``-th neighbour:

* **recall@k** (eq. 19) = queries with a correct node among their first ``k`` candidates /
  queries. Every query has exactly one correct place, so "#total correct matches" is the
  number of queries;
* **precision@k** (eq. 20, as in Gil et al. 2009: correct matches retrieved over matches
  retrieved) = correct nodes among the first ``k`` candidates of all queries / (``k`` x
  queries). Without ties precision@1 = recall@1 and precision@k <= 1/k.

Heading errors are taken over the queries whose first candidate is correct: the estimated
heading (query relative to that node) minus the true one, wrapped to [-180, 180) degrees.

Test images
-----------
Every image of the query log (the map log itself in the papers' self test), each in
``rotations`` orientations: the working panorama rolled by whole columns,
``query = np.roll(panorama, -s * cols // rotations, axis=1)``, which is the robot turned
counter-clockwise by ``s * 360 / rotations`` degrees (CONVENTIONS: azimuth grows with the
column index), so its true heading relative to a node is its true yaw plus that angle minus
the node's yaw.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from appmap.descriptors.base import Descriptor, DescriptorBatch
from appmap.descriptors.registry import make_descriptor
from appmap.errors import AppmapError
from appmap.evaluation.datasets import PanoramaSet, grid_indices, load_panoramas
from appmap.mapping.quality import typical_step
from appmap.localize.store import DescriptorStore
from recorders.sim.sets import SUBGRID_LETTERS

__all__ = [
    "DescriptorTask",
    "GridScores",
    "GridTimes",
    "DescriptorResult",
    "run_descriptor_task",
    "subgrid_nodes",
    "rotate_panoramas",
    "rank_nodes",
    "correct_nodes",
    "recall_precision",
    "heading_histogram",
    "map_bytes",
    "TIE_TOLERANCE_M",
]

log = logging.getLogger(__name__)

#: Map nodes within this distance of the nearest one are correct too (metres).
TIE_TOLERANCE_M = 0.01


@dataclass(frozen=True)
class DescriptorTask:
    """One descriptor setting on one set under one variant, for some sub-grids.

    Attributes
    ----------
    key : tuple of str
    variant : str
        ``self`` for the papers' test, else a variant name.
    study : str
        The sweep or compare entry this belongs to.
    set_name : str
    descriptor : str
    params : tuple of (str, value)
    axis : str or None
        The swept parameter (x axis of the plots).
    axis_value : float or None
    map_log, query_log : Path
    base_step_m : float
        Step of grid A; NaN to take it from the map log's positions.
    grids : tuple of str
    rotations : int
    rows, cols : int
    filter : str
    cache : Path
    neighbours : int
    bins_deg : tuple of float
    query_stride : int
    timing_queries : int
    cost : float
        Rough relative cost (the pool starts expensive tasks first).
    """

    key: tuple[str, ...]
    variant: str
    study: str
    set_name: str
    descriptor: str
    params: tuple[tuple[str, Any], ...]
    axis: str | None
    axis_value: float | None
    map_log: Path
    query_log: Path
    base_step_m: float
    grids: tuple[str, ...]
    rotations: int
    rows: int
    cols: int
    filter: str
    cache: Path
    neighbours: int = 3
    bins_deg: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0, 10.0)
    query_stride: int = 1
    timing_queries: int = 100
    cost: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class GridScores:
    """Deterministic results on one sub-grid.

    Attributes
    ----------
    grid : str
    step_m : float
    map_nodes, queries : int
    recall, precision : tuple of float
        At the 1st, 2nd, ... neighbour (see the module text).
    heading_counts : tuple of int
        Correct first candidates per heading error bin (``bins_deg`` upper edges, then the
        rest).
    heading_median_deg : float or None
        Median absolute heading error of the correct first candidates.
    position_error_median_m : float
        Median true distance from a query to its first candidate.
    memory_bytes : int
        What the map stores (see :func:`map_bytes`).
    """

    grid: str
    step_m: float
    map_nodes: int
    queries: int
    recall: tuple[float, ...]
    precision: tuple[float, ...]
    heading_counts: tuple[int, ...]
    heading_median_deg: float | None
    position_error_median_m: float
    memory_bytes: int


@dataclass(frozen=True)
class GridTimes:
    """Measured times on one sub-grid (they vary between runs and machines).

    Attributes
    ----------
    grid : str
    build_s : float
        Describing the map's images (after fitting, for rotational PCA) and filling the store.
    fit_s : float
        Fitting alone (0 for descriptors without fitting).
    position_ms, pose_ms : float
        Mean per query image, one at a time: describe it and find its nearest nodes; the same
        plus the heading of the first candidate.
    """

    grid: str
    build_s: float
    fit_s: float
    position_ms: float
    pose_ms: float


@dataclass(frozen=True)
class DescriptorResult:
    """What a :class:`DescriptorTask` gives."""

    key: tuple[str, ...]
    variant: str
    study: str
    set_name: str
    descriptor: str
    params: tuple[tuple[str, Any], ...]
    axis: str | None
    axis_value: float | None
    rotations: int
    bins_deg: tuple[float, ...]
    scores: tuple[GridScores, ...]
    times: tuple[GridTimes, ...]


# -- pieces ----------------------------------------------------------------------------------

def subgrid_nodes(truth_xy: np.ndarray, base_step_m: float, grid: str) -> np.ndarray:
    """Indices of the images on sub-grid ``grid`` (A-D: every 1st-4th grid index from the
    lowest x and y, as ``recorders.sim.sets.grid_positions``).

    Parameters
    ----------
    truth_xy : (n, 2) float
        True positions of the map log's images, metres.
    base_step_m : float
        The set's step (grid A).
    grid : str

    Returns
    -------
    (m,) int64, increasing
    """
    factor = SUBGRID_LETTERS.index(grid) + 1
    idx = grid_indices(truth_xy, base_step_m)
    return np.flatnonzero((idx[:, 0] % factor == 0) & (idx[:, 1] % factor == 0)).astype(np.int64)


def rotate_panoramas(panoramas: np.ndarray, rotation: int, rotations: int) -> np.ndarray:
    """Panoramas turned counter-clockwise by ``rotation * 360 / rotations`` degrees (whole
    columns: ``np.roll(p, -rotation * cols // rotations, axis=-1)``)."""
    cols = panoramas.shape[-1]
    if cols % rotations:
        raise AppmapError(f"{rotations} rotations do not divide {cols} columns")
    return np.roll(panoramas, -rotation * (cols // rotations), axis=-1)


def rank_nodes(query: np.ndarray, nodes: np.ndarray, k: int, chunk: int = 2048) -> np.ndarray:
    """The ``k`` nearest nodes of every query by Euclidean distance, nearest first.

    Distances are computed exactly in float64; equal distances keep the lower node index
    first.

    Parameters
    ----------
    query : (q, d) float
    nodes : (m, d) float
    k : int

    Returns
    -------
    (q, min(k, m)) int64
    """
    nodes64 = np.asarray(nodes, dtype=np.float64)
    k = min(k, nodes64.shape[0])
    out = np.empty((query.shape[0], k), dtype=np.int64)
    for lo in range(0, query.shape[0], chunk):
        q = np.asarray(query[lo:lo + chunk], dtype=np.float64)
        d2 = (q * q).sum(axis=1)[:, None] + (nodes64 * nodes64).sum(axis=1)[None, :] \
            - 2.0 * (q @ nodes64.T)
        out[lo:lo + chunk] = np.argsort(d2, axis=1, kind="stable")[:, :k]
    return out


def correct_nodes(query_xy: np.ndarray, node_xy: np.ndarray,
                  tolerance_m: float = TIE_TOLERANCE_M) -> np.ndarray:
    """(q, m) bool: node ``j`` is a correct match of query ``i`` (nearest by ground truth,
    ties within ``tolerance_m``)."""
    q = np.asarray(query_xy, dtype=np.float64)
    n = np.asarray(node_xy, dtype=np.float64)
    dist = np.hypot(q[:, None, 0] - n[None, :, 0], q[:, None, 1] - n[None, :, 1])
    return dist <= dist.min(axis=1, keepdims=True) + tolerance_m


def recall_precision(ranked: np.ndarray, correct: np.ndarray
                     ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Recall@k and precision@k for k = 1 .. ``ranked.shape[1]`` (see the module text).

    Parameters
    ----------
    ranked : (q, K) int
        Candidates per query, best first.
    correct : (q, m) bool

    Returns
    -------
    recall, precision : tuple of float
    """
    hits = np.take_along_axis(correct, ranked, axis=1)  # (q, K)
    queries = hits.shape[0]
    if queries == 0:
        return (), ()
    found = np.logical_or.accumulate(hits, axis=1)
    recall = tuple(float(v) for v in found.mean(axis=0))
    cumulative = np.cumsum(hits, axis=1).sum(axis=0)
    precision = tuple(float(cumulative[k] / ((k + 1) * queries)) for k in range(hits.shape[1]))
    return recall, precision


def heading_histogram(errors_deg: np.ndarray, bins_deg: tuple[float, ...]) -> tuple[int, ...]:
    """Counts of absolute errors up to each edge of ``bins_deg`` (left-open bins), then
    above the last edge."""
    e = np.abs(np.asarray(errors_deg, dtype=np.float64)).reshape(-1)
    # an error equal to an edge falls in the bin that the edge closes
    idx = np.searchsorted(np.asarray(bins_deg, dtype=np.float64), e, side="left")
    counts = np.bincount(idx, minlength=len(bins_deg) + 1)
    return tuple(int(c) for c in counts)


def map_bytes(store: DescriptorStore, descriptor: Descriptor) -> int:
    """Bytes of what a map stores: every node's position vector and orientation record, and
    what the descriptor learned from the map (rotational PCA's eigen-images, mean, classes
    and eigenvalues)."""
    learned = sum(int(np.asarray(v).nbytes) for v in descriptor.state().values())
    return int(store.position.nbytes + store.orientation.nbytes + learned)


def _wrap_deg(angle_rad: np.ndarray) -> np.ndarray:
    return np.degrees(np.remainder(np.asarray(angle_rad) + math.pi, 2 * math.pi) - math.pi)


@dataclass(frozen=True)
class _Queries:
    """Test images as (image, rotation) pairs, rotation-major."""

    image: np.ndarray      # (q,) index into the query log's images
    rotation: np.ndarray   # (q,) rotation step
    xy: np.ndarray         # (q, 2) true position
    yaw_rad: np.ndarray    # (q,) true yaw including the rotation


def _queries(data: PanoramaSet, rotations: int, stride: int) -> _Queries:
    images = np.arange(0, len(data), stride, dtype=np.int64)
    rot = np.repeat(np.arange(rotations, dtype=np.int64), images.size)
    img = np.tile(images, rotations)
    yaw = data.truth[img, 2] + 2.0 * math.pi * rot / rotations
    return _Queries(img, rot, data.truth[img, :2], yaw)


def _describe_queries(descriptor: Descriptor, data: PanoramaSet, queries: _Queries,
                      rotations: int) -> DescriptorBatch:
    positions, orientations = [], []
    images = queries.image[queries.rotation == 0]
    for s in range(rotations):
        batch = descriptor.describe(rotate_panoramas(data.panoramas[images], s, rotations))
        positions.append(batch.position)
        orientations.append(batch.orientation)
    return DescriptorBatch(np.concatenate(positions), np.concatenate(orientations))


def _time_queries(descriptor: Descriptor, store: DescriptorStore, data: PanoramaSet,
                  queries: _Queries, rotations: int, count: int, k: int) -> tuple[float, float]:
    n = queries.image.size
    if count <= 0 or n == 0:
        return math.nan, math.nan
    picks = np.unique(np.linspace(0, n - 1, min(count, n)).astype(np.int64))
    panos = [rotate_panoramas(data.panoramas[queries.image[i]], int(queries.rotation[i]),
                              rotations)[None] for i in picks]
    descriptor.describe(panos[0])  # warm caches (filter banks, DFT matrices)
    position = pose = 0.0
    for pano in panos:
        t0 = time.perf_counter()
        batch = descriptor.describe(pano)
        idx, _ = store.nearest(batch.position[0], k)
        t1 = time.perf_counter()
        descriptor.heading_rad(batch.orientation[0], store.orientation[idx[0]])
        t2 = time.perf_counter()
        position += t1 - t0
        pose += t2 - t0
    return 1e3 * position / len(panos), 1e3 * pose / len(panos)


def _score_grid(task: DescriptorTask, grid: str, descriptor: Descriptor, map_data: PanoramaSet,
                query_data: PanoramaSet, queries: _Queries, described: DescriptorBatch | None,
                base_step: float) -> tuple[GridScores, GridTimes]:
    nodes = subgrid_nodes(map_data.truth[:, :2], base_step, grid)
    if nodes.size < 2:
        raise AppmapError(f"grid {grid} of {task.set_name} has {nodes.size} image(s); a map "
                          "needs at least 2")
    map_panos = np.ascontiguousarray(map_data.panoramas[nodes])
    t0 = time.perf_counter()
    if descriptor.needs_fit:
        descriptor.fit(map_panos)
    t_fit = time.perf_counter() - t0
    batch = descriptor.describe(map_panos)
    store = DescriptorStore.from_arrays(batch.position, batch.orientation,
                                        map_data.stamps_ns[nodes])
    t_build = time.perf_counter() - t0
    if described is None:
        described = _describe_queries(descriptor, query_data, queries, task.rotations)

    ranked = rank_nodes(described.position, store.position, task.neighbours)
    node_xy = map_data.truth[nodes, :2]
    correct = correct_nodes(queries.xy, node_xy)
    recall, precision = recall_precision(ranked, correct)
    first = ranked[:, 0]
    ok = np.flatnonzero(correct[np.arange(first.size), first])
    node_yaw = map_data.truth[nodes, 2]
    estimates = np.array([descriptor.heading_rad(described.orientation[i],
                                                 store.orientation[first[i]]) for i in ok])
    truth = queries.yaw_rad[ok] - node_yaw[first[ok]]
    errors = np.abs(_wrap_deg(estimates - truth)) if ok.size else np.zeros(0)
    pos_err = np.hypot(*(queries.xy - node_xy[first]).T)
    position_ms, pose_ms = _time_queries(descriptor, store, query_data, queries,
                                         task.rotations, task.timing_queries, task.neighbours)
    scores = GridScores(
        grid=grid, step_m=round(base_step * (SUBGRID_LETTERS.index(grid) + 1), 6),
        map_nodes=int(nodes.size), queries=int(first.size), recall=recall, precision=precision,
        heading_counts=heading_histogram(errors, task.bins_deg),
        heading_median_deg=float(np.median(errors)) if errors.size else None,
        position_error_median_m=float(np.median(pos_err)), memory_bytes=map_bytes(store,
                                                                                  descriptor))
    times = GridTimes(grid=grid, build_s=t_build, fit_s=t_fit, position_ms=position_ms,
                      pose_ms=pose_ms)
    return scores, times


def run_descriptor_task(task: DescriptorTask) -> DescriptorResult:
    """Build the maps of ``task.grids`` and localize every test image against each.

    Parameters
    ----------
    task : DescriptorTask

    Returns
    -------
    DescriptorResult
    """
    map_data = load_panoramas(Path(task.map_log), task.cache, task.rows, task.cols, task.filter)
    query_data = (map_data if Path(task.query_log) == Path(task.map_log) else
                  load_panoramas(Path(task.query_log), task.cache, task.rows, task.cols,
                                 task.filter))
    base_step = task.base_step_m
    if not math.isfinite(base_step):
        base_step = typical_step(map_data.truth[:, :2])
    queries = _queries(query_data, task.rotations, task.query_stride)
    descriptor = make_descriptor(task.descriptor, dict(task.params))
    described = (None if descriptor.needs_fit
                 else _describe_queries(descriptor, query_data, queries, task.rotations))
    scores, times = [], []
    for grid in task.grids:
        s, t = _score_grid(task, grid, descriptor, map_data, query_data, queries, described,
                           base_step)
        scores.append(s)
        times.append(t)
        log.debug("%s grid %s: recall@1 %.3f", task.key, grid, s.recall[0])
    return DescriptorResult(key=task.key, variant=task.variant, study=task.study,
                            set_name=task.set_name, descriptor=task.descriptor,
                            params=task.params, axis=task.axis, axis_value=task.axis_value,
                            rotations=task.rotations, bins_deg=task.bins_deg,
                            scores=tuple(scores), times=tuple(times))
