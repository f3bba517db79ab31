"""``appmap cache path|clear``: where the map cache is (:mod:`appmap.cache`), and emptying it."""

from __future__ import annotations

import click

from appmap.cli.options import handle_errors

__all__ = ["command"]


@click.group("cache")
def command() -> None:
    """The map cache: maps built from --map logs, kept for the next run with the same log
    and settings ($XDG_CACHE_HOME/appmap/maps, else ~/.cache/appmap/maps)."""


@command.command("path")
@handle_errors
def path() -> None:
    """Print the folder of the map cache."""
    from appmap.cache import MapCache
    click.echo(MapCache().root)


@command.command("clear")
@handle_errors
def clear() -> None:
    """Remove every map kept in the cache."""
    from appmap.cache import MapCache
    cache = MapCache()
    files, freed = cache.clear()
    click.echo(f"removed {files} cached map(s), {freed / 1e6:.1f} MB, from {cache.root}",
               err=True)
