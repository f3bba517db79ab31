"""Errors of the recorders: drivers, odometry sources, importers and the capture loop.

Both subclass :class:`appmap.errors.AppmapError`, so the CLI turns them into one line and exit
status 1.
"""

from __future__ import annotations

from appmap.errors import AppmapError

__all__ = ["RecorderError", "CameraLost"]


class RecorderError(AppmapError):
    """A recorder input that cannot be used: an unknown driver, a bad CSV row, a missing file."""


class CameraLost(RecorderError):
    """A live frame source stopped delivering frames (unplugged device, dropped stream).

    Raised by :meth:`recorders.drivers.FrameSource.read`; the capture loop stops cleanly and
    keeps what was written.
    """
