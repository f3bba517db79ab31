"""Run independent evaluation tasks on a local process pool or a Dask cluster.

Tasks are small frozen records with a ``key`` (a tuple of strings); a task function turns one
into a picklable result. Results come back sorted by task key whatever order the workers
finish in, and each task runs with its numerical libraries held to one thread, so a run gives
the same numbers on one core, on a pool or on a cluster (measured times aside).
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, Protocol, TypeVar

from appmap.errors import AppmapError

__all__ = ["Task", "run_tasks", "default_workers", "call_single_threaded"]

log = logging.getLogger(__name__)

R = TypeVar("R")


class Task(Protocol):
    key: tuple[str, ...]


def default_workers() -> int:
    """Local workers when none are asked for: one per CPU."""
    return os.cpu_count() or 1


def call_single_threaded(fn: Callable[[Any], R], task: Any) -> R:
    """``fn(task)`` with BLAS/OpenMP pools limited to one thread (when threadpoolctl is
    installed): parallelism comes from the workers, and results do not depend on how many
    threads a worker's linear algebra happened to use."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        return fn(task)
    with threadpool_limits(limits=1):
        return fn(task)


def _check_keys(tasks: Sequence[Task]) -> None:
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        seen: set = set()
        dup = next(k for k in keys if k in seen or seen.add(k))
        raise AppmapError(f"two evaluation tasks share the key {dup!r}")


def run_tasks(tasks: Sequence[Task], fn: Callable[[Any], R], *, scheduler: str | None = None,
              workers: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[R]:
    """Run ``fn`` on every task; results in the order of the sorted task keys.

    Parameters
    ----------
    tasks : sequence of records with a ``key`` tuple
        Picklable; keys must be unique.
    fn : callable
        A module-level (picklable) function of one task.
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:8786``); the tasks are submitted
        to it through ``distributed.Client``. None: a local process pool.
    workers : int or None
        Local processes (default: one per CPU); 1 runs the tasks in this process. Ignored
        with ``scheduler``.
    progress : callable (done, total) or None
        Called after each finished task.

    Returns
    -------
    list
        One result per task, sorted by task key.
    """
    _check_keys(tasks)
    ordered = sorted(tasks, key=lambda t: t.key)
    # expensive tasks start first so that the last ones to finish are short
    start = sorted(range(len(ordered)), key=lambda i: -float(getattr(ordered[i], "cost", 0.0)))
    total = len(ordered)
    if progress is not None:
        progress(0, total)
    if not ordered:
        return []
    if scheduler is not None:
        results = _run_dask(ordered, start, fn, scheduler, progress)
    else:
        count = default_workers() if workers is None else int(workers)
        if count < 1:
            raise AppmapError(f"workers must be >= 1, got {workers}")
        results = _run_local(ordered, start, fn, min(count, total), progress)
    return results


def _run_local(ordered: list, start: list[int], fn: Callable, workers: int,
               progress: Callable[[int, int], None] | None) -> list:
    total = len(ordered)
    results: list = [None] * total
    if workers == 1:
        for i, task in enumerate(ordered):
            results[i] = call_single_threaded(fn, task)
            if progress is not None:
                progress(i + 1, total)
        return results
    # spawn: workers start clean (no inherited threads or locks from the caller)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(call_single_threaded, fn, ordered[i]): i for i in start}
        done = 0
        try:
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                done += 1
                if progress is not None:
                    progress(done, total)
        except BaseException:
            for future in futures:
                future.cancel()
            raise
    return results


def _run_dask(ordered: list, start: list[int], fn: Callable, scheduler: str,
              progress: Callable[[int, int], None] | None) -> list:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise AppmapError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    total = len(ordered)
    results: list = [None] * total
    run = uuid.uuid4().hex[:8]  # two runs on one scheduler never share keys
    try:
        client = Client(scheduler, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise AppmapError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        with client.as_current():
            index = {}
            futures = []
            for priority, i in enumerate(start):
                future = client.submit(call_single_threaded, fn, ordered[i], pure=False,
                                       key=f"appmap-eval-{run}-{i:06d}", priority=-priority)
                futures.append(future)
                index[future.key] = i
            for done, future in enumerate(dask_completed(futures), start=1):
                results[index[future.key]] = future.result()
                if progress is not None:
                    progress(done, total)
    finally:
        client.close()
    return results
