"""``appmap record ...``: logs from the simulator, a camera, or image sets on disk (glue over
:mod:`recorders`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from appmap.cli.options import (
    Names,
    Progress,
    camera_from_flags,
    camera_model_options,
    camera_of,
    check_writable,
    fail,
    handle_errors,
)
from appmap.errors import AppmapError

__all__ = ["command"]


def _sets() -> tuple[str, ...]:
    from recorders.sim.sets import SET_NAMES
    return SET_NAMES


def _lightings() -> tuple[str, ...]:
    from recorders.sim.scene import LIGHTINGS
    return LIGHTINGS


def _trajectories() -> tuple[str, ...]:
    from recorders.sim.record import TRAJECTORIES
    return TRAJECTORIES


def _drifts() -> list[str]:
    from recorders.sim.record import DRIFTS
    return list(DRIFTS)


@click.group("record")
def command() -> None:
    """Record logs: from the simulator, a camera, or a folder of images."""


@command.command("sim")
@click.option("--set", "set_name", required=True, type=Names(_sets),
              help="One of the papers' image sets (office: 6 x 8 positions 0.5 m apart; "
              "hall, corridor1/2, living-room, kitchen, combined: 0.1 m grids; lab1 0.3 m, "
              "lab2 0.5 m).")
@click.option("--projection", type=click.Choice(["panoramic", "catadioptric"]),
              default="panoramic", show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--lighting", type=Names(_lightings), default="day", show_default=True,
              help="day: daylight and every other ceiling lamp; night: all lamps at 70 %%, "
              "warm, the window dark; lamps-off: daylight only; dim: overcast daylight.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed: sensor "
              "and odometry noise, random headings and walks, people (the room stays).")
@click.option("--scene-seed", type=int, default=0, show_default=True, help="Room seed: "
              "furniture, posters, textures (another seed is another room).")
@click.option("--trajectory", type=Names(_trajectories),
              default="grid", show_default=True,
              help="Serpentine grid drive, a free random walk, a smooth wiggly route across "
              "the room (heading along travel), or such a loop driven 1.5 times (revisits).")
@click.option("--frames", type=click.IntRange(1),
              help="Frames of a random, route or loop trajectory (route/loop default: steps "
              "of a third of the set's grid step).")
@click.option("--pace", type=click.Choice(["steady", "varying"]), default="steady",
              show_default=True, help="A route's or loop's speed: steps of one length, or a "
              "speed swinging between 0.4 and 1.6 times its mean (frames at a steady rate).")
@click.option("--odometry-drift", "drift", type=Names(_drifts),
              default="bias", show_default=True,
              help="Odometry drift model: 1 deg/m yaw bias (with 0.3 deg/step noise), heading "
              "random walk without bias (1 deg/step), 5 %% scale error, or wheel-slip bursts.")
@click.option("--rows", type=click.IntRange(2), help="Panorama rows (default: the set's).")
@click.option("--cols", type=click.IntRange(8), default=256, show_default=True,
              help="Panorama columns (360 degrees of azimuth).")
@click.option("--size", type=click.IntRange(32), default=400, show_default=True,
              help="Catadioptric image size (pixels).")
@click.option("--compressed", type=click.Choice(["none", "png", "jpeg"]), default="none",
              show_default=True, help="Write CompressedImage frames.")
@click.option("--progress/--no-progress", default=None, help="Progress bar (default: on a "
              "terminal).")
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
def record_sim(set_name: str, projection: str, output: str, progress: bool | None,
               **options: Any) -> None:
    """Render a simulated image set into a log (with noisy odometry and ground truth)."""
    check_writable(output, "log")
    from recorders.sim.record import DRIFTS, SimOptions, record_sim as run_sim
    drift = options.pop("drift")
    opts = SimOptions(set_name=set_name, projection=projection, odometry=DRIFTS[drift],
                      **options)
    bar = Progress(Path(output).name, progress)
    try:
        stats = run_sim(opts, output, progress=bar)
    finally:
        bar.close()
    click.echo(f"wrote {output}: {stats}")


@command.command("camera")
@click.argument("source")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@camera_model_options
@click.option("--driver", default="opencv", show_default=True,
              help="Camera driver (entry point group appmap.drivers).")
@click.option("--odometry", "odometry_spec", default="none", show_default=True,
              help="Odometry source: none or csv:PATH, a CSV with a header time,x,y,yaw "
              "(time in seconds, or time_ns in integer nanoseconds; x, y in metres; yaw in "
              "radians, counter-clockwise).")
@click.option("--odometry-times", type=click.Choice(["auto", "epoch", "relative"]),
              default="auto", show_default=True, help="The CSV's times: since the Unix epoch "
              "(as the frames' stamps), or counted from the first frame; auto: relative when "
              "they start before 2001, since no recording does.")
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
                      odometry_times: str,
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
        camera = camera_from_flags(camera_file, projection, shape, elevation_min,
                                    elevation_max, center, radius_inner, radius_outer)
        if camera is None:
            raise AppmapError("say how the frames map to directions: --camera FILE, or "
                              "--projection with --elevation-min/--elevation-max (and the "
                              "mirror flags for catadioptric frames), or --equirect")
    tty = sys.stderr.isatty()

    def show(stats: Any) -> None:
        if tty:
            click.echo("\r" + format_progress(stats), err=True, nl=False)

    odometry = (open_odometry(odometry_spec, times=odometry_times)
                if odometry_spec.strip().startswith("csv:") else open_odometry(odometry_spec))
    stats = record_camera(frame_source, output, camera, odometry=odometry,
                          frames=frames, duration_s=duration, compressed=compressed,
                          progress=show, equirect=converter)
    if tty:
        click.echo("", err=True)
    with_odometry = (f", {stats.odometry_written} odometry poses"
                     if odometry_spec.strip() != "none" else "")
    click.echo(f"wrote {output}: {stats.frames_written} frames{with_odometry}, "
               f"{stats.dropped_frames} dropped ({stats.stop_reason.value})")
    if stats.stop_reason.failed:
        fail(f"{stats.message}; the complete chunks of {output} are readable "
             f"(appmap recover {output} -o FIXED.mcap rewrites them as a finished log)")
    if odometry_spec.strip() != "none" and stats.frames_written and not stats.odometry_written:
        fail(f"{output} has no odometry: no frame's stamp falls within the times of "
             f"{odometry_spec} (the warning above says where each is; --odometry-times)")


def _print_import(stats: Any) -> None:
    click.echo(f"wrote {stats.output}: {stats.frames_written} frames; skipped "
               f"{stats.unreadable} unreadable, {stats.wrong_size} of another size, "
               f"{stats.missing_images} missing images")


@command.command("folder")
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--poses", type=click.Path(dir_okay=False), help="CSV with a header "
              "image,x,y,yaw: an image file name, the ground-truth pose in metres and radians "
              "(counter-clockwise).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@camera_model_options
@handle_errors
def record_folder(folder: str, poses: str | None, output: str, camera_file: str | None,
                  projection: str | None, elevation_min: float | None,
                  elevation_max: float | None, center: tuple[float, float] | None,
                  radius_inner: float | None, radius_outer: float | None) -> None:
    """Import a folder of panoramic or catadioptric images (sorted by name)."""
    check_writable(output, "log")
    from recorders.importers.common import list_images, read_image
    from recorders.importers.folder import import_folder
    images = list_images(Path(folder))
    first = read_image(images[0]) if images else None
    if first is None:
        raise AppmapError(f"{folder} holds no readable images (png, jpg, pgm, ...)")
    camera = camera_from_flags(camera_file, projection or "panoramic", first.shape[:2],
                                elevation_min, elevation_max, center, radius_inner,
                                radius_outer)
    _print_import(import_folder(folder, poses, output, camera))


@command.command("bielefeld")
@click.argument("db_file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--unit-m", type=click.FloatRange(0, min_open=True), help="Metres per unit "
              "of the .db's grid spacing w (default: 0.01, centimetres, when w >= 1, else 1).")
@click.option("--elevation-min", type=float, help="Lowest elevation, degrees (default: from "
              "the .db's vertRes and horizon).")
@click.option("--elevation-max", type=float, help="Highest elevation, degrees (default: from "
              "the .db's vertRes and horizon).")
@handle_errors
def record_bielefeld(db_file: str, output: str, unit_m: float | None,
                     elevation_min: float | None, elevation_max: float | None) -> None:
    """Import a Bielefeld panoramic database: DB_FILE's first line of 7 numbers,
    w xmin xmax ymin ymax vertRes horizon (grid spacing w in db units, the grid index ranges,
    degrees of elevation per image row, the image row at elevation 0 counted from the top),
    and the cv_<x>_<y>*.pgm panoramas beside it, at (x w, y w)."""
    check_writable(output, "log")
    from recorders.importers.bielefeld import import_bielefeld
    _print_import(import_bielefeld(db_file, output, unit_m=unit_m,
                                   elevation_min_deg=elevation_min,
                                   elevation_max_deg=elevation_max))


@command.command("bob")
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
@click.option("--camera", "camera_file", type=click.Path(dir_okay=False),
              help="Camera model file (TOML/JSON, docs/conventions.md) of the images; or "
              "give --elevation-min/--elevation-max for unwrapped panoramas.")
@click.option("--elevation-min", type=float, help="Lowest elevation, degrees (the last row).")
@click.option("--elevation-max", type=float, help="Highest elevation, degrees (the first row).")
@click.option("--heading-clockwise", is_flag=True, help="Headings in the CSV grow clockwise.")
@handle_errors
def record_bob(folder: str, output: str, camera_file: str | None, elevation_min: float | None,
               elevation_max: float | None, heading_clockwise: bool) -> None:
    """Import a BoB robotics image database: FOLDER's database_entries.csv (X [mm], Y [mm],
    Heading [degrees], Filename, optionally Timestamp [ms]; millimetres become metres) and
    its images."""
    if camera_file is None and (elevation_min is None or elevation_max is None):
        raise click.UsageError("give --camera FILE, or --elevation-min and --elevation-max "
                               "(degrees) for panoramas sized from the images")
    check_writable(output, "log")
    from recorders.importers.bob import import_bob
    _print_import(import_bob(folder, output, camera_of(camera_file),
                             elevation_min_deg=elevation_min, elevation_max_deg=elevation_max,
                             heading_clockwise=heading_clockwise))


@command.command("find-mirror")
@click.argument("image", type=click.Path(dir_okay=False, exists=True))
@click.option("--elevation-min", type=float, default=-45.0, show_default=True)
@click.option("--elevation-max", type=float, default=25.0, show_default=True)
@handle_errors
def record_find_mirror(image: str, elevation_min: float, elevation_max: float) -> None:
    """Find the mirror centre and radii in a catadioptric frame; print the camera model."""
    from recorders.mirror import find_mirror, format_camera_toml, read_frame
    click.echo(format_camera_toml(find_mirror(read_frame(image)), elevation_min, elevation_max))
