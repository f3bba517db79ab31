"""The command line end to end on the shipped sample logs: the foundation's contract."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from appmap.mapping.mapfile import load_map
from appmap.log.writer import LogWriter
from appmap.records import Pose2D
from appmap.log.replay import Replay
from appmap.viz.viewer import rerun_binary
from tests.conftest import DATA, angle_errors_deg, heading_arrows, map_rotation

OFFICE = DATA / "office.mcap"
OFFICE_CATA = DATA / "office_catadioptric.mcap"
ENV = {**os.environ, "CI": "1"}


def appmap(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "appmap", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


def read_matches(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows, "no matches written"
    return rows


def test_sample_log_passes_rerun_mcap_check() -> None:
    out = subprocess.run([rerun_binary(), "mcap", "check", str(OFFICE)], capture_output=True,
                         text=True, timeout=120, env=ENV)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("log", [OFFICE, OFFICE_CATA])
def test_sample_logs_read_whole_with_rosbags(log: Path) -> None:
    with AnyReader([log]) as reader:
        counts: dict[str, int] = {}
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.msgtype] = counts.get(conn.msgtype, 0) + 1
    image_type = ("sensor_msgs/msg/Image" if log == OFFICE
                  else "sensor_msgs/msg/CompressedImage")
    assert counts == {image_type: 48, "nav_msgs/msg/Odometry": 48,
                      "tf2_msgs/msg/TFMessage": 48, "geometry_msgs/msg/PoseStamped": 48}


def test_process_writes_verified_rrd_and_csvs(tmp_path: Path) -> None:
    rrd, matches, nodes = tmp_path / "o.rrd", tmp_path / "m.csv", tmp_path / "n.csv"
    out = appmap("process", OFFICE, "--rrd", rrd, "--matches", matches, "--nodes", nodes)
    assert out.returncode == 0, out.stderr
    assert "frames: 48 used, 0 skipped" in out.stdout
    assert "map: 48 nodes" in out.stdout
    verify = subprocess.run([rerun_binary(), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, timeout=120, env=ENV)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    rows = read_matches(matches)
    assert list(rows[0]) == ["query_time_ns", "rank", "map_time_ns", "distance", "heading_deg"]
    with nodes.open() as fh:
        node_rows = list(csv.DictReader(fh))
    assert len(node_rows) == 48 and list(node_rows[0]) == ["time_ns", "x", "y"]
    assert all(math.isfinite(float(r["x"])) for r in node_rows)


def test_self_localization_finds_every_frame_with_its_heading(tmp_path: Path) -> None:
    matches = tmp_path / "m.csv"
    out = appmap("process", OFFICE, "--map", OFFICE, "--matches", matches)
    assert out.returncode == 0, out.stderr
    rank1 = [r for r in read_matches(matches) if r["rank"] == "1"]
    assert len(rank1) == 48
    for row in rank1:
        assert row["map_time_ns"] == row["query_time_ns"]
        assert abs(float(row["heading_deg"])) < 1.0
    assert len({r["query_time_ns"] for r in read_matches(matches)}) == 48


def test_catadioptric_frames_localize_against_panoramic_map(tmp_path: Path) -> None:
    """Same poses, other camera: right node for most frames and the heading of the drive,
    which shows the unwarp and the azimuth convention are right."""
    matches = tmp_path / "m.csv"
    out = appmap("process", OFFICE_CATA, "--map", OFFICE, "--matches", matches)
    assert out.returncode == 0, out.stderr
    rank1 = [r for r in read_matches(matches) if r["rank"] == "1"]
    right = [r for r in rank1 if r["map_time_ns"] == r["query_time_ns"]]
    assert len(right) >= 0.8 * 48
    assert sum(abs(float(r["heading_deg"])) < 2.0 for r in right) >= 0.9 * len(right)


@pytest.fixture(scope="module")
def office_map(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("map") / "office.npz"
    out = appmap("process", OFFICE, "--save-map", path)
    assert out.returncode == 0, out.stderr
    return path


@pytest.fixture(scope="module")
def turned_query(tmp_path_factory) -> Path:
    """The office drive again, the robot facing a random way at every pose."""
    path = tmp_path_factory.mktemp("query") / "office_turned.mcap"
    out = appmap("record", "sim", "--set", "office", "--heading", "random", "-o", path)
    assert out.returncode == 0, out.stderr
    return path


@pytest.mark.parametrize("query", ["catadioptric", "turned"])
def test_localizing_heading_arrows_follow_the_true_yaw(tmp_path: Path, office_map: Path,
                                                       turned_query: Path, query: str) -> None:
    """Against a saved map (built with odometry), map/heading is the frame's heading in the
    map frame: the best node's heading plus the heading relative to it. After the rotation
    of the map onto the ground truth it is the query's true yaw up to the node's own heading
    error in the map, within a few degrees, also when the robot faces another way than when
    the map was made ("turned": the relative heading is then large, which checks its
    sign)."""
    log = OFFICE_CATA if query == "catadioptric" else turned_query
    rrd, matches = tmp_path / "q.rrd", tmp_path / "m.csv"
    out = appmap("process", log, "--map", office_map, "--rrd", rrd, "--matches", matches)
    assert out.returncode == 0, out.stderr
    ref = load_map(office_map)
    arrows = heading_arrows(rrd)
    assert len(arrows) == 48 and all(a is not None for a in arrows.values())
    truth = {f.index: f.truth.yaw_rad for f in Replay(log)}
    turn = map_rotation(ref.xy, ref.truth[:, :2])
    error = angle_errors_deg(arrows, truth, turn)
    # the best node of each frame, and that node's heading error in the map
    stamps = sorted({int(r["query_time_ns"]) for r in read_matches(matches)})
    node_of = {int(r["query_time_ns"]): int(np.flatnonzero(ref.stamps_ns
                                                            == int(r["map_time_ns"]))[0])
               for r in read_matches(matches) if r["rank"] == "1"}
    nodes = np.array([node_of[stamps[f]] for f in sorted(arrows)])
    node_error = np.degrees(np.angle(np.exp(1j * (ref.headings[nodes] + turn
                                                  - ref.truth[nodes, 2]))))
    relative = np.degrees(np.angle(np.exp(1j * np.radians(error - node_error))))
    # measured: within +-0.2 deg both ways (the queries stand where the map's nodes do). The
    # nodes' own heading errors are office's dead reckoning: no closure on its 0.5 m grid can
    # be verified (docs/mapping.md), and the odometry's heading drifts by its bias, up to
    # 14 deg at the end of the drive; the former map fitted that bias (the simulator's own
    # drift model) and took it out, which kept the arrows within 6.5 deg of the true yaw
    assert np.abs(relative).max() < 6.5 and np.median(np.abs(relative)) < 3.0
    assert np.all(np.isfinite(ref.headings))  # the map file holds the nodes' headings


def test_map_file_without_headings_draws_no_arrow(tmp_path: Path, office_map: Path) -> None:
    """A map file saved before node headings were stored: localizing works, no arrow."""
    with np.load(office_map) as archive:
        arrays = {k: archive[k] for k in archive.files if k != "headings"}
    old = tmp_path / "old.npz"
    np.savez_compressed(old, **arrays)
    assert np.all(np.isnan(load_map(old).headings))
    rrd, matches = tmp_path / "q.rrd", tmp_path / "m.csv"
    out = appmap("process", OFFICE_CATA, "--map", old, "--rrd", rrd, "--matches", matches)
    assert out.returncode == 0, out.stderr
    assert len([r for r in read_matches(matches) if r["rank"] == "1"]) == 48
    assert heading_arrows(rrd) == {}


def test_missing_file_is_one_line_exit_1(tmp_path: Path) -> None:
    out = appmap("process", tmp_path / "nope.mcap")
    assert out.returncode == 1
    assert out.stderr.strip().count("\n") == 0 and "Traceback" not in out.stderr
    assert "no such log file" in out.stderr


def test_log_without_images_is_one_line_exit_1(tmp_path: Path) -> None:
    path = tmp_path / "odom_only.mcap"
    with LogWriter(path) as w:
        for i in range(3):
            w.write_odometry(i, Pose2D(0.1 * i, 0, 0))
    out = appmap("process", path)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "no camera frames" in lines[0] and "/odom (nav_msgs/msg/Odometry" in lines[0]


def test_not_an_mcap_file_and_bad_usage(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("just some text\n")
    out = appmap("process", path)
    assert out.returncode == 1 and "not an MCAP file" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert appmap("process").returncode == 2
    assert appmap("process", OFFICE, "--descriptor", "nonsense").returncode == 2


def test_unwritable_output_is_refused_before_work(tmp_path: Path) -> None:
    out = appmap("process", OFFICE, "--rrd", tmp_path / "no" / "such" / "dir" / "x.rrd")
    assert out.returncode == 1 and "does not exist" in out.stderr


def test_info_lists_topics_and_camera() -> None:
    out = appmap("info", OFFICE)
    assert out.returncode == 0, out.stderr
    assert "/camera/omni/image_raw" in out.stdout and "sensor_msgs/msg/Image" in out.stdout
    assert "projection=panoramic" in out.stdout and "rows=56" in out.stdout
