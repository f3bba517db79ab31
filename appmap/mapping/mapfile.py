"""Saved maps: a versioned ``.npz`` of plain arrays plus a JSON header; never pickled.

A map records the parameters that made it (working size, filter, descriptor and its
parameters) so that a query made with other parameters is refused rather than silently
compared against incompatible descriptors.

Arrays added to the format later are optional, so older files of the same version still load:
``headings`` (node headings in the map frame) reads as NaN where a file has none.  Version 2
added the verification records (``verify``) and changed the default filter and Fourier
position vector, so version 1 maps are refused with a request to rebuild.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from appmap.atomic import atomic_write_bytes
from appmap.errors import MapFileError

__all__ = ["FORMAT", "VERSION", "MapData", "from_arrays", "is_map_file", "load_map", "save_map",
           "to_arrays"]

FORMAT = "appmap-map"
VERSION = 2
_REQUIRED = ("position", "orientation", "stamps_ns", "xy", "edges", "truth")


@dataclass(frozen=True)
class MapData:
    """Everything a saved map holds.

    params : dict
        The processing parameters that made the descriptors (compared on load).
    position : (n, d) float32 position descriptors
    orientation : (n, ...) orientation records
    stamps_ns : (n,) int64 log times of the node frames
    xy : (n, 2) float64 node positions in the map frame after relaxation
    edges : (m, 2) int64 node index pairs
    truth : (n, 3) float64 ground-truth x, y, yaw per node (NaN where unknown)
    state : descriptor arrays learned by fitting (rotational PCA basis), by name
    headings : (n,) float64 node headings in the map frame, rad (NaN where unknown: maps built
        without odometry, or files saved before headings were stored); None means all NaN
    verify : (n, harmonics - 1, rows) complex64 verification records (appmap.localize.verify),
        or None for a map made with verification off
    """

    params: dict[str, Any]
    position: np.ndarray
    orientation: np.ndarray
    stamps_ns: np.ndarray
    xy: np.ndarray
    edges: np.ndarray
    truth: np.ndarray
    state: dict[str, np.ndarray] = field(default_factory=dict)
    headings: np.ndarray | None = None
    verify: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.stamps_ns)
        headings = (np.full(n, np.nan) if self.headings is None
                    else np.asarray(self.headings, dtype=np.float64).reshape(-1))
        if headings.shape != (n,):
            raise ValueError(f"headings has {headings.size} values for {n} nodes")
        object.__setattr__(self, "headings", headings)

    def __len__(self) -> int:
        return len(self.stamps_ns)


def save_map(path: str | Path, data: MapData) -> None:
    header = {"format": FORMAT, "version": VERSION, "params": data.params, "nodes": len(data)}
    buf = io.BytesIO()
    np.savez_compressed(buf, **to_arrays(data, header))
    atomic_write_bytes(path, buf.getvalue())


def to_arrays(data: MapData, header: dict) -> dict[str, np.ndarray]:
    """The arrays a map is kept as (a saved map, a cache entry), ``header`` as JSON bytes."""
    arrays = {
        "header": np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8),
        "position": np.ascontiguousarray(data.position),
        "orientation": np.ascontiguousarray(data.orientation),
        "stamps_ns": np.asarray(data.stamps_ns, dtype=np.int64),
        "xy": np.asarray(data.xy, dtype=np.float64),
        "edges": np.asarray(data.edges, dtype=np.int64).reshape(-1, 2),
        "truth": np.asarray(data.truth, dtype=np.float64).reshape(-1, 3),
        "headings": np.asarray(data.headings, dtype=np.float64),
    }
    if data.verify is not None:
        arrays["verify"] = np.ascontiguousarray(data.verify, dtype=np.complex64)
    for name, value in data.state.items():
        arrays[f"state.{name}"] = np.ascontiguousarray(value)
    return arrays


def from_arrays(params: dict, arrays: dict[str, np.ndarray]) -> MapData:
    """The map of :func:`to_arrays`'s arrays (the header already read and checked)."""
    state = {k.removeprefix("state."): v for k, v in arrays.items() if k.startswith("state.")}
    return MapData(params=params, position=arrays["position"],
                   orientation=arrays["orientation"], stamps_ns=arrays["stamps_ns"],
                   xy=arrays["xy"], edges=arrays["edges"], truth=arrays["truth"], state=state,
                   headings=arrays.get("headings"), verify=arrays.get("verify"))


