"""Reading MCAP logs: a streaming scan that survives truncation and damage.

Records are taken one at a time from the file, a chunk that cannot be decompressed or fails its
CRC is skipped and counted, a damaged record header (opcode or length) makes the scan
resynchronise on the next record that holds up, and a file cut short (no footer, a chunk cut in
half) yields every message before the cut. What a log may claim is bounded by
:class:`~appmap.log.damage.Limits`; each refusal is counted in
:class:`~appmap.log.damage.Damage` with its reason, and the rest of the log is read (a
compressed chunk must not decompress to more than its header says; CDR string and sequence
lengths are checked against the message by rosbags, :func:`appmap.log.ros.undecodable_reason`).
"""

from __future__ import annotations

import bisect
import logging
import re
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema, Statistics

from appmap.errors import LogError
from appmap.log.chunks import (
    CHUNK_FIXED,
    COMPRESSIONS,
    FOOTER,
    MAGIC,
    MAX_SUMMARY,
    MAX_UNCOMPRESSED,
    MESSAGES,
    MIN_LENGTH,
    RECORD_HEADER,
    U64,
    WINDOW,
    ChunkHead,
    Oversized,
    breakup_chunk_checked,
    index_entries,
    parse_record,
    read_summary,
)
from appmap.log.damage import Damage, Limits
from appmap.log.ros import normalize_type

