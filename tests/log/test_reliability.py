"""Bad logs, bad frames and damaged files: clear answers, nothing readable lost."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcap.records import Channel, Chunk, Message

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError, MapFileError
from appmap.image.codec import encode_compressed
from appmap.mapping.mapfile import MapData, load_map, save_map
from appmap.records import Pose2D
from appmap.log import ros
from appmap.log.replay import Replay
from appmap.log.scan import LogScanner
from appmap.log.writer import LogWriter
from tests.conftest import write_log
from tests.synthetic import smooth_panorama

CAM = CameraModel.panoramic(56, 256, -45, 25)


def _raw_image(stamp: int, image: np.ndarray, encoding: str) -> object:
    step = image.shape[1] * (3 if image.ndim == 3 else 1)
    return ros.image_message(stamp, image.shape[0], image.shape[1], encoding, step,
                             np.ascontiguousarray(image).tobytes())


def test_bad_frames_are_skipped_with_counted_reasons(tmp_path: Path, caplog) -> None:
    path = tmp_path / "mixed.mcap"
    good = smooth_panorama()
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, CAM.to_metadata())
        w.write_image(10, good)
        w.write_message(ros.DEFAULT_TOPICS[ros.IMAGE], ros.IMAGE, 20,
                        _raw_image(20, good, "yuv422"))               # unsupported encoding
        w.write_image(30, smooth_panorama(40, 256))                    # wrong size
        w.write_image(40, good)
        w.write_image(40, good)                                        # duplicated stamp
        w.write_image(35, good)                                        # out of order
        w.write_image(50, good)
    with caplog.at_level(logging.WARNING):
        replay = Replay(path)
        frames = list(replay)
    assert [f.stamp_ns for f in frames] == [10, 35, 40, 50]
    skipped = replay.report.skipped
    assert sum(skipped.values()) == 3
    assert any("unsupported image encoding 'yuv422'" in r for r in skipped)
    assert any("differs from the camera model" in r for r in skipped)
    assert any("duplicated" in r for r in skipped)
    assert replay.report.reordered == 1
    assert any("skipping frame" in m for m in caplog.messages)


def test_undecodable_compressed_frame_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    img = np.stack([smooth_panorama()] * 3, axis=-1)
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, CAM.to_metadata())
        w.write_compressed_image(1, encode_compressed(img, "jpeg"), "jpeg")
        w.write_compressed_image(2, b"\xff\xd8\xff garbage", "jpeg")
        w.write_compressed_image(3, encode_compressed(img, "png"), "png")
    replay = Replay(path)
    assert [f.stamp_ns for f in replay] == [1, 3]
    assert any("cannot decode" in r for r in replay.report.skipped)


def test_nan_odometry_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, CAM.to_metadata())
        for i in range(3):
            w.write_image(i * 100, smooth_panorama(seed=i))
        w.write_odometry(0, Pose2D(0, 0, 0))
        bad = ros.odometry_message(100, Pose2D(1, 1, 0))
        bad.pose.pose.position.x = math.nan
        w.write_message("/odom", ros.ODOMETRY, 100, bad)
        w.write_odometry(200, Pose2D(0.2, 0, 0))
    frames = list(Replay(path, tolerance_ns=50))
    assert frames[0].odom is not None and frames[2].odom is not None
    assert frames[1].odom is None  # its only sample within tolerance was NaN


def test_a_frame_beside_an_odometry_gap_takes_no_other_frames_sample(tmp_path: Path) -> None:
    """Odometry at the frame rate with frames 2-3's samples missing: frames 2 and 3 have no
    odometry (each of the samples 1 and 4 within tolerance is another frame's own), not the
    neighbour's pose a period off; a frame with a sample at its stamp keeps it."""
    path = tmp_path / "gap.mcap"
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, CAM.to_metadata())
        for i in range(6):
            w.write_image(i * 200, smooth_panorama(seed=i))
        for i in (0, 1, 4, 5):
            w.write_odometry(i * 200, Pose2D(0.1 * i, 0, 0.5 * i))
        w.write_odometry(1_100, Pose2D(9.0, 9.0, 0.0))  # a late sample, nearest frame 5
    frames = list(Replay(path, tolerance_ns=200))
    assert [f.odom is None for f in frames] == [False, False, True, True, False, False]
    assert frames[1].odom.x == pytest.approx(0.1) and frames[4].odom.x == pytest.approx(0.4)
    assert frames[5].odom.x == pytest.approx(0.5)  # its own, not the late one 100 ns after


