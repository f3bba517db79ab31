"""Hostile logs and images (issue 19): what a file claims must not decide what it costs.

The corpus is built here (``tests/hostile_corpus.py``), nothing is shipped as a binary. Memory is
measured with ``tracemalloc`` in this process (numpy, and so OpenCV's decoded images, report
their buffers to it) and as the peak resident memory of ``appmap`` child processes.
"""

from __future__ import annotations

import os
import struct
import sys
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError, CameraModelError
from appmap.image.codec import FrameDecodeError, decode_compressed, image_file_size, image_size
from appmap.records import Pose2D
from appmap.log import ros
from appmap.log.damage import Limits
from appmap.log.replay import Replay
from appmap.log.scan import LogScanner
from appmap.log.writer import LogWriter
from recorders.importers.bielefeld import import_bielefeld
from recorders.importers.bob import import_bob
from recorders.importers.folder import import_folder
from tests.hostile_corpus import (
    BOMB_CAMERA, bomb_log, donut, jpeg_claiming, lying_cdr_log, lying_chunk_log,
    many_channels_log, metadata_log, png_zeros, run_measured,
)

ENV = {**os.environ, "CI": "1"}
SIZE_REASON = "frame size 20000x20000 differs from the camera model's 400x400"
PEAK_MB = 300   # the bound on `appmap process` for the image-bomb log


def traced_peak_mb(func) -> tuple[object, float]:
    """(func(), the peak of memory traced while it ran, MB)."""
    tracemalloc.start()
    try:
        result = func()
        return result, tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def appmap_measured(*args: str) -> tuple[int, str, float]:
    code, stderr, peak_mb, _ = run_measured([sys.executable, "-m", "appmap", *map(str, args)],
                                            env=ENV, timeout=120)
    return code, stderr, peak_mb


def assert_one_line_answers(stderr: str) -> None:
    """No traceback: every line is a message of its own (a warning, the summary)."""
    assert "Traceback" not in stderr, stderr
    assert not any(line.startswith('  File "') for line in stderr.splitlines()), stderr


# --------------------------------------------------------------------------- the corpus itself


def test_the_bombs_are_what_they_claim() -> None:
    """The builders make real images: OpenCV decodes them at the size they claim (which is
    what makes them bombs), here at a size that costs little."""
    png = png_zeros(3000, 2000)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.shape == (2000, 3000) and not image.any()
    assert len(png_zeros(20000, 20000)) < 500_000            # 400 Mpx in under 500 KB
    jpeg = jpeg_claiming(2000, 1000)
    assert len(jpeg) < 400
    assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED).shape == (1000, 2000)


# --------------------------------------------------------------------------- sizes from headers


@pytest.mark.parametrize("ext", [".png", ".jpg", ".pgm", ".bmp", ".tif"])
@pytest.mark.parametrize("channels,dtype", [(1, np.uint8), (3, np.uint8), (1, np.uint16)])
def test_header_size_is_the_decoded_size(ext: str, channels: int, dtype: type,
                                         tmp_path: Path) -> None:
    if dtype == np.uint16 and ext in (".jpg", ".bmp"):
        pytest.skip("8-bit format")
    ext = ".ppm" if ext == ".pgm" and channels == 3 else ext
    rng = np.random.default_rng(1)
    shape = (37, 53) if channels == 1 else (37, 53, 3)
    image = rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype)
    ok, buf = cv2.imencode(ext, image)
    assert ok
    decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    assert image_size(buf.tobytes()) == (decoded.shape[1], decoded.shape[0]) == (53, 37)
    path = tmp_path / f"a{ext}"
    path.write_bytes(buf.tobytes())
    assert image_file_size(path) == (53, 37)


