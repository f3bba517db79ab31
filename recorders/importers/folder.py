"""``appmap record folder``: a folder of images and a poses CSV into a log.

The images (``.png``, ``.jpg``/``.jpeg``, ``.pgm``/``.ppm``, ``.bmp``, ``.tif``/``.tiff``) are
taken in sorted name order; the poses CSV has the columns ``image,x,y,yaw`` (image file name
relative to the folder, x and y in metres, yaw in radians counter-clockwise) and optionally
``time`` (seconds since the Unix epoch) or ``time_ns``. Stamps are the CSV's times when given,
else ``start_ns + i * period_s``.
"""

from __future__ import annotations

from pathlib import Path

from appmap.image.camera import CameraModel
from appmap.records import Pose2D
from recorders.errors import RecorderError
from recorders.importers.common import (
    DEFAULT_START_NS,
    IMAGE_SUFFIXES,
    Importer,
    ImportStats,
    list_images,
    number,
    read_csv,
    table_stamp_ns,
)

__all__ = ["import_folder"]


def import_folder(folder: str | Path, poses_csv: str | Path | None, output: str | Path,
                  camera: CameraModel, *, period_s: float = 0.2,
                  start_ns: int = DEFAULT_START_NS, compressed: str | None = None,
                  odometry_from_truth: bool = False, chunk_size: int = 1 << 20) -> ImportStats:
    """A folder of panoramic or catadioptric images plus their poses -> an MCAP log.

    Parameters
    ----------
    folder : str or Path
        The images (``IMAGE_SUFFIXES``), written in sorted file-name order.
    poses_csv : str or Path or None
        CSV with header ``image,x,y,yaw``: ``image`` a file name in ``folder``, ``x``, ``y`` in
        metres (frame ``map``), ``yaw`` in radians counter-clockwise; optional ``time``
        (seconds since the Unix epoch) or ``time_ns`` column for the stamps. None: frames only.
    output : str or Path
        The ``.mcap`` log to write.
    camera : CameraModel
        The images' camera model (written as the ``appmap.camera`` record).
    period_s : float
        Time between frames (seconds) when the CSV has no time column.
    start_ns : int
        Stamp of the first frame (ns since the Unix epoch) when the CSV has no time column.
    compressed : {"jpeg", "png"}, optional
        Write CompressedImage messages.
    odometry_from_truth : bool
        Also write ``/odom`` equal to the ground truth (noise-free).

    Returns
    -------
    ImportStats
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise RecorderError(f"no such image folder: {folder}")
    images = list_images(folder)
    if not images:
        raise RecorderError(f"no image files ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    poses: dict[str, tuple[Pose2D, int | None]] = {}
    missing = 0
    if poses_csv is not None:
        path = Path(poses_csv)
        header, rows = read_csv(path, "poses CSV")
        lower = [h.lower() for h in header]
        need = [k for k in ("image", "x", "y", "yaw") if k not in lower]
        if need:
            raise RecorderError(f"poses CSV {path}: header {header} lacks {need}; expected "
                                "image,x,y,yaw (yaw in radians) and optionally time or time_ns")
        col = {k: lower.index(k) for k in ("image", "x", "y", "yaw")}
        time_col = lower.index("time_ns") if "time_ns" in lower else (
            lower.index("time") if "time" in lower else None)
        names = {p.name for p in images}
        for line, fields in rows:
            if len(fields) < len(header):
                raise RecorderError(f"{path}:{line}: {len(fields)} fields, {len(header)} expected")
            name = Path(fields[col["image"]]).name
            pose = Pose2D(number(fields[col["x"]], path, line, "x"),
                          number(fields[col["y"]], path, line, "y"),
                          number(fields[col["yaw"]], path, line, "yaw"))
            stamp = None
            if time_col is not None:
                stamp = table_stamp_ns(fields[time_col], path, line, lower[time_col],
                                       1 if lower[time_col] == "time_ns" else 1_000_000_000)
            if name not in names:
                missing += 1
                continue
            poses[name] = (pose, stamp)
    period_ns = round(period_s * 1e9)
    importer = Importer(output, camera, compressed=compressed,
                         odometry_from_truth=odometry_from_truth, source=f"folder:{folder}",
                         chunk_size=chunk_size)
    importer.missing = missing
    try:
        for i, path in enumerate(images):
            pose, stamp = poses.get(path.name, (None, None))
            importer.add(path, stamp if stamp is not None else start_ns + i * period_ns, pose)
    except BaseException:
        importer.abort()
        raise
    return importer.finish({"importer": "folder"})
