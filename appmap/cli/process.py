"""``appmap process LOG``: a log through every stage (glue over :func:`appmap.process.run`)."""

from __future__ import annotations

import dataclasses
import signal
from pathlib import Path
from typing import Any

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


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _refuse_other_settings(map_path: str, saved: dict[str, Any], descriptor: str | None,
                           filter_name: str | None, extra: dict[str, Any]) -> None:
    """Flags that contradict what a saved map was made with: bad usage, naming the flag."""
    made = saved.get("descriptor")
    if descriptor is not None and made is not None and descriptor != made:
        raise click.UsageError(f"{map_path} was made with --descriptor {made}; drop "
                               f"--descriptor {descriptor} (a saved map brings its own "
                               "settings) or rebuild the map")
    if filter_name is not None and saved.get("filter") not in (None, filter_name):
        raise click.UsageError(f"{map_path} was made with --filter {saved['filter']}; drop "
                               f"--filter {filter_name} or rebuild the map")
    made_params = saved.get("descriptor_params", {})
    for key, value in extra.items():
        if key in made_params and made_params[key] != value:
            raise click.UsageError(f"{map_path} was made with --param {key}="
                                   f"{made_params[key]!r}; drop --param {key}={value!r} or "
                                   "rebuild the map")


def _with_params(config: Any, extra: dict[str, Any]) -> Any:
    """``config`` with --param values for its descriptor, checked now (bad usage: exit 2)."""
    if not extra:
        return config
    from appmap.descriptors.registry import make_descriptor
    merged = {**config.params_of(), **extra}
    try:
        make_descriptor(config.descriptor, merged)
    except AppmapError as exc:
        raise click.BadParameter(str(exc), param_hint="'--param'") from None
    return dataclasses.replace(config, descriptor_params={**config.descriptor_params,
                                                          config.descriptor: merged})


@click.command("process")
@click.argument("log_path", metavar="LOG", type=click.Path())
@click.option("--map", "map_path", type=click.Path(),
              help="Localize against this map: a log (built first) or a saved map file.")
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
              "every frame (CSV query_time_ns,rank,map_time_ns,distance,heading_deg; "
              "heading_deg: the frame's heading relative to that node's, counter-clockwise).")
@click.option("--nodes", type=click.Path(dir_okay=False), help="Write the final map's nodes "
              "(CSV).")
@click.option("--sequence", type=click.Choice(["filter", "smooth"]), is_flag=False,
              flag_value="filter", default=None, help="With --map: localize the frames as a "
              "sequence, a Bayes filter over the map's nodes driven by the odometry; "
              "'--sequence smooth' ranks by the offline smoother (the whole log behind every "
              "frame). --matches then ranks nodes by posterior.")