def test_header_size_of_the_bombs_and_of_damaged_headers() -> None:
    assert image_size(png_zeros(20000, 20000)) == (20000, 20000)
    assert image_size(jpeg_claiming(20000, 30000)) == (20000, 30000)
    ok, webp = cv2.imencode(".webp", np.zeros((8, 8), np.uint8))
    for bad in (b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff\xe0\x00", b"\xff\xd8" + bytes(1000),
                b"P5 12", b"BM", b"II*\x00\xff\xff\xff\xff", webp.tobytes()):
        with pytest.raises(FrameDecodeError, match="cannot decode"):
            image_size(bad)


def test_a_compressed_image_over_the_pixel_limit_is_not_decoded() -> None:
    _, peak = traced_peak_mb(lambda: pytest.raises(FrameDecodeError, decode_compressed, "png",
                                                   png_zeros(20000, 20000)))
    assert peak < 16


# --------------------------------------------------------------------------- image-bomb logs


@pytest.mark.parametrize("bomb", ["png", "jpeg"])
def test_replay_skips_image_bombs_without_decoding_them(bomb: str, tmp_path: Path) -> None:
    log = bomb_log(tmp_path / "bomb.mcap", bomb=bomb)
    replay = Replay(log)
    frames, peak = traced_peak_mb(lambda: list(replay))
    assert [f.image.shape for f in frames] == [(400, 400)] * 3
    assert replay.report.skipped == {SIZE_REASON: 3}
    assert peak < 32, f"{peak:.0f} MB traced: a bomb was decoded"


@pytest.mark.parametrize("bomb", ["png", "jpeg"])
def test_process_on_the_image_bomb_log(bomb: str, tmp_path: Path) -> None:
    """The issue's log: exit 0, three frames used, three skipped with the reason, at most
    300 MB of peak memory (the wall time is measured by benchmarks/bench_hostile.py)."""
    log = bomb_log(tmp_path / "bomb.mcap", bomb=bomb)
    code, stderr, peak_mb = appmap_measured("process", log, "--no-progress")
    assert code == 0, stderr
    assert "frames: 3 used, 3 skipped" in stderr
    assert f"(3 {SIZE_REASON})" in stderr
    assert_one_line_answers(stderr)
    assert peak_mb <= PEAK_MB, f"peak RSS {peak_mb:.0f} MB"


def test_process_on_a_log_of_bombs_only(tmp_path: Path) -> None:
    log = bomb_log(tmp_path / "bombs.mcap", frames=3, good_every=0)
    code, stderr, peak_mb = appmap_measured("process", log, "--no-progress")
    assert code == 1
    errors = [line for line in stderr.splitlines() if line.startswith("appmap: error:")]
    assert len(errors) == 1 and SIZE_REASON in errors[0]
    assert_one_line_answers(stderr)
    assert peak_mb <= PEAK_MB


# --------------------------------------------------------------------------- lying fields


def _raw_image(stamp: int, height: int, width: int, data: bytes) -> object:
    return ros.image_message(stamp, height, width, "mono8", width, data)


def test_raw_images_whose_fields_lie_are_skipped(tmp_path: Path) -> None:
    cam = CameraModel.panoramic(56, 256, -45, 25)
    path = tmp_path / "raw.mcap"
    good = np.full((56, 256), 100, np.uint8)
    topic = ros.DEFAULT_TOPICS[ros.IMAGE]
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, cam.to_metadata())
        w.write_image(10, good)
        w.write_message(topic, ros.IMAGE, 20, _raw_image(20, 100_000, 100_000,
                                                             bytes(14_000)))
        w.write_message(topic, ros.IMAGE, 30, _raw_image(30, 2**31, 2**31, bytes(100)))
        w.write_image(40, good)
    replay = Replay(path)
    frames, peak = traced_peak_mb(lambda: list(replay))
    assert [f.stamp_ns for f in frames] == [10, 40]
    assert replay.report.frames_skipped == 2
    assert all("expected" in r for r in replay.report.skipped)
    assert peak < 16


@pytest.mark.parametrize("rows,cols,message", [("1e6", "1e6", "over the limit"),
                                                ("inf", "256", "not finite"),
                                                ("56", "nan", "not finite")])
