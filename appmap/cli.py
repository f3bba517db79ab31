"""The ``appmap`` command line (the only module that imports click).

Each subcommand is a few lines of glue over library calls. Known errors (the project's own
:class:`~appmap.errors.AppmapError` and OS errors on the files named) become one line on
stderr and exit status 1; click's usage errors exit with status 2.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from appmap.errors import AppmapError

log = logging.getLogger("appmap")


# --------------------------------------------------------------------------- shared pieces


class _OneLine(logging.Handler):
    """Warnings and errors from the library as single 'appmap: warning: ...' lines."""

    def emit(self, record: logging.LogRecord) -> None:
        level = "warning" if record.levelno < logging.ERROR else "error"
        click.echo(f"appmap: {level}: {record.getMessage()}", err=True)


def _setup_logging(verbose: int) -> None:
    root = logging.getLogger("appmap")
    root.handlers[:] = [_OneLine()]
    root.setLevel(logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)
    root.propagate = False
    for name in ("recorders",):
        other = logging.getLogger(name)
        other.handlers[:] = [_OneLine()]
        other.setLevel(root.level)
        other.propagate = False


def fail(message: str) -> None:
    click.echo(f"appmap: error: {message}", err=True)
    sys.exit(1)


def handle_errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Turn known failures into one line and exit status 1 (no traceback)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except AppmapError as exc:
            fail(str(exc))
        except OSError as exc:
            where = f" {exc.filename}" if exc.filename else ""
            fail(f"{exc.strerror or exc}{':' if where else ''}{where}")
        except KeyboardInterrupt:
            fail("interrupted")

    return wrapper


def check_writable(path: str | None, what: str) -> None:
    """Refuse an output path that cannot be written, before any work starts."""
    if path is None:
        return
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise AppmapError(f"{what} {path} is a folder; give a file name")
    if not parent.is_dir():
        raise AppmapError(f"cannot write {what} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise AppmapError(f"cannot write {what} {path}: permission denied")


class Progress:
    """A one-line progress display on a terminal (frames, frames per second); silent otherwise."""

    def __init__(self, label: str, enabled: bool | None = None, unit: str = "frames") -> None:
        self.label = label
        self.unit = unit
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self.last = 0.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1 and done != total:
            return
        self.last = now
        fps = done / max(now - self.start, 1e-9)
        width = 30
        filled = int(width * done / total) if total else width
        bar = "#" * filled + "-" * (width - filled)
        click.echo(f"\r{self.label} [{bar}] {done}/{total} {self.unit}  {fps:6.0f} "
                   f"{self.unit}/s", err=True, nl=False)

    def close(self) -> None:
        if self.enabled:
            click.echo("", err=True)


def topic_options(func: Callable[..., Any]) -> Callable[..., Any]:
    func = click.option("--truth-topic", help="Ground-truth PoseStamped topic (found by type "
                        "when omitted).")(func)
    func = click.option("--odom-topic", help="Odometry topic (found by type when omitted).")(func)
    func = click.option("--image-topic", help="Image or CompressedImage topic (found by type "
                        "when omitted).")(func)
    func = click.option("--camera", "camera_file", type=click.Path(dir_okay=False),
                        help="Camera model file (TOML/JSON, CONVENTIONS keys) for logs without "
                        "an appmap.camera record.")(func)
    return func


def _camera(camera_file: str | None):
    if camera_file is None:
        return None
    from appmap.image.camera import load_camera_file
    return load_camera_file(camera_file)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More messages (-vv for debugging).")
@click.version_option(package_name="appmap")
def main(verbose: int) -> None:
    """Appearance-based mapping and localization from omnidirectional cameras.

    Record a log (appmap record ...), then replay it through every stage
    (appmap process LOG --rrd OUT.rrd) and inspect the stages in the Rerun viewer.
    """
    _setup_logging(verbose)


# --------------------------------------------------------------------------- info


@main.command()
@click.argument("log_path", metavar="LOG", type=click.Path(dir_okay=False))
@handle_errors
def info(log_path: str) -> None:
    """Topics, types, counts, duration and camera model of a log."""
    from appmap.log.info import describe_log
    click.echo(describe_log(log_path))


# --------------------------------------------------------------------------- process


@main.command()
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
@click.option("--descriptor", type=click.Choice(["fourier", "pca", "gist"]),
              help="Global-appearance descriptor (default: fourier).")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE",
              help="A parameter of the chosen descriptor, e.g. coefficients=16 (repeatable).")
@click.option("--filter", "filter_name",
              help="Illumination normalisation: contrast (default: local contrast, "
                   "docs/generalization.md), robust, night, paper (the first seed's "
                   "homomorphic filter), off.")
@click.option("-k", "--top-k", "k", type=click.IntRange(1), help="Map nodes per frame in "
              "--matches (default 3).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False),
              help="TOML configuration file.")
@click.option("--progress/--no-progress", default=None, help="Progress bar (default: on a "
              "terminal).")
@topic_options
@handle_errors
def process(log_path: str, map_path: str | None, rrd: str | None, spawn: bool,
            connect: str | None, serve: bool, bind: str, embed_log: bool, matches: str | None,
            nodes: str | None, save_map: str | None, no_odometry: bool,
            descriptor: str | None, params: tuple[str, ...], filter_name: str | None,
            k: int | None, config_file: str | None, progress: bool | None,
            camera_file: str | None, image_topic: str | None, odom_topic: str | None,
            truth_topic: str | None) -> None:
    """Replay LOG through every stage: unwarp, filter, describe, map, localize."""
    from appmap.config import load_config
    from appmap.process import CsvOut, MATCHES_HEADER, Topics, reference_map, run, write_nodes
    from appmap.mapfile import save_map as write_map

    for path, what in ((rrd, "recording"), (matches, "matches CSV"), (nodes, "nodes CSV"),
                       (save_map, "map file")):
        check_writable(path, what)
    if not Path(log_path).exists():
        raise AppmapError(f"no such log file: {log_path}")
    if map_path is not None and not Path(map_path).exists():
        raise AppmapError(f"no such map: {map_path}")
    config = load_config(config_file, descriptor=descriptor,
                         descriptor_params=_parse_params(params), filter=filter_name, k=k,
                         use_odometry=False if no_odometry else None)
    camera = _camera(camera_file)
    topics = Topics(image_topic, odom_topic, truth_topic)

    sink = None
    if rrd or spawn or connect or serve:
        from appmap.viz_rerun import RerunSink
        sink = RerunSink(Path(log_path).stem, rrd=rrd, spawn=spawn, connect=connect,
                         serve=serve, bind=bind, embed_log=log_path if embed_log else None)
        if sink.serve_url:
            click.echo(f"serving the recording: open {sink.serve_url}", err=True)
    reference = None
    if map_path is not None:
        # the map log is read with its own camera record; the same topic choices apply
        reference = reference_map(map_path, config, None, topics)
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


def _parse_params(items: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise click.BadParameter(f"{item!r}: expected KEY=VALUE", param_hint="--param")
        out[key.strip()] = _number(value.strip())
    return out


def _number(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if "," in text:
        return tuple(_number(t) for t in text.split(","))
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    return text


# --------------------------------------------------------------------------- record


@main.group()
def record() -> None:
    """Record logs: from the simulator, a camera, or a folder of images."""


@record.command("sim")
@click.option("--set", "set_name", required=True, help="One of the papers' image sets, e.g. "
              "office, lab1, living-room.")
@click.option("--projection", type=click.Choice(["panoramic", "catadioptric"]),
              default="panoramic", show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--lighting", default="day", show_default=True, help="Lighting variant.")
@click.option("--seed", type=int, default=0, show_default=True, help="Scene and noise seed.")
@click.option("--trajectory", type=click.Choice(["grid", "random", "route", "loop"]),
              default="grid", show_default=True,
              help="Serpentine grid drive, a free random walk, a smooth wiggly route across "
              "the room (heading along travel), or such a loop driven 1.5 times (revisits).")
@click.option("--frames", type=click.IntRange(1),
              help="Frames of a random, route or loop trajectory (route/loop default: steps "
              "of a third of the set's grid step).")
@click.option("--odometry-drift", "drift", type=click.Choice(["bias", "walk", "scale", "slip"]),
              default="bias", show_default=True,
              help="Odometry drift model: 1 deg/m yaw bias (with 0.3 deg/step noise), heading "
              "random walk without bias (1 deg/step), 5 %% scale error, or wheel-slip bursts.")
@click.option("--rows", type=click.IntRange(2), help="Panorama rows (default: the set's).")
@click.option("--cols", type=click.IntRange(8), default=256, show_default=True)
@click.option("--size", type=click.IntRange(32), default=400, show_default=True,
              help="Catadioptric image size (pixels).")
@click.option("--compressed", type=click.Choice(["none", "png", "jpeg"]), default="none",
              show_default=True, help="Write CompressedImage frames.")
@click.option("--noise", type=float, default=0.01, show_default=True,
              help="Sensor noise (std, fraction of full scale).")
@click.option("--heading", type=click.Choice(["drive", "random", "fixed"]), default="drive",
              show_default=True, help="Robot heading at each pose: along the drive, random, "
              "or fixed along +x (as the papers' image sets were taken).")
@click.option("--occluders", type=click.IntRange(0), default=0, show_default=True,
              help="People walking through the scene.")
@click.option("--offset", type=float, nargs=2, default=(0.0, 0.0), show_default=True,
              help="Shift every grid pose by DX DY metres (off-grid queries).")
@handle_errors
def record_sim(set_name: str, projection: str, output: str, **options: Any) -> None:
    """Render a simulated image set into a log."""
    check_writable(output, "log")
    from recorders.sim.record import DRIFTS, SimOptions, record_sim as run_sim
    drift = options.pop("drift")
    opts = SimOptions(set_name=set_name, projection=projection, odometry=DRIFTS[drift],
                      **options)
    stats = run_sim(opts, output)
    click.echo(f"wrote {output}: {stats}", err=True)


def camera_model_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """Flags of the CONVENTIONS camera model (or --camera FILE)."""
    opts = [
        click.option("--camera", "camera_file", type=click.Path(dir_okay=False),
                     help="Camera model file (TOML/JSON with the CONVENTIONS keys)."),
        click.option("--projection", type=click.Choice(["panoramic", "catadioptric"]),
                     help="Projection of the frames (with the flags below)."),
        click.option("--elevation-min", type=float, help="Lowest elevation, degrees."),
        click.option("--elevation-max", type=float, help="Highest elevation, degrees."),
        click.option("--center", type=float, nargs=2, help="Catadioptric mirror centre X Y (px)."),
        click.option("--radius-inner", type=float, help="Catadioptric inner radius (px)."),
        click.option("--radius-outer", type=float, help="Catadioptric outer radius (px)."),
    ]
    for opt in reversed(opts):
        func = opt(func)
    return func


def _camera_from_flags(camera_file: str | None, projection: str | None, shape: tuple[int, int],
                       elevation_min: float | None, elevation_max: float | None,
                       center: tuple[float, float] | None, radius_inner: float | None,
                       radius_outer: float | None):
    from appmap.image.camera import CameraModel, load_camera_file
    if camera_file:
        return load_camera_file(camera_file)
    if projection is None:
        return None
    if elevation_min is None or elevation_max is None:
        raise AppmapError("give --elevation-min and --elevation-max (or --camera FILE)")
    height, width = shape
    if projection == "panoramic":
        return CameraModel.panoramic(height, width, elevation_min, elevation_max)
    if center is None or radius_inner is None or radius_outer is None:
        raise AppmapError("a catadioptric camera needs --center X Y, --radius-inner and "
                          "--radius-outer (appmap record find-mirror IMAGE prints them)")
    return CameraModel.catadioptric(width, height, center[0], center[1], radius_inner,
                                    radius_outer, elevation_min, elevation_max)


@record.command("camera")
@click.argument("source")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@camera_model_options
@click.option("--driver", default="opencv", show_default=True,
              help="Camera driver (entry point group appmap.drivers).")
@click.option("--odometry", "odometry_spec", default="none", show_default=True,
              help="Odometry source: none or csv:PATH (time,x,y,yaw).")
@click.option("--frames", type=click.IntRange(1), help="Stop after N frames.")
@click.option("--duration", type=click.FloatRange(0, min_open=True), help="Stop after S s.")
@click.option("--fps", type=float, help="Frame rate of a file source (stamps).")
@click.option("--compressed", type=click.Choice(["jpeg", "png"]), help="Write CompressedImage.")
@click.option("--equirect", is_flag=True, help="The source is a 360-degree camera's "
              "equirectangular stream: convert it to the cylindrical panorama.")
@click.option("--rows", type=click.IntRange(2), default=128, show_default=True,
              help="Panorama rows for --equirect.")
@click.option("--cols", type=click.IntRange(8), default=512, show_default=True,
              help="Panorama columns for --equirect.")
@handle_errors
def record_camera_cmd(source: str, output: str, camera_file: str | None, projection: str | None,
                      elevation_min: float | None, elevation_max: float | None,
                      center: tuple[float, float] | None, radius_inner: float | None,
                      radius_outer: float | None, driver: str, odometry_spec: str,
                      frames: int | None, duration: float | None, fps: float | None,
                      compressed: str | None, equirect: bool, rows: int, cols: int) -> None:
    """Record frames (and odometry) from a camera, a video file, an image sequence
    (e.g. frames/img_%04d.png or 'frames/*.png') or a stream URL."""
    check_writable(output, "log")
    from recorders.capture import format_progress, record_camera
    from recorders.drivers import load_driver, open_odometry
    frame_source = load_driver(driver)(source, fps=fps)
    frame_source.open()
    shape = tuple(frame_source.frame_shape)
    converter = None
    if equirect:
        from recorders.equirect import EquirectConverter
        converter = EquirectConverter(shape[1], shape[0], rows, cols,
                                      -90.0 if elevation_min is None else elevation_min,
                                      90.0 if elevation_max is None else elevation_max)
        camera = converter.camera
    else:
        camera = _camera_from_flags(camera_file, projection, shape, elevation_min,
                                    elevation_max, center, radius_inner, radius_outer)
        if camera is None:
            raise AppmapError("say how the frames map to directions: --camera FILE, or "
                              "--projection with --elevation-min/--elevation-max (and the "
                              "mirror flags for catadioptric frames), or --equirect")
    tty = sys.stderr.isatty()

    def show(stats: Any) -> None:
        if tty:
            click.echo("\r" + format_progress(stats), err=True, nl=False)

    stats = record_camera(frame_source, output, camera, odometry=open_odometry(odometry_spec),
                          frames=frames, duration_s=duration, compressed=compressed,
                          progress=show, equirect=converter)
    if tty:
        click.echo("", err=True)
    click.echo(f"wrote {output}: {stats.frames_written} frames, {stats.dropped_frames} dropped "
               f"({stats.stop_reason.value})", err=True)
    if stats.stop_reason.failed:
        fail(f"{stats.message}; the complete chunks of {output} are readable "
             f"(appmap recover {output} -o FIXED.mcap rewrites them as a finished log)")


def _print_import(stats: Any) -> None:
    click.echo(f"wrote {stats.output}: {stats.frames_written} frames; skipped "
               f"{stats.unreadable} unreadable, {stats.wrong_size} of another size, "
               f"{stats.missing_images} missing images", err=True)


@record.command("folder")
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--poses", type=click.Path(dir_okay=False), help="CSV image,x,y,yaw (metres, "
              "radians) of ground-truth poses.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@camera_model_options
@handle_errors
def record_folder(folder: str, poses: str | None, output: str, camera_file: str | None,
                  projection: str | None, elevation_min: float | None,
                  elevation_max: float | None, center: tuple[float, float] | None,
                  radius_inner: float | None, radius_outer: float | None) -> None:
    """Import a folder of panoramic or catadioptric images (sorted by name)."""
    check_writable(output, "log")
    from recorders.folder import list_images, import_folder, read_image
    images = list_images(Path(folder))
    first = read_image(images[0]) if images else None
    if first is None:
        raise AppmapError(f"{folder} holds no readable images (png, jpg, pgm, ...)")
    camera = _camera_from_flags(camera_file, projection or "panoramic", first.shape[:2],
                                elevation_min, elevation_max, center, radius_inner,
                                radius_outer)
    _print_import(import_folder(folder, poses, output, camera))


@record.command("bielefeld")
@click.argument("db_file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--unit-m", type=float, help="Metres per database unit (default: guessed).")
@click.option("--elevation-min", type=float, help="Lowest elevation, degrees.")
@click.option("--elevation-max", type=float, help="Highest elevation, degrees.")
@handle_errors
def record_bielefeld(db_file: str, output: str, unit_m: float | None,
                     elevation_min: float | None, elevation_max: float | None) -> None:
    """Import a Bielefeld panoramic database (.db file and cv_<x>_<y>*.pgm images)."""
    check_writable(output, "log")
    from recorders.folder import import_bielefeld
    _print_import(import_bielefeld(db_file, output, unit_m=unit_m,
                                   elevation_min_deg=elevation_min,
                                   elevation_max_deg=elevation_max))


@record.command("bob")
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--camera", "camera_file", type=click.Path(dir_okay=False))
@click.option("--elevation-min", type=float, help="Lowest elevation, degrees.")
@click.option("--elevation-max", type=float, help="Highest elevation, degrees.")
@click.option("--heading-clockwise", is_flag=True, help="Headings in the CSV grow clockwise.")
@handle_errors
def record_bob(folder: str, output: str, camera_file: str | None, elevation_min: float | None,
               elevation_max: float | None, heading_clockwise: bool) -> None:
    """Import a BoB robotics image database (database_entries.csv)."""
    check_writable(output, "log")
    from recorders.folder import import_bob
    _print_import(import_bob(folder, output, _camera(camera_file),
                             elevation_min_deg=elevation_min, elevation_max_deg=elevation_max,
                             heading_clockwise=heading_clockwise))


@record.command("find-mirror")
@click.argument("image", type=click.Path(dir_okay=False, exists=True))
@click.option("--elevation-min", type=float, default=-45.0, show_default=True)
@click.option("--elevation-max", type=float, default=25.0, show_default=True)
@handle_errors
def record_find_mirror(image: str, elevation_min: float, elevation_max: float) -> None:
    """Find the mirror centre and radii in a catadioptric frame; print the camera model."""
    from recorders.mirror import find_mirror, format_camera_toml, read_frame
    click.echo(format_camera_toml(find_mirror(read_frame(image)), elevation_min, elevation_max))


# --------------------------------------------------------------------------- evaluate


@main.command()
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
def evaluate(config_path: str, output: str, scheduler: str | None, workers: int | None,
             rrd: str | None, progress: bool | None) -> None:
    """Reproduce the papers' experiments (and more) as a CONFIG file describes them."""
    check_writable(rrd, "recording")
    if not Path(config_path).is_file():
        raise AppmapError(f"no such evaluation config: {config_path} (see evaluations/*.toml)")
    from appmap.evaluation.generalization import is_generalization_config, run_generalization
    bar = Progress("evaluate", progress, unit="tasks")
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
        click.echo(line, err=True)


# --------------------------------------------------------------------------- recover


@main.command()
@click.argument("in_path", metavar="IN", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@handle_errors
def recover(in_path: str, output: str) -> None:
    """Rewrite the readable part of a damaged log (crash, truncation) as a valid log."""
    check_writable(output, "log")
    from appmap.log.recover import recover_log
    kept, damage = recover_log(in_path, output)
    click.echo(f"wrote {output}: {kept} messages kept" + (f"; {damage}" if damage else ""),
               err=True)


# --------------------------------------------------------------------------- route


@main.command()
@click.argument("map_path", metavar="MAP", type=click.Path(dir_okay=False))
@click.option("--from", "start", required=True, type=int, help="Start node (index or log time "
              "in ns).")
@click.option("--to", "goal", required=True, type=int, help="Goal node (index or log time in ns).")
@handle_errors
def route(map_path: str, start: int, goal: int) -> None:
    """Shortest path of nodes between two nodes of a saved map."""
    from appmap.mapfile import load_map
    from appmap.route import shortest_route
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


if __name__ == "__main__":
    main()
