"""Hostile inputs, built on the fly (nothing is shipped as a binary): image bombs, images whose
headers lie, and logs that claim more than they hold.

Used by ``tests/log/test_hostile.py`` and by ``benchmarks/bench_hostile.py``. Every builder is cheap
in time and memory: a 20000 x 20000 PNG of zeros is assembled from one compressed block
repeated, never from 400 MB of pixels.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import zlib
from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.log.writer import LogWriter
from appmap.records import Pose2D

__all__ = ["BOMB_CAMERA", "png_zeros", "jpeg_claiming", "donut", "bomb_log", "lying_cdr_log",
           "many_channels_log", "metadata_log", "lying_chunk_log", "run_measured"]

# the catadioptric 400 x 400 camera of the image-bomb log
BOMB_CAMERA = CameraModel.catadioptric(400, 400, 199.5, 199.5, 40.0, 190.0, -45.0, 25.0)


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))


def png_zeros(width: int, height: int) -> bytes:
    """A valid 8-bit grey PNG of ``width`` x ``height`` zeros (about 1 KB per MB of pixels).

    The zlib stream is one full-flushed compressed block of 1 MiB of zeros repeated (a full
    flush resets the compressor, so each block compresses to the same bytes), closed by an
    empty final block and the Adler-32 of ``n`` zero bytes, which is ``(n mod 65521) << 16 | 1``.
    """
    total = (width + 1) * height          # a filter byte (0) before every row
    block = 1 << 20
    comp = zlib.compressobj(9)
    n, rest = divmod(total, block)
    parts = []
    if n:   # the first block carries the zlib header, the others are all alike
        parts.append(comp.compress(bytes(block)) + comp.flush(zlib.Z_FULL_FLUSH))
    if n > 1:
        parts += [comp.compress(bytes(block)) + comp.flush(zlib.Z_FULL_FLUSH)] * (n - 1)
    if rest:
        parts.append(comp.compress(bytes(rest)) + comp.flush(zlib.Z_FULL_FLUSH))
    parts.append(b"\x03\x00" + struct.pack(">I", ((total % 65521) << 16) | 1))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr)
            + _png_chunk(b"IDAT", b"".join(parts)) + _png_chunk(b"IEND", b""))


def jpeg_claiming(width: int, height: int) -> bytes:
    """A 16 x 16 JPEG (about 300 bytes) whose frame header claims ``width`` x ``height``:
    libjpeg decodes it to a full-size image, the missing data padded ("premature end")."""
    ok, buf = cv2.imencode(".jpg", np.zeros((16, 16), np.uint8))
    assert ok
    data = bytearray(buf.tobytes())
    pos = 2
    while data[pos] == 0xFF:
        marker = data[pos + 1]
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if 0xC0 <= marker <= 0xC2:
            struct.pack_into(">HH", data, pos + 5, height, width)
            return bytes(data)
        pos += 2 + length
    raise AssertionError("no SOF marker in OpenCV's JPEG")


def donut(camera: CameraModel = BOMB_CAMERA, seed: int = 0) -> np.ndarray:
    """A catadioptric-looking grey frame: smooth texture on the mirror ring, dark elsewhere."""
    rng = np.random.default_rng(seed)
    h, w = camera.image_shape
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 4.0)
    texture = cv2.normalize(texture, None, 60, 230, cv2.NORM_MINMAX)
    yy, xx = np.mgrid[0:h, 0:w]
    r = np.hypot(xx - camera.center_x, yy - camera.center_y)
    ring = (r >= camera.radius_inner) & (r <= camera.radius_outer)
    return np.where(ring, texture, 10).astype(np.uint8)


def bomb_log(path: Path, frames: int = 6, bomb: str = "png", side: int = 20000,
             good_every: int = 2, extra_metadata: list[int] = ()) -> Path:
    """The issue's image-bomb log: a catadioptric 400 x 400 PNG log whose every other frame
    is a ``side`` x ``side`` bomb (``"png"``: zeros, ``"jpeg"``: a small JPEG claiming that
    size), with odometry. ``good_every``: 1, no bombs; 0, bombs only. ``extra_metadata``: the
    sizes (bytes) of metadata records written after the camera record."""
    bomb_bytes = png_zeros(side, side) if bomb == "png" else jpeg_claiming(side, side)
    fmt = "png" if bomb == "png" else "jpeg"
    with LogWriter(path) as writer:
        writer.add_metadata(METADATA_NAME, BOMB_CAMERA.to_metadata())
        for i, size in enumerate(extra_metadata):
            writer.add_metadata(f"hostile.{i}", {"value": "x" * size})
        for i in range(frames):
            stamp = 1_000_000_000 + i * 100_000_000
            if good_every and i % good_every == 0:
                ok, buf = cv2.imencode(".png", donut(seed=i))
                writer.write_compressed_image(stamp, buf.tobytes(), "png")
            else:
                writer.write_compressed_image(stamp, bomb_bytes, fmt)
            writer.write_odometry(stamp, Pose2D(0.1 * i, 0.0, math.radians(3 * i)))
    return path


# Runs the command given to it and prints its exit status and peak RSS (kB). The kernel counts
# in a child's peak the memory of the process it was spawned from (until its exec), so the
# command is spawned from this small launcher (about 10 MB), never from the caller.
_LAUNCHER = """import os, subprocess, sys
child = subprocess.Popen(sys.argv[1:], stdout=sys.stderr)
_, status, usage = os.wait4(child.pid, 0)
print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)
"""


def run_measured(cmd: list[str], env: dict[str, str] | None = None, timeout: float = 120
                 ) -> tuple[int, str, float, float]:
    """Run ``cmd``: (exit status, its output (stderr and stdout, the summary, together), peak
    resident memory of ``cmd`` in MB, wall seconds).

    The peak is ``ru_maxrss`` of ``cmd`` from ``os.wait4``, in a launcher process of its own
    (its count includes up to the launcher's own 10 MB). A command still running after
    ``timeout`` is killed (``TimeoutError``).
    """
    import signal
    import sys
    import time
    start = time.perf_counter()
    launcher = subprocess.Popen([sys.executable, "-c", _LAUNCHER, *cmd], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env=env, start_new_session=True)
    try:
        out, err = launcher.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        os.killpg(launcher.pid, signal.SIGKILL)   # the launcher and the command
        launcher.communicate()
        raise TimeoutError(f"{cmd} ran for more than {timeout} s") from exc
    code, peak_kb = (int(v) for v in out.split())
    return code, err.decode(errors="replace"), peak_kb / 1024, time.perf_counter() - start


# --------------------------------------------------------------------------- lying logs


def _cdr_length_offsets(data: bytes, strings: int) -> list[int]:
    """Offsets of the length prefixes of the first ``strings`` strings after a Header's stamp
    (CDR: a 4-byte encapsulation header, the stamp, then 4-aligned length-prefixed strings),
    and of the sequence length after them."""
    offsets, pos = [], 12
    for _ in range(strings):
        offsets.append(pos)
        (length,) = struct.unpack_from("<I", data, pos)
        pos += 4 + length
        pos += -(pos - 4) % 4
    offsets.append(pos)
    return offsets


def lying_cdr_log(path: Path, good: int = 3) -> Path:
    """``good`` healthy PNG frames, each followed by CompressedImage messages whose frame_id,
    format or data length prefix claims 2^32 - 1 bytes, and an Odometry whose child_frame_id
    does."""
    from appmap.log import ros
    topic = ros.DEFAULT_TOPICS[ros.COMPRESSED_IMAGE]
    ok, png = cv2.imencode(".png", donut(seed=0))
    healthy = ros.serialize(ros.compressed_image_message(0, png.tobytes(), "png"),
                            ros.COMPRESSED_IMAGE)
    with LogWriter(path) as writer:
        writer.add_metadata(METADATA_NAME, BOMB_CAMERA.to_metadata())
        stamp = 1_000_000_000
        for i in range(good):
            writer.write_compressed_image(stamp, png.tobytes(), "png")
            writer.write_odometry(stamp, Pose2D(0.1 * i, 0.0, 0.0), with_tf=False)
            for offset in _cdr_length_offsets(healthy, 2):   # frame_id, format, data
                stamp += 10_000_000
                bad = bytearray(healthy)
                struct.pack_into("<I", bad, offset, 0xFFFFFFFF)
                writer.write_raw(writer.channel_id(topic, ros.COMPRESSED_IMAGE), stamp,
                                 bytes(bad))
            odom = bytearray(_odometry_cdr(stamp))
            struct.pack_into("<I", odom, _cdr_length_offsets(bytes(odom), 1)[1], 0x7FFFFFFF)
            writer.write_raw(writer.channel_id(ros.DEFAULT_TOPICS[ros.ODOMETRY], ros.ODOMETRY),
                             stamp, bytes(odom))
            stamp += 100_000_000
    return path


def _odometry_cdr(stamp: int) -> bytes:
    from appmap.log import ros
    return ros.serialize(ros.odometry_message(stamp, Pose2D(0.0, 0.0, 0.0)), ros.ODOMETRY)


def many_channels_log(path: Path, channels: int, schemas: int = 0) -> Path:
    """The three-frame image-bomb log's healthy frames, then ``channels`` more channels (one
    message each) and ``schemas`` more schemas, all defined after the frames' channel."""
    from mcap.writer import Writer
    bomb_log(path, frames=3, good_every=1)
    frames = path.read_bytes()
    from appmap.log.scan import LogScanner
    scanner = LogScanner(path)
    kept = [(ch.topic, ch.msgtype, log_time, data)
            for ch, log_time, _, data in scanner.messages()]
    with path.open("wb") as fh:
        writer = Writer(fh, chunk_size=1 << 20)
        writer.start(profile="ros2", library="hostile")
        writer.add_metadata(METADATA_NAME, BOMB_CAMERA.to_metadata())
        ids: dict[str, int] = {}
        for topic, msgtype, log_time, data in kept:
            if topic not in ids:
                schema = writer.register_schema(msgtype, "ros2msg", b"")
                ids[topic] = writer.register_channel(topic, "cdr", schema, {})
            writer.add_message(ids[topic], log_time=log_time, data=data, publish_time=log_time)
        for i in range(schemas):
            writer.register_schema(f"hostile/msg/Type{i}", "ros2msg", b"")
        junk = writer.register_schema("std_msgs/msg/Empty", "ros2msg", b"")
        for i in range(channels):
            channel = writer.register_channel(f"/junk/{i}", "cdr", junk, {})
            writer.add_message(channel, log_time=2_000_000_000 + i, data=b"\x00\x01\x00\x00",
                               publish_time=2_000_000_000 + i)
        writer.finish()
    del frames
    return path


