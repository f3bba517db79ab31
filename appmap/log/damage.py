"""What a read of a log is allowed to cost (:class:`Limits`) and what it could not recover
(:class:`Damage`).

What a log claims is bounded, so that a small hostile file cannot cost much memory: a message
over ``max_message_bytes`` is skipped, a chunk over that plus ``chunk_slack_bytes``
uncompressed is skipped unopened (a writer closes a chunk once it passes its target size, a few
MiB in every tool, so a chunk holds at most that and one message), and the channels, schemas
and metadata kept are limited in number and bytes. Each refusal is counted in :class:`Damage`
with its reason; the rest of the log is read.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ["MAX_MESSAGE_BYTES", "Limits", "Damage"]

#: The largest message read (bytes); a larger one is skipped and counted. An uncompressed RGB
#: frame of ``appmap.image.camera.MAX_FRAME_PIXELS`` (96 MiB) fits.
MAX_MESSAGE_BYTES = 128 << 20


@dataclass(frozen=True, slots=True)
class Limits:
    """The most a read keeps of what a log claims (bytes unless said otherwise)."""

    max_message_bytes: int = MAX_MESSAGE_BYTES
    #: a chunk may hold this much besides its largest message
    chunk_slack_bytes: int = 64 << 20
    #: MCAP ids are 16-bit (65535 channels and schemas); robots publish hundreds of topics
    max_channels: int = 4096
    max_schemas: int = 4096
    #: schema and channel records kept, in all
    max_definition_bytes: int = 64 << 20
    #: one metadata record (the camera model: 300 bytes)
    max_metadata_record_bytes: int = 1 << 20
    #: metadata records kept, in all
    max_metadata_bytes: int = 16 << 20

    @property
    def max_chunk_bytes(self) -> int:
        """The largest uncompressed chunk opened."""
        return self.max_message_bytes + self.chunk_slack_bytes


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
    limits: Limits = field(default_factory=Limits)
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
        lim = self.limits
        limit_mib = lim.max_message_bytes / 2**20
        if self.oversized_chunks:
            lost.append(f"{self.oversized_chunks} chunk(s) over "
                        f"{limit_mib + lim.chunk_slack_bytes / 2**20:g} MiB uncompressed skipped")
        if lost:
            parts.append(", ".join(lost) + f", {self.lost_messages} message(s) lost")
        if self.oversized_messages:
            parts.append(f"{self.oversized_messages} message(s) over the limit of "
                         f"{limit_mib:g} MiB skipped")
        if self.refused_definitions:
            parts.append(f"{self.refused_definitions} channel or schema record(s) ignored: past "
                         f"the limit of {lim.max_channels} channels, {lim.max_schemas} schemas or "
                         f"{lim.max_definition_bytes >> 20} MiB of them")
        if self.refused_metadata:
            parts.append(f"{self.refused_metadata} metadata record(s) ignored: over "
                         f"{lim.max_metadata_record_bytes >> 20} MiB each or "
                         f"{lim.max_metadata_bytes >> 20} MiB in all")
        if self.orphan_messages:
            parts.append(f"{self.orphan_messages} message(s) skipped: their channel's "
                         "definition was lost with a damaged chunk or ignored")
        if self.repaired_chunks:
            parts.append(f"{self.repaired_chunks} chunk(s) with a damaged record header "
                         "read whole (CRC checked)")
        for topic, n in sorted(self.undecodable.items()):
            parts.append(f"{n} message(s) on {topic} could not be deserialized")
        return "; ".join(parts)

