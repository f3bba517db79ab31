"""``appmap process LOG``: a log through every stage (glue over :func:`appmap.process.run`)."""

from __future__ import annotations

from pathlib import Path

import click

from appmap.cli.options import (
    Names,
    Progress,
    camera_of,
    check_writable,
    handle_errors,
    parse_params,
    topic_options,
)
from appmap.errors import AppmapError

__all__ = ["command"]


def _descriptors() -> list[str]:
    from appmap.descriptors.registry import DESCRIPTORS
    return sorted(DESCRIPTORS)


def _filters() -> tuple[str, ...]:
    from appmap.image.filters import FILTERS
    return FILTERS


@click.command("process")
@click.argument("log_path", metavar="LOG", type=click.Path(dir_okay=False))
@click.option("--map", "map_path", type=click.Path(dir_okay=False),
              help="Localize against this map: an MCAP log (built first) or a saved map file.")
@click.option("--rrd", type=click.Path(dir_okay=False), help="Write a Rerun recording here.")
@click.option("--spawn", is_flag=True, help="Stream to a native Rerun viewer it starts.")
@click.option("--connect", metavar="URL", help="Stream to a running Rerun viewer "
              "(e.g. rerun+http://127.0.0.1:9876/proxy).")
@click.option("--serve", is_flag=True, help="Serve the recording to a browser (web viewer and "
              "gRPC) until Ctrl-C.")
@click.option("--bind", default="127.0.0.1", show_default=True, help="Address --serve and "
              "--spawn listen on (this machine only unless told otherwise).")
@click.option("--embed-log", is_flag=True, help="Embed the log's raw topics in the recording.")
@click.option("--matches", type=click.Path(dir_okay=False), help="Write the best map nodes of "
              "every frame (CSV).")
@click.option("--nodes", type=click.Path(dir_okay=False), help="Write the final map's nodes "
              "(CSV).")
@click.option("--save-map", type=click.Path(dir_okay=False), help="Save the map built from "
              "LOG (or the --map) to a file.")
@click.option("--no-odometry", is_flag=True, help="Build the map from appearance alone.")
@click.option("--descriptor", type=Names(_descriptors),
              help="Global-appearance descriptor (default: fourier).")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE",
              help="A parameter of the chosen descriptor, a TOML value, e.g. coefficients=16 "
                   "(repeatable).")
@click.option("--filter", "filter_name", type=Names(_filters),
              help="Illumination normalisation, the first the default (local contrast, "
                   "docs/generalization.md; paper: the first seed's homomorphic filter).")
@click.option("-k", "--top-k", "k", type=click.IntRange(1), help="Map nodes per frame in "
              "--matches (default 3).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False),
              help="TOML configuration file.")
@click.option("--no-cache", is_flag=True, help="Build the --map log's map again instead of "
              "taking it from the map cache (appmap cache path), and do not keep it there.")
@click.option("--progress/--no-progress", default=None, help="Progress bar (default: on a "
              "terminal).")
@topic_options
@handle_errors
def command(log_path: str, map_path: str | None, rrd: str | None, spawn: bool,
            connect: str | None, serve: bool, bind: str, embed_log: bool, matches: str | None,
            nodes: str | None, save_map: str | None, no_odometry: bool,
            descriptor: str | None, params: tuple[str, ...], filter_name: str | None,
            k: int | None, config_file: str | None, no_cache: bool, progress: bool | None,
            camera_file: str | None, image_topic: str | None, odom_topic: str | None,
            truth_topic: str | None) -> None:
    """Replay LOG through every stage: unwarp, filter, describe, map, localize."""
    from appmap.config import load_config
    from appmap.mapping.mapfile import save_map as write_map
    from appmap.process import MATCHES_HEADER, CsvOut, Topics, reference_map, run, write_nodes

    for path, what in ((rrd, "recording"), (matches, "matches CSV"), (nodes, "nodes CSV"),
                       (save_map, "map file")):
        check_writable(path, what)
    if not Path(log_path).exists():
        raise AppmapError(f"no such log file: {log_path}")
    if map_path is not None and not Path(map_path).exists():
        raise AppmapError(f"no such map: {map_path}")
    config = load_config(config_file, descriptor=descriptor,
                         descriptor_params=parse_params(params), filter=filter_name, k=k,
                         use_odometry=False if no_odometry else None)
    camera = camera_of(camera_file)
    topics = Topics(image_topic, odom_topic, truth_topic)

    sink = None
    if rrd or spawn or connect or serve:
        from appmap.viz.rerun_bridge import RerunSink
        sink = RerunSink(Path(log_path).stem, rrd=rrd, spawn=spawn, connect=connect,
                         serve=serve, bind=bind, embed_log=log_path if embed_log else None)
        if sink.serve_url:
            click.echo(f"serving the recording: open {sink.serve_url}", err=True)
    reference = None
    if map_path is not None:
        from appmap.cache import MapCache
        # the map log is read with its own camera record; the same topic choices apply.
        # Localization needs only the map's descriptors; the laid-out map only when
        # something shows it (a viewer) or writes it (--save-map, --nodes)
        reference = reference_map(map_path, config, None, topics,
                                  layout=sink is not None or bool(save_map or nodes),
                                  cache=None if no_cache else MapCache())
    out = CsvOut(matches, MATCHES_HEADER) if matches else None
    bar = Progress(Path(log_path).name, progress)
    try:
        result = run(log_path, config, camera=camera, topics=topics, reference=reference,
                     sink=sink, matches=out, progress=bar)
    except BaseException:
        if out is not None:
            out.abort()
        raise
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    if out is not None:
        out.commit()
    if nodes:
        write_nodes(nodes, result.pipeline)
    if save_map:
        write_map(save_map, result.pipeline.map_data())
    for line in result.summary.lines:
        click.echo(line, err=True)
    if sink is not None and sink.serve_url:
        click.echo(f"still serving at {sink.serve_url} (Ctrl-C to stop)", err=True)
        sink.wait_while_serving()

