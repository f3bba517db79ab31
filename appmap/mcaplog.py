"""ROS 2 MCAP logs: the one module that speaks MCAP and CDR (through ``mcap`` and ``rosbags``).

Reading is streaming and fault tolerant: records are taken one at a time from the file, a chunk
that cannot be decompressed or fails its CRC is skipped and counted, and a file cut short (no
footer, a chunk cut in half) yields every message before the cut. Writing follows
CONVENTIONS section 1: profile ``ros2``, CDR messages, ``ros2msg`` schemas from the rosbags
Humble typestore, zstd chunks, summary and indexes, and the rosbag2 channel metadata keys.
Each message is flushed to the operating system as its chunk completes, so a recorder killed
mid-run leaves every finished chunk readable.
"""

from __future__ import annotations

import io
import logging
import math
import os
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import (
    Channel, Chunk, Footer, Message, MessageIndex, Metadata, Schema, Statistics,
)
from mcap.opcode import Opcode
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

from appmap.errors import LogError
from appmap.records import Pose2D

__all__ = [
    "IMAGE", "COMPRESSED_IMAGE", "ODOMETRY", "POSE_STAMPED", "TF", "DEFAULT_TOPICS",
    "ChannelInfo", "Damage", "LogScanner", "LogWriter", "decode", "ros_type",
    "yaw_from_quaternion",
    "pose_of", "decode_pose", "scan_summary",
]

log = logging.getLogger(__name__)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"

DEFAULT_TOPICS = {
    IMAGE: "/camera/omni/image_raw",
    COMPRESSED_IMAGE: "/camera/omni/image_raw/compressed",
    ODOMETRY: "/odom",
    POSE_STAMPED: "/ground_truth/pose",
    TF: "/tf",
}

_TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)

# rosbag2's serialization of a reliable, volatile, keep-last QoS profile (what `ros2 bag record`
# writes for an ordinary sensor publisher).
_QOS_YAML = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)


