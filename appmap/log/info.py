"""``appmap info``: what a log holds, in a few lines."""

from __future__ import annotations

from pathlib import Path

from appmap.errors import AppmapError
from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.log.scan import scan_summary

__all__ = ["describe_log"]


def describe_log(path: str | Path) -> str:
    scanner, counts, first, last = scan_summary(path)
    lines = [f"log:       {path} ({scanner.size / 1e6:.2f} MB)"]
    duration = (last - first) / 1e9 if counts else 0.0
    lines.append(f"duration:  {duration:.3f} s ({first} .. {last} ns)")
    lines.append(f"messages:  {sum(counts.values())}")
    width = max((len(c.topic) for c in scanner.channels.values()), default=5)
    lines.append("topics:")
    for ch in sorted(scanner.channels.values(), key=lambda c: c.topic):
        lines.append(f"  {ch.topic:<{width}}  {ch.msgtype or '(no schema)':<32} {counts[ch.id]:>7}")
    record = scanner.metadata.get(METADATA_NAME)
    if record is None:
        lines.append(f"camera:    no '{METADATA_NAME}' record (give --camera FILE to process)")
    else:
        try:
            camera = CameraModel.from_mapping(record, source=METADATA_NAME)
            keys = ", ".join(f"{k}={v}" for k, v in camera.to_metadata().items())
            lines.append(f"camera:    {keys}")
        except AppmapError as exc:
            lines.append(f"camera:    invalid record: {exc}")
    for name, values in sorted(scanner.metadata.items()):
        if name != METADATA_NAME:
            lines.append(f"metadata:  {name}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
    if scanner.damage.any:
        lines.append(f"damage:    {scanner.damage.describe()}")
    elif not scanner.complete:
        lines.append("damage:    the log has no footer (recording did not finish)")
    return "\n".join(lines)