def test_a_camera_record_that_lies_is_one_line(rows: str, cols: str, message: str,
                                               tmp_path: Path) -> None:
    path = tmp_path / "camera.mcap"
    with LogWriter(path) as w:
        w.add_metadata(METADATA_NAME, {"projection": "panoramic", "rows": rows, "cols": cols,
                                       "elevation_min_deg": "-45", "elevation_max_deg": "25"})
        w.write_image(10, np.zeros((56, 256), np.uint8))
    with pytest.raises(CameraModelError, match=message):
        Replay(path)
    if rows == "inf":   # (a traceback before)
        code, stderr, _ = appmap_measured("process", path, "--no-progress")
        assert code == 1 and stderr.count("\n") == 1 and message in stderr, stderr


def test_cdr_length_prefixes_larger_than_the_message(tmp_path: Path) -> None:
    """frame_id, format and data lengths of CompressedImage messages, and child_frame_id of
    Odometry, claiming more than the message holds: each message refused with its reason, the
    healthy ones read."""
    log = lying_cdr_log(tmp_path / "cdr.mcap")
    replay = Replay(log)
    frames, peak = traced_peak_mb(lambda: list(replay))
    assert len(frames) == 3
    assert replay.report.skipped == {
        "message does not deserialize: a CDR string length is larger than the message": 6,
        "message does not deserialize: a CDR sequence length is larger than the message": 3}
    assert replay.damage.undecodable == {"/odom": 3}
    assert len(replay.odometry) == 3
    assert peak < 16
    code, stderr, _ = appmap_measured("process", log, "--no-progress")
    assert code == 0 and "frames: 3 used, 9 skipped" in stderr, stderr
    assert_one_line_answers(stderr)


# --------------------------------------------------------------------------- claims of the log


def test_many_channels_and_schemas(tmp_path: Path) -> None:
    log = many_channels_log(tmp_path / "many.mcap", channels=4200, schemas=4200)
    replay = Replay(log)
    frames = list(replay)
    assert len(frames) == 3
    assert len(replay._scanner.channels) == 4096 and len(replay._scanner.schemas) == 4096
    damage = replay.damage
    assert damage.refused_definitions == (3 + 4200 - 4096) + (3 + 4200 + 1 - 4096)
    assert "channel or schema record(s) ignored" in damage.describe()
    code, stderr, _ = appmap_measured("process", log, "--no-progress")
    assert code == 0 and "frames: 3 used" in stderr, stderr
    assert_one_line_answers(stderr)


def test_definitions_past_their_byte_budget(tmp_path: Path) -> None:
    log = many_channels_log(tmp_path / "many.mcap", channels=50)
    scanner = LogScanner(log, limits=Limits(max_definition_bytes=300))
    list(scanner.messages())
    assert 0 < len(scanner.channels) < 53
    assert scanner.damage.refused_definitions == 53 + 4 - len(scanner.channels) - len(
        scanner.schemas)


def test_huge_metadata_is_not_read(tmp_path: Path) -> None:
    log = metadata_log(tmp_path / "meta.mcap", [8 << 20, 1000])
    scanner = LogScanner(log)
    _, peak = traced_peak_mb(lambda: list(scanner.messages()))
    assert sorted(scanner.metadata) == [METADATA_NAME, "hostile.1"]
    assert scanner.damage.refused_metadata == 1
    assert peak < 4, f"{peak:.1f} MB traced: the 8 MiB record was read"
    code, stderr, _ = appmap_measured("process", log, "--no-progress")
    assert code == 0 and "metadata record(s) ignored" in stderr, stderr


def test_metadata_past_the_total_budget(tmp_path: Path) -> None:
    log = metadata_log(tmp_path / "meta.mcap", [300_000] * 8)
    scanner = LogScanner(log, limits=Limits(max_metadata_bytes=1 << 20))
    list(scanner.messages())
    assert METADATA_NAME in scanner.metadata
    assert len(scanner.metadata) == 1 + 3 and scanner.damage.refused_metadata == 5


