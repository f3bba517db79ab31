"""Frame sources and odometry sources, and how they are found by name.

A driver is a class implementing :class:`FrameSource`, registered under the entry-point group
``appmap.drivers``; an odometry source implements :class:`OdometrySource` and is registered under
``appmap.odometry``. Other packages add drivers by declaring entry points in those groups, e.g.::

    [project.entry-points."appmap.drivers"]
    mycam = "mypackage.mycam:MyCameraDriver"
"""

from __future__ import annotations

import importlib.metadata
from typing import Any, Protocol, runtime_checkable

import numpy as np

from appmap.records import Pose2D
from recorders.errors import RecorderError

__all__ = [
    "FrameSource", "OdometrySource", "DRIVER_GROUP", "ODOMETRY_GROUP", "driver_names",
    "odometry_names", "load_driver", "load_odometry", "open_odometry",
]

DRIVER_GROUP = "appmap.drivers"
ODOMETRY_GROUP = "appmap.odometry"


@runtime_checkable
class FrameSource(Protocol):
    """Where camera frames come from.

    Attributes
    ----------
    live : bool
        True for a device or network stream, where frames arrive in real time and are lost if
        not taken (the capture loop then drops frames rather than block); False for files,
        where the capture loop waits for the writer instead.
    description : str
        What the source is, for logs and the ``appmap.recording`` record.
    """

    live: bool
    description: str

    def open(self) -> None:
        """Start the source; raises :class:`~recorders.errors.RecorderError` if it cannot.
        Calling it on an open source does nothing."""

    def read(self) -> tuple[int, np.ndarray] | None:
        """The next frame as ``(stamp_ns, image)``, or None at the end of a finite source.

        ``stamp_ns`` is int nanoseconds since the Unix epoch; ``image`` is (H, W) grey or
        (H, W, 3) RGB, uint8. Raises :class:`~recorders.errors.CameraLost` when a live source
        disappears.
        """

    def close(self) -> None:
        """Release the source; safe to call twice."""


@runtime_checkable
class OdometrySource(Protocol):
    """Where robot poses come from, looked up at each frame's stamp."""

    description: str

    def start(self, first_stamp_ns: int) -> None:
        """Called once with the stamp of the first frame (lets a source with relative times
        align itself to the recording)."""

    def pose_at(self, stamp_ns: int) -> Pose2D | None:
        """The odometry pose (metres, radians, frame ``odom``) at ``stamp_ns``, or None."""


def _entry_points(group: str) -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


def driver_names() -> list[str]:
    """Names of the installed frame-source drivers."""
    return sorted(_entry_points(DRIVER_GROUP))


def odometry_names() -> list[str]:
    """Names of the installed odometry sources."""
    return sorted(_entry_points(ODOMETRY_GROUP))


def _load(group: str, name: str, what: str) -> type:
    points = _entry_points(group)
    if name not in points:
        available = ", ".join(sorted(points)) or "none (is the appmap package installed?)"
        raise RecorderError(f"unknown {what} {name!r}; available: {available}")
    try:
        return points[name].load()
    except Exception as exc:  # noqa: BLE001 - a plug-in that fails to import
        raise RecorderError(f"{what} {name!r} ({points[name].value}) cannot be loaded: "
                            f"{type(exc).__name__}: {exc}") from None


def load_driver(name: str) -> type:
    """The frame-source class registered as ``name`` in ``appmap.drivers``.

    Raises
    ------
    RecorderError
        When no driver has that name (the message lists the installed ones).
    """
    return _load(DRIVER_GROUP, name, "camera driver")


def load_odometry(name: str) -> type:
    """The odometry-source class registered as ``name`` in ``appmap.odometry``."""
    return _load(ODOMETRY_GROUP, name, "odometry source")


def open_odometry(spec: str, **kwargs: Any) -> OdometrySource:
    """An odometry source from a ``NAME[:ARGUMENT]`` spec, e.g. ``csv:poses.csv`` or ``none``.

    The argument (everything after the first colon) is passed as the first positional argument
    of the class, ``kwargs`` as keywords.
    """
    name, sep, argument = spec.partition(":")
    cls = _load(ODOMETRY_GROUP, name.strip(), "odometry source")
    return cls(argument, **kwargs) if sep else cls(**kwargs)