def test_map_file_validation(tmp_path: Path) -> None:
    n = 4
    data = MapData(params={"descriptor": "fourier"}, position=np.ones((n, 8), np.float32),
                   orientation=np.ones((n, 2, 3), np.complex64),
                   stamps_ns=np.arange(n, dtype=np.int64), xy=np.zeros((n, 2)),
                   edges=np.array([[0, 1], [1, 2]]), truth=np.full((n, 3), np.nan))
    path = tmp_path / "m.map"
    save_map(path, data)
    back = load_map(path)
    np.testing.assert_array_equal(back.position, data.position)
    assert back.params == data.params
    raw = path.read_bytes()
    (tmp_path / "cut.map").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(MapFileError):
        load_map(tmp_path / "cut.map")
    (tmp_path / "text.map").write_text("hello")
    with pytest.raises(MapFileError):
        load_map(tmp_path / "text.map")
    # an object array would need pickle: refused, never unpickled
    np.savez(tmp_path / "pickled.npz", header=np.frombuffer(b'{"format": "appmap-map", '
             b'"version": 1}', dtype=np.uint8), position=np.array([object()], dtype=object))
    with pytest.raises(MapFileError):
        load_map(tmp_path / "pickled.npz")


def _old_map_file(path: Path, n: int, version: int = 2) -> None:
    """A map file without the optional arrays (node headings, verification records), as
    appmap wrote it before they were stored."""
    header = {"format": "appmap-map", "version": version, "params": {"descriptor": "fourier"},
              "nodes": n}
    with path.open("wb") as fh:  # a file object: savez would add .npz to the name
        np.savez_compressed(
            fh, header=np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8),
            position=np.ones((n, 8), np.float32), orientation=np.ones((n, 2, 3), np.complex64),
            stamps_ns=np.arange(n, dtype=np.int64), xy=np.zeros((n, 2)),
            edges=np.array([[0, 1], [1, 2]], dtype=np.int64), truth=np.full((n, 3), np.nan))


def test_map_file_node_headings(tmp_path: Path) -> None:
    n = 4
    headings = np.array([0.0, 1.5, np.nan, -3.0])
    data = MapData(params={"descriptor": "fourier"}, position=np.ones((n, 8), np.float32),
                   orientation=np.ones((n, 2, 3), np.complex64),
                   stamps_ns=np.arange(n, dtype=np.int64), xy=np.zeros((n, 2)),
                   edges=np.array([[0, 1], [1, 2]]), truth=np.full((n, 3), np.nan),
                   headings=headings)
    save_map(tmp_path / "new.map", data)
    np.testing.assert_array_equal(load_map(tmp_path / "new.map").headings, headings)
    # a map made without headings has them unknown
    bare = MapData(params={}, position=data.position, orientation=data.orientation,
                   stamps_ns=data.stamps_ns, xy=data.xy, edges=data.edges, truth=data.truth)
    assert bare.headings.shape == (n,) and np.all(np.isnan(bare.headings))
    with pytest.raises(ValueError):
        MapData(params={}, position=data.position, orientation=data.orientation,
                stamps_ns=data.stamps_ns, xy=data.xy, edges=data.edges, truth=data.truth,
                headings=np.zeros(n + 1))
    # a file written before headings were stored still loads, its headings unknown
    _old_map_file(tmp_path / "old.map", n)
    old = load_map(tmp_path / "old.map")
    assert len(old) == n and old.headings.shape == (n,) and np.all(np.isnan(old.headings))
    assert old.verify is None
    np.testing.assert_array_equal(old.position, data.position)
    # a version-1 file (another default filter and position vector) is refused: rebuild it
    _old_map_file(tmp_path / "v1.map", n, version=1)
    with pytest.raises(MapFileError, match="version 1.*rebuild the map"):
        load_map(tmp_path / "v1.map")
    # headings that do not match the nodes are refused
    with np.load(tmp_path / "new.map") as archive:
        arrays = dict(archive)
    for bad in (np.zeros(n + 1), np.zeros((n, 2)), np.array(["a"] * n)):
        with (tmp_path / "bad.map").open("wb") as fh:
            np.savez_compressed(fh, **{**arrays, "headings": bad})
        with pytest.raises(MapFileError, match="headings"):
            load_map(tmp_path / "bad.map")