def _big_message_log(path: Path, chunked: bool) -> Path:
    from mcap.writer import Writer
    with path.open("wb") as fh:
        writer = Writer(fh, chunk_size=64, use_chunking=chunked)   # a chunk each
        writer.start(profile="ros2", library="hostile")
        schema = writer.register_schema("std_msgs/msg/Empty", "ros2msg", b"")
        channel = writer.register_channel("/blob", "cdr", schema, {})
        for i, size in enumerate([100, 3 << 20, 100, 100]):
            writer.add_message(channel, log_time=10 + i, publish_time=10 + i, data=bytes(size))
        writer.finish()
    return path


@pytest.mark.parametrize("chunked", [True, False])
def test_a_message_over_the_limit_is_skipped(chunked: bool, tmp_path: Path) -> None:
    log = _big_message_log(tmp_path / "big.mcap", chunked)
    scanner = LogScanner(log, limits=Limits(max_message_bytes=1 << 20))
    times = [t for _, t, _, _ in scanner.messages()]
    assert times == [10, 12, 13]
    assert scanner.damage.oversized_messages == 1
    assert "1 message(s) over the limit of 1 MiB skipped" in scanner.damage.describe()
    assert [t for _, t, _, _ in LogScanner(log).messages()] == [10, 11, 12, 13]


def test_a_chunk_over_the_limit_is_not_opened(tmp_path: Path) -> None:
    log = _big_message_log(tmp_path / "big.mcap", chunked=True)
    scanner = LogScanner(log, limits=Limits(max_message_bytes=1 << 20, chunk_slack_bytes=0))
    times = [t for _, t, _, _ in scanner.messages()]
    assert times == [10, 12, 13]
    assert scanner.damage.oversized_chunks == 1 and scanner.damage.lost_messages == 1
    assert "1 chunk(s) over 1 MiB uncompressed skipped" in scanner.damage.describe()


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_chunk_that_decompresses_to_more_than_it_says(compression: str,
                                                        tmp_path: Path) -> None:
    """A chunk claiming 1,000 bytes whose data decompress to 64 MiB (a zstd frame that gives
    its own size, which zstandard would trust; lz4, which has no size): taken as corrupt
    without the 64 MiB, the healthy chunk before it read."""
    log = lying_chunk_log(tmp_path / "chunk.mcap", compression, 1000, 64 << 20)
    scanner = LogScanner(log)
    times, peak = traced_peak_mb(lambda: [t for _, t, _, _ in scanner.messages()])
    assert times == [10, 11, 12]
    assert scanner.damage.corrupt_chunks == 1
    assert peak < 16, f"{peak:.0f} MB traced: the chunk was decompressed"


# --------------------------------------------------------------------------- importers


def _bomb_files(folder: Path) -> list[Path]:
    """good, PNG bomb, JPEG bomb, good (catadioptric 400 x 400)."""
    folder.mkdir(exist_ok=True)
    paths = [folder / "a_good.png", folder / "b_bomb.png", folder / "c_bomb.jpg",
             folder / "d_good.png"]
    cv2.imwrite(str(paths[0]), donut(seed=1))
    paths[1].write_bytes(png_zeros(20000, 20000))
    paths[2].write_bytes(jpeg_claiming(20000, 20000))
    cv2.imwrite(str(paths[3]), donut(seed=2))
    return paths


def test_folder_import_skips_bombs_without_decoding(tmp_path: Path) -> None:
    _bomb_files(tmp_path / "images")
    stats, peak = traced_peak_mb(lambda: import_folder(tmp_path / "images", None,
                                                       tmp_path / "out.mcap", BOMB_CAMERA))
    assert (stats.frames_written, stats.wrong_size, stats.unreadable) == (2, 2, 0)
    assert peak < 32, f"{peak:.0f} MB traced: a bomb was decoded"
    code, stderr, peak_mb = appmap_measured(
        "record", "folder", tmp_path / "images", "-o", tmp_path / "cli.mcap",
        "--projection", "catadioptric", "--center", "199.5", "199.5", "--radius-inner", "40",
        "--radius-outer", "190", "--elevation-min", "-45", "--elevation-max", "25")
    assert code == 0 and "2 frames; skipped 0 unreadable, 2 of another size" in stderr, stderr
    assert peak_mb <= PEAK_MB


