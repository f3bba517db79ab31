"""From a configuration to the list of tasks: which logs to record, which maps to build.

Every task is a small frozen record with a sortable ``key`` and a rough ``cost`` (the pool
starts the expensive ones first; results are still returned in key order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from appmap.evaluation.config import EvaluationConfig, NamedDescriptor, QuerySpec
from appmap.evaluation.datasets import LogSpec, PrepareTask, prepare
from appmap.evaluation.descriptors import DescriptorTask, run_descriptor_task
from appmap.evaluation.mapping import MappingTask, run_mapping_task
from recorders.sim.sets import SET_NAMES, get_set

__all__ = ["Plan", "plan_logs", "plan_tasks", "run_task", "query_spec"]

#: Relative cost per image of describing with each descriptor (for scheduling only).
_COST = {"fourier": 1.0, "gist": 20.0, "pca": 12.0}


@dataclass(frozen=True)
class Plan:
    """The logs an evaluation needs: each spec's preparation task."""

    prepare: tuple[PrepareTask, ...]


def query_spec(set_name: str, query: QuerySpec, seed: int) -> LogSpec:
    """The log of a variant's queries: the map's scene under the query's conditions."""
    return LogSpec(set_name, lighting=query.lighting, noise=query.noise,
                   occluders=query.occluders, trajectory=query.trajectory, heading=query.heading,
                   offset_steps=query.offset_steps, frames=query.frames, seed=seed)


def _descriptor_specs(config: EvaluationConfig) -> list[LogSpec]:
    study = config.descriptors
    if not study.enabled:
        return []
    specs = [LogSpec(s, seed=config.seed) for s in study.sets]
    for variant in study.variants:
        for set_name in variant.sets or study.sets:
            specs.append(LogSpec(set_name, seed=config.seed))
            specs.append(query_spec(set_name, variant.query, config.seed))
    return specs


def _mapping_specs(config: EvaluationConfig) -> list[LogSpec]:
    study = config.mapping
    if not study.enabled:
        return []
    return [LogSpec(s, seed=config.seed + i) for s in study.sets for i in range(study.seeds)]


def plan_logs(config: EvaluationConfig) -> Plan:
    """One preparation task per distinct log, with the working sizes its panoramas are
    needed at."""
    sizes: dict[LogSpec, set[tuple[int, int, str]]] = {}
    d, m = config.descriptors, config.mapping
    for spec in _descriptor_specs(config):
        sizes.setdefault(spec, set()).add((d.rows, d.cols, d.filter))
    for spec in _mapping_specs(config):
        sizes.setdefault(spec, set()).add((m.rows, m.cols, m.filter))
    tasks = []
    for spec, wanted in sizes.items():
        frames = len(get_set(spec.set_name)) if spec.set_name in SET_NAMES else 0
        tasks.append(PrepareTask(key=("log", spec.label), spec=spec, cache=config.cache,
                                 logs=config.logs, sizes=tuple(sorted(wanted)),
                                 cost=float(frames)))
    return Plan(tuple(sorted(tasks, key=lambda t: t.key)))


def _base_step(set_name: str) -> float:
    return get_set(set_name).step_m if set_name in SET_NAMES else math.nan


def _frames(set_name: str) -> int:
    return len(get_set(set_name)) if set_name in SET_NAMES else 100


