"""Odometry sources for the camera recorder: a replayed CSV file, or none.

CSV layout (comma separated, one header line, ``#`` comment lines and blank lines ignored)::

    time,x,y,yaw          # time in seconds (a decimal, read exactly), or
    time_ns,x,y,yaw       # time in integer nanoseconds

``x``, ``y`` in metres in the ``odom`` frame, ``yaw`` in radians counter-clockwise about +z.
Extra columns are ignored. Times are since the Unix epoch, like camera stamps
(``times="epoch"``), or count from the first camera frame (``times="relative"``); by default
(``"auto"``) times that start before 2001 are taken as relative, since no camera recording of
this project's stamps comes from before then (``appmap record camera --odometry-times``).
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import numpy as np

from appmap.records import Pose2D, parse_stamp_ns
from recorders.errors import RecorderError

__all__ = ["CsvOdometry", "NoOdometry", "TIMES", "EPOCH_FLOOR_NS"]

#: How CSV times relate to the frames' stamps (``--odometry-times``).
TIMES = ("auto", "epoch", "relative")
#: 2001-09-09: CSV times before it are not Unix times of a recording (``times="auto"``).
EPOCH_FLOOR_NS = 1_000_000_000 * 1_000_000_000

log = logging.getLogger(__name__)


class NoOdometry:
    """No odometry: every lookup gives None, so the log has no ``/odom`` topic."""

    description = "none"

    def start(self, first_stamp_ns: int) -> None:
        pass

    def pose_at(self, stamp_ns: int) -> Pose2D | None:
        return None


def _content_lines(fh) -> list[tuple[int, str]]:
    """(line number, text) of the lines that are neither blank nor ``#`` comments."""
    return [(number, line) for number, line in enumerate(fh, start=1)
            if line.strip() and not line.lstrip().startswith("#")]