__all__ = ["ChannelInfo", "LogScanner", "scan_summary"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    id: int
    topic: str
    msgtype: str
    message_encoding: str


class LogScanner:
    """Streams the messages of one MCAP file, surviving truncation and corrupt chunks.

    Iterate :meth:`messages`; schemas, channels and metadata records become known as they are
    met (``channels``, ``metadata``), and :attr:`damage` tells what was lost.
    """

    def __init__(self, path: str | Path, *, limits: Limits = Limits()) -> None:
        self.path = Path(path)
        self.limits = limits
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
        self.damage = Damage(limits=self.limits)
        self.complete = False
        self._fh: BinaryIO | None = None
        self._summary_points: list[int] | None = None
        self._summary_records: list[Any] = []
        self._summary_definitions = False
        self._chunked = False
        self._decoded: tuple[int, list[Any]] | None = None
        self._seen = 0
        self._kept: dict[int, tuple[ChunkHead, list[Any]]] = {}
        self._kept_bytes = 0
        self._keep_budget = 0

    def keep_chunks(self, budget: int) -> None:
        """From now on keep the decoded chunks the scans read, up to ``budget`` bytes of them
        (0: keep no more), each for the next scan that reaches it, which takes it instead of
        reading and decompressing it again and lets it go (a replay reads a log twice: its
        poses, then its frames). A chunk is taken only if its head reads the same again."""
        self._keep_budget = budget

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
            nbytes = kept_bytes((record.name, record.encoding, record.data), {})
        else:
            nbytes = kept_bytes((record.topic, record.message_encoding), record.metadata)
        lim = self.limits
        limit = lim.max_schemas if isinstance(record, Schema) else lim.max_channels
        if len(kept) >= limit or self._definition_bytes + nbytes > lim.max_definition_bytes:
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
        nbytes = kept_bytes((record.name,), record.metadata)
        total = self._metadata_bytes - self._metadata_sizes.get(record.name, 0)
        lim = self.limits
        if nbytes > lim.max_metadata_record_bytes or total + nbytes > lim.max_metadata_bytes:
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
        self.damage = Damage(limits=self.limits)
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
                opcode, length = RECORD_HEADER.unpack(head)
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
                        self._seen += sum(1 for item in records if type(item) in MESSAGES)
                        for item in records:
                            yield from self._handle(item, channel_ids)
                        continue
                elif (opcode in MIN_LENGTH and length >= MIN_LENGTH[opcode] and end <= size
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
                elif (opcode in MIN_LENGTH and length >= MIN_LENGTH[opcode] and end <= size):
                    body = fh.read(length)
                    if opcode == Opcode.MESSAGE_INDEX:
                        entries = index_entries(body)
                        if entries is not None:
                            if not after_chunk:   # a message index always follows its chunk
                                damage.corrupt_chunks += 1
                                lost_pending = after_chunk = True
                            if lost_pending:
                                damage.lost_messages += entries
                            pos = end
                            continue
                    elif opcode == Opcode.FOOTER:
                        if end + 8 == size and fh.read(8) == MAGIC:
                            self.complete = True
                            break
                    else:
                        record = parse_record(opcode, body)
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
                        self._seen += sum(1 for item in records if type(item) in MESSAGES)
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
            return length - 22 > self.limits.max_message_bytes
        return opcode == Opcode.METADATA and length > self.limits.max_metadata_record_bytes

    # -- reading records at an offset (the scan seeks before each record it reads)
    def _read_at(self, offset: int, n: int) -> bytes:
        fh = self._fh
        fh.seek(offset)
        return fh.read(n)

    def _chunk_head(self, pos: int) -> ChunkHead | None:
        """The fields before the records of a chunk whose record starts at ``pos``; None when
        they cannot be a chunk's (unknown compression, impossible sizes)."""
        fixed = self._read_at(pos + 9, CHUNK_FIXED.size)
        if len(fixed) < CHUNK_FIXED.size:
            return None
        start, stop, usize, crc, clen = CHUNK_FIXED.unpack(fixed)
        if clen > 4 or usize > MAX_UNCOMPRESSED:
            return None
        rest = self._fh.read(clen + 8)
        if len(rest) < clen + 8:
            return None
        try:
            compression = rest[:clen].decode()
        except UnicodeDecodeError:
            return None
        (records_length,) = U64.unpack_from(rest, clen)
        if compression not in COMPRESSIONS or records_length > self.size:
            return None
        return ChunkHead(start, stop, usize, crc, compression, records_length,
                          CHUNK_FIXED.size + clen + 8)

    def _decode_chunk(self, pos: int, head: ChunkHead) -> list[Any] | None:
        """The records of the chunk at ``pos`` (CRC checked), or None when it is corrupt."""
        if self._decoded is not None and self._decoded[0] == pos:
            records = self._decoded[1]
            self._decoded = None
            return records
        kept = self._kept.pop(pos, None)
        if kept is not None:
            self._kept_bytes -= kept[0].uncompressed_size
            if kept[0] == head:
                return kept[1]
        if head.uncompressed_size > self.limits.max_chunk_bytes:
            return None
        data = self._read_at(pos + 9 + head.header_length, head.records_length)
        if len(data) < head.records_length:
            return None
        chunk = Chunk(compression=head.compression, data=data,
                      message_end_time=head.end_time, message_start_time=head.start_time,
                      uncompressed_crc=head.crc, uncompressed_size=head.uncompressed_size)
        try:
            records = breakup_chunk_checked(chunk, self.limits.max_message_bytes)
        except Exception as exc:  # noqa: BLE001 - any failure means this chunk is lost
            log.debug("corrupt chunk at byte %d: %r", pos, exc)
            return None
        if self._kept_bytes + head.uncompressed_size <= self._keep_budget:
            self._kept[pos] = (head, records)
            self._kept_bytes += head.uncompressed_size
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
        if (head.length == length and head.uncompressed_size > self.limits.max_chunk_bytes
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
        opcode, length = RECORD_HEADER.unpack(self._read_at(pos, 9))
        return (opcode in MIN_LENGTH and opcode != Opcode.HEADER
                and MIN_LENGTH[opcode] <= length < max(self.size, 1 << 36))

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
            window = self._read_at(start, WINDOW + 8)
            for match in pattern.finditer(window):
                if match.start() >= WINDOW:
                    break
                if self._candidate(start + match.start()):
                    return start + match.start()
            start += WINDOW
        return None

    def _candidate(self, pos: int) -> bool:
        """Whether a record that fits in the file and parses starts at ``pos``, followed by
        another record header (or the end of the file). A chunk must also decompress and
        match its CRC; a footer must close the file."""
        head = self._read_at(pos, 9)
        if len(head) < 9:
            return False
        opcode, length = RECORD_HEADER.unpack(head)
        end = pos + 9 + length
        if (opcode not in MIN_LENGTH or opcode == Opcode.HEADER or length < MIN_LENGTH[opcode]
                or end > self.size):
            return False
        if opcode == Opcode.FOOTER:
            return length == 20 and end + 8 == self.size and self._read_at(end, 8) == MAGIC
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
        if length > MAX_SUMMARY or not self._plausible_next(end):
            return False   # (a larger record is passed over: memory stays bounded)
        body = self._read_at(pos + 9, length)
        if opcode == Opcode.MESSAGE_INDEX:
            return index_entries(body) is not None
        record = parse_record(opcode, body)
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
        opcode, length = RECORD_HEADER.unpack_from(tail)
        if opcode != Opcode.FOOTER or length != 20 or tail[29:] != MAGIC:
            return []
        summary_start, _, crc = FOOTER.unpack_from(tail, 9)
        if not 8 < summary_start < footer_pos or footer_pos - summary_start > MAX_SUMMARY:
            return []
        summary = self._read_at(summary_start, footer_pos - summary_start)
        if crc and zlib.crc32(tail[:25], zlib.crc32(summary)) != crc:
            return []   # damaged, or moved by bytes inserted before it: its offsets are stale
        offsets, self._summary_records = read_summary(summary)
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
        elif isinstance(record, Oversized):
            self.damage.oversized_messages += 1


def kept_bytes(strings: tuple[str | bytes, ...], entries: dict[str, str]) -> int:
    """What keeping a record costs, as counted against the limits: its strings' bytes, plus
    100 bytes for the Python objects of the record and of each of its map entries."""
    return (100 + sum(map(len, strings))
            + sum(100 + len(k) + len(v) for k, v in entries.items()))


def scan_summary(path: str | Path) -> tuple[LogScanner, Counter, int, int]:
    """Scan a whole log (a file or a ROS 2 bag folder): (scanner, message count per channel
    id, first and last log time)."""
    from appmap.log.bag import open_log
    scanner = open_log(path)
    counts: Counter = Counter()
    first, last = None, None
    for channel, log_time, _, _ in scanner.messages():
        counts[channel.id] += 1
        first = log_time if first is None else min(first, log_time)
        last = log_time if last is None else max(last, log_time)
    return scanner, counts, first or 0, last or 0
