"""`appmap export-truth` writes the ground truth as TUM, and evo reads it: evo_ape gives the
error of a trajectory against it (evo is a test dependency)."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from appmap.log.replay import Replay
from appmap.records import Pose2D
from appmap.trajectory import read_tum, write_tum
from tests.conftest import DATA

OFFICE = DATA / "office.mcap"


def evo_ape(*args: object, home: Path) -> float:
    """The APE RMSE evo_ape prints (evo keeps its settings in $HOME/.evo)."""
    tool = Path(sys.executable).with_name("evo_ape")
    exe = str(tool) if tool.exists() else shutil.which("evo_ape")
    assert exe, "evo_ape not found (pip install '.[test]')"
    out = subprocess.run([exe, "tum", *map(str, args)], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "HOME": str(home), "CI": "1"})
    assert out.returncode == 0, out.stdout + out.stderr
    rmse = [line.split()[1] for line in out.stdout.splitlines() if line.strip().startswith("rmse")]
    assert rmse, out.stdout
    return float(rmse[0])


def test_export_truth_is_read_by_evo_with_the_error_of_an_estimate(tmp_path: Path) -> None:
    truth = tmp_path / "truth.tum"
    out = subprocess.run([sys.executable, "-m", "appmap", "export-truth", OFFICE, "-o", truth],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "CI": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"wrote {truth}: 48 poses of the ground truth"
    stamps, poses = read_tum(truth)
    frames = list(Replay(OFFICE))
    assert list(stamps) == [f.stamp_ns for f in frames]
    assert all(math.isclose(p.x, f.truth.x, abs_tol=1e-6) and math.isclose(p.y, f.truth.y,
               abs_tol=1e-6) and abs(math.remainder(p.yaw_rad - f.truth.yaw_rad, math.tau))
               < 1e-6 for p, f in zip(poses, frames))
    # an estimate 0.1 m off along x: evo finds exactly that, and nothing once aligned
    shifted = tmp_path / "shifted.tum"
    write_tum(shifted, [(s, Pose2D(p.x + 0.1, p.y, p.yaw_rad)) for s, p in zip(stamps, poses)])
    assert evo_ape(truth, shifted, home=tmp_path) == pytest.approx(0.1, abs=1e-6)
    assert evo_ape(truth, shifted, "-a", home=tmp_path) == pytest.approx(0.0, abs=1e-6)
    # the log's own odometry (dead reckoning) against the truth: a real, non-zero error
    odometry = tmp_path / "odom.tum"
    write_tum(odometry, [(f.stamp_ns, f.odom) for f in frames])
    assert 0.0 < evo_ape(truth, odometry, "-a", home=tmp_path) < 1.0


def test_export_truth_of_a_log_without_truth_is_one_line(tmp_path: Path) -> None:
    from appmap.image.camera import METADATA_NAME
    from appmap.log.writer import LogWriter
    bare = tmp_path / "bare.mcap"
    replay = Replay(OFFICE)
    with LogWriter(bare) as writer:
        writer.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for frame in list(replay)[:3]:
            writer.write_image(frame.stamp_ns, frame.image)
    out = subprocess.run([sys.executable, "-m", "appmap", "export-truth", bare, "-o",
                          tmp_path / "t.tum"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "CI": "1"})
    assert out.returncode == 1 and "has no ground truth" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "t.tum").exists()
