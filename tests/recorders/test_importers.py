"""Importers: a plain image folder with poses, the Bielefeld database, a BoB robotics
database; each on a small layout made here, read back with Replay."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from appmap.image.camera import CameraModel, Projection
from appmap.log.scan import LogScanner
from appmap.log.replay import Replay
from recorders.errors import RecorderError
from recorders.importers.bielefeld import import_bielefeld, read_bielefeld_db
from recorders.importers.bob import import_bob
from recorders.importers.common import panoramic_camera_for
from recorders.importers.folder import import_folder
from tests.synthetic import smooth_panorama

ROWS, COLS = 41, 256


def write_grey(path: Path, seed: int, shape: tuple[int, int] = (ROWS, COLS)) -> np.ndarray:
    image = smooth_panorama(*shape, seed=seed)
    assert cv2.imwrite(str(path), image)
    return image


def test_folder_with_poses_csv(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    originals = {f"p{i:02d}.png": write_grey(folder / f"p{i:02d}.png", i) for i in range(5)}
    colour = np.dstack([smooth_panorama(ROWS, COLS, seed=9)] * 3)
    colour[:, :, 2] = 7
    cv2.imwrite(str(folder / "p05.jpg"), cv2.cvtColor(colour, cv2.COLOR_RGB2BGR))  # colour
    (folder / "p06.png").write_bytes(b"not a png")        # unreadable: skipped, counted
    write_grey(folder / "p07.pgm", 7, shape=(20, 64))     # wrong size: skipped, counted
    (folder / "notes.txt").write_text("ignored")
    poses = tmp_path / "poses.csv"
    poses.write_text("image,x,y,yaw\n" + "".join(
        f"p{i:02d}.png,{0.5 * i},{-0.25 * i},{0.1 * i}\n" for i in range(5))
        + "p05.jpg,9,9,3\nmissing.png,1,1,0\n")
    cam = CameraModel.panoramic(ROWS, COLS, -20, 20)
    out = tmp_path / "folder.mcap"
    with caplog.at_level(logging.WARNING, logger="recorders.importers"):
        stats = import_folder(folder, poses, out, cam, period_s=0.5, start_ns=10**18,
                              odometry_from_truth=True)
    assert (stats.frames_written, stats.unreadable, stats.wrong_size) == (6, 1, 1)
    assert stats.missing_images == 1 and stats.without_pose == 0
    assert "unreadable" in caplog.text
    replay = Replay(out)
    frames = list(replay)
    assert len(frames) == 6 and replay.has_truth and replay.odometry is not None
    for i, name in enumerate(sorted(originals)):
        np.testing.assert_array_equal(frames[i].image, originals[name])
        assert frames[i].truth.x == pytest.approx(0.5 * i)
        assert frames[i].truth.y == pytest.approx(-0.25 * i)
        assert frames[i].truth.yaw_rad == pytest.approx(0.1 * i)
        assert frames[i].odom == frames[i].truth
        assert frames[i].stamp_ns == 10**18 + i * 500_000_000
    assert frames[5].image.shape == (ROWS, COLS, 3)       # the JPEG, as RGB
    assert abs(int(frames[5].image[:, :, 2].mean()) - 7) <= 3
    assert frames[5].truth.x == 9.0


def test_folder_csv_times_and_bad_rows(tmp_path: Path) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(3):
        write_grey(folder / f"{i}.png", i)
    cam = CameraModel.panoramic(ROWS, COLS, -20, 20)
    poses = tmp_path / "poses.csv"
    poses.write_text("image,x,y,yaw,time\n0.png,0,0,0,100.0\n1.png,1,0,0,100.25\n"
                     "2.png,2,0,0,100.5\n")
    import_folder(folder, poses, tmp_path / "t.mcap", cam)
    assert [f.stamp_ns for f in Replay(tmp_path / "t.mcap")] == [
        100_000_000_000, 100_250_000_000, 100_500_000_000]
    poses.write_text("image,x,y,yaw\n0.png,0,0,0\n1.png,one,0,0\n")
    with pytest.raises(RecorderError, match=r"poses\.csv:3: x='one' is not a number"):
        import_folder(folder, poses, tmp_path / "bad.mcap", cam)
    poses.write_text("name,x,y\n")
    with pytest.raises(RecorderError, match=r"lacks \['image', 'yaw'\]"):
        import_folder(folder, poses, tmp_path / "bad.mcap", cam)


def test_catadioptric_folder_without_poses(tmp_path: Path) -> None:
    folder = tmp_path / "donuts"
    folder.mkdir()
    for i in range(3):
        image = np.zeros((120, 160), np.uint8)
        cv2.circle(image, (80, 60), 50, 100 + 40 * i, -1)
        cv2.imwrite(str(folder / f"d{i}.png"), image)
    cam = CameraModel.catadioptric(160, 120, 79.5, 59.5, 10, 50, -30, 30)
    stats = import_folder(folder, None, tmp_path / "cat.mcap", cam)
    assert stats.frames_written == 3 and stats.without_pose == 3
    replay = Replay(tmp_path / "cat.mcap")
    assert replay.camera.projection is Projection.CATADIOPTRIC and not replay.has_truth
    assert len(list(replay)) == 3


def make_bielefeld(folder: Path, db_line: str, nx: int = 3, ny: int = 2) -> Path:
    folder.mkdir()
    for y in range(ny):
        for x in range(nx):
            write_grey(folder / f"cv_{x}_{y}_unwarped.pgm", seed=10 * y + x)
    db = folder / "living.db"
    db.write_text("w xmin xmax ymin ymax vertRes horizon\n" + db_line + "\n")
    return db


def test_bielefeld_database(tmp_path: Path) -> None:
    # 10 cm grid, indices 0..2 x 0..1, 1.5 deg per row, horizon at row 20 of 41
    db = make_bielefeld(tmp_path / "bielefeld", "10 0 2 0 1 1.5 20")
    (tmp_path / "bielefeld" / "cv_2_1_broken.pgm").write_bytes(b"P5\n")  # unreadable
    values = read_bielefeld_db(db)
    assert (values.w, values.vert_res, values.horizon) == (10.0, 1.5, 20.0)
    out = tmp_path / "bielefeld.mcap"
    stats = import_bielefeld(db, out)
    assert stats.frames_written == 6 and stats.unreadable == 1
    replay = Replay(out)
    cam = replay.camera
    assert (cam.rows, cam.cols) == (ROWS, COLS)
    assert cam.elevation_max_deg == pytest.approx(30.0)     # 20 rows above the horizon
    assert cam.elevation_min_deg == pytest.approx(-30.0)    # 20 rows below
    frames = list(replay)
    positions = [(round(f.truth.x, 6), round(f.truth.y, 6)) for f in frames]
    assert positions == [(0.0, 0.0), (0.1, 0.0), (0.2, 0.0), (0.0, 0.1), (0.1, 0.1), (0.2, 0.1)]
    assert all(f.truth.yaw_rad == 0.0 for f in frames)
    # metres instead of the default centimetre assumption, and explicit elevations
    stats = import_bielefeld(db, tmp_path / "m.mcap", unit_m=1.0, elevation_min_deg=-10,
                             elevation_max_deg=50)
    frames = list(Replay(tmp_path / "m.mcap"))
    assert frames[1].truth.x == pytest.approx(10.0)
    assert stats.camera.elevation_max_deg == 50


def test_bielefeld_needs_an_elevation_range(tmp_path: Path) -> None:
    db = make_bielefeld(tmp_path / "b", "30 0 2 0 1 5 1")  # 5 deg/row: -195 deg at the bottom
    with pytest.raises(RecorderError, match="give --elevation-min and --elevation-max"):
        import_bielefeld(db, tmp_path / "x.mcap")
    (tmp_path / "b" / "bad.db").write_text("hello\n")
    with pytest.raises(RecorderError, match="7 numbers"):
        read_bielefeld_db(tmp_path / "b" / "bad.db")


def test_bob_robotics_database(tmp_path: Path) -> None:
    folder = tmp_path / "route1"
    folder.mkdir()
    for i in range(4):
        write_grey(folder / f"image_{i:05d}.png", i, shape=(58, 720))
    # the header as BoB writes it, with spaces after the commas
    rows = ["Timestamp [ms], X [mm], Y [mm], Z [mm], Heading [degrees], Pitch [degrees], "
            "Roll [degrees], Filename"]
    for i in range(4):
        rows.append(f"{100 * i}, {1000 * i}, {-500 * i}, 12.5, {45 * i}, 0, 0, image_{i:05d}.png")
    rows.append("400, , , , , 0, 0, image_00003.png")   # no position known: no ground truth
    rows.append("500, 1, 2, 3, 4, 0, 0, image_00009.png")  # missing file
    (folder / "database_entries.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "bob.mcap"
    stats = import_bob(folder, out, elevation_min_deg=-15, elevation_max_deg=15,
                       start_ns=10**18)
    assert stats.frames_written == 5 and stats.missing_images == 1 and stats.without_pose == 1
    assert stats.camera.image_shape == (58, 720)
    frames = list(Replay(out))
    assert [f.stamp_ns - 10**18 for f in frames] == [i * 100_000_000 for i in range(5)]
    for i in range(4):
        assert frames[i].truth.x == pytest.approx(1.0 * i)
        assert frames[i].truth.y == pytest.approx(-0.5 * i)
        assert frames[i].truth.yaw_rad == pytest.approx(math.remainder(math.radians(45 * i),
                                                                       2 * math.pi))
    # the last frame (no pose in its row) is paired with the nearest truth, 100 ms away
    assert frames[4].stamp_ns - frames[3].stamp_ns == 100_000_000
    clockwise = import_bob(folder, tmp_path / "cw.mcap", heading_clockwise=True,
                           camera=stats.camera)
    assert clockwise.frames_written == 5
    assert list(Replay(tmp_path / "cw.mcap"))[1].truth.yaw_rad == pytest.approx(-math.pi / 4)
    scanner = LogScanner(out)
    list(scanner.messages())
    assert scanner.metadata["appmap.recording"]["frames"] == "5"


def test_bob_needs_its_columns(tmp_path: Path) -> None:
    folder = tmp_path / "db"
    folder.mkdir()
    write_grey(folder / "a.png", 0)
    (folder / "database_entries.csv").write_text("X [mm],Y [mm],Filename\n0,0,a.png\n")
    with pytest.raises(RecorderError, match=r"lacks \['Heading \[degrees\]'\]"):
        import_bob(folder, tmp_path / "x.mcap", camera=panoramic_camera_for(folder / "a.png",
                                                                            -10, 10))
    with pytest.raises(RecorderError, match="not a BoB robotics database"):
        import_bob(tmp_path, tmp_path / "x.mcap")


def test_table_times_are_exact_integer_nanoseconds(tmp_path: Path) -> None:
    """Times in a poses CSV (seconds) and a BoB database (milliseconds) with more digits than
    a float holds are read exactly: frame and pose share the stamp to the nanosecond."""
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(3):
        write_grey(folder / f"p{i}.png", i)
    poses = tmp_path / "poses.csv"
    times = ["1700000000.123456789", "1700000000.323456791", "1.7000000005234567e9"]
    poses.write_text("image,x,y,yaw,time\n" + "".join(
        f"p{i}.png,{i},0,0,{t}\n" for i, t in enumerate(times)))
    cam = CameraModel.panoramic(ROWS, COLS, -20, 20)
    import_folder(folder, poses, tmp_path / "f.mcap", cam)
    frames = list(Replay(tmp_path / "f.mcap", tolerance_ns=0))
    assert [f.stamp_ns for f in frames] == [1700000000123456789, 1700000000323456791,
                                            1700000000523456700]
    assert [f.truth.x for f in frames] == [0.0, 1.0, 2.0]   # paired at exactly that stamp
    assert float(times[0]) * 1e9 != 1700000000123456789     # what a float would have given
    bob = tmp_path / "bob"
    bob.mkdir()
    write_grey(bob / "a.png", 0, shape=(58, 720))
    (bob / "database_entries.csv").write_text(
        "Timestamp [ms],X [mm],Y [mm],Heading [degrees],Filename\n"
        "1234.567891,0,0,0,a.png\n")
    import_bob(bob, tmp_path / "b.mcap", elevation_min_deg=-15, elevation_max_deg=15,
               start_ns=10**18)
    (frame,) = list(Replay(tmp_path / "b.mcap", tolerance_ns=0))
    assert frame.stamp_ns == 10**18 + 1_234_567_891 and frame.truth is not None
    with pytest.raises(RecorderError, match="not a finite time"):
        poses.write_text("image,x,y,yaw,time\np0.png,0,0,0,nan\n")
        import_folder(folder, poses, tmp_path / "g.mcap", cam)
