"""The mapping comparison of the first seed: the batch mass-spring-damper map
(:func:`appmap.mapping.build_batch`, all images at once from a random start) against the
incremental one (:class:`appmap.mapping.seed.SeedMap`, the seed's incremental map), at
several step constants ``xi``; build time against the number of images, map shape against
the true grid, and false minima.

Both maps use the Fourier signature of the filtered working panoramas. With ``xi`` given, the
relaxations follow the seed's eqs. 4-5 as they stand (relative damping ``kappa`` only, no
particle drag and no cap on the step; a divergence is recovered by halving ``xi``); with
``xi = None`` they use this project's default relaxation (a step capped at the stability bound,
particle drag) for the batch map, and the incremental map is this project's appearance-only
map (:class:`appmap.mapping.TopologicalMap`), for comparison.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from appmap.descriptors.registry import make_descriptor
from appmap.evaluation.datasets import load_panoramas
from appmap.mapping.quality import typical_step
from appmap.mapping.quality import align_similarity, evaluate_map
from appmap.mapping import (
    MapParams,
    SeedParams,
    TopologicalMap,
    appearance_springs,
    build_batch,
)
from appmap.mapping.batch import PROJECT_RELAXATION
from appmap.mapping.folds import detect_folds
from appmap.mapping.params import SpringParams

__all__ = ["MappingResult", "MappingTask", "MethodResult", "prefix_sizes", "run_mapping_task"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MappingTask:
    """Batch and incremental maps of one log at one ``xi``.

    Attributes
    ----------
    key : tuple of str
    set_name : str
    seed : int
        Scene seed of the log, and seed of the batch map's random start layout.
    log : Path
    cache : Path
    xi : float or None
        None: the project's default relaxation.
    step_m : float
        Grid step (NaN: from the positions).
    nx : int or None
        Images per grid row of the drive (None: unknown; sizes are then spread evenly).
    coefficients, rows, cols : int
    filter : str
    sizes : int
    s_tot, place_steps, local_steps : int
    damping : float
    incremental, batch : tuple of (str, value)
        Further :class:`appmap.mapping.SeedParams` keys.
    cost : float
        Rough relative cost (the pool starts expensive tasks first).
    """

    key: tuple[str, ...]
    set_name: str
    seed: int
    log: Path
    cache: Path
    xi: float | None
    step_m: float
    nx: int | None
    coefficients: int = 16
    rows: int = 56
    cols: int = 256
    filter: str = "robust"
    sizes: int = 6
    s_tot: int = 1000
    place_steps: int = 200
    local_steps: int = 300
    damping: float = 1.0
    incremental: tuple[tuple[str, Any], ...] = ()
    batch: tuple[tuple[str, Any], ...] = ()
    cost: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class MethodResult:
    """One map against the true grid.

    Attributes
    ----------
    method : str
        ``batch`` or ``incremental``.
    disparity : float
        Procrustes disparity against the true positions (0 perfect, 1 unrelated).
    neighbours : float
        4-neighbour preservation: mean share of each node's grid neighbours among its 4
        nearest map neighbours.
    rmse_m : float
        RMS error after the best similarity transform (reflection allowed), metres.
    folded : bool
        :func:`appmap.mapping.folds.detect_folds` verdict: a false minimum.
    fold_fraction : float
        Share of particles it found inconsistent.
    sizes : tuple of int
        Map sizes (images) at which the build was timed.
    seconds : tuple of float
        Build time at each size (measured; excluded from the deterministic results).
    layout : (n, 2) float64 array
        Final layout aligned onto the truth (for plots; not written to JSON).
    """

    method: str
    disparity: float
    neighbours: float
    rmse_m: float
    folded: bool
    fold_fraction: float
    sizes: tuple[int, ...]
    seconds: tuple[float, ...]
    layout: np.ndarray = field(repr=False, compare=False)


@dataclass(frozen=True)
class MappingResult:
    """What a :class:`MappingTask` gives."""

    key: tuple[str, ...]
    set_name: str
    seed: int
    xi: float | None
    step_m: float
    images: int
    truth: np.ndarray = field(repr=False, compare=False)
    batch: MethodResult = field(repr=False)
    incremental: MethodResult = field(repr=False)


def prefix_sizes(n: int, nx: int | None, count: int) -> tuple[int, ...]:
    """Map sizes for the timing curve: prefixes of the drive ending at whole grid rows
    (at least two rows), ``count`` of them spread evenly up to all ``n`` images."""
    if nx and nx > 0 and n % nx == 0 and n // nx >= 2:
        rows = np.unique(np.rint(np.linspace(2, n // nx, count)).astype(int))
        return tuple(int(r * nx) for r in rows)
    return tuple(int(v) for v in np.unique(np.rint(np.linspace(max(3, n // count), n,
                                                               count)).astype(int)))


def _paper(xi: float, steps: int, damping: float) -> SpringParams:
    return SpringParams(xi=xi, s_tot=steps, damping=damping, drag=0.0)


def _params(task: MappingTask) -> tuple[SeedParams, MapParams]:
    """(batch, incremental) map parameters."""
    def seed(extra: dict, **stages) -> SeedParams:
        try:
            return SeedParams(**{**stages, **extra})
        except TypeError as exc:
            raise ValueError(f"mapping task {task.key}: {exc}") from None
    if task.xi is None:
        return (seed(dict(task.batch), whole=PROJECT_RELAXATION),
                MapParams(use_odometry=False))
    whole = _paper(task.xi, task.s_tot, task.damping)
    batch = seed(dict(task.batch), whole=whole)
    incremental = seed(dict(task.incremental), whole=whole,
                       place=_paper(task.xi, task.place_steps, task.damping),
                       local=_paper(task.xi, task.local_steps, task.damping))
    return batch, MapParams(use_odometry=False, method="seed", seed=incremental)


def _quality(method: str, layout: np.ndarray, truth: np.ndarray, springs, step: float,
             sizes: tuple[int, ...], seconds: list[float]) -> MethodResult:
    quality = evaluate_map(layout, truth, step=step, allow_reflection=True)
    folds = detect_folds(layout, springs)
    aligned = align_similarity(layout, truth, allow_reflection=True)[0]
    return MethodResult(method=method, disparity=quality.disparity,
                        neighbours=quality.neighbours, rmse_m=quality.rmse_m,
                        folded=bool(folds.folded), fold_fraction=float(folds.fraction),
                        sizes=sizes, seconds=tuple(seconds), layout=aligned)


def run_mapping_task(task: MappingTask) -> MappingResult:
    """Build the batch map at every timing size and the incremental map once (timed at the
    same sizes), and score both final maps.

    Parameters
    ----------
    task : MappingTask

    Returns
    -------
    MappingResult
    """
    data = load_panoramas(Path(task.log), task.cache, task.rows, task.cols, task.filter)
    descriptor = make_descriptor("fourier", {"coefficients": task.coefficients})
    desc = descriptor.describe(data.panoramas).position
    truth = np.asarray(data.truth[:, :2])
    n = desc.shape[0]
    step = task.step_m if math.isfinite(task.step_m) else typical_step(truth)
    sizes = prefix_sizes(n, task.nx, task.sizes)
    batch_params, incr_params = _params(task)

    batch_s = []
    layout = None
    for size in sizes:
        t0 = time.perf_counter()
        layout = build_batch(desc[:size], batch_params, seed=task.seed)
        batch_s.append(time.perf_counter() - t0)
    batch = _quality("batch", layout, truth, appearance_springs(desc, batch_params), step,
                     sizes, batch_s)

    tmap = TopologicalMap(incr_params)
    incr_s = []
    elapsed = 0.0
    wanted = set(sizes)
    for i in range(n):
        t0 = time.perf_counter()
        tmap.update(desc[i], None, int(data.stamps_ns[i]))
        if i + 1 == n:
            tmap.finish()
        elapsed += time.perf_counter() - t0
        if i + 1 in wanted:
            incr_s.append(elapsed)
    incremental = _quality("incremental", np.asarray(tmap.positions), truth, tmap.springs, step,
                           sizes, incr_s)
    return MappingResult(key=task.key, set_name=task.set_name, seed=task.seed, xi=task.xi,
                         step_m=float(step), images=int(n), truth=truth, batch=batch,
                         incremental=incremental)