def test_bob_and_bielefeld_size_their_camera_past_a_bomb(tmp_path: Path) -> None:
    """The first image sizes the camera model when none is given: a bomb there is refused
    before it is decoded and the next image is used."""
    bob = tmp_path / "bob"
    bob.mkdir()
    (bob / "a.png").write_bytes(png_zeros(20000, 20000))
    pano = np.tile(np.linspace(40, 200, 256, dtype=np.uint8), (56, 1))
    cv2.imwrite(str(bob / "b.png"), pano)
    cv2.imwrite(str(bob / "c.png"), pano)
    (bob / "database_entries.csv").write_text(
        "X [mm],Y [mm],Z [mm],Heading [degrees],Filename\n"
        "0,0,0,0,a.png\n100,0,0,0,b.png\n200,0,0,0,c.png\n")
    stats, peak = traced_peak_mb(lambda: import_bob(bob, tmp_path / "bob.mcap",
                                                    elevation_min_deg=-45,
                                                    elevation_max_deg=25))
    assert stats.camera.image_shape == (56, 256)
    assert (stats.frames_written, stats.wrong_size) == (2, 1)
    assert peak < 32

    biele = tmp_path / "biele"
    biele.mkdir()
    (biele / "db.db").write_text("10 0 2 0 0 0.5 28\n")
    (biele / "cv_0_0.pgm").write_bytes(b"P5 20000 20000 255\n" + bytes(1000))
    cv2.imwrite(str(biele / "cv_1_0.pgm"), pano)
    cv2.imwrite(str(biele / "cv_2_0.pgm"), pano)
    stats, peak = traced_peak_mb(lambda: import_bielefeld(biele / "db.db",
                                                          tmp_path / "biele.mcap"))
    assert stats.camera.image_shape == (56, 256)
    assert (stats.frames_written, stats.wrong_size) == (2, 1)
    assert peak < 32


def test_find_mirror_refuses_a_huge_image_before_decoding(tmp_path: Path) -> None:
    for name, data in (("bomb.png", png_zeros(20000, 20000)),
                       ("bomb.jpg", jpeg_claiming(20000, 20000))):
        (tmp_path / name).write_bytes(data)
        code, stderr, peak_mb = appmap_measured("record", "find-mirror", tmp_path / name)
        assert code == 1 and stderr.count("\n") == 1, stderr
        assert "20000x20000, over the limit" in stderr
        assert peak_mb <= PEAK_MB


# --------------------------------------------------------------------------- mutated headers


def _healthy_log(path: Path) -> bytes:
    """A small catadioptric log with uncompressed chunks whose CRCs are zeroed (allowed by the
    specification), so that every field inside a chunk can be mutated and still be read."""
    cam = CameraModel.catadioptric(64, 48, 31.5, 23.5, 4.0, 22.0, -45.0, 25.0)
    with LogWriter(path, chunk_size=8_000, compression=CompressionType.NONE) as w:
        w.add_metadata(METADATA_NAME, cam.to_metadata())
        for i in range(6):
            stamp = 1_000_000_000 + i * 100_000_000
            ok, png = cv2.imencode(".png", donut(cam, seed=i))
            w.write_compressed_image(stamp, png.tobytes(), "png")
            w.write_odometry(stamp, Pose2D(0.1 * i, 0.0, 0.0), with_tf=False)
    data = bytearray(path.read_bytes())
    pos = 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            struct.pack_into("<I", data, pos + 9 + 24, 0)   # chunk CRC: not checked
        pos += 9 + length
    return bytes(data)


