"""The MCAP writer and streaming reader: round trips through our reader and other people's."""

from __future__ import annotations

import io
import logging
import os
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from rosbags.highlevel import AnyReader

from appmap.image.camera import CameraModel
from appmap.errors import LogError
from appmap.records import Pose2D
from appmap.log.replay import Replay
from appmap.log.scan import LogScanner
from appmap.log.writer import LogWriter
from appmap.viz.viewer import rerun_binary
from tests.conftest import write_log
from tests.synthetic import smooth_panorama

RERUN = rerun_binary()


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


def test_rerun_mcap_check_accepts_log(tiny_log: Path) -> None:
    out = subprocess.run([RERUN, "mcap", "check", str(tiny_log)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_channel_metadata_has_rosbag2_keys(tiny_log: Path) -> None:
    scanner = LogScanner(tiny_log)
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
    with LogWriter(path) as w:
        w.write_odometry(1, Pose2D(0, 0, 0), with_tf=False)
    with pytest.raises(LogError, match=r"no camera frames.*/odom \(nav_msgs/msg/Odometry"):
        Replay(path)


def test_compressed_frames_and_topic_discovery_by_type(tmp_path: Path) -> None:
    from appmap.image.codec import encode_compressed
    path = tmp_path / "c.mcap"
    cam = CameraModel.panoramic(56, 256, -45, 25)
    images = [np.stack([smooth_panorama(seed=i)] * 3, axis=-1) for i in range(3)]
    with LogWriter(path) as w:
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


# --------------------------------------------------------------------------- damaged headers
# A chunk's record header (opcode, length) or inner fields damaged: the scan reads the chunk
# through its own fields when its CRC vouches for it, else resynchronises on the next record;
# every message of every other chunk is replayed, and the warning counts bytes and messages.

@dataclass
class ChunkRef:
    offset: int
    length: int                              # the record's content length
    messages: list[tuple[int, int, bytes]]   # (channel id, log time, data)


@dataclass
class DamageSource:
    data: bytes
    chunks: list[ChunkRef]


@pytest.fixture(scope="module")
def damage_source(tmp_path_factory) -> DamageSource:
    """60 frames of noise with poses (240 messages) in 16 chunks, and its chunks as mcap's
    own reader sees them."""
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 255, (56, 256), dtype=np.uint8) for _ in range(60)]
    poses = [Pose2D(0.1 * i, 0.0, 0.01 * i) for i in range(60)]
    path = write_log(tmp_path_factory.mktemp("d") / "full.mcap", frames,
                     CameraModel.panoramic(56, 256, -45, 25), poses, chunk_size=50_000)
    data = path.read_bytes()
    chunks = []
    pos = 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9: pos + 9 + length])))
            chunks.append(ChunkRef(pos, length, [(m.channel_id, m.log_time, m.data)
                                                 for m in breakup_chunk(chunk, True)
                                                 if isinstance(m, Message)]))
        pos += 9 + length
    assert len(chunks) >= 10 and sum(len(c.messages) for c in chunks) == 240
    return DamageSource(data, chunks)


def _scan(tmp_path: Path, data: bytes | bytearray) -> LogScanner:
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    scanner = LogScanner(path)
    scanner.got = [(c.id, t, d) for c, t, _, d in scanner.messages()]
    return scanner


def _expected(src: DamageSource, lost: set[int], cut: bool) -> list[tuple[int, int, bytes]]:
    """The messages of the chunks not in ``lost`` (and before the cut), in file order."""
    keep = src.chunks[:-2] if cut else src.chunks
    return [m for i, c in enumerate(keep) if i not in lost for m in c.messages]


def _cut(src: DamageSource, data: bytearray, cut: bool) -> bytearray:
    """Without footer nor summary: the file cut in the middle of its second last chunk."""
    return data[: src.chunks[-2].offset + 5000] if cut else data


