"""``appmap info LOG``: topics, types, counts, duration and camera model of a log."""

from __future__ import annotations

import click

from appmap.cli.options import handle_errors

__all__ = ["command"]


@click.command("info")
@click.argument("log_path", metavar="LOG", type=click.Path())
@handle_errors
def command(log_path: str) -> None:
    """Topics, types, counts, duration and camera model of a log (an MCAP file or a ROS 2
    bag folder)."""
    from appmap.log.info import describe_log
    click.echo(describe_log(log_path))