def is_map_file(path: str | Path) -> bool:
    """True when ``path`` looks like a saved map (a zip archive), not an MCAP log."""
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"PK\x03\x04"
    except OSError:
        return False


def load_map(path: str | Path) -> MapData:
    """Read and validate a saved map; raises :class:`MapFileError` with what is wrong."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(5)
    except FileNotFoundError:
        raise MapFileError(f"no such map file: {path}") from None
    except OSError as exc:
        raise MapFileError(f"cannot read map file {path}: {exc.strerror or exc}") from None
    if magic[:4] != b"PK\x03\x04":  # not a zip: numpy would offer to unpickle it
        what = ("an MCAP log, not a saved map" if magic == b"\x89MCAP"
                else "not a saved appmap map")
        raise MapFileError(f"{path} is {what}; save one with appmap process LOG "
                           "--save-map FILE")
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MapFileError(f"no such map file: {path}") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise MapFileError(f"{path} is not a readable appmap map file ({exc})") from None
    try:
        with archive:
            names = set(archive.files)
            if "header" not in names:
                raise MapFileError(f"{path} is not an appmap map file (no header)")
            try:
                header = json.loads(archive["header"].tobytes().decode())
            except (ValueError, UnicodeDecodeError):
                raise MapFileError(f"{path}: the map header is not valid JSON") from None
            if header.get("format") != FORMAT:
                raise MapFileError(f"{path} is not an appmap map file")
            if header.get("version") != VERSION:
                raise MapFileError(f"{path} is map format version {header.get('version')}; "
                                   f"this appmap reads version {VERSION}: rebuild the map")
            missing = [n for n in _REQUIRED if n not in names]
            if missing:
                raise MapFileError(f"{path}: the map lacks arrays {missing}")
            arrays = {n: archive[n] for n in names if n != "header"}
    except MapFileError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise MapFileError(f"{path}: the map file is damaged ({exc})") from None
    n = len(arrays["stamps_ns"])
    checks = [
        (arrays["position"].ndim == 2 and len(arrays["position"]) == n, "position"),
        (len(arrays["orientation"]) == n, "orientation"),
        (arrays["xy"].shape == (n, 2), "xy"),
        (arrays["truth"].shape == (n, 3), "truth"),
        (arrays["edges"].ndim == 2 and arrays["edges"].shape[1] == 2, "edges"),
        ("headings" not in arrays or (arrays["headings"].shape == (n,)
                                      and arrays["headings"].dtype.kind == "f"), "headings"),
        ("verify" not in arrays or (arrays["verify"].ndim == 3 and len(arrays["verify"]) == n
                                    and arrays["verify"].dtype == np.complex64), "verify"),
    ]
    bad = [name for ok, name in checks if not ok]
    if bad:
        raise MapFileError(f"{path}: arrays {bad} do not match the {n} nodes of the map")
    edges = arrays["edges"]
    if edges.size and (edges.min() < 0 or edges.max() >= n):
        raise MapFileError(f"{path}: edges refer to nodes outside the map")
    if not np.all(np.isfinite(arrays["position"])) or not np.all(np.isfinite(arrays["xy"])) \
            or ("verify" in arrays and not np.all(np.isfinite(arrays["verify"]))):
        raise MapFileError(f"{path}: the map holds non-finite descriptors or positions")
    return from_arrays(header.get("params", {}), arrays)
