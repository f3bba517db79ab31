"""``appmap record bob``: a BoB robotics image database into a log: a folder with
``database_entries.csv`` (columns ``X [mm]``, ``Y [mm]``, ``Z [mm]``, ``Heading [degrees]``,
``Filename``, optionally ``Timestamp [ms]``; header names are stripped of spaces, as BoB's own
reader does).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from appmap.image.camera import CameraModel
from appmap.records import Pose2D
from recorders.errors import RecorderError
from recorders.importers.common import (
    DEFAULT_START_NS,
    Importer,
    ImportStats,
    maybe_number,
    read_csv,
    read_image,
    table_stamp_ns,
)

__all__ = ["BOB_ENTRIES", "import_bob"]


BOB_ENTRIES = "database_entries.csv"


def _column(header: Iterable[str], *names: str) -> int | None:
    lookup = {h.strip().lower(): i for i, h in enumerate(header)}
    for name in names:
        if name.lower() in lookup:
            return lookup[name.lower()]
    return None


def import_bob(folder: str | Path, output: str | Path, camera: CameraModel | None = None, *,
               elevation_min_deg: float | None = None, elevation_max_deg: float | None = None,
               heading_clockwise: bool = False, period_s: float = 0.2,
               start_ns: int = DEFAULT_START_NS, compressed: str | None = None,
               odometry_from_truth: bool = False, chunk_size: int = 1 << 20) -> ImportStats:
    """A BoB robotics image database folder (``database_entries.csv`` + images) -> a log.

    Parameters
    ----------
    folder : str or Path
        The database folder.
    output : str or Path
        The ``.mcap`` log to write.
    camera : CameraModel, optional
        The images' camera model. Default: panoramic, sized from the first image, with
        ``elevation_min_deg`` / ``elevation_max_deg`` (then required).
    heading_clockwise : bool
        ``Heading [degrees]`` grows clockwise (a compass heading); default counter-clockwise
        (BoB stores the yaw of its pose, counter-clockwise about +z).
    period_s, start_ns : float, int
        Stamps when the CSV has no ``Timestamp [ms]`` column; with it, the stamp is
        ``start_ns + timestamp_ms * 1e6``.

    Notes
    -----
    Positions: ``X [mm]``, ``Y [mm]`` / 1000 -> metres; ``Z [mm]`` is not used (planar poses).
    Heading: degrees -> radians. Rows in file order. A row with an empty (or NaN) position or
    heading gives a frame without ground truth.
    """
    folder = Path(folder)
    entries_path = folder / BOB_ENTRIES
    if not entries_path.is_file():
        raise RecorderError(f"{folder} has no {BOB_ENTRIES}: not a BoB robotics database")
    header, rows = read_csv(entries_path, "BoB database")
    cx = _column(header, "X [mm]", "X")
    cy = _column(header, "Y [mm]", "Y")
    ch = _column(header, "Heading [degrees]", "Heading")
    cf = _column(header, "Filename")
    ct = _column(header, "Timestamp [ms]")
    missing = [name for name, c in (("X [mm]", cx), ("Y [mm]", cy), ("Heading [degrees]", ch),
                                    ("Filename", cf)) if c is None]
    if missing:
        raise RecorderError(f"{entries_path}: header {header} lacks {missing}")
    if not rows:
        raise RecorderError(f"{entries_path} has no entries")
    if camera is None:
        if elevation_min_deg is None or elevation_max_deg is None:
            raise RecorderError("a BoB database needs a camera model (--camera FILE), or "
                                "--elevation-min and --elevation-max (elevation_min_deg, "
                                "elevation_max_deg) for panoramas sized from the images")
        camera = None
        for _, fields in rows:
            if len(fields) > cf and (image := read_image(folder / fields[cf])) is not None:
                camera = CameraModel.panoramic(image.shape[0], image.shape[1],
                                               elevation_min_deg, elevation_max_deg)
                break
        if camera is None:
            raise RecorderError(f"no readable image among the {len(rows)} entries of "
                                f"{entries_path}")
    sign = -1.0 if heading_clockwise else 1.0
    period_ns = round(period_s * 1e9)
    importer = Importer(output, camera, compressed=compressed,
                         odometry_from_truth=odometry_from_truth, source=f"bob:{folder}",
                         chunk_size=chunk_size)
    try:
        for i, (line, fields) in enumerate(rows):
            if len(fields) <= max(cx, cy, ch, cf):
                raise RecorderError(f"{entries_path}:{line}: {len(fields)} fields, "
                                    f"{len(header)} expected")
            image_path = folder / fields[cf]
            if not image_path.is_file():
                importer.missing += 1
                continue
            values = [maybe_number(fields[c], entries_path, line, header[c])
                      for c in (cx, cy, ch)]
            pose = None
            if None not in values:  # BoB writes unknown values as empty fields (pandas NaN)
                x_mm, y_mm, heading_deg = values
                yaw = math.remainder(sign * math.radians(heading_deg), 2 * math.pi)
                pose = Pose2D(x_mm / 1000.0, y_mm / 1000.0, yaw)
            stamp = start_ns + i * period_ns
            if ct is not None and len(fields) > ct and fields[ct]:
                stamp = start_ns + table_stamp_ns(fields[ct], entries_path, line, header[ct],
                                                  1_000_000)
            importer.add(image_path, stamp, pose)
    except BaseException:
        importer.abort()
        raise
    return importer.finish({"importer": "bob"})