VALID_FRAMES = list(np.random.default_rng(3).integers(0, 255, (16, 56, 256), dtype=np.uint8))
#: the frames of ``valid_log`` by stamp (write_log's stamps)
VALID_BY_STAMP = {1_000_000_000 + i * 100_000_000: f for i, f in enumerate(VALID_FRAMES)}


@pytest.fixture(scope="module")
def valid_log(tmp_path_factory) -> bytes:
    poses = [Pose2D(0.1 * i, 0, 0) for i in range(16)]
    path = write_log(tmp_path_factory.mktemp("v") / "v.mcap", VALID_FRAMES, CAM, poses,
                     chunk_size=20_000)
    return path.read_bytes()


@settings(max_examples=60, deadline=5000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0),
                                                          st.integers(1, 255)), max_size=6))
def test_reader_survives_truncation_and_byte_flips(valid_log: bytes, tmp_path: Path,
                                                   cut: float, flips) -> None:
    data = bytearray(valid_log[: int(len(valid_log) * cut)])
    for where, xor in flips:
        if data:
            data[int(where * (len(data) - 1))] ^= xor
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(bytes(data))
    try:
        replay = Replay(path)
        frames = list(replay)
    except AppmapError:
        return
    assert len(frames) <= 16
    stamps = [frame.stamp_ns for frame in frames]
    assert stamps == sorted(set(stamps))
    for frame in frames:  # whatever is read is what was written at that stamp
        assert frame.stamp_ns in VALID_BY_STAMP
        np.testing.assert_array_equal(frame.image, VALID_BY_STAMP[frame.stamp_ns])


def _chunk_messages(data: bytes) -> list[tuple[int, list[tuple[int, int]], set[int]]]:
    """(offset, [(channel id, log time)], ids of the channels it defines) of every chunk
    record, as mcap's own reader reads them."""
    import struct

    from mcap.stream_reader import StreamReader, breakup_chunk
    out, chunk_offsets = [], []
    pos = 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            chunk_offsets.append(pos)
        pos += 9 + length
    import io
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
              if isinstance(r, Chunk)]
    for offset, chunk in zip(chunk_offsets, chunks):
        records = breakup_chunk(chunk)
        out.append((offset, [(m.channel_id, m.log_time) for m in records
                             if isinstance(m, Message)],
                    {c.id for c in records if isinstance(c, Channel)}))
    return out


@settings(max_examples=60, deadline=5000, suppress_health_check=[HealthCheck.too_slow,
          HealthCheck.function_scoped_fixture])
@given(which=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.integers(0, 52),
                                                           st.integers(1, 255)),
                                                 min_size=1, max_size=4),
       garbage=st.binary(max_size=300), cut=st.booleans())
def test_damaged_chunk_header_loses_nothing_else(valid_log: bytes, tmp_path: Path,
                                                 which: float, flips, garbage: bytes,
                                                 cut: bool) -> None:
    """Bytes flipped in one chunk's header (opcode, length, its own fields), garbage inserted
    before the next chunk, the file maybe cut: every message of every other chunk before the
    cut is read, in order; the damaged chunk's are read whole or not at all. (When that chunk
    defined channels and the summary cannot be used, cut off or moved by the garbage, those
    channels' later messages are counted as orphans.)"""
    chunks = _chunk_messages(valid_log)
    k = min(int(which * len(chunks)), len(chunks) - 1)
    data = bytearray(valid_log)
    for where, xor in flips:
        data[chunks[k][0] + where] ^= xor
    keep = chunks[:-2] if cut else chunks
    if k + 1 < len(chunks):
        at = chunks[k + 1][0]
        data[at:at] = garbage
    if cut:
        data = data[: chunks[-2][0] + len(garbage) + 3000]
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    scanner = LogScanner(path)
    try:
        got = [(c.id, t) for c, t, _, _ in scanner.messages()]
    except AppmapError:
        return
    whole = [m for _, ms, _ in keep for m in ms]
    without = [m for i, (_, ms, _) in enumerate(keep) if i != k for m in ms]
    orphaned = [m for m in without if m[0] not in chunks[k][2]]
    assert got in (whole, without, orphaned)
    if got != without and got == orphaned:
        assert scanner.damage.orphan_messages == len(without) - len(orphaned)
        assert (cut or garbage) and k < len(keep)
    if garbage and k + 1 < len(keep):
        assert scanner.damage.damaged_regions >= 1