def _descriptor_tasks(config: EvaluationConfig, paths: dict[LogSpec, Path]) -> list[Any]:
    study = config.descriptors
    if not study.enabled:
        return []
    tasks: list[DescriptorTask] = []

    def add(variant: str, study_name: str, set_name: str, index: int, descriptor: str,
            params, axis, axis_value, query_log: Path, rotations: int,
            grids: tuple[str, ...]) -> None:
        map_log = paths[LogSpec(set_name, seed=config.seed)]
        # rotational PCA is fitted per map: one task per grid keeps the tasks even
        groups = [(g,) for g in grids] if descriptor == "pca" else [tuple(grids)]
        for group in groups:
            cost = _COST.get(descriptor, 1.0) * _frames(set_name) * rotations * len(group)
            if descriptor == "pca" and "A" in group:
                cost *= 2.0
            tasks.append(DescriptorTask(
                key=("desc", variant, set_name, study_name, f"{index:03d}",
                     "".join(group)),
                variant=variant, study=study_name, set_name=set_name, descriptor=descriptor,
                params=params, axis=axis, axis_value=axis_value, map_log=map_log,
                query_log=query_log, base_step_m=_base_step(set_name), grids=group,
                rotations=rotations, rows=study.rows, cols=study.cols, filter=study.filter,
                cache=config.cache, neighbours=study.neighbours,
                bins_deg=study.heading_bins_deg, query_stride=study.query_stride,
                timing_queries=study.timing_queries, cost=cost / study.query_stride))

    covered: set[tuple[str, str, tuple]] = set()
    if study.self_test:
        for sweep in study.sweeps:
            for set_name in study.sets:
                map_log = paths[LogSpec(set_name, seed=config.seed)]
                for i, point in enumerate(sweep.points):
                    add("self", sweep.name, set_name, i, sweep.descriptor, point, sweep.axis,
                        sweep.axis_value(point), map_log, study.rotations, study.grids)
                    covered.add((set_name, sweep.descriptor, point))
        for entry in study.compare:
            for set_name in study.sets:
                if (set_name, entry.descriptor, entry.params) in covered:
                    continue
                map_log = paths[LogSpec(set_name, seed=config.seed)]
                add("self", entry.name, set_name, 0, entry.descriptor, entry.params, None, None,
                    map_log, study.rotations, study.grids)
    compare: dict[str, NamedDescriptor] = {c.name: c for c in study.compare}
    for variant in study.variants:
        names = variant.descriptors or tuple(compare)
        for set_name in variant.sets or study.sets:
            query_log = paths[query_spec(set_name, variant.query, config.seed)]
            for name in names:
                entry = compare[name]
                add(variant.name, entry.name, set_name, 0, entry.descriptor, entry.params,
                    None, None, query_log, variant.rotations, variant.grids or study.grids)
    return tasks


def _mapping_tasks(config: EvaluationConfig, paths: dict[LogSpec, Path]) -> list[Any]:
    study = config.mapping
    if not study.enabled:
        return []
    xis: list[float | None] = list(study.xi) + ([None] if study.project_defaults else [])
    tasks = []
    for set_name in study.sets:
        nx = get_set(set_name).nx if set_name in SET_NAMES else None
        for i in range(study.seeds):
            seed = config.seed + i
            log = paths[LogSpec(set_name, seed=seed)]
            for xi in xis:
                label = "default" if xi is None else f"xi{xi:g}"
                task = MappingTask(
                    key=("map", set_name, f"seed{seed:03d}", label), set_name=set_name,
                    seed=seed, log=log, cache=config.cache, xi=xi,
                    step_m=_base_step(set_name), nx=nx, coefficients=study.coefficients,
                    rows=study.rows, cols=study.cols, filter=study.filter, sizes=study.sizes,
                    s_tot=study.s_tot, place_steps=study.place_steps,
                    local_steps=study.local_steps, damping=study.damping,
                    incremental=study.incremental, batch=study.batch,
                    cost=40.0 * _frames(set_name))
                tasks.append(task)
    return tasks


def plan_tasks(config: EvaluationConfig, paths: dict[LogSpec, Path]) -> list[Any]:
    """The descriptor and mapping tasks, given where each needed log is."""
    return _descriptor_tasks(config, paths) + _mapping_tasks(config, paths)


def run_task(task: Any) -> Any:
    """Run any evaluation task (the one function the workers are given)."""
    if isinstance(task, DescriptorTask):
        return run_descriptor_task(task)
    if isinstance(task, MappingTask):
        return run_mapping_task(task)
    if isinstance(task, PrepareTask):
        return prepare(task)
    raise TypeError(f"not an evaluation task: {task!r}")

