"""``appmap evaluate``: the seeds' experiments on simulated image sets, from a config file.

Two studies, each a set of independent tasks run on a local process pool or a Dask cluster
(:mod:`appmap.evaluation.sweep`):

* the descriptor comparison of the second seed (:mod:`appmap.evaluation.descriptors`):
  Fourier signature, rotational PCA and Gist-Gabor maps on sub-grids A-D, recall and
  precision at the first neighbours, heading errors, time and memory; plus the same under
  other lighting, noise, occlusions, free trajectories and off-grid queries;
* the mapping comparison of the first seed (:mod:`appmap.evaluation.mapping`): batch against
  incremental mass-spring-damper maps, time against images, map shape, false minima.

:func:`evaluate` writes ``results.json``, PNG plots and a Markdown report into the output
folder and returns a :class:`Summary`.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from appmap.errors import AppmapError
from appmap.evaluation.config import EvaluationConfig, load_evaluation_config
from appmap.evaluation.datasets import log_path
from appmap.evaluation.descriptors import DescriptorResult
from appmap.evaluation.mapping import MappingResult
from appmap.evaluation.plan import plan_logs, plan_tasks, run_task
from appmap.evaluation.report import (
    claims,
    deterministic,
    evaluation_series,
    results_document,
    write_json,
    write_plots,
    write_results_md,
)
from appmap.evaluation.sweep import default_workers, run_tasks

__all__ = ["evaluate", "Summary", "load_evaluation_config", "EvaluationConfig"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Summary:
    """What :func:`evaluate` did.

    Attributes
    ----------
    out_dir : Path
    results_json, results_md : Path
    files : tuple of Path
        Every file written (JSON, Markdown, PNGs, the resolved config).
    document : dict
        The JSON document (see :func:`appmap.evaluation.report.results_document`).
    wall_s : float
    lines : tuple of str
        A few lines for the terminal: what ran and the headline figures.
    """

    out_dir: Path
    results_json: Path
    results_md: Path
    files: tuple[Path, ...]
    document: dict = field(repr=False)
    wall_s: float = 0.0
    lines: tuple[str, ...] = ()

    def scores(self) -> dict:
        """The results without measured times: equal between runs of the same config
        (local or Dask, any number of workers)."""
        return deterministic(self.document)

    def series(self) -> dict:
        """The curves as plain arrays (path -> (x, y)), for a viewer bridge."""
        return evaluation_series(self.document)


def _revision() -> str | None:
    """The checkout's commit (with ``+dirty`` when it has local changes), if it is one."""
    import subprocess
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                                capture_output=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, text=True, capture_output=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty.strip() else "")


def _relative(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:  # another drive
        return str(path)


def evaluate(config_path: str | Path, out_dir: str | Path, scheduler: str | None = None,
             workers: int | None = None, rrd: str | Path | None = None,
             progress: Callable[[int, int], None] | None = None) -> Summary:
    """Run the evaluation a config file describes and write its results.

    Parameters
    ----------
    config_path : str or Path
        Evaluation config (TOML, see :mod:`appmap.evaluation.config`).
    out_dir : str or Path
        Output folder: ``results.json``, ``config.json`` and the PNG plots (created if
        missing); the Markdown report goes to ``[report] results_md`` or ``results.md`` here.
    scheduler : str or None
        Address of a running Dask scheduler to run the tasks on; None: a local process pool.
    workers : int or None
        Local processes (default: one per CPU; 1 runs everything in this process).
    rrd : str or Path or None
        Also write the curves to a Rerun recording through ``appmap.viz.rerun_bridge.
        send_evaluation(series, path)``; refused up front when the bridge lacks it.
    progress : callable (done, total) or None
        Called as tasks finish (recording logs first, then the experiments).

    Returns
    -------
    Summary

    Raises
    ------
    ConfigError
        For a bad config file.
    AppmapError
        When a log cannot be recorded or read, or the scheduler cannot be reached.
    """
    started = time.perf_counter()
    config = load_evaluation_config(config_path)
    out = Path(out_dir)
    writer = None
    if rrd is not None:
        import importlib
        bridge = importlib.import_module("appmap.viz.rerun_bridge")  # the one module importing rerun
        writer = getattr(bridge, "send_evaluation", None)
        if writer is None:
            raise AppmapError("--rrd: appmap.viz.rerun_bridge has no send_evaluation(series, path) "
                              "yet; run without --rrd")
    out.mkdir(parents=True, exist_ok=True)
    config_file = out / "config.json"
    config_file.write_text(config.to_json() + "\n")

    plan = plan_logs(config)
    logs = dict(config.logs)
    paths = {t.spec: log_path(t.spec, config.cache, logs) for t in plan.prepare}
    tasks = plan_tasks(config, paths)
    total = len(plan.prepare) + len(tasks)
    log.info("evaluation: %d logs to prepare, %d tasks", len(plan.prepare), len(tasks))

    def stage(offset: int) -> Callable[[int, int], None] | None:
        if progress is None:
            return None
        return lambda done, _total: progress(offset + done, total)

    count = workers if scheduler is None else None
    run_tasks(list(plan.prepare), run_task, scheduler=scheduler, workers=count,
              progress=stage(0))
    results = run_tasks(tasks, run_task, scheduler=scheduler, workers=count,
                        progress=stage(len(plan.prepare)))
    descriptor_results = [r for r in results if isinstance(r, DescriptorResult)]
    mapping_results = [r for r in results if isinstance(r, MappingResult)]

    results_json = out / "results.json"
    results_md = config.results_md or out / "results.md"
    wall = time.perf_counter() - started
    command = f"appmap evaluate {_relative(Path(config_path))} -o {_relative(out)}"
    if scheduler:
        command += f" --scheduler {scheduler}"
    elif workers:
        command += f" --workers {workers}"
    meta = {
        "command": command, "config_arg": _relative(Path(config_path)),
        "out_arg": _relative(out), "results_json": _relative(results_json),
        "results_md": _relative(Path(results_md)), "wall_s": wall,
        "workers": scheduler or (workers or default_workers()), "cpu_count": os.cpu_count(),
        "tasks": total, "python": sys.version.split()[0], "machine": platform.machine(),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "revision": _revision(),
    }
    document = results_document(config.to_dict(), descriptor_results, mapping_results, meta)
    write_json(results_json, document)
    files = [config_file, results_json]
    files += write_plots(document, out, mapping_results)
    files.append(write_results_md(results_json, results_md))
    wall = time.perf_counter() - started
    document["meta"]["wall_s"] = wall
    write_json(results_json, document)
    write_results_md(results_json, results_md)
    if writer is not None:
        writer(evaluation_series(document), str(rrd))
        files.append(Path(rrd))
    lines = [f"{len(descriptor_results)} descriptor and {len(mapping_results)} mapping "
             f"results in {wall:.0f} s; report: {results_md}"]
    lines += [f"{what}: {measured}" for what, _, measured in claims(document)]
    return Summary(out_dir=out, results_json=results_json, results_md=Path(results_md),
                   files=tuple(files), document=document, wall_s=wall, lines=tuple(lines))
