"""The record commands through the CLI, on real files made in the test."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from appmap.log.replay import Replay
from tests.conftest import DATA
from tests.synthetic import smooth_panorama
from tests.cli.test_process import appmap


def test_record_camera_from_image_sequence_then_process(tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(6):
        img = np.roll(smooth_panorama(seed=1), 10 * i, axis=1)
        cv2.imwrite(str(frames / f"img_{i:04d}.png"), img)
    out = tmp_path / "cam.mcap"
    res = appmap("record", "camera", str(frames / "img_%04d.png"), "-o", out,
                 "--projection", "panoramic", "--elevation-min", "-45", "--elevation-max", "25")
    assert res.returncode == 0, res.stderr
    replay = Replay(out)
    assert len(list(replay)) == 6 and replay.camera.cols == 256
    res = appmap("process", out, "--map", out)
    assert res.returncode == 0, res.stderr


def test_record_camera_needs_a_camera_model(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), smooth_panorama())
    res = appmap("record", "camera", str(tmp_path / "*.png"), "-o", tmp_path / "x.mcap")
    assert res.returncode == 1 and "--projection" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_record_folder_with_poses(tmp_path: Path) -> None:
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"p{i}.png"), smooth_panorama(seed=i))
    poses = tmp_path / "poses.csv"
    poses.write_text("image,x,y,yaw\n" + "".join(f"p{i}.png,{i * 0.5},0,0\n" for i in range(4)))
    out = tmp_path / "f.mcap"
    res = appmap("record", "folder", tmp_path, "--poses", poses, "-o", out,
                 "--elevation-min", "-45", "--elevation-max", "25")
    assert res.returncode == 0, res.stderr
    frames = list(Replay(out))
    assert len(frames) == 4 and frames[3].truth.x == 1.5


def test_find_mirror_on_a_simulated_catadioptric_frame(tmp_path: Path) -> None:
    frame = next(iter(Replay(DATA / "office_catadioptric.mcap")))
    path = tmp_path / "donut.png"
    cv2.imwrite(str(path), np.ascontiguousarray(frame.image[:, :, ::-1]))
    res = appmap("record", "find-mirror", path)
    assert res.returncode == 0, res.stderr
    values = dict(line.split(" = ") for line in res.stdout.splitlines() if " = " in line)
    cam = Replay(DATA / "office_catadioptric.mcap").camera
    assert abs(float(values["center_x"]) - cam.center_x) < 3
    assert abs(float(values["center_y"]) - cam.center_y) < 3
    assert abs(float(values["radius_outer"]) - cam.radius_outer) < 4