@click.option("--trajectory", type=click.Path(dir_okay=False), help="With --map: write each "
              "frame's pose in the map frame (TUM format, as evo reads it): the filtered pose "
              "with --sequence, else the best node's position and the measured heading.")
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
            nodes: str | None, sequence: str | None, trajectory: str | None,
            save_map: str | None, no_odometry: bool,
            descriptor: str | None, params: tuple[str, ...], filter_name: str | None,
            k: int | None, config_file: str | None, no_cache: bool, progress: bool | None,
            camera_file: str | None, image_topic: str | None, odom_topic: str | None,
            truth_topic: str | None) -> None:
    """Replay LOG through every stage: unwarp, filter, describe, map, localize.

    LOG is an MCAP file or a ROS 2 bag folder (metadata.yaml and its .mcap files, split
    bags read in order)."""
    from appmap.config import filter_given, load_config
    from appmap.log.bag import is_log
    from appmap.mapping.mapfile import is_map_file, load_map, save_map as write_map
    from appmap.process import (MATCHES_HEADER, CsvOut, Topics, chosen_reference, open_log,
                                reference_map, run, write_nodes)

    for path, what in ((rrd, "recording"), (matches, "matches CSV"), (nodes, "nodes CSV"),
                       (save_map, "map file"), (trajectory, "trajectory")):
        check_writable(path, what)
    for flag, value in (("--sequence", sequence), ("--trajectory", trajectory)):
        if value is not None and map_path is None:
            raise click.UsageError(f"{flag} localizes against a map: give --map MAP too")
    if not Path(log_path).exists():
        raise AppmapError(f"no such log file: {log_path}")
    if map_path is not None and not Path(map_path).exists():
        raise AppmapError(f"no such map: {map_path}")
    if map_path is not None and not (is_map_file(map_path) or is_log(map_path)):
        raise AppmapError(f"--map {map_path} is neither an MCAP log nor a saved map "
                          "(appmap process LOG --save-map FILE)")
    extra = parse_params(params)
    saved = load_map(map_path) if map_path is not None and is_map_file(map_path) else None
    config = load_config(config_file, descriptor=descriptor, filter=filter_name, k=k,
                         use_odometry=False if no_odometry else None)
    if saved is not None:  # the map's own settings: a query repeats none of them
        _refuse_other_settings(map_path, saved.params, descriptor, filter_name, extra)
        config = config.with_identity(saved.params)
    config = _with_params(config, extra)
    camera = camera_of(camera_file)
    topics = Topics(image_topic, odom_topic, truth_topic)

    sink = None
    if rrd or spawn or connect or serve:
        from appmap.viz.rerun_bridge import RerunSink
        sink = RerunSink(Path(log_path).stem, rrd=rrd, spawn=spawn, connect=connect,
                         serve=serve, bind=bind, embed_log=log_path if embed_log else None)
        if sink.serve_url:
            click.echo(f"serving the recording: open {sink.serve_url}", err=True)
            # `kill PID` while serving stops the server too, as Ctrl-C does; and Ctrl-C
            # (`kill -INT PID`) stops it even when started where SIGINT is ignored (a
            # shell's background job inherits that, and Python then installs no handler)
            signal.signal(signal.SIGTERM, _interrupt)
            signal.signal(signal.SIGINT, _interrupt)
    reference = saved
    replay = None
    if map_path is not None and saved is None:
        from appmap.cache import MapCache
        cache = None if no_cache else MapCache()
        layout = sink is not None or bool(save_map or nodes or sequence or trajectory)
        # the map log is read with its own camera record; the same topic choices apply.
        # Localization needs only the map's descriptors; the laid-out map (node positions and
        # headings) only when something shows it (a viewer), uses it (--sequence,
        # --trajectory) or writes it (--save-map, --nodes)
        if filter_given(config_file, filter_name):
            reference = reference_map(map_path, config, None, topics, layout=layout,
                                      cache=cache)
        else:  # the filter the query's matches stand out in (appmap.localize.lighting)
            replay = open_log(log_path, config, camera, topics)  # read once, for both
            config, reference, choice = chosen_reference(log_path, map_path, config, camera,
                                                         topics, layout=layout, cache=cache,
                                                         replay=replay)
            if choice.frames:
                scores = ", ".join(f"{name} {v:.3f}" for name, v in choice.scores.items())
                click.echo(f"filter: {choice.filter} (its matches stand out most over the "
                           f"first {choice.frames} frames, mean confidence {scores}; --filter "
                           "NAME to choose)", err=True)
    out = CsvOut(matches, MATCHES_HEADER) if matches else None
    bar = Progress(Path(log_path).name, progress)
    try:
        result = run(log_path, config, camera=camera, topics=topics, reference=reference,
                     sink=sink, matches=out, progress=bar, sequence=sequence, replay=replay)
    except BaseException:
        if out is not None:
            out.abort()
        if sink is not None:
            sink.stop_serving()
        raise
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    if out is not None:
        out.commit()
    if nodes:
        write_nodes(nodes, result.pipeline)
    if trajectory:
        from appmap.trajectory import write_tum
        posed = [(stamp, pose) for stamp, pose in result.poses if pose is not None]
        write_tum(trajectory, posed)
        if len(posed) < len(result.poses):
            click.echo(f"warning: {len(result.poses) - len(posed)} frame(s) left out of "
                       f"{trajectory}: their map node has no heading (a map built without "
                       "odometry has no metric frame)", err=True)
    if save_map:
        write_map(save_map, result.pipeline.map_data())
    for line in result.summary.lines:
        click.echo(line)
    if sink is not None and sink.serve_url:
        click.echo(f"still serving at {sink.serve_url} (Ctrl-C to stop)", err=True)
        sink.wait_while_serving()

