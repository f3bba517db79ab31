"""TUM trajectories: stamps to the nanosecond, planar yaw through the quaternion."""

from __future__ import annotations

import math

from appmap.records import Pose2D
from appmap.trajectory import read_tum, write_tum


def test_line_format_and_exact_stamp(tmp_path) -> None:
    path = tmp_path / "t.tum"
    write_tum(path, [(1_700_000_000_000_000_123, Pose2D(1.5, -2.0, math.pi / 2))])
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    fields = lines[0].split()
    assert fields[0] == "1700000000.000000123"
    assert len(fields) == 8
    assert [float(f) for f in fields[3:6]] == [0.0, 0.0, 0.0]
    assert math.isclose(float(fields[6]), math.sin(math.pi / 4), abs_tol=1e-9)
    assert math.isclose(float(fields[7]), math.cos(math.pi / 4), abs_tol=1e-9)


def test_round_trip(tmp_path) -> None:
    poses = [(1_000_000_007 * i, Pose2D(0.1 * i, -0.2 * i, math.remainder(1.3 * i, 2 * math.pi)))
             for i in range(20)]
    path = tmp_path / "t.tum"
    assert write_tum(path, poses) == 20
    stamps, back = read_tum(path)
    assert stamps.tolist() == [s for s, _ in poses]
    for (_, a), b in zip(poses, back, strict=True):
        assert math.isclose(a.x, b.x, abs_tol=1e-6) and math.isclose(a.y, b.y, abs_tol=1e-6)
        assert abs(math.remainder(a.yaw_rad - b.yaw_rad, 2 * math.pi)) < 1e-8
