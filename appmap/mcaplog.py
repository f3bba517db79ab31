"""ROS 2 MCAP logs: the one module that speaks MCAP and CDR (through ``mcap`` and ``rosbags``).

Reading is streaming and fault tolerant: records are taken one at a time from the file, a chunk
that cannot be decompressed or fails its CRC is skipped and counted, a damaged record header
(opcode or length) makes the scan resynchronise on the next record that holds up, and a file
cut short (no footer, a chunk cut in half) yields every message before the cut. Writing follows
CONVENTIONS section 1: profile ``ros2``, CDR messages, ``ros2msg`` schemas from the rosbags
Humble typestore, zstd chunks, summary and indexes, and the rosbag2 channel metadata keys.
Each message is flushed to the operating system as its chunk completes, so a recorder killed
mid-run leaves every finished chunk readable.

What a log may claim is bounded, so that a small hostile file cannot cost much memory: a
message over ``max_message_bytes`` (:data:`MAX_MESSAGE_BYTES` by default) is skipped, a chunk
over that plus 64 MiB uncompressed is skipped unopened (a writer closes a chunk once it passes
its target size, a few MiB in every tool, so a chunk holds at most that and one message), a
compressed chunk must not decompress to more than its header says, and the channels, schemas
and metadata kept are limited in number and bytes. Each refusal is counted in :class:`Damage`
with its reason; the rest of the log is read. CDR string and sequence lengths are checked
against the message by rosbags (:func:`undecodable_reason` names them).
"""

from __future__ import annotations

import bisect
import io
import logging
import math
import os
import re
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Header, Message,
    Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

from appmap.errors import LogError
from appmap.records import Pose2D

__all__ = [
    "IMAGE", "COMPRESSED_IMAGE", "ODOMETRY", "POSE_STAMPED", "TF", "DEFAULT_TOPICS",
    "ChannelInfo", "Damage", "LogScanner", "LogWriter", "decode", "ros_type",
    "yaw_from_quaternion", "undecodable_reason", "MAX_MESSAGE_BYTES",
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

#: The largest message read (bytes); a larger one is skipped and counted. An uncompressed RGB
#: frame of ``appmap.camera.MAX_FRAME_PIXELS`` (96 MiB) fits.
MAX_MESSAGE_BYTES = 128 << 20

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
    damaged_regions: int = 0    # stretches of bytes skipped to resynchronise on a record
    skipped_bytes: int = 0
    repaired_chunks: int = 0    # chunks read whole despite a damaged opcode or length field
    orphan_messages: int = 0    # messages whose channel's definition was lost or refused
    # what the log claimed past the reader's limits (refused, the rest of the log read)
    max_message_bytes: int = MAX_MESSAGE_BYTES
    oversized_messages: int = 0
    oversized_chunks: int = 0
    refused_definitions: int = 0   # channel and schema records past the limits
    refused_metadata: int = 0      # metadata records past the limits

    @property
    def any(self) -> bool:
        return bool(self.corrupt_chunks or self.truncated or self.undecodable
                    or self.damaged_regions or self.repaired_chunks or self.orphan_messages
                    or self.oversized_messages or self.oversized_chunks
                    or self.refused_definitions or self.refused_metadata)

    def describe(self) -> str:
        parts = []
        if self.truncated:
            parts.append(f"the log is cut short: its last {self.unreadable_bytes} bytes "
                         "(an incomplete chunk or summary) could not be read")
        lost = []
        if self.corrupt_chunks:
            lost.append(f"{self.corrupt_chunks} corrupt chunk(s) skipped")
        if self.damaged_regions:
            lost.append(f"{self.damaged_regions} damaged region(s) of {self.skipped_bytes} "
                        "bytes skipped")
        limit_mib = self.max_message_bytes / 2**20
        if self.oversized_chunks:
            lost.append(f"{self.oversized_chunks} chunk(s) over "
                        f"{limit_mib + _CHUNK_SLACK / 2**20:g} MiB uncompressed skipped")
        if lost:
            parts.append(", ".join(lost) + f", {self.lost_messages} message(s) lost")
        if self.oversized_messages:
            parts.append(f"{self.oversized_messages} message(s) over the limit of "
                         f"{limit_mib:g} MiB skipped")
        if self.refused_definitions:
            parts.append(f"{self.refused_definitions} channel or schema record(s) ignored: past "
                         f"the limit of {_MAX_CHANNELS} channels, {_MAX_SCHEMAS} schemas or "
                         f"{_MAX_DEFINITION_BYTES >> 20} MiB of them")
        if self.refused_metadata:
            parts.append(f"{self.refused_metadata} metadata record(s) ignored: over "
                         f"{_MAX_METADATA_RECORD >> 20} MiB each or "
                         f"{_MAX_METADATA_BYTES >> 20} MiB in all")
        if self.orphan_messages:
            parts.append(f"{self.orphan_messages} message(s) skipped: their channel's "
                         "definition was lost with a damaged chunk or ignored")
        if self.repaired_chunks:
            parts.append(f"{self.repaired_chunks} chunk(s) with a damaged record header "
                         "read whole (CRC checked)")
        for topic, n in sorted(self.undecodable.items()):
            parts.append(f"{n} message(s) on {topic} could not be deserialized")
        return "; ".join(parts)


def _decompress(chunk: Chunk) -> bytes:
    """The records of a chunk, never more bytes than its ``uncompressed_size`` says."""
    size = chunk.uncompressed_size
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "zstd":
        # zstandard sizes its output by the frame's own content size when it has one, and
        # ignores max_output_size then: a frame claiming more than the chunk is refused
        claimed = zstandard.frame_content_size(chunk.data)
        if claimed not in (-1, size):
            raise McapError(f"zstd frame of {claimed} bytes in a chunk of {size}")
        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=size)
    if chunk.compression == "lz4":
        import lz4.frame  # optional: only logs written by other tools use it
        out = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
        if len(out) > size:
            raise McapError(f"lz4 data decompresses to more than the chunk's {size} bytes")
        return out
    raise McapError(f"unsupported chunk compression {chunk.compression!r}")


