"""``appmap evaluate CONFIG -o OUT``: the papers' experiments, or the generalization study."""

from __future__ import annotations

from pathlib import Path

import click

from appmap.cli.options import Progress, check_writable, handle_errors
from appmap.errors import AppmapError

__all__ = ["command"]


@click.command("evaluate")
@click.argument("config_path", metavar="CONFIG", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Output folder (JSON, Markdown, PNG plots).")
@click.option("--scheduler", metavar="ADDRESS", help="Run the sweep on this Dask scheduler "
              "(e.g. tcp://10.0.0.5:8786) instead of a local process pool.")
@click.option("--workers", type=click.IntRange(1), help="Local processes (default: one per "
              "CPU).")
@click.option("--rrd", type=click.Path(dir_okay=False), help="Also write the curves to a "
              "Rerun recording.")
@click.option("--progress/--no-progress", default=None, help="Progress bar (default: on a "
              "terminal).")
@handle_errors
def command(config_path: str, output: str, scheduler: str | None, workers: int | None,
            rrd: str | None, progress: bool | None) -> None:
    """Reproduce the papers' experiments (and more) as a CONFIG file describes them."""
    check_writable(rrd, "recording")
    if not Path(config_path).is_file():
        raise AppmapError(f"no such evaluation config: {config_path} (see evaluations/*.toml)")
    from appmap.evaluation.generalization import is_generalization_config, run_generalization
    bar = Progress("evaluate", progress)
    try:
        if is_generalization_config(config_path):
            if scheduler or rrd:
                raise click.UsageError("--scheduler and --rrd are for the papers' studies, not "
                                       "[generalization]")
            summary = run_generalization(config_path, output, workers=workers, progress=bar)
        else:
            from appmap.evaluation import evaluate as run_evaluation
            summary = run_evaluation(config_path, output, scheduler=scheduler,
                                     workers=workers, rrd=rrd, progress=bar)
    finally:
        bar.close()
    for line in summary.lines:
        click.echo(line)
