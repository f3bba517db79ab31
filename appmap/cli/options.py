"""What the commands share: the error handler, output checks, the progress bar, option
decorators (topics, camera models) and parameter parsing."""

from __future__ import annotations

import functools
import os
import sys
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

from appmap.errors import AppmapError

__all__ = ["fail", "handle_errors", "check_writable", "Progress", "Names", "topic_options",
           "camera_model_options", "camera_from_flags", "camera_of", "parse_params"]


def fail(message: str) -> None:
    """One line on stderr and exit status 1."""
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
    """A ``progress(done, total)`` callback drawing click's progress bar on stderr; silent
    unless enabled (default: when stderr is a terminal)."""

    def __init__(self, label: str, enabled: bool | None = None) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self._bar is None:
            self._bar = click.progressbar(length=max(total, 1), label=self.label,
                                          file=click.get_text_stream("stderr"), show_pos=True)
        self._bar.update(done - self._bar.pos)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.render_finish()


class Names(click.ParamType):
    """A choice among the names a registry holds, read when an option is parsed or its help
    shown (so that starting the CLI does not import what the registry describes)."""

    name = "name"

    def __init__(self, names: Callable[[], Sequence[str]]) -> None:
        self._names = names

    def get_metavar(self, param: click.Parameter, ctx: click.Context) -> str:
        return "[" + "|".join(self._names()) + "]"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> str:
        names = list(self._names())
        if value in names:
            return value
        self.fail(f"{value!r} is not one of {', '.join(names)}", param, ctx)


def topic_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """--camera FILE and the topic choices of a log to read."""
    func = click.option("--truth-topic", help="Ground-truth PoseStamped topic (found by type "
                        "when omitted).")(func)
    func = click.option("--odom-topic", help="Odometry topic (found by type when omitted).")(func)
    func = click.option("--image-topic", help="Image or CompressedImage topic (found by type "
                        "when omitted).")(func)
    func = click.option("--camera", "camera_file", type=click.Path(dir_okay=False),
                        help="Camera model file (TOML/JSON, CONVENTIONS keys) for logs without "
                        "an appmap.camera record.")(func)
    return func


def camera_of(path: str | None):
    """The camera model of a --camera FILE, or None."""
    if path is None:
        return None
    from appmap.image.camera import load_camera_file
    return load_camera_file(path)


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


def camera_from_flags(camera_file: str | None, projection: str | None, shape: tuple[int, int],
                      elevation_min: float | None, elevation_max: float | None,
                      center: tuple[float, float] | None, radius_inner: float | None,
                      radius_outer: float | None):
    """The camera model the flags of :func:`camera_model_options` give for frames of
    ``shape`` (height, width); None without --camera or --projection."""
    from appmap.image.camera import CameraModel, load_camera_file
    if camera_file:
        return load_camera_file(camera_file)
    if projection is None:
        return None
    if elevation_min is None or elevation_max is None:
        raise click.UsageError("give --elevation-min and --elevation-max (degrees: the "
                               "elevation the frames' last and first rows look at), or "
                               "--camera FILE")
    if not -90.0 <= elevation_min < elevation_max <= 90.0:
        raise click.UsageError(f"need -90 <= --elevation-min < --elevation-max <= 90, got "
                               f"{elevation_min:g} and {elevation_max:g}")
    height, width = shape
    if projection == "panoramic":
        return CameraModel.panoramic(height, width, elevation_min, elevation_max)
    if center is None or radius_inner is None or radius_outer is None:
        raise click.UsageError("a catadioptric camera needs --center X Y, --radius-inner and "
                               "--radius-outer (appmap record find-mirror IMAGE prints them)")
    return CameraModel.catadioptric(width, height, center[0], center[1], radius_inner,
                                    radius_outer, elevation_min, elevation_max)


def parse_params(items: tuple[str, ...]) -> dict[str, Any]:
    """``KEY=VALUE`` items as a mapping, each value read as a TOML value (``16``, ``0.5``,
    ``true``, ``"text"``, ``[1, 2]``); a value that is not TOML is taken as a string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise click.BadParameter(f"{item!r}: expected KEY=VALUE", param_hint="--param")
        text = value.strip()
        try:
            out[key.strip()] = tomllib.loads(f"value = {text}")["value"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = text
    return out
