"""Trajectories as files in the TUM format, the one evo reads (``evo_ape tum TRUTH EST``).

One pose a line, ``stamp_s x y z qx qy qz qw``: the time in seconds (written with all nine
decimals of the nanosecond stamp), the position in metres and the orientation as a unit
quaternion, ``#`` lines are comments. appmap's poses are planar (:class:`~appmap.records.Pose2D`:
x, y and a yaw counter-clockwise about +z), so z is 0 and the quaternion a rotation about +z.
Written by hand because it is a few lines of text; evo (a test dependency) reads what is
written here in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from appmap.atomic import AtomicFile
from appmap.errors import AppmapError
from appmap.records import Pose2D, parse_stamp_ns

__all__ = ["TUM_HEADER", "read_tum", "write_tum"]

TUM_HEADER = "# stamp_s x y z qx qy qz qw"


def _stamp_s(stamp_ns: int) -> str:
    stamp_ns = int(stamp_ns)
    sign = "-" if stamp_ns < 0 else ""
    seconds, nanos = divmod(abs(stamp_ns), 1_000_000_000)
    return f"{sign}{seconds}.{nanos:09d}"


def write_tum(path: str | Path, poses: Iterable[tuple[int, Pose2D]]) -> int:
    """Write (stamp_ns, pose) pairs to ``path`` (atomically); returns the number of lines.

    Poses with a non-finite value are left out (TUM has no missing values)."""
    count = 0
    with AtomicFile(path, "w") as out:
        out.file.write(TUM_HEADER + "\n")
        for stamp_ns, pose in poses:
            if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw_rad)):
                continue
            half = 0.5 * pose.yaw_rad
            out.file.write(f"{_stamp_s(stamp_ns)} {pose.x:.6f} {pose.y:.6f} 0 0 0 "
                           f"{math.sin(half):.9f} {math.cos(half):.9f}\n")
            count += 1
    return count


def read_tum(path: str | Path) -> tuple[np.ndarray, list[Pose2D]]:
    """(stamps_ns (n,) int64, poses) of a TUM file, the yaw taken about +z.

    Raises
    ------
    AppmapError
        A line that is not 8 numbers (the message gives its number).
    """
    stamps: list[int] = []
    poses: list[Pose2D] = []
    with Path(path).open() as fh:
        for number, line in enumerate(fh, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.split()
            try:
                if len(fields) != 8:
                    raise ValueError(f"{len(fields)} fields, 8 expected")
                stamp_ns = parse_stamp_ns(fields[0])
                x, y, _z, qx, qy, qz, qw = (float(v) for v in fields[1:])
            except ValueError as exc:
                raise AppmapError(f"{path}:{number}: not a TUM pose line ({exc})") from None
            stamps.append(stamp_ns)
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            poses.append(Pose2D(x, y, yaw))
    return np.asarray(stamps, dtype=np.int64), poses
