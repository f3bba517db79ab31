"""The map cache: maps built from a log, kept for the next run that gives the same log.

``appmap process QUERY --map MAP.mcap`` builds what it needs from ``MAP.mcap`` (its nodes'
descriptors, or the whole relaxed map when something shows or saves it) and keeps the result
here, so that the next run with the same map log and settings loads it instead of building it
again. An entry is found by a digest of

* the log's bytes (a log edited, re-recorded or repaired is another log; the digest is
  remembered by the file's inode, size and modification time, :func:`file_digest`),
* the settings that shape the map (:meth:`appmap.config.ProcessConfig.to_dict` less ``k``),
  the topics and the camera model given,
* the library's source (:func:`source_digest`: a map built by other code is built again) and
  the versions of the libraries the numbers come from (numpy, scipy, OpenCV, GTSAM, rosbags).

Where: ``$XDG_CACHE_HOME/appmap/maps`` (``~/.cache/appmap/maps`` when ``XDG_CACHE_HOME`` is
not set); ``appmap cache path`` prints it and ``appmap cache clear`` empties it. Entries are
plain ``.npz`` files (never pickled), written atomically, so that a run stopped half way or two
runs at once leave no partial entry; an entry that does not load is built again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from appmap.atomic import AtomicFile, atomic_write_text
from appmap.mapping.mapfile import MapData, from_arrays, to_arrays

__all__ = ["MapCache", "cache_root", "file_digest", "source_digest"]

log = logging.getLogger(__name__)

#: format of the entries; raised when what an entry holds changes
_ENTRY_VERSION = 1
#: libraries whose versions enter the key
_LIBRARIES = ("numpy", "scipy", "opencv-python-headless", "opencv-python", "gtsam", "rosbags",
              "mcap")
#: parts of the package that do not build maps (their source does not enter the key)
_NOT_MAPPING = ("evaluation", "cli", "viz")


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/appmap`` or ``~/.cache/appmap``: the user's cache of appmap."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "appmap"


@lru_cache(maxsize=1)
def source_digest() -> str:
    """A digest of the library's source that builds maps (every ``appmap/**/*.py`` but the
    evaluation, the command line and the viewer bridge)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] in _NOT_MAPPING:
            continue
        h.update(str(rel).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    out = {}
    for name in _LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def file_digest(path: str | Path, memo: Path | None = None) -> str:
    """BLAKE2b digest of a file's bytes (hex).

    With ``memo`` (a folder) the digest is remembered there under the file's identity --
    device, inode, size and modification time in nanoseconds -- and read back while that
    identity holds, so that a large log is hashed once, not at every run (a file rewritten
    in place changes its modification time, and so is hashed again).
    """
    stat = os.stat(path)
    ident = f"{stat.st_dev}-{stat.st_ino}-{stat.st_size}-{stat.st_mtime_ns}"
    note = memo / f"{hashlib.sha256(ident.encode()).hexdigest()[:32]}.digest" if memo else None
    if note is not None:
        try:
            text = note.read_text().split()
            if len(text) == 2 and text[0] == ident:
                return text[1]
        except OSError:
            pass
    h = hashlib.blake2b(digest_size=20)
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 22):
            h.update(chunk)
    digest = h.hexdigest()
    if note is not None and os.stat(path).st_mtime_ns == stat.st_mtime_ns:
        try:
            note.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(note, f"{ident} {digest}\n")
        except OSError:
            pass
    return digest


class MapCache:
    """Maps and node descriptors built from logs, by a key of the log and the settings.

    Parameters
    ----------
    root : Path, optional
        Folder of the entries (default ``cache_root() / "maps"``).
    """

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else cache_root() / "maps"

    def key(self, log_path: str | Path, settings: dict[str, Any], kind: str) -> str:
        """The entry name for a log, the settings that shape what is built, and ``kind``
        (``"map"``: the relaxed map; ``"descriptors"``: the nodes' descriptors only)."""
        text = json.dumps({"version": _ENTRY_VERSION, "kind": kind,
                           "log": file_digest(log_path, self.root / "digests"),
                           "settings": settings,
                           "source": source_digest(), "libraries": _versions()},
                          sort_keys=True, default=str)
        digest = hashlib.sha256(text.encode()).hexdigest()[:24]
        return f"{Path(log_path).stem}-{kind}-{digest}"

    def _path(self, key: str) -> Path:
        return self.root / f"{key}.npz"

    def get(self, key: str) -> MapData | None:
        """The entry ``key``, or None when there is none (or it does not load)."""
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
            header = json.loads(arrays.pop("header").tobytes().decode())
            if header.get("version") != _ENTRY_VERSION:
                return None
            return from_arrays(header["params"], arrays)
        except (OSError, ValueError, KeyError, EOFError) as exc:
            log.warning("map cache entry %s does not load (%s); building it again", path, exc)
            return None

    def put(self, key: str, data: MapData) -> None:
        """Keep ``data`` as entry ``key`` (a cache that cannot be written is only warned of)."""
        arrays = to_arrays(data, {"version": _ENTRY_VERSION, "params": data.params})
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            with AtomicFile(self._path(key), "wb") as out:
                np.savez(out.file, **arrays)
        except OSError as exc:
            log.warning("could not keep the map in the cache %s (%s)", self.root, exc)

    def entries(self) -> list[Path]:
        return sorted(self.root.glob("*.npz")) if self.root.is_dir() else []

    def clear(self) -> tuple[int, int]:
        """Remove every entry: (files removed, bytes freed)."""
        files = self.entries()
        freed = sum(p.stat().st_size for p in files)
        freed += sum(p.stat().st_size for p in (self.root / "digests").glob("*.digest"))
        if self.root.is_dir():
            shutil.rmtree(self.root)
        return len(files), freed
