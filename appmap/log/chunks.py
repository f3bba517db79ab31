"""MCAP records as the scanner reads them: the record layout, chunk decompression and parsing.

The layout follows the MCAP specification (https://mcap.dev/spec) and the ``mcap`` package's
``records.py``; the package's readers parse the rare records (schemas, channels, indexes), and
message headers inside chunks are unpacked here in one call each (see :func:`chunk_records`).
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["ChunkHead", "Oversized", "MESSAGES", "decompress", "breakup_chunk_checked",
           "parse_record", "index_entries", "read_summary", "chunk_records"]


RECORD_HEADER = struct.Struct("<BQ")        # opcode, length
MESSAGE_HEADER = struct.Struct("<HIQQ")     # channel id, sequence, log time, publish time

MAGIC = b"\x89MCAP0\r\n"
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
FOOTER = struct.Struct("<QQI")            # summary start, summary offset start, summary CRC
CHUNK_FIXED = struct.Struct("<QQQII")     # start, end time, uncompressed size, CRC, len(comp.)
COMPRESSIONS = frozenset({"", "zstd", "lz4"})
MAX_UNCOMPRESSED = 1 << 32                # a chunk claiming more is taken as damaged
WINDOW = 1 << 20                          # bytes searched at a time when resynchronising
MAX_SUMMARY = 64 << 20                    # a larger summary section is not used to resync

# the smallest content length of each record type (every field there, strings and maps empty)
MIN_LENGTH = {
    Opcode.HEADER: 8, Opcode.FOOTER: 20, Opcode.SCHEMA: 14, Opcode.CHANNEL: 16,
    Opcode.MESSAGE: 22, Opcode.CHUNK: 40, Opcode.MESSAGE_INDEX: 6, Opcode.CHUNK_INDEX: 64,
    Opcode.ATTACHMENT: 36, Opcode.ATTACHMENT_INDEX: 48, Opcode.STATISTICS: 46,
    Opcode.METADATA: 8, Opcode.METADATA_INDEX: 20, Opcode.SUMMARY_OFFSET: 17,
    Opcode.DATA_END: 4,
}
MIN_LENGTH = {int(op): n for op, n in MIN_LENGTH.items()}
_READERS = {
    Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}


def decompress(chunk: Chunk) -> bytes:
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


def breakup_chunk_checked(chunk: Chunk, max_message_bytes: int) -> list[Any]:
    """The records inside a chunk, after decompression and a CRC check."""
    data = decompress(chunk)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    return chunk_records(data, max_message_bytes)


@dataclass(frozen=True, slots=True)
class Oversized:
    """A message record over the size limit, in place of the message."""

    channel_id: int
    length: int


MESSAGES = (Message, Oversized)


@dataclass(frozen=True, slots=True)
class ChunkHead:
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


def parse_record(opcode: int, body: bytes) -> Any:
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


def index_entries(body: bytes) -> int | None:
    """The number of messages a message index record lists; None when it is malformed."""
    if len(body) < 6:
        return None
    (nbytes,) = U32.unpack_from(body, 2)
    if nbytes % 16 or 6 + nbytes > len(body):
        return None
    return nbytes // 16


def read_summary(summary: bytes) -> tuple[list[int], list[Any]]:
    """The record offsets in the data section named by the index records of a summary
    section, and its Schema and Channel records."""
    points: list[int] = []
    records: list[Any] = []
    pos, end = 0, len(summary)
    while pos + 9 <= end:
        opcode, length = RECORD_HEADER.unpack_from(summary, pos)
        if pos + 9 + length > end:
            break
        if opcode in (Opcode.CHUNK_INDEX, Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX):
            record = parse_record(opcode, summary[pos + 9: pos + 9 + length])
            if isinstance(record, ChunkIndex):
                points.append(record.chunk_start_offset)
                if record.message_index_length:
                    points.append(record.chunk_start_offset + record.chunk_length)
            elif record is not None:
                points.append(record.offset)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            record = parse_record(opcode, summary[pos + 9: pos + 9 + length])
            if record is not None:
                records.append(record)
        pos += 9 + length
    return points, records


def chunk_records(data: bytes, max_message_bytes: int) -> list[Any]:
    """The Schema, Channel and Message records of a decompressed chunk, in order.

    Message headers are unpacked here in one call each: the ``mcap`` library reads every
    field through a stream object, which made parsing the larger part of a log scan. Schemas
    and channels (a few per log) go through the library's readers.
    """
    records: list[Any] = []
    unpack_record = RECORD_HEADER.unpack_from
    unpack_message = MESSAGE_HEADER.unpack_from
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
                records.append(Oversized(channel_id, length - 22))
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