def _fields(data: bytes) -> list[tuple[int, int, str]]:
    """(offset, width in bytes, byte order) of the header fields of a log: every record's
    length; a chunk's sizes and compression length; inside chunks, every record's length,
    the string lengths of schemas and channels, a message's channel id, its CDR string and
    sequence length prefixes and, in a PNG frame, the width and height of its IHDR; the
    lengths in metadata records; the footer's summary offsets."""
    out: list[tuple[int, int, str]] = []

    def records(start: int, end: int, inside: bool) -> None:
        pos = start
        while pos + 9 <= end:
            opcode, length = struct.unpack_from("<BQ", data, pos)
            out.append((pos + 1, 8, "<"))
            body = pos + 9
            if opcode == 0x06 and not inside:          # chunk
                (clen,) = struct.unpack_from("<I", data, body + 28)
                out.extend([(body + 16, 8, "<"), (body + 28, 4, "<"), (body + 32 + clen, 8, "<")])
                records(body + 40 + clen, body + length, True)
            elif opcode == 0x03:                       # schema: name length
                out.append((body + 2, 4, "<"))
            elif opcode == 0x04:                       # channel: topic length
                out.append((body + 4, 4, "<"))
            elif opcode == 0x0C:                       # metadata: name, map lengths
                (nlen,) = struct.unpack_from("<I", data, body)
                out.extend([(body, 4, "<"), (body + 4 + nlen, 4, "<")])
            elif opcode == 0x05 and inside:            # message: channel id, CDR prefixes
                out.append((body, 2, "<"))
                cdr = body + 22
                (n,) = struct.unpack_from("<I", data, cdr + 12)
                if data[cdr + 16: cdr + 16 + n] == b"camera\x00":
                    offsets = [cdr + 12]
                    fmt = cdr + 16 + n + (-(16 + n - 4) % 4)
                    (flen,) = struct.unpack_from("<I", data, fmt)
                    seq = fmt + 4 + flen + (-(fmt + 4 + flen - cdr - 4) % 4)
                    offsets += [fmt, seq]
                    out.extend([(o, 4, "<") for o in offsets])
                    out.extend([(seq + 4 + 16, 4, ">"), (seq + 4 + 20, 4, ">")])   # IHDR
                else:
                    out.append((cdr + 12, 4, "<"))
            elif opcode == 0x02:                       # footer
                out.extend([(body, 8, "<"), (body + 8, 8, "<")])
            pos = body + length

    records(8, len(data) - 8, False)
    return out


@pytest.fixture(scope="module")
def healthy(tmp_path_factory) -> tuple[bytes, list[tuple[int, int, str]]]:
    data = _healthy_log(tmp_path_factory.mktemp("h") / "healthy.mcap")
    return data, _fields(data)


_VALUES = st.one_of(st.sampled_from([0, 1, 2, 0x7F, 0xFF, 20000, 0x7FFF, 0xFFFF, 0x7FFFFFFF,
                                     0xFFFFFFFF, 2**63 - 1, 2**64 - 1]),
                    st.integers(0, 2**64 - 1))


@settings(max_examples=80, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(picks=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), _VALUES), min_size=1,
                      max_size=3))
def test_mutated_header_fields_cost_little(healthy, tmp_path: Path, picks) -> None:
    """Any header field of a healthy log set to any value: a clean answer (frames of the
    camera's size, or a project error), in bounded memory and time."""
    data, fields = healthy
    mutated = bytearray(data)
    for where, value in picks:
        offset, width, order = fields[int(where * len(fields))]
        mutated[offset: offset + width] = (value % 2 ** (8 * width)).to_bytes(
            width, "little" if order == "<" else "big")
    path = tmp_path / "mutated.mcap"
    path.write_bytes(bytes(mutated))

    def read() -> list:
        try:
            replay = Replay(path)
            return [f.image.shape for f in replay]
        except AppmapError:
            return []

    start = time.perf_counter()
    shapes, peak = traced_peak_mb(read)
    assert time.perf_counter() - start < 20
    assert all(shape == (48, 64) for shape in shapes)
    assert peak < 24, f"{peak:.1f} MB traced for a {len(data):,}-byte log"
