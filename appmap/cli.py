"""The ``appmap`` command line (the only module that imports click)."""

import click


@click.group()
def main() -> None:
    """Appearance-based mapping and localization from omnidirectional cameras."""
