"""A log given as a ROS 2 bag directory: ``metadata.yaml`` and one or more ``.mcap`` files,
as ``ros2 bag record`` writes it (split by ``--max-bag-size``/``--max-bag-duration``).

The files of a split bag are read as one log, in the order ``metadata.yaml`` lists them
(``relative_file_paths``, the recording order): :class:`SplitScanner` is a
:class:`~appmap.log.scan.LogScanner` over all of them, with the channels of the parts joined
by topic and type (each part defines its own channel ids). The YAML is read with ruamel.yaml,
the parser rosbags reads bag metadata with.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path, PurePath

from appmap.errors import LogError
from appmap.log.damage import Damage, Limits
from appmap.log.scan import ChannelInfo, LogScanner

__all__ = ["BAG_METADATA", "SplitScanner", "bag_files", "is_log", "open_log"]

BAG_METADATA = "metadata.yaml"
_MCAP_MAGIC = b"\x89MCAP"


def _read_metadata(folder: Path) -> dict:
    from ruamel.yaml import YAML, YAMLError
    path = folder / BAG_METADATA
    try:
        data = YAML(typ="safe").load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"cannot read the bag metadata {path}: {exc}") from None
    except YAMLError as exc:
        raise LogError(f"the bag metadata {path} is not valid YAML: {exc}") from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise LogError(f"{path} is not ROS 2 bag metadata (no rosbag2_bagfile_information)")
    return info


def bag_files(path: str | Path) -> list[Path]:
    """The MCAP files of a log: ``[path]`` for a file; for a ROS 2 bag directory, its files
    in recording order (a directory without ``metadata.yaml`` holding exactly one ``.mcap``
    file: that file).

    Raises
    ------
    LogError
        A directory that is not an MCAP bag (another storage, compressed files, files listed
        but missing, no .mcap files), saying what is wrong.
    """
    path = Path(path)
    if not path.is_dir():
        return [path]
    if not (path / BAG_METADATA).is_file():
        found = sorted(path.glob("*.mcap"))
        if len(found) == 1:
            return found
        raise LogError(f"{path} is a folder without {BAG_METADATA} holding "
                       f"{len(found) or 'no'} .mcap files; give a ROS 2 bag folder or one "
                       ".mcap file")
    info = _read_metadata(path)
    storage = info.get("storage_identifier")
    if storage not in (None, "mcap"):
        raise LogError(f"{path} is a ROS 2 bag in {storage!r} storage; appmap reads MCAP bags "
                       "(ros2 bag convert, or record with -s mcap)")
    if str(info.get("compression_mode") or "").lower() == "file":
        raise LogError(f"{path}: the bag's files are compressed whole "
                       f"({info.get('compression_format')}); decompress them first "
                       "(ros2 bag decompress)")
    names = info.get("relative_file_paths") or []
    if not isinstance(names, list) or not names:
        raise LogError(f"{path / BAG_METADATA} lists no files (relative_file_paths)")
    files = [path / PurePath(str(name)).name for name in names]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise LogError(f"{path}: the bag's files {missing} are missing (metadata.yaml lists "
                       f"{len(files)})")
    return files


def is_log(path: str | Path) -> bool:
    """True for an MCAP file (by its magic) or a directory of one (a ROS 2 bag)."""
    path = Path(path)
    if path.is_dir():
        return (path / BAG_METADATA).is_file() or any(path.glob("*.mcap"))
    try:
        with path.open("rb") as fh:
            return fh.read(5) == _MCAP_MAGIC
    except OSError:
        return False


def open_log(path: str | Path, *, limits: Limits = Limits()) -> LogScanner | SplitScanner:
    """The scanner of a log file or ROS 2 bag directory (several files: a
    :class:`SplitScanner`)."""
    files = bag_files(path)
    if len(files) == 1:
        return LogScanner(files[0], limits=limits)
    return SplitScanner(path, files, limits=limits)


def _add_damage(total: Damage, part: Damage) -> None:
    for f in fields(Damage):
        if f.name == "limits":
            continue
        mine, theirs = getattr(total, f.name), getattr(part, f.name)
        if isinstance(mine, Counter):
            mine.update(theirs)
        elif isinstance(mine, bool):
            setattr(total, f.name, mine or theirs)
        else:
            setattr(total, f.name, mine + theirs)


class SplitScanner:
    """The parts of a split bag read as one log: the :class:`LogScanner` interface
    (``messages``, ``channels``, ``metadata``, ``damage``, ``complete``, ``size``)."""

    def __init__(self, path: str | Path, files: list[Path], *,
                 limits: Limits = Limits()) -> None:
        self.path = Path(path)
        self.files = list(files)
        self.limits = limits
        self._parts = [LogScanner(f, limits=limits) for f in self.files]
        self.size = sum(part.size for part in self._parts)
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage = Damage(limits=limits)
        self.complete = False
        self._ids: dict[tuple[str, str, str], int] = {}

    def _joined(self, channel: ChannelInfo) -> ChannelInfo:
        key = (channel.topic, channel.msgtype, channel.message_encoding)
        if key not in self._ids:
            self._ids[key] = len(self._ids) + 1
            self.channels[self._ids[key]] = ChannelInfo(self._ids[key], *key)
        return self.channels[self._ids[key]]

    def keep_chunks(self, budget: int) -> None:
        """:meth:`LogScanner.keep_chunks` of the parts (the budget is each part's)."""
        for part in self._parts:
            part.keep_chunks(budget)

    def messages(self, channel_ids: set[int] | None = None
                 ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        """Yield (channel, log_time_ns, publish_time_ns, data): each part in file order, the
        parts in the bag's order; channel ids are the joined ones of :attr:`channels`."""
        self.damage = Damage(limits=self.limits)
        complete = True
        for part in self._parts:
            for channel, log_time, publish_time, data in part.messages():
                joined = self._joined(channel)
                if channel_ids is None or joined.id in channel_ids:
                    yield joined, log_time, publish_time, data
            for channel in part.channels.values():  # channels without messages too
                self._joined(channel)
            for name, record in part.metadata.items():
                self.metadata.setdefault(name, record)
            _add_damage(self.damage, part.damage)
            complete = complete and part.complete
        self.complete = complete
