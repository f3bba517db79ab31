"""Outputs written atomically: under a temporary name beside the target, renamed into place
when complete, so that a crash, a kill or a full disk never leaves a half-written file (and a
reader never sees one). The one helper every output of the project goes through.

The temporary file gets the permissions an ordinary ``open`` would give (``0o666`` less the
umask), not ``mkstemp``'s private ``0o600``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import IO, Any

__all__ = ["AtomicFile", "atomic_path", "atomic_write_bytes", "atomic_write_text"]


def _temporary(path: Path, suffix: str = "") -> tuple[int, str]:
    return tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)


def _publish(tmp: str, path: Path) -> None:
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, path)


def _discard(tmp: str) -> None:
    with suppress(OSError):
        os.unlink(tmp)


class AtomicFile:
    """An open file (``file``) that becomes ``path`` on :meth:`commit` (flushed and synced to
    disk first) and disappears on :meth:`abort`; as a context manager, committed when the
    block ends normally and aborted when it raises.

    Parameters
    ----------
    path : the target
    mode : ``"w"`` (text) or ``"wb"``
    newline : as :func:`open` (``""`` for the ``csv`` module)
    """

    def __init__(self, path: str | Path, mode: str = "w", newline: str | None = None) -> None:
        if mode not in ("w", "wb"):
            raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
        self.path = Path(path)
        fd, self._tmp = _temporary(self.path)
        self.file: IO[Any] = os.fdopen(fd, mode, newline=newline)

    def commit(self) -> None:
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            _publish(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        self.file.close()
        _discard(self._tmp)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, kind: type | None, *rest: object) -> None:
        if kind is None:
            self.commit()
        else:
            self.abort()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with AtomicFile(path, "wb") as out:
        out.file.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode())


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that opens files by name (a log
    recorder, ``numpy.savez``); renamed to ``path`` when the block ends normally, removed when
    it raises. ``suffix`` keeps a file type readers look for (``".mcap"``)."""
    target = Path(path)
    fd, tmp = _temporary(target, suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        _publish(tmp, target)
    except BaseException:
        _discard(tmp)
        raise