def normalize_type(name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (other tools sometimes drop the ``msg`` part)."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    id: int
    topic: str
    msgtype: str
    message_encoding: str


@dataclass(slots=True)
class Damage:
    """What a read could not recover, filled in as the file is scanned."""

    corrupt_chunks: int = 0
    lost_messages: int = 0
    truncated: bool = False
    unreadable_bytes: int = 0
    undecodable: Counter = field(default_factory=Counter)

    @property
    def any(self) -> bool:
        return bool(self.corrupt_chunks or self.truncated or self.undecodable)

    def describe(self) -> str:
        parts = []
        if self.truncated:
            parts.append(f"the log is cut short: its last {self.unreadable_bytes} bytes "
                         "(an incomplete chunk or summary) could not be read")
        if self.corrupt_chunks:
            parts.append(f"{self.corrupt_chunks} corrupt chunk(s) skipped, "
                         f"{self.lost_messages} message(s) lost")
        for topic, n in sorted(self.undecodable.items()):
            parts.append(f"{n} message(s) on {topic} could not be deserialized")
        return "; ".join(parts)


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame  # optional: only logs written by other tools use it
        return lz4.frame.decompress(chunk.data)
    raise McapError(f"unsupported chunk compression {chunk.compression!r}")


class LogScanner:
    """Streams the messages of one MCAP file, surviving truncation and corrupt chunks.

    Iterate :meth:`messages`; schemas, channels and metadata records become known as they are
    met (``channels``, ``metadata``), and :attr:`damage` tells what was lost.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise LogError(f"no such log file: {self.path}")
        if self.path.is_dir():
            raise LogError(f"{self.path} is a folder; give the .mcap file inside it")
        size = self.path.stat().st_size
        if size == 0:
            raise LogError(f"{self.path} is empty (0 bytes): record the log again")
        with self.path.open("rb") as fh:
            magic = fh.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise LogError(f"{self.path} is not an MCAP file (its first bytes are not the MCAP "
                           "magic); give a ROS 2 .mcap log")
        self.size = size
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.raw_channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.statistics: Statistics | None = None
        self.damage = Damage()
        self.complete = False

    def _add_channel(self, record: Channel) -> None:
        schema = self.schemas.get(record.schema_id)
        msgtype = normalize_type(schema.name) if schema else ""
        self.raw_channels[record.id] = record
        self.channels[record.id] = ChannelInfo(record.id, record.topic, msgtype,
                                               record.message_encoding)

    def messages(self, channel_ids: set[int] | None = None
                 ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        """Yield (channel, log_time_ns, publish_time_ns, data) in file order.

        ``channel_ids`` limits the messages yielded (all records are still scanned so that
        channels and metadata are known). Each call rescans the file from the start and
        resets :attr:`damage`.
        """
        self.damage = Damage()
        lost_chunk_pending = False
        with self.path.open("rb") as fh:
            reader = StreamReader(fh, emit_chunks=True, record_size_limit=1 << 31)
            records = reader.records
            good_end = 8
            while True:
                try:
                    record = next(records)
                    good_end = fh.tell()
                except StopIteration:
                    self.complete = True
                    break
                except (EndOfFile, RecordLengthLimitExceeded, ValueError, McapError,
                        UnicodeDecodeError, OSError, MemoryError) as exc:
                    self.damage.truncated = True
                    self.damage.unreadable_bytes = max(0, self.size - good_end)
                    log.debug("scan stopped after byte %d: %r", good_end, exc)
                    break
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk_checked(record)
                    except Exception as exc:  # noqa: BLE001 - any failure means this chunk is lost
                        log.debug("corrupt chunk: %r", exc)
                        self.damage.corrupt_chunks += 1
                        lost_chunk_pending = True
                        continue
                    lost_chunk_pending = False
                    for item in inner:
                        yield from self._handle(item, channel_ids)
                elif isinstance(record, MessageIndex):
                    if lost_chunk_pending:
                        self.damage.lost_messages += len(record.records)
                else:
                    lost_chunk_pending = False
                    yield from self._handle(record, channel_ids)
                    if isinstance(record, Footer):
                        self.complete = True
                        break

    def _handle(self, record: Any, channel_ids: set[int] | None
                ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        if isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                return
            if channel_ids is None or record.channel_id in channel_ids:
                yield channel, record.log_time, record.publish_time, record.data
        elif isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                self._add_channel(record)
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Statistics):
            self.statistics = record


def breakup_chunk_checked(chunk: Chunk) -> list[Any]:
    """The records inside a chunk, after decompression and a CRC check."""
    import zlib
    data = _decompress(chunk)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    return _chunk_records(data)


_RECORD_HEADER = struct.Struct("<BQ")        # opcode, length
_MESSAGE_HEADER = struct.Struct("<HIQQ")     # channel id, sequence, log time, publish time


def _chunk_records(data: bytes) -> list[Any]:
    """The Schema, Channel and Message records of a decompressed chunk, in order.

    Message headers are unpacked here in one call each: the ``mcap`` library reads every
    field through a stream object, which made parsing the larger part of a log scan. Schemas
    and channels (a few per log) go through the library's readers.
    """
    records: list[Any] = []
    unpack_record = _RECORD_HEADER.unpack_from
    unpack_message = _MESSAGE_HEADER.unpack_from
    pos, end = 0, len(data)
    while pos < end:
        if pos + 9 > end:
            raise McapError(f"record header cut short at byte {pos} of a chunk")
        opcode, length = unpack_record(data, pos)
        start = pos + 9
        stop = start + length
        if stop > end:
            raise McapError(f"record at byte {pos} runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise McapError(f"message record of {length} bytes at byte {pos} of a chunk")
            channel_id, sequence, log_time, publish_time = unpack_message(data, start)
            records.append(Message(channel_id=channel_id, log_time=log_time,
                                   data=data[start + 22:stop], publish_time=publish_time,
                                   sequence=sequence))
        elif opcode == Opcode.CHANNEL or opcode == Opcode.SCHEMA:
            kind = Channel if opcode == Opcode.CHANNEL else Schema
            records.append(kind.read(ReadDataStream(io.BytesIO(data[start:stop]))))
        pos = stop
    return records


def ros_type(msgtype: str) -> Any:
    """The message class of a ROS 2 Humble type, e.g. ``ros_type(IMAGE)(...)``."""
    return _TYPESTORE.types[msgtype]


def decode(msgtype: str, data: bytes) -> Any:
    """Deserialize CDR ``data`` of a ROS 2 type known to the Humble typestore."""
    return _TYPESTORE.deserialize_cdr(data, msgtype)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Rotation about +z (radians) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_of(msgtype: str, msg: Any) -> Pose2D | None:
    """The planar pose in an Odometry or PoseStamped message; None when not finite."""
    pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
    p, q = pose.position, pose.orientation
    return _planar(p.x, p.y, q.x, q.y, q.z, q.w)


def _planar(px: float, py: float, qx: float, qy: float, qz: float, qw: float) -> Pose2D | None:
    if not all(math.isfinite(v) for v in (px, py, qx, qy, qz, qw)):
        return None
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if norm < 1e-9:
        return None
    return Pose2D(float(px), float(py), yaw_from_quaternion(qx, qy, qz, qw))


_CDR_LE = b"\x00\x01\x00\x00"
_POSE_DOUBLES = struct.Struct("<3d4d")  # position x y z, orientation x y z w


def _skip_string(data: bytes, pos: int) -> int:
    """Offset after a CDR string starting (4-aligned, relative to byte 4) at ``pos``."""
    pos += -(pos - 4) % 4
    (length,) = struct.unpack_from("<I", data, pos)
    return pos + 4 + length


def decode_pose(msgtype: str, data: bytes) -> Pose2D | None:
    """The planar pose of a CDR-encoded Odometry or PoseStamped message.

    Little-endian CDR is read straight from the bytes (header stamp, frame id, the child frame
    id of an Odometry, then the seven doubles of the pose): a tenth of the cost of a full
    deserialization, which made the larger part of a log's first pass. Anything else goes
    through rosbags (:func:`decode` and :func:`pose_of`), which raises on malformed data.
    """
    try:
        if data[:4] == _CDR_LE:
            pos = _skip_string(data, 12)               # after stamp (8 bytes) + frame_id
            if msgtype == ODOMETRY:
                pos = _skip_string(data, pos)          # child_frame_id
            pos += -(pos - 4) % 8
            # a message cut short anywhere is left to rosbags (which refuses it): an Odometry
            # has its pose covariance and twist (78 doubles) after the pose
            if pos + (56 + 78 * 8 if msgtype == ODOMETRY else 56) <= len(data):
                px, py, _, qx, qy, qz, qw = _POSE_DOUBLES.unpack_from(data, pos)
                return _planar(px, py, qx, qy, qz, qw)
    except struct.error:
        pass
    return pose_of(msgtype, decode(msgtype, data))


def scan_summary(path: str | Path) -> tuple[LogScanner, Counter, int, int]:
    """Scan a whole log: (scanner, message count per channel id, first and last log time)."""
    scanner = LogScanner(path)
    counts: Counter = Counter()
    first, last = None, None
    for channel, log_time, _, _ in scanner.messages():
        counts[channel.id] += 1
        first = log_time if first is None else min(first, log_time)
        last = log_time if last is None else max(last, log_time)
    return scanner, counts, first or 0, last or 0


# --------------------------------------------------------------------------- writing


def _stamp(stamp_ns: int) -> Any:
    Time = _TYPESTORE.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def _header(stamp_ns: int, frame_id: str) -> Any:
    Header = _TYPESTORE.types["std_msgs/msg/Header"]
    return Header(stamp=_stamp(stamp_ns), frame_id=frame_id)


def _quaternion(yaw_rad: float) -> Any:
    Quaternion = _TYPESTORE.types["geometry_msgs/msg/Quaternion"]
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def _pose(pose: Pose2D) -> Any:
    T = _TYPESTORE.types
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(pose.x), y=float(pose.y), z=0.0),
        orientation=_quaternion(pose.yaw_rad))


class LogWriter:
    """Writes a ROS 2 MCAP log (CONVENTIONS section 1).

    Use as a context manager; :meth:`close` writes the summary. Messages are written with
    ``log_time = publish_time = header.stamp``.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20,
                 compression: CompressionType = CompressionType.ZSTD,
                 fsync_every_chunk: bool = False) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO = self.path.open("wb")
        except OSError as exc:
            raise LogError(f"cannot write {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile="ros2", library="appmap")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: Counter = Counter()
        self._fsync = fsync_every_chunk
        self._last_size = 0
        self.messages_written = 0
        self.closed = False

    # -- low level, also used to copy messages from another log
    def schema_id(self, msgtype: str, data: bytes | None = None, encoding: str = "ros2msg") -> int:
        if msgtype not in self._schemas:
            if data is None:
                text, _ = _TYPESTORE.generate_msgdef(msgtype, ros_version=2)
                data = text.encode()
            self._schemas[msgtype] = self._writer.register_schema(msgtype, encoding, data)
        return self._schemas[msgtype]

    def channel_id(self, topic: str, msgtype: str, metadata: dict[str, str] | None = None,
                   schema_data: bytes | None = None, message_encoding: str = "cdr") -> int:
        if topic not in self._channels:
            if metadata is None:
                metadata = {"offered_qos_profiles": _QOS_YAML,
                            "topic_type_hash": _TYPESTORE.hash_rihs01(msgtype)}
            self._channels[topic] = self._writer.register_channel(
                topic, message_encoding, self.schema_id(msgtype, schema_data), metadata)
        return self._channels[topic]

    def write_raw(self, channel: int, stamp_ns: int, data: bytes,
                  publish_time_ns: int | None = None) -> None:
        self._sequence[channel] += 1
        self._writer.add_message(channel, log_time=int(stamp_ns), data=data,
                                 publish_time=int(stamp_ns if publish_time_ns is None
                                                  else publish_time_ns),
                                 sequence=self._sequence[channel])
        self.messages_written += 1
        # push completed chunks to the OS at once so a kill loses only the open chunk
        self._fh.flush()
        if self._fsync:
            size = self._fh.tell()
            if size != self._last_size:
                os.fsync(self._fh.fileno())
                self._last_size = size

    def write_message(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        data = _TYPESTORE.serialize_cdr(msg, msgtype)
        self.write_raw(self.channel_id(topic, msgtype), stamp_ns, bytes(data))

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        self._fh.flush()

    # -- the project's message kinds
    def write_image(self, stamp_ns: int, image: np.ndarray, topic: str | None = None,
                    frame_id: str = "camera") -> None:
        from appmap.imagecodec import encode_raw
        encoding, step, data = encode_raw(image)
        Image = _TYPESTORE.types[IMAGE]
        msg = Image(header=_header(stamp_ns, frame_id), height=image.shape[0],
                    width=image.shape[1], encoding=encoding, is_bigendian=0, step=step,
                    data=np.frombuffer(data, dtype=np.uint8))
        self.write_message(topic or DEFAULT_TOPICS[IMAGE], IMAGE, stamp_ns, msg)

    def write_compressed_image(self, stamp_ns: int, data: bytes, fmt: str,
                               topic: str | None = None, frame_id: str = "camera") -> None:
        CompressedImage = _TYPESTORE.types[COMPRESSED_IMAGE]
        msg = CompressedImage(header=_header(stamp_ns, frame_id), format=fmt,
                              data=np.frombuffer(data, dtype=np.uint8))
        self.write_message(topic or DEFAULT_TOPICS[COMPRESSED_IMAGE], COMPRESSED_IMAGE,
                           stamp_ns, msg)

    def write_odometry(self, stamp_ns: int, pose: Pose2D, topic: str | None = None,
                       with_tf: bool = True) -> None:
        T = _TYPESTORE.types
        cov = np.zeros(36, dtype=np.float64)
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msg = T[ODOMETRY](
            header=_header(stamp_ns, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(pose), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov))
        self.write_message(topic or DEFAULT_TOPICS[ODOMETRY], ODOMETRY, stamp_ns, msg)
        if with_tf:
            tf = T["geometry_msgs/msg/TransformStamped"](
                header=_header(stamp_ns, "odom"), child_frame_id="base_link",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=float(pose.x), y=float(pose.y),
                                                               z=0.0),
                    rotation=_quaternion(pose.yaw_rad)))
            self.write_message(DEFAULT_TOPICS[TF], TF, stamp_ns, T[TF](transforms=[tf]))

    def write_truth(self, stamp_ns: int, pose: Pose2D, topic: str | None = None) -> None:
        msg = _TYPESTORE.types[POSE_STAMPED](header=_header(stamp_ns, "map"), pose=_pose(pose))
        self.write_message(topic or DEFAULT_TOPICS[POSE_STAMPED], POSE_STAMPED, stamp_ns, msg)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