class LogScanner:
    """Streams the messages of one MCAP file, surviving truncation and corrupt chunks.

    Iterate :meth:`messages`; schemas, channels and metadata records become known as they are
    met (``channels``, ``metadata``), and :attr:`damage` tells what was lost.
    """

    def __init__(self, path: str | Path, *, max_message_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.path = Path(path)
        self.max_message_bytes = int(max_message_bytes)
        self.max_chunk_bytes = self.max_message_bytes + _CHUNK_SLACK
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
        self._metadata_sizes: dict[str, int] = {}   # what each kept record is counted for
        self._metadata_bytes = 0
        self._definition_bytes = 0
        self._refused: set[tuple[bool, int]] = set()   # (is a schema, id) of ignored definitions
        self.statistics: Statistics | None = None
        self.damage = Damage(max_message_bytes=self.max_message_bytes)
        self.complete = False
        self._fh: BinaryIO | None = None
        self._summary_points: list[int] | None = None
        self._summary_records: list[Any] = []
        self._summary_definitions = False
        self._chunked = False
        self._decoded: tuple[int, list[Any]] | None = None
        self._seen = 0

    def _add_channel(self, record: Channel) -> None:
        schema = self.schemas.get(record.schema_id)
        msgtype = normalize_type(schema.name) if schema else ""
        self.raw_channels[record.id] = record
        self.channels[record.id] = ChannelInfo(record.id, record.topic, msgtype,
                                               record.message_encoding)

    def _handle_definition(self, record: Schema | Channel) -> None:
        kept = self.schemas if isinstance(record, Schema) else self.channels
        if record.id in kept:
            return
        if isinstance(record, Schema):
            nbytes = _kept_bytes((record.name, record.encoding, record.data), {})
        else:
            nbytes = _kept_bytes((record.topic, record.message_encoding), record.metadata)
        limit = _MAX_SCHEMAS if isinstance(record, Schema) else _MAX_CHANNELS
        if len(kept) >= limit or self._definition_bytes + nbytes > _MAX_DEFINITION_BYTES:
            # counted once though the summary section repeats it
            self._refused.add((type(record) is Schema, record.id))
            self.damage.refused_definitions = len(self._refused)
            return
        self._definition_bytes += nbytes
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        else:
            self._add_channel(record)

    def _handle_metadata(self, record: Metadata) -> None:
        nbytes = _kept_bytes((record.name,), record.metadata)
        total = self._metadata_bytes - self._metadata_sizes.get(record.name, 0)
        if nbytes > _MAX_METADATA_RECORD or total + nbytes > _MAX_METADATA_BYTES:
            self.damage.refused_metadata += 1
            return
        self._metadata_sizes[record.name] = nbytes
        self._metadata_bytes = total + nbytes
        self.metadata[record.name] = dict(record.metadata)

    def messages(self, channel_ids: set[int] | None = None
                 ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        """Yield (channel, log_time_ns, publish_time_ns, data) in file order.

        ``channel_ids`` limits the messages yielded (all records are still scanned so that
        channels and metadata are known). Each call rescans the file from the start and
        resets :attr:`damage`.

        A record header that does not hold up (unknown opcode, a length past the end of the
        file or disagreeing with the chunk's own fields, a footer that is not at the end) is
        first read as a chunk through its inner fields, kept when its CRC matches; otherwise
        the scan resynchronises on the next record that does hold up (see :meth:`_resync`).
        """
        self.damage = Damage(max_message_bytes=self.max_message_bytes)
        self.complete = False
        self.statistics = None
        self._summary_points = None
        self._summary_records = []
        self._summary_definitions = False   # the summary's schemas and channels were taken
        self._chunked = False   # a chunk was read: messages are not expected outside chunks
        self._decoded = None
        self._seen = 0
        self._refused = set()
        damage = self.damage
        size = self.size
        lost_pending = False   # message indexes from here on belong to a chunk that was lost
        after_chunk = False    # the previous record was a chunk or one of its message indexes
        adrift = False         # resynchronised, and no chunk has been read since
        with self.path.open("rb") as fh:
            self._fh = fh
            pos = 8
            while True:
                fh.seek(pos)
                head = fh.read(9)
                if len(head) < 9:
                    damage.truncated = True
                    damage.unreadable_bytes = size - pos
                    break
                opcode, length = _RECORD_HEADER.unpack(head)
                end = pos + 9 + length
                if opcode == Opcode.CHUNK:
                    outcome = self._chunk_at(pos, length)
                    if outcome is not None:
                        status, records, pos = outcome
                        after_chunk = self._chunked = True
                        adrift = False
                        if records is None:
                            if status == "oversized":
                                damage.oversized_chunks += 1
                            else:
                                damage.corrupt_chunks += 1
                            lost_pending = True
                            continue
                        if status == "repaired":
                            log.debug("chunk with a damaged length field read whole")
                            damage.repaired_chunks += 1
                        lost_pending = False
                        self._seen += sum(1 for item in records if type(item) in _MESSAGES)
                        for item in records:
                            yield from self._handle(item, channel_ids)
                        continue
                elif (opcode in _MIN_LENGTH and length >= _MIN_LENGTH[opcode] and end <= size
                      and self._too_large(opcode, length)):
                    # not read: skipped whole when a record follows it, else taken as damage
                    # (as is a message met adrift in a chunked file; see below)
                    if self._plausible_next(end) and not (
                            opcode == Opcode.MESSAGE and adrift and self._chunked):
                        if opcode == Opcode.MESSAGE:
                            damage.oversized_messages += 1
                            self._seen += 1
                        else:
                            damage.refused_metadata += 1
                        lost_pending = after_chunk = False
                        pos = end
                        continue
                elif (opcode in _MIN_LENGTH and length >= _MIN_LENGTH[opcode] and end <= size):
                    body = fh.read(length)
                    if opcode == Opcode.MESSAGE_INDEX:
                        entries = _index_entries(body)
                        if entries is not None:
                            if not after_chunk:   # a message index always follows its chunk
                                damage.corrupt_chunks += 1
                                lost_pending = after_chunk = True
                            if lost_pending:
                                damage.lost_messages += entries
                            pos = end
                            continue
                    elif opcode == Opcode.FOOTER:
                        if end + 8 == size and fh.read(8) == _MAGIC:
                            self.complete = True
                            break
                    else:
                        record = _parse_record(opcode, body)
                        if type(record) is Message and adrift and self._chunked:
                            record = None   # likely inside a damaged uncompressed chunk
                        elif type(record) is DataEnd:
                            adrift = False
                        if record is not None:
                            lost_pending = after_chunk = False
                            if type(record) is Message:
                                self._seen += 1
                            yield from self._handle(record, channel_ids)
                            pos = end
                            continue
                # this record header does not hold up
                if opcode != Opcode.CHUNK:
                    outcome = self._chunk_at(pos, None)   # a chunk whose opcode was hit?
                    if outcome is not None and outcome[1] is not None:
                        damage.repaired_chunks += 1
                        lost_pending, after_chunk, self._chunked = False, True, True
                        adrift = False
                        records, pos = outcome[1], outcome[2]
                        self._seen += sum(1 for item in records if type(item) in _MESSAGES)
                        for item in records:
                            yield from self._handle(item, channel_ids)
                        continue
                    # opcodes 0x80-0xff are private records, skipped; the others are not in
                    # the specification, so are taken as damage
                    if opcode >= 0x80 and end <= size and self._plausible_next(end):
                        lost_pending = after_chunk = False
                        pos = end
                        continue
                found = self._resync(pos)
                if found is None:
                    log.debug("no readable record after byte %d", pos)
                    damage.truncated = True
                    damage.unreadable_bytes = size - pos
                    break
                log.debug("bytes %d to %d skipped", pos, found)
                damage.damaged_regions += 1
                damage.skipped_bytes += found - pos
                lost_pending = after_chunk = adrift = True
                pos = found
            self._fh = None
        stats = self.statistics
        if (stats is not None
                and (damage.corrupt_chunks or damage.damaged_regions or damage.oversized_chunks)
                and stats.message_count >= self._seen):
            # the summary's count is exact where message indexes may be lost with their chunk
            damage.lost_messages = stats.message_count - self._seen

    def _too_large(self, opcode: int, length: int) -> bool:
        """Whether a record outside chunks is past the limits, and so is not read."""
        if opcode == Opcode.MESSAGE:
            return length - 22 > self.max_message_bytes
        return opcode == Opcode.METADATA and length > _MAX_METADATA_RECORD

    # -- reading records at an offset (the scan seeks before each record it reads)
    def _read_at(self, offset: int, n: int) -> bytes:
        fh = self._fh
        fh.seek(offset)
        return fh.read(n)

    def _chunk_head(self, pos: int) -> _ChunkHead | None:
        """The fields before the records of a chunk whose record starts at ``pos``; None when
        they cannot be a chunk's (unknown compression, impossible sizes)."""
        fixed = self._read_at(pos + 9, _CHUNK_FIXED.size)
        if len(fixed) < _CHUNK_FIXED.size:
            return None
        start, stop, usize, crc, clen = _CHUNK_FIXED.unpack(fixed)
        if clen > 4 or usize > _MAX_UNCOMPRESSED:
            return None
        rest = self._fh.read(clen + 8)
        if len(rest) < clen + 8:
            return None
        try:
            compression = rest[:clen].decode()
        except UnicodeDecodeError:
            return None
        (records_length,) = _U64.unpack_from(rest, clen)
        if compression not in _COMPRESSIONS or records_length > self.size:
            return None
        return _ChunkHead(start, stop, usize, crc, compression, records_length,
                          _CHUNK_FIXED.size + clen + 8)

    def _decode_chunk(self, pos: int, head: _ChunkHead) -> list[Any] | None:
        """The records of the chunk at ``pos`` (CRC checked), or None when it is corrupt."""
        if self._decoded is not None and self._decoded[0] == pos:
            records = self._decoded[1]
            self._decoded = None
            return records
        if head.uncompressed_size > self.max_chunk_bytes:
            return None
        data = self._read_at(pos + 9 + head.header_length, head.records_length)
        if len(data) < head.records_length:
            return None
        chunk = Chunk(compression=head.compression, data=data,
                      message_end_time=head.end_time, message_start_time=head.start_time,
                      uncompressed_crc=head.crc, uncompressed_size=head.uncompressed_size)
        try:
            records = breakup_chunk_checked(chunk, self.max_message_bytes)
        except Exception as exc:  # noqa: BLE001 - any failure means this chunk is lost
            log.debug("corrupt chunk at byte %d: %r", pos, exc)
            return None
        return records

    def _chunk_at(self, pos: int, length: int | None
                  ) -> tuple[str, list[Any] | None, int] | None:
        """The chunk at ``pos``: ("ok" or "repaired", records, next offset), ("corrupt" or
        "oversized", None, next offset) when it is corrupt or over ``max_chunk_bytes`` but its
        extent is sure, or None when it does not hold up.

        ``length`` is the record's length field; None reads the record as a chunk whatever
        its opcode, and keeps it only when a nonzero CRC matches.
        """
        head = self._chunk_head(pos)
        if head is None:
            return None
        inner_end = pos + 9 + head.length
        if inner_end > self.size:
            return None
        if (head.length == length and head.uncompressed_size > self.max_chunk_bytes
                and self._plausible_next(inner_end)):
            return "oversized", None, inner_end   # not opened
        if head.length == length:
            records = self._decode_chunk(pos, head)
            if records is not None:
                return "ok", records, inner_end
            if self._plausible_next(inner_end):
                return "corrupt", None, inner_end
            return None   # the CRC fails and nothing sensible follows: the length is suspect
        # the length field (or the opcode) disagrees with the chunk's own fields
        if not self._plausible_next(inner_end):
            return None
        if length is None and not head.crc:
            return None
        records = self._decode_chunk(pos, head)
        if records is None:
            return None if length is None else ("corrupt", None, inner_end)
        return "repaired", records, inner_end

    def _plausible_next(self, pos: int) -> bool:
        """Whether a record header can start at ``pos`` (or the file ends there, cut short)."""
        if pos > self.size:
            return False
        if self.size - pos < 9:
            return True
        opcode, length = _RECORD_HEADER.unpack(self._read_at(pos, 9))
        return (opcode in _MIN_LENGTH and opcode != Opcode.HEADER
                and _MIN_LENGTH[opcode] <= length < max(self.size, 1 << 36))

    # -- resynchronisation
    def _resync(self, pos: int) -> int | None:
        """The offset of the next record after ``pos`` that holds up, or None.

        When the file has a summary section and the first of its chunk, message-index and
        metadata offsets after ``pos`` holds up (see :meth:`_candidate`), the scan goes on
        there: exact, and immune to record-like bytes inside the damage. Offsets moved by
        inserted bytes fail the check; then, and without a summary, the file is searched
        forward in windows of 1 MiB for a record type byte followed by a length that fits
        in the file, each such place checked by :meth:`_candidate`.
        """
        if self._summary_points is None:
            self._summary_points = self._load_summary_points()
        points = self._summary_points
        after = bisect.bisect_right(points, pos)
        if after < len(points) and self._candidate(points[after]):
            return points[after]
        nonzero = max(1, (self.size.bit_length() + 7) // 8)
        pattern = re.compile(b"[\\x02-\\x0f](?=[\\x00-\\xff]{%d}\\x00{%d})"
                             % (nonzero, 8 - nonzero))
        start = pos + 1
        while start + 9 <= self.size:
            window = self._read_at(start, _WINDOW + 8)
            for match in pattern.finditer(window):
                if match.start() >= _WINDOW:
                    break
                if self._candidate(start + match.start()):
                    return start + match.start()
            start += _WINDOW
        return None

    def _candidate(self, pos: int) -> bool:
        """Whether a record that fits in the file and parses starts at ``pos``, followed by
        another record header (or the end of the file). A chunk must also decompress and
        match its CRC; a footer must close the file."""
        head = self._read_at(pos, 9)
        if len(head) < 9:
            return False
        opcode, length = _RECORD_HEADER.unpack(head)
        end = pos + 9 + length
        if (opcode not in _MIN_LENGTH or opcode == Opcode.HEADER or length < _MIN_LENGTH[opcode]
                or end > self.size):
            return False
        if opcode == Opcode.FOOTER:
            return length == 20 and end + 8 == self.size and self._read_at(end, 8) == _MAGIC
        if opcode == Opcode.CHUNK:
            chunk = self._chunk_head(pos)
            if (chunk is None or chunk.length != length or chunk.start_time > chunk.end_time
                    or not self._plausible_next(end)):
                return False
            records = self._decode_chunk(pos, chunk)
            if records is None:
                return False
            self._decoded = (pos, records)
            return True
        if length > _MAX_SUMMARY or not self._plausible_next(end):
            return False   # (a larger record is passed over: memory stays bounded)
        body = self._read_at(pos + 9, length)
        if opcode == Opcode.MESSAGE_INDEX:
            return _index_entries(body) is not None
        record = _parse_record(opcode, body)
        if isinstance(record, Message):
            # in a chunked file, a message outside chunks is far more likely one inside a
            # damaged or cut chunk stored uncompressed, whose CRC cannot vouch for it
            return not self._chunked and record.channel_id in self.channels
        return record is not None

    def _load_summary_points(self) -> list[int]:
        """Record offsets listed by the summary section, when the footer and the summary's
        CRC hold up: chunks, their message indexes, metadata, attachments, the summary, the
        footer. Empty without a summary."""
        size = self.size
        if size < 8 + 9 + 29 + 8:
            return []
        footer_pos = size - 8 - 29
        tail = self._read_at(footer_pos, 37)
        opcode, length = _RECORD_HEADER.unpack_from(tail)
        if opcode != Opcode.FOOTER or length != 20 or tail[29:] != _MAGIC:
            return []
        summary_start, _, crc = _FOOTER.unpack_from(tail, 9)
        if not 8 < summary_start < footer_pos or footer_pos - summary_start > _MAX_SUMMARY:
            return []
        summary = self._read_at(summary_start, footer_pos - summary_start)
        if crc and zlib.crc32(tail[:25], zlib.crc32(summary)) != crc:
            return []   # damaged, or moved by bytes inserted before it: its offsets are stale
        offsets, self._summary_records = _read_summary(summary)
        points = {footer_pos, summary_start, *offsets}
        return sorted(p for p in points if 8 < p < size)

    def _handle(self, record: Any, channel_ids: set[int] | None
                ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        if isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None and self._fh is not None and not self._summary_definitions:
                # its Channel record may have been lost with a damaged chunk: the summary
                # repeats them all
                self._summary_definitions = True
                if self._summary_points is None:
                    self._summary_points = self._load_summary_points()
                for item in self._summary_records:
                    self._handle_definition(item)
                channel = self.channels.get(record.channel_id)
            if channel is None:
                self.damage.orphan_messages += 1
                return
            if channel_ids is None or record.channel_id in channel_ids:
                yield channel, record.log_time, record.publish_time, record.data
        elif isinstance(record, (Schema, Channel)):
            self._handle_definition(record)
        elif isinstance(record, Metadata):
            self._handle_metadata(record)
        elif isinstance(record, Statistics):
            self.statistics = record
        elif isinstance(record, _Oversized):
            self.damage.oversized_messages += 1


def _kept_bytes(strings: tuple[str | bytes, ...], entries: dict[str, str]) -> int:
    """What keeping a record costs, as counted against the limits: its strings' bytes, plus
    100 bytes for the Python objects of the record and of each of its map entries."""
    return (100 + sum(map(len, strings))
            + sum(100 + len(k) + len(v) for k, v in entries.items()))


def breakup_chunk_checked(chunk: Chunk, max_message_bytes: int = MAX_MESSAGE_BYTES
                          ) -> list[Any]:
    """The records inside a chunk, after decompression and a CRC check."""
    data = _decompress(chunk)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    return _chunk_records(data, max_message_bytes)


@dataclass(frozen=True, slots=True)
class _Oversized:
    """A message record over the size limit, in place of the message."""

    channel_id: int
    length: int


_MESSAGES = (Message, _Oversized)


_RECORD_HEADER = struct.Struct("<BQ")        # opcode, length
_MESSAGE_HEADER = struct.Struct("<HIQQ")     # channel id, sequence, log time, publish time


# --------------------------------------------------------------------------- record layout
# (MCAP specification, https://mcap.dev/spec; the ``mcap`` package's records.py)

_MAGIC = b"\x89MCAP0\r\n"
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_FOOTER = struct.Struct("<QQI")            # summary start, summary offset start, summary CRC
_CHUNK_FIXED = struct.Struct("<QQQII")     # start, end time, uncompressed size, CRC, len(comp.)
_COMPRESSIONS = frozenset({"", "zstd", "lz4"})
_MAX_UNCOMPRESSED = 1 << 32                # a chunk claiming more is taken as damaged
_WINDOW = 1 << 20                          # bytes searched at a time when resynchronising
_MAX_SUMMARY = 64 << 20                    # a larger summary section is not used to resync
_CHUNK_SLACK = 64 << 20                    # a chunk may hold this much besides its largest message
# MCAP ids are 16-bit (65535 channels and schemas); robots publish hundreds of topics
_MAX_CHANNELS = 4096
_MAX_SCHEMAS = 4096
_MAX_DEFINITION_BYTES = 64 << 20           # schema and channel records kept, in all
_MAX_METADATA_RECORD = 1 << 20             # one metadata record (the camera model: 300 bytes)
_MAX_METADATA_BYTES = 16 << 20             # metadata records kept, in all

# the smallest content length of each record type (every field there, strings and maps empty)
_MIN_LENGTH = {
    Opcode.HEADER: 8, Opcode.FOOTER: 20, Opcode.SCHEMA: 14, Opcode.CHANNEL: 16,
    Opcode.MESSAGE: 22, Opcode.CHUNK: 40, Opcode.MESSAGE_INDEX: 6, Opcode.CHUNK_INDEX: 64,
    Opcode.ATTACHMENT: 36, Opcode.ATTACHMENT_INDEX: 48, Opcode.STATISTICS: 46,
    Opcode.METADATA: 8, Opcode.METADATA_INDEX: 20, Opcode.SUMMARY_OFFSET: 17,
    Opcode.DATA_END: 4,
}
_MIN_LENGTH = {int(op): n for op, n in _MIN_LENGTH.items()}
_READERS = {
    Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}


@dataclass(frozen=True, slots=True)
class _ChunkHead:
    """The fields of a chunk record before its records."""

    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    records_length: int
    header_length: int   # bytes of content before the records

    @property
    def length(self) -> int:
        """The record's content length as its own fields give it."""
        return self.header_length + self.records_length


def _parse_record(opcode: int, body: bytes) -> Any:
    """A record outside chunks read from its content; None when it does not parse."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            return Message.read(stream, len(body))
        reader = _READERS.get(opcode)
        return None if reader is None else reader.read(stream)
    except (EndOfFile, McapError, ValueError, UnicodeDecodeError, struct.error, OverflowError,
            MemoryError):
        return None


def _index_entries(body: bytes) -> int | None:
    """The number of messages a message index record lists; None when it is malformed."""
    if len(body) < 6:
        return None
    (nbytes,) = _U32.unpack_from(body, 2)
    if nbytes % 16 or 6 + nbytes > len(body):
        return None
    return nbytes // 16


def _read_summary(summary: bytes) -> tuple[list[int], list[Any]]:
    """The record offsets in the data section named by the index records of a summary
    section, and its Schema and Channel records."""
    points: list[int] = []
    records: list[Any] = []
    pos, end = 0, len(summary)
    while pos + 9 <= end:
        opcode, length = _RECORD_HEADER.unpack_from(summary, pos)
        if pos + 9 + length > end:
            break
        if opcode in (Opcode.CHUNK_INDEX, Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX):
            record = _parse_record(opcode, summary[pos + 9: pos + 9 + length])
            if isinstance(record, ChunkIndex):
                points.append(record.chunk_start_offset)
                if record.message_index_length:
                    points.append(record.chunk_start_offset + record.chunk_length)
            elif record is not None:
                points.append(record.offset)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            record = _parse_record(opcode, summary[pos + 9: pos + 9 + length])
            if record is not None:
                records.append(record)
        pos += 9 + length
    return points, records


def _chunk_records(data: bytes, max_message_bytes: int = MAX_MESSAGE_BYTES) -> list[Any]:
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
            if length - 22 > max_message_bytes:
                records.append(_Oversized(channel_id, length - 22))
                pos = stop
                continue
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


_CDR_LENGTH = re.compile(r"Invalid (string|sequence) length")


def undecodable_reason(exc: Exception) -> str:
    """Why a message did not deserialize, in words alike for every message with the fault
    (so that skips are counted by reason): a string or sequence whose CDR length prefix runs
    past the end of the message (rosbags checks every one), or any other malformation."""
    found = _CDR_LENGTH.match(str(exc))
    if found:
        return (f"message does not deserialize: a CDR {found.group(1)} length is larger than "
                "the message")
    return "message does not deserialize"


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
