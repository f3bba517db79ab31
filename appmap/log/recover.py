"""``appmap recover``: rewrite the readable part of a damaged log as a valid log.

Every message of every complete chunk is copied with its channel, schema and metadata, and a
fresh summary and index are written, so the result opens in every MCAP reader.
"""

from __future__ import annotations

from pathlib import Path

from appmap.errors import LogError
from appmap.log.scan import LogScanner
from appmap.log.writer import LogWriter

__all__ = ["recover_log"]


def recover_log(in_path: str | Path, out_path: str | Path) -> tuple[int, str]:
    """Copy what can be read of ``in_path`` into ``out_path``: (messages kept, damage text)."""
    if Path(in_path).resolve() == Path(out_path).resolve():
        raise LogError("recover writes a new file: give an output path other than the input")
    scanner = LogScanner(in_path)
    kept = 0
    ids: dict[int, int] = {}
    with LogWriter(out_path) as writer:
        for channel, log_time, publish_time, data in scanner.messages():
            if channel.id not in ids:
                raw = scanner.raw_channels[channel.id]
                schema = scanner.schemas.get(raw.schema_id)
                if schema is not None:
                    writer.schema_id(schema.name, schema.data, schema.encoding)
                    msgtype = schema.name
                else:
                    msgtype = channel.msgtype or "unknown"
                    writer.schema_id(msgtype, b"", "")
                ids[channel.id] = writer.channel_id(channel.topic, msgtype, dict(raw.metadata),
                                                    message_encoding=raw.message_encoding)
            writer.write_raw(ids[channel.id], log_time, data, publish_time)
            kept += 1
        for name, values in scanner.metadata.items():
            writer.add_metadata(name, values)
    return kept, scanner.damage.describe()