class CsvOdometry:
    """Poses replayed from a CSV file, looked up at frame stamps.

    Parameters
    ----------
    path : str or Path
        The CSV file (layout in the module docstring).
    tolerance_s : float
        How far (seconds) the nearest sample may be from a frame stamp outside the samples'
        span, or beside a gap longer than ``max_gap_s``; farther, the frame gets no odometry.
    max_gap_s : float
        A frame between two samples at most this far apart (seconds) gets the pose
        interpolated between them (position linearly, yaw along the shorter arc).
    times : {"auto", "epoch", "relative"}
        The CSV times are Unix times (``epoch``), or count from the first camera frame
        (``relative``); ``auto``: relative when they start before :data:`EPOCH_FLOOR_NS` and
        the frames' stamps do not.
    relative : bool
        Shorthand for ``times="relative"``.
    time_offset_s : float
        Added to every CSV time (e.g. a known clock offset between the logger and the camera).

    Raises
    ------
    RecorderError
        When the file cannot be read, lacks the columns, or a row does not parse (the message
        gives the line number).
    """

    def __init__(self, path: str | Path, *, tolerance_s: float = 0.25, max_gap_s: float = 1.0,
                 times: str = "auto", relative: bool = False,
                 time_offset_s: float = 0.0) -> None:
        self.path = Path(path)
        self.description = f"csv:{self.path}"
        if times not in TIMES:
            raise RecorderError(f"odometry times {times!r}: expected one of {', '.join(TIMES)}")
        self.times = "relative" if relative else times
        self.relative = self.times == "relative"
        try:
            with self.path.open(newline="") as fh:
                lines = _content_lines(fh)
        except OSError as exc:
            raise RecorderError(f"cannot read odometry CSV {self.path}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise RecorderError(f"odometry CSV {self.path} is not text") from None
        if not lines:
            raise RecorderError(f"odometry CSV {self.path} is empty; expected a header "
                                "'time,x,y,yaw' (or time_ns) and rows")
        header_no, header_line = lines[0]
        header = [h.strip().lower() for h in next(csv.reader([header_line]))]
        time_key = "time_ns" if "time_ns" in header else "time"
        missing = [k for k in (time_key, "x", "y", "yaw") if k not in header]
        if missing:
            raise RecorderError(f"{self.path}:{header_no}: header {header} lacks {missing}; "
                                "expected 'time,x,y,yaw' (seconds) or 'time_ns,x,y,yaw'")
        col = {k: header.index(k) for k in (time_key, "x", "y", "yaw")}
        offset_ns = round(time_offset_s * 1e9)
        stamps: list[int] = []
        poses: list[Pose2D] = []
        for number, line in lines[1:]:
            row = next(csv.reader([line]))
            try:
                if len(row) < len(header):
                    raise ValueError(f"{len(row)} fields, {len(header)} expected")
                t_text = row[col[time_key]].strip()
                stamp = (int(t_text) if time_key == "time_ns"
                         else parse_stamp_ns(t_text, 1_000_000_000))
                pose = Pose2D(float(row[col["x"]]), float(row[col["y"]]),
                              float(row[col["yaw"]]))
            except ValueError as exc:
                raise RecorderError(f"{self.path}:{number}: bad odometry row {line.strip()!r} "
                                    f"({exc})") from None
            stamps.append(stamp + offset_ns)
            poses.append(pose)
        if not stamps:
            raise RecorderError(f"odometry CSV {self.path} has a header but no rows")
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        if (np.diff(order) != 1).any():
            log.warning("%s: rows are not in time order; sorting them", self.path.name)
        t = np.asarray(stamps, dtype=np.int64)[order]
        values = np.array([[poses[i].x, poses[i].y, poses[i].yaw_rad] for i in order])
        keep = np.ones(len(t), dtype=bool)
        keep[1:] = np.diff(t) > 0
        if not keep.all():
            log.warning("%s: %d row(s) repeat a time; the first of each is used",
                        self.path.name, int((~keep).sum()))
        self._t = t[keep]
        self._values = values[keep]
        self._values[:, 2] = np.unwrap(self._values[:, 2])
        self._tolerance_ns = round(tolerance_s * 1e9)
        self._max_gap_ns = round(max_gap_s * 1e9)
        self._offset_ns = 0

    def __len__(self) -> int:
        return len(self._t)

    @property
    def span_ns(self) -> tuple[int, int]:
        """First and last sample time (ns, before any ``relative`` alignment)."""
        return int(self._t[0]), int(self._t[-1])

    def start(self, first_stamp_ns: int) -> None:
        """Align relative CSV times to the first frame; warn when the times do not overlap."""
        if (self.times == "auto" and self.span_ns[0] < EPOCH_FLOOR_NS <= first_stamp_ns):
            self.relative = True
            log.info("odometry %s: its times start at %.3f s, before 2001: taken as counted "
                     "from the first frame (--odometry-times epoch to refuse)",
                     self.path.name, self.span_ns[0] / 1e9)
        self._offset_ns = int(first_stamp_ns) if self.relative else 0
        first, last = (s + self._offset_ns for s in self.span_ns)
        if not first - self._tolerance_ns <= first_stamp_ns <= last + self._tolerance_ns:
            hint = ("times since the Unix epoch? --odometry-times epoch" if self.relative else
                    "times counted from the first frame? --odometry-times relative")
            log.warning("odometry %s covers %.3f..%.3f s but the first frame is at %.3f s: "
                        "frames outside get no odometry (%s)",
                        self.path.name, first / 1e9, last / 1e9, first_stamp_ns / 1e9, hint)

    def pose_at(self, stamp_ns: int) -> Pose2D | None:
        """The pose at ``stamp_ns`` (interpolated, or nearest within tolerance), or None."""
        t = int(stamp_ns) - self._offset_ns
        n = len(self._t)
        k = int(np.searchsorted(self._t, t))
        if k < n and self._t[k] == t:
            v = self._values[k]
        elif 0 < k < n and self._t[k] - self._t[k - 1] <= self._max_gap_ns:
            w = (t - self._t[k - 1]) / (self._t[k] - self._t[k - 1])
            v = (1 - w) * self._values[k - 1] + w * self._values[k]
        else:
            i = min((j for j in (k - 1, k) if 0 <= j < n), key=lambda j: abs(int(self._t[j]) - t))
            if abs(int(self._t[i]) - t) > self._tolerance_ns:
                return None
            v = self._values[i]
        return Pose2D(float(v[0]), float(v[1]), math.remainder(float(v[2]), 2 * math.pi))