def _check_rest(scanner: LogScanner, cut: bool) -> None:
    assert scanner.complete == (not cut)
    assert scanner.damage.truncated == cut
    assert "\n" not in scanner.damage.describe()


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
@pytest.mark.parametrize("length", ["huge", "small", "larger"])
def test_damaged_chunk_length_is_read_through_the_chunk_fields(
        damage_source: DamageSource, tmp_path: Path, length: str, cut: bool) -> None:
    src = damage_source
    mid = src.chunks[len(src.chunks) // 2]
    wrong = {"huge": mid.length | 0x7F << 40, "small": mid.length - 1000,
             "larger": mid.length + 3000}[length]
    data = bytearray(src.data)
    data[mid.offset + 1: mid.offset + 9] = struct.pack("<Q", wrong)
    scanner = _scan(tmp_path, _cut(src, data, cut))
    assert scanner.got == _expected(src, set(), cut)   # the CRC vouches for the whole chunk
    assert scanner.damage.repaired_chunks == 1
    assert (scanner.damage.corrupt_chunks, scanner.damage.lost_messages) == (0, 0)
    assert "1 chunk(s) with a damaged record header read whole" in scanner.damage.describe()
    _check_rest(scanner, cut)


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
@pytest.mark.parametrize("length", ["huge", "larger"])
def test_damaged_chunk_length_and_data_lose_only_that_chunk(
        damage_source: DamageSource, tmp_path: Path, length: str, cut: bool, caplog) -> None:
    src = damage_source
    k = len(src.chunks) // 2
    mid = src.chunks[k]
    wrong = {"huge": mid.length | 0x7F << 40, "larger": mid.length + 3000}[length]
    data = bytearray(src.data)
    data[mid.offset + 1: mid.offset + 9] = struct.pack("<Q", wrong)
    data[mid.offset + 500: mid.offset + 564] = bytes(64)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(_cut(src, data, cut)))
    with caplog.at_level(logging.WARNING):
        replay = Replay(path)
        frames = list(replay)
    expected = _expected(src, {k}, cut)
    images = [m for m in expected if m[0] == expected[0][0]]
    assert [f.stamp_ns for f in frames] == [t for _, t, _ in images]
    assert replay.damage.corrupt_chunks == 1
    assert replay.damage.lost_messages == len(mid.messages)
    warning = [m for m in caplog.messages if "message(s) lost" in m]
    assert len(warning) == 1 and f"{len(mid.messages)} message(s) lost" in warning[0]
    scanner = _scan(tmp_path, _cut(src, data, cut))
    assert scanner.got == expected
    _check_rest(scanner, cut)


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
def test_unreadable_chunk_header_resyncs_on_the_next_record(
        damage_source: DamageSource, tmp_path: Path, cut: bool) -> None:
    """Length and the chunk's own records length both damaged: nothing says where the chunk
    ends, so the scan searches for the next record (its message indexes)."""
    src = damage_source
    k = len(src.chunks) // 2
    mid = src.chunks[k]
    data = bytearray(src.data)
    data[mid.offset + 1: mid.offset + 9] = struct.pack("<Q", mid.length | 0x7F << 40)
    records_length = mid.offset + 9 + 8 + 8 + 8 + 4 + 4 + len("zstd")
    data[records_length + 5] ^= 0x55
    scanner = _scan(tmp_path, _cut(src, data, cut))
    assert scanner.got == _expected(src, {k}, cut)
    damage = scanner.damage
    assert (damage.damaged_regions, damage.skipped_bytes) == (1, 9 + mid.length)
    assert damage.lost_messages == len(mid.messages)
    assert (f"1 damaged region(s) of {9 + mid.length} bytes skipped, "
            f"{len(mid.messages)} message(s) lost") in damage.describe()
    _check_rest(scanner, cut)


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
@pytest.mark.parametrize("also_data", [False, True], ids=["opcode", "opcode+data"])
def test_damaged_chunk_opcode(damage_source: DamageSource, tmp_path: Path, also_data: bool,
                              cut: bool) -> None:
    src = damage_source
    k = len(src.chunks) // 2
    mid = src.chunks[k]
    data = bytearray(src.data)
    data[mid.offset] = 0x16
    if also_data:
        data[mid.offset + 500: mid.offset + 564] = bytes(64)
    scanner = _scan(tmp_path, _cut(src, data, cut))
    damage = scanner.damage
    if also_data:   # the CRC fails: its message indexes give the count
        assert scanner.got == _expected(src, {k}, cut)
        assert damage.damaged_regions == 1 and damage.skipped_bytes == 9 + mid.length
        assert damage.lost_messages == len(mid.messages)
    else:
        assert scanner.got == _expected(src, set(), cut)
        assert damage.repaired_chunks == 1 and damage.lost_messages == 0
    _check_rest(scanner, cut)


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
def test_garbage_between_chunks_is_skipped(damage_source: DamageSource, tmp_path: Path,
                                           cut: bool) -> None:
    src = damage_source
    rng = np.random.default_rng(5)
    garbage = bytearray(rng.integers(0, 256, 900, dtype=np.uint8).tobytes())
    for at in (0, 100, 300):   # record-like bytes: a chunk and a message index that fit
        garbage[at: at + 9] = struct.pack("<BQ", Opcode.CHUNK, 120)
        garbage[at + 200: at + 209] = struct.pack("<BQ", Opcode.MESSAGE_INDEX, 38)
    at = src.chunks[len(src.chunks) // 2].offset
    data = bytearray(src.data[:at] + garbage + src.data[at:])
    scanner = _scan(tmp_path, data[: src.chunks[-2].offset + 900 + 5000] if cut else data)
    assert scanner.got == _expected(src, set(), cut)
    damage = scanner.damage
    assert (damage.damaged_regions, damage.skipped_bytes, damage.lost_messages) == (1, 900, 0)
    assert "1 damaged region(s) of 900 bytes skipped, 0 message(s) lost" in damage.describe()
    _check_rest(scanner, cut)


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
def test_two_damaged_chunks(damage_source: DamageSource, tmp_path: Path, cut: bool) -> None:
    src = damage_source
    a, b = 3, len(src.chunks) - 4
    first, second = src.chunks[a], src.chunks[b]
    data = bytearray(src.data)
    data[first.offset + 1: first.offset + 9] = struct.pack("<Q", first.length | 0x7F << 40)
    data[first.offset + 400: first.offset + 440] = bytes(40)
    data[second.offset] = 0
    data[second.offset + 400: second.offset + 440] = bytes(40)
    scanner = _scan(tmp_path, _cut(src, data, cut))
    assert scanner.got == _expected(src, {a, b}, cut)
    damage = scanner.damage
    assert damage.corrupt_chunks == 1 and damage.damaged_regions == 1
    assert damage.lost_messages == len(first.messages) + len(second.messages)
    _check_rest(scanner, cut)


def test_lost_first_chunk_channels_come_from_the_summary(damage_source: DamageSource,
                                                         tmp_path: Path) -> None:
    """The schemas and channels are in the first chunk; lost with it, the summary has them."""
    src = damage_source
    first = src.chunks[0]
    data = bytearray(src.data)
    data[first.offset + 1: first.offset + 9] = struct.pack("<Q", first.length | 0x7F << 40)
    data[first.offset + 400: first.offset + 440] = bytes(40)
    scanner = _scan(tmp_path, data)
    assert scanner.got == _expected(src, {0}, False)
    assert scanner.damage.lost_messages == len(first.messages)
    assert scanner.damage.orphan_messages == 0
    cut = _scan(tmp_path, _cut(src, data, True))   # no summary: counted, not silent
    assert cut.got == []
    assert cut.damage.orphan_messages == sum(len(c.messages) for c in src.chunks[1:-2])
    assert "definition was lost" in cut.damage.describe()


def test_healthy_log_reads_as_mcaps_own_reader(damage_source: DamageSource,
                                               tmp_path: Path) -> None:
    scanner = _scan(tmp_path, damage_source.data)
    assert scanner.got == _expected(damage_source, set(), False)
    assert scanner.complete and not scanner.damage.any and scanner.damage.describe() == ""
    assert scanner.statistics.message_count == 240


def test_process_cli_goes_on_past_damaged_chunk_headers(damage_source: DamageSource,
                                                        tmp_path: Path) -> None:
    src = damage_source
    k = len(src.chunks) // 2
    mid = src.chunks[k]
    data = bytearray(src.data)
    data[mid.offset + 1: mid.offset + 9] = struct.pack("<Q", mid.length | 0x7F << 40)
    data[mid.offset + 9 + 36 + 5] ^= 0x55              # its records length too
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data[: src.chunks[-2].offset + 5000]))
    out = subprocess.run([sys.executable, "-m", "appmap", "process", str(path)],
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, "CI": "1"})
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    images = len([m for m in _expected(src, {k}, True) if m[0] == src.chunks[0].messages[0][0]])
    assert f"frames: {images} used" in out.stdout
    line = (f"1 damaged region(s) of {9 + mid.length} bytes skipped, "
            f"{len(mid.messages)} message(s) lost")
    assert sum(line in row for row in (out.stdout + out.stderr).splitlines()) >= 1
