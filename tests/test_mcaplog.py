"""The MCAP writer and streaming reader: round trips through our reader and other people's."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from appmap import mcaplog
from appmap.camera import CameraModel
from appmap.errors import LogError
from appmap.records import Pose2D
from appmap.replay import Replay
from tests.conftest import rerun_cli, smooth_panorama, write_log

RERUN = rerun_cli()


def test_round_trip_frames_and_poses(tiny_log: Path) -> None:
    replay = Replay(tiny_log)
    frames = list(replay)
    assert len(frames) == 12
    assert frames[5].image.shape == (56, 256)
    np.testing.assert_array_equal(frames[5].image, smooth_panorama(seed=5))
    assert frames[5].odom == pytest.approx(Pose2D(0.5, 0.0, 0.25))
    assert frames[5].truth.yaw_rad == pytest.approx(0.25)
    assert replay.camera == CameraModel.panoramic(56, 256, -45, 25)


def test_rosbags_reads_whole_log_as_ros2_types(tiny_log: Path) -> None:
    with AnyReader([tiny_log]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        count = 0
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            count += 1
    assert types == {"/camera/omni/image_raw": "sensor_msgs/msg/Image",
                     "/odom": "nav_msgs/msg/Odometry", "/tf": "tf2_msgs/msg/TFMessage",
                     "/ground_truth/pose": "geometry_msgs/msg/PoseStamped"}
    assert count == 12 * 4


@pytest.mark.skipif(RERUN is None, reason="rerun CLI not on PATH")
def test_rerun_mcap_check_accepts_log(tiny_log: Path) -> None:
    out = subprocess.run([RERUN, "mcap", "check", str(tiny_log)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_channel_metadata_has_rosbag2_keys(tiny_log: Path) -> None:
    scanner = mcaplog.LogScanner(tiny_log)
    list(scanner.messages())
    for raw in scanner.raw_channels.values():
        assert {"offered_qos_profiles", "topic_type_hash"} <= set(raw.metadata)
        assert raw.metadata["topic_type_hash"].startswith("RIHS01_")
    assert all("/msg/" in s.name for s in scanner.schemas.values())


def test_truncated_log_keeps_complete_chunks(tmp_path: Path) -> None:
    cam = CameraModel.panoramic(56, 256, -45, 25)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (56, 256), dtype=np.uint8) for _ in range(60)]
    path = write_log(tmp_path / "full.mcap", frames, cam, chunk_size=50_000)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    replay = Replay(cut)
    got = list(replay)
    assert replay.damage.truncated
    assert 20 <= len(got) < 60
    for frame in got:  # every frame before the cut is intact
        np.testing.assert_array_equal(frame.image, frames[frame.index])


def test_corrupt_chunk_is_skipped_and_counted(tmp_path: Path) -> None:
    cam = CameraModel.panoramic(56, 256, -45, 25)
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 255, (56, 256), dtype=np.uint8) for _ in range(60)]
    path = write_log(tmp_path / "full.mcap", frames, cam, chunk_size=50_000)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle: middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    replay = Replay(bad)
    got = list(replay)
    assert replay.damage.corrupt_chunks >= 1
    assert replay.damage.lost_messages >= 1
    assert len(got) + replay.damage.lost_messages >= 60 - 4
    assert len(got) < 60


@pytest.mark.parametrize("content, message", [
    (b"", "empty"), (b"hello world, not a log at all", "not an MCAP file")])
def test_not_a_log(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=message):
        Replay(path)


def test_log_without_images_lists_topics(tmp_path: Path) -> None:
    path = tmp_path / "odom.mcap"
    with mcaplog.LogWriter(path) as w:
        w.write_odometry(1, Pose2D(0, 0, 0), with_tf=False)
    with pytest.raises(LogError, match=r"no camera frames.*/odom \(nav_msgs/msg/Odometry"):
        Replay(path)


def test_compressed_frames_and_topic_discovery_by_type(tmp_path: Path) -> None:
    from appmap.imagecodec import encode_compressed
    path = tmp_path / "c.mcap"
    cam = CameraModel.panoramic(56, 256, -45, 25)
    images = [np.stack([smooth_panorama(seed=i)] * 3, axis=-1) for i in range(3)]
    with mcaplog.LogWriter(path) as w:
        w.add_metadata("appmap.camera", cam.to_metadata())
        for i, img in enumerate(images):
            w.write_compressed_image(10 + i, encode_compressed(img, "png"), "png",
                                     topic="/some/other/name")
    frames = list(Replay(path))
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[2].image, images[2])


def test_missing_requested_topic(tiny_log: Path) -> None:
    with pytest.raises(LogError, match="/nope is not in the log"):
        Replay(tiny_log, image_topic="/nope")
