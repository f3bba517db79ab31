"""``appmap recover IN -o OUT``: the readable part of a damaged log as a valid log."""

from __future__ import annotations

import click

from appmap.cli.options import check_writable, handle_errors

__all__ = ["command"]


@click.command("recover")
@click.argument("in_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@handle_errors
def command(in_path: str, output: str) -> None:
    """Rewrite the readable part of a damaged log (crash, truncation) as a valid log."""
    check_writable(output, "log")
    from appmap.log.recover import recover_log
    kept, damage = recover_log(in_path, output)
    click.echo(f"wrote {output}: {kept} messages kept" + (f"; {damage}" if damage else ""))
