"""``appmap route MAP --from A --to B``: the shortest path of nodes over a saved map."""

from __future__ import annotations

import click

from appmap.cli.options import handle_errors
from appmap.errors import AppmapError

__all__ = ["command"]


@click.command("route")
@click.argument("map_path", metavar="MAP", type=click.Path(dir_okay=False))
@click.option("--from", "start", required=True, type=int, help="Start node (index or log time "
              "in ns).")
@click.option("--to", "goal", required=True, type=int, help="Goal node (index or log time in ns).")
@handle_errors
def command(map_path: str, start: int, goal: int) -> None:
    """Shortest path of nodes between two nodes of a saved map."""
    from appmap.mapping.mapfile import load_map
    from appmap.mapping.route import shortest_route
    data = load_map(map_path)
    stamps = [int(s) for s in data.stamps_ns]

    def node(value: int) -> int:
        if 0 <= value < len(stamps):
            return value
        if value in stamps:
            return stamps.index(value)
        raise AppmapError(f"{value} is neither a node index (0..{len(stamps) - 1}) nor a node's "
                          "log time")

    path = shortest_route(data.xy, data.edges, node(start), node(goal))
    click.echo("node,time_ns,x,y")
    for i in path:
        click.echo(f"{i},{stamps[i]},{data.xy[i, 0]:.4f},{data.xy[i, 1]:.4f}")