def metadata_log(path: Path, records: list[int]) -> Path:
    """The image-bomb log's three healthy frames with metadata records of the given sizes
    (bytes of value each) written after the camera record."""
    bomb_log(path, frames=3, good_every=1, extra_metadata=records)
    return path


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _mcap_string(text: bytes) -> bytes:
    return struct.pack("<I", len(text)) + text


def lying_chunk_log(path: Path, compression: str, claimed: int, actual: int) -> Path:
    """A hand-built MCAP: one healthy chunk (a channel and three messages), then a chunk that
    says ``claimed`` bytes uncompressed and decompresses to ``actual`` bytes of zeros (zstd
    with the true size in its frame header, or lz4), then a data end and a footer."""
    import lz4.frame
    import zstandard
    schema = _record(0x03, struct.pack("<H", 1) + _mcap_string(b"std_msgs/msg/Empty")
                     + _mcap_string(b"ros2msg") + _mcap_string(b""))
    channel = _record(0x04, struct.pack("<HH", 1, 1) + _mcap_string(b"/empty")
                      + _mcap_string(b"cdr") + struct.pack("<I", 0))
    messages = b"".join(_record(0x05, struct.pack("<HIQQ", 1, i, 10 + i, 10 + i)
                                + b"\x00\x01\x00\x00") for i in range(3))

    def chunk(records: bytes, kind: str, size: int, crc: int) -> bytes:
        data = (zstandard.ZstdCompressor().compress(records) if kind == "zstd"
                else lz4.frame.compress(records) if kind == "lz4" else records)
        return _record(0x06, struct.pack("<QQQI", 10, 20, size, crc) + _mcap_string(kind.encode())
                       + struct.pack("<Q", len(data)) + data)

    healthy = schema + channel + messages
    lying = chunk(bytes(actual), compression, claimed, 0)
    header = _record(0x01, _mcap_string(b"ros2") + _mcap_string(b"hostile"))
    body = (b"\x89MCAP0\r\n" + header + chunk(healthy, "zstd", len(healthy), zlib.crc32(healthy))
            + lying + _record(0x0F, struct.pack("<I", 0)))
    path.write_bytes(body + _record(0x02, struct.pack("<QQI", 0, 0, 0)) + b"\x89MCAP0\r\n")
    return path
