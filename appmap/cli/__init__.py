"""The ``appmap`` command line: a click group, one module per command, shared options in
:mod:`appmap.cli.options` (only this package imports click).

Each command is a few lines of glue over library calls. Known errors (the project's own
:class:`~appmap.errors.AppmapError` and OS errors on the files named) become one line on
stderr and exit status 1; click's usage errors exit with status 2.
"""

from __future__ import annotations

import logging

import click

from appmap.cli import cache, evaluate, export_truth, info, process, record, recover, route

__all__ = ["main"]


class _OneLine(logging.Handler):
    """Warnings and errors from the library as single 'appmap: warning: ...' lines."""

    def emit(self, record: logging.LogRecord) -> None:
        level = "warning" if record.levelno < logging.ERROR else "error"
        click.echo(f"appmap: {level}: {record.getMessage()}", err=True)


def _setup_logging(verbose: int) -> None:
    """Warnings always; -v adds what the library found out (guesses it made, counts), -vv
    debugging."""
    level = logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING
    for name in ("appmap", "recorders"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [_OneLine()]
        logger.setLevel(level)
        logger.propagate = False


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More messages (-vv for debugging).")
@click.version_option(package_name="appmap")
def main(verbose: int) -> None:
    """Appearance-based mapping and localization from omnidirectional cameras.

    Record a log (appmap record ...), then replay it through every stage
    (appmap process LOG --rrd OUT.rrd) and inspect the stages in the Rerun viewer.
    """
    _setup_logging(verbose)


def _more_verbose(ctx: click.Context, _param: click.Parameter, value: int) -> None:
    """-v given after the subcommand (``appmap process LOG -v``): adds to the group's."""
    if value:
        root = ctx.find_root()
        _setup_logging(int(root.params.get("verbose") or 0) + value)


def _accept_verbose(command: click.Command) -> None:
    """Give ``command`` (and every subcommand of a group) the group's -v/--verbose."""
    command.params.append(click.Option(["-v", "--verbose"], count=True, expose_value=False,
                                       callback=_more_verbose,
                                       help="More messages (-vv for debugging)."))
    for sub in getattr(command, "commands", {}).values():
        _accept_verbose(sub)


for _module in (info, process, record, evaluate, export_truth, recover, route, cache):
    _accept_verbose(_module.command)
    main.add_command(_module.command)
