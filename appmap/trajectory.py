"""Trajectories in the TUM format that evo reads (``evo_ape tum truth.txt estimate.txt``).

One line per pose, ``timestamp x y z qx qy qz qw``: the time in seconds, the position in
metres, the orientation as a unit quaternion. appmap's poses are planar (z = 0, a rotation
about +z by the yaw). Written by hand: the format is one line of text per pose, and evo, whose
reader it is, is a plotting application too heavy to be a dependency of the library.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from appmap.atomic import AtomicFile
from appmap.records import Pose2D

__all__ = ["tum_line", "write_tum", "read_tum"]


def tum_line(stamp_ns: int, pose: Pose2D) -> str:
    """One TUM line; the stamp exactly, to the nanosecond."""
    seconds, nanos = divmod(int(stamp_ns), 1_000_000_000)
    half = 0.5 * pose.yaw_rad
    return (f"{seconds}.{nanos:09d} {pose.x:.6f} {pose.y:.6f} 0 0 0 "
            f"{math.sin(half):.9f} {math.cos(half):.9f}")


def write_tum(path: str | Path, poses: Iterable[tuple[int, Pose2D]]) -> int:
    """Write ``(stamp_ns, pose)`` pairs to ``path`` atomically; returns the number written."""
    out = AtomicFile(path, "w")
    n = 0
    try:
        for stamp_ns, pose in poses:
            out.file.write(tum_line(stamp_ns, pose) + "\n")
            n += 1
        out.commit()
    except BaseException:
        out.abort()
        raise
    return n


def read_tum(path: str | Path) -> list[tuple[int, Pose2D]]:
    """The planar poses of a TUM file (comment lines ``#`` skipped): the yaw of each
    quaternion about +z."""
    poses = []
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        sec, _, frac = fields[0].partition(".")
        stamp_ns = int(sec) * 1_000_000_000 + int((frac + "000000000")[:9])
        x, y = float(fields[1]), float(fields[2])
        qx, qy, qz, qw = map(float, fields[4:8])
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        poses.append((stamp_ns, Pose2D(x, y, yaw)))
    return poses
