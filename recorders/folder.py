"""Importers: image databases on disk to ROS 2 MCAP logs (frames + ground truth).

Three layouts:

- :func:`import_folder`: a folder of images (``.png``, ``.jpg``/``.jpeg``, ``.pgm``/``.ppm``,
  ``.bmp``, ``.tif``/``.tiff``) taken in sorted name order, and a poses CSV with the columns
  ``image,x,y,yaw`` (image file name relative to the folder, x and y in metres, yaw in radians
  counter-clockwise) and optionally ``time`` (seconds since the Unix epoch) or ``time_ns``.
- :func:`import_bielefeld`: the Bielefeld panoramic image database (Moeller et al.): a ``.db``
  text file whose values are ``w xmin xmax ymin ymax vertRes horizon`` and unwarped panoramas
  named ``cv_<x>_<y>...pgm`` for grid indices x, y.
- :func:`import_bob`: a BoB robotics image database: a folder with ``database_entries.csv``
  (columns ``X [mm]``, ``Y [mm]``, ``Z [mm]``, ``Heading [degrees]``, ``Filename``, optionally
  ``Timestamp [ms]``; header names are stripped of spaces, as BoB's own reader does).

Frames are written as ``sensor_msgs/msg/Image`` (or CompressedImage when asked) with
``geometry_msgs/msg/PoseStamped`` ground truth on ``/ground_truth/pose`` at the same stamp, and
optionally ``nav_msgs/msg/Odometry`` equal to the truth (noise-free). Stamps are the CSV's
times when given, else ``start_ns + i * period_s``. Unreadable or wrongly sized image files are
skipped and counted with a warning; they never stop the import. An image's size is read from
its file header before it is decoded (:func:`appmap.image.codec.image_file_size`), so that a
file of another size, or one over ``appmap.image.camera.MAX_FRAME_PIXELS``, is never decoded.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError
from appmap.image.codec import check_pixels, encode_compressed, image_file_size
from appmap.log.writer import LogWriter
from appmap.records import Pose2D
from recorders.errors import RecorderError

__all__ = ["ImportStats", "BielefeldDb", "import_folder", "import_bielefeld", "import_bob",
           "read_bielefeld_db", "read_image", "panoramic_camera_for", "IMAGE_SUFFIXES",
           "DEFAULT_START_NS"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff")
DEFAULT_START_NS = 1_700_000_000_000_000_000
IMPORT_METADATA = "appmap.recording"


@dataclass(frozen=True, slots=True)
class ImportStats:
    """What an import wrote and skipped.

    Attributes
    ----------
    output : Path
    frames_written : int
    unreadable : int
        Image files that could not be decoded (skipped).
    wrong_size : int
        Images whose size differs from the camera model (skipped).
    missing_images : int
        Rows (poses) whose image file is absent.
    without_pose : int
        Frames written without ground truth (no pose for the image).
    camera : CameraModel
    """

    output: Path
    frames_written: int
    unreadable: int
    wrong_size: int
    missing_images: int
    without_pose: int
    camera: CameraModel


def read_image(path: Path) -> np.ndarray | None:
    """An image file as (H, W) grey or (H, W, 3) RGB uint8 (uint16 grey kept); None if
    unreadable or over ``MAX_FRAME_PIXELS`` (said in a warning; not decoded)."""
    try:
        width, height = image_file_size(path)
    except (AppmapError, OSError):
        return None
    try:
        check_pixels(width, height, what=f"image {path}")
    except AppmapError as exc:
        log.warning("skipping %s", exc)
        return None
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        if image.dtype != np.uint8:
            image = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else None
            if image is None:
                return None
        code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
        return cv2.cvtColor(image, code)
    if image.dtype not in (np.uint8, np.uint16):
        return None
    return image


def panoramic_camera_for(image_path: str | Path, elevation_min_deg: float,
                         elevation_max_deg: float) -> CameraModel:
    """A panoramic camera model sized from one image file (rows, cols = its height, width)."""
    image = read_image(Path(image_path))
    if image is None:
        raise RecorderError(f"cannot read image {image_path}")
    return CameraModel.panoramic(image.shape[0], image.shape[1], elevation_min_deg,
                                 elevation_max_deg)


class _Importer:
    """Writes frames with ground truth, counting what is skipped."""

    def __init__(self, output: str | Path, camera: CameraModel, *, compressed: str | None,
                 odometry_from_truth: bool, source: str, chunk_size: int) -> None:
        if compressed is not None:
            compressed = {"jpg": "jpeg"}.get(compressed.lower(), compressed.lower())
            if compressed not in ("jpeg", "png"):
                raise RecorderError(f"compressed format {compressed!r} is not jpeg or png")
        self.camera = camera
        self.compressed = compressed
        self.odometry = odometry_from_truth
        self.source = source
        self.writer = LogWriter(output, chunk_size=chunk_size)
        self.writer.add_metadata(METADATA_NAME, camera.to_metadata())
        self.written = self.unreadable = self.wrong_size = self.without_pose = 0
        self.missing = 0
        self._warnings = 0
        self._last_stamp = -1

    def _warn(self, text: str, *args: object) -> None:
        self._warnings += 1
        if self._warnings <= 5:
            log.warning(text, *args)
        elif self._warnings == 6:
            log.warning("more files skipped; the total is reported at the end")

    def add(self, path: Path, stamp_ns: int, pose: Pose2D | None) -> None:
        try:
            width, height = image_file_size(path)
        except (AppmapError, OSError) as exc:
            self.unreadable += 1
            self._warn("skipping unreadable image file %s: %s", path, exc)
            return
        if (height, width) != self.camera.image_shape:   # not decoded
            self.wrong_size += 1
            self._warn("skipping %s: %dx%d, the camera model says %dx%d", path.name, width,
                       height, self.camera.image_shape[1], self.camera.image_shape[0])
            return
        image = read_image(path)
        if image is None or image.shape[:2] != self.camera.image_shape:
            self.unreadable += 1
            self._warn("skipping unreadable image file %s", path)
            return
        stamp_ns = max(int(stamp_ns), self._last_stamp + 1)
        self._last_stamp = stamp_ns
        if self.compressed:
            self.writer.write_compressed_image(stamp_ns, encode_compressed(image, self.compressed),
                                               self.compressed)
        else:
            self.writer.write_image(stamp_ns, image)
        self.written += 1
        if pose is None:
            self.without_pose += 1
            return
        self.writer.write_truth(stamp_ns, pose)
        if self.odometry:
            self.writer.write_odometry(stamp_ns, pose)

    def finish(self, extra: dict[str, object] | None = None) -> ImportStats:
        skipped = self.unreadable + self.wrong_size
        if skipped:
            log.warning("%d image file(s) skipped (%d unreadable, %d of the wrong size)",
                        skipped, self.unreadable, self.wrong_size)
        if self.missing:
            log.warning("%d pose row(s) name image files that are not there", self.missing)
        if self.without_pose:
            log.warning("%d frame(s) have no pose (no ground truth written for them)",
                        self.without_pose)
        values: dict[str, object] = {
            "frames": self.written, "unreadable_files": self.unreadable,
            "wrong_size_files": self.wrong_size, "missing_images": self.missing,
            "frames_without_pose": self.without_pose, "source": self.source,
            "stop_reason": "end_of_source", "compressed": self.compressed or "none",
            "recorder": "appmap recorders.folder",
        }
        values.update(extra or {})
        self.writer.add_metadata(IMPORT_METADATA, {k: str(v) for k, v in values.items()})
        self.writer.close()
        if self.written == 0:
            raise RecorderError(f"no frames were imported from {self.source}: every image was "
                                "unreadable or of the wrong size")
        return ImportStats(self.writer.path, self.written, self.unreadable, self.wrong_size,
                           self.missing, self.without_pose, self.camera)

    def abort(self) -> None:
        try:
            self.writer.close()
        except OSError:
            pass


def list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _read_csv(path: Path, what: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header (names stripped) and (line number, fields) rows; blank and # lines skipped."""
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            rows = []
            header: list[str] | None = None
            for fields in reader:
                number = reader.line_num
                if not fields or not "".join(fields).strip() or fields[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header = [f.strip() for f in fields]
                else:
                    rows.append((number, [f.strip() for f in fields]))
    except OSError as exc:
        raise RecorderError(f"cannot read {what} {path}: {exc.strerror}") from None
    except (csv.Error, UnicodeDecodeError) as exc:
        raise RecorderError(f"{what} {path} is not a readable CSV: {exc}") from None
    if header is None:
        raise RecorderError(f"{what} {path} is empty")
    return header, rows


def _number(text: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RecorderError(f"{path}:{line}: {column}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise RecorderError(f"{path}:{line}: {column}={text!r} is not finite")
    return value


def _maybe_number(text: str, path: Path, line: int, column: str) -> float | None:
    """A number, or None for an empty field or NaN; other text is an error."""
    if text.strip() == "" or text.strip().lower() == "nan":
        return None
    return _number(text, path, line, column)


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
        header, rows = _read_csv(path, "poses CSV")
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
            pose = Pose2D(_number(fields[col["x"]], path, line, "x"),
                          _number(fields[col["y"]], path, line, "y"),
                          _number(fields[col["yaw"]], path, line, "yaw"))
            stamp = None
            if time_col is not None:
                t = fields[time_col]
                stamp = int(_number(t, path, line, "time_ns")) if lower[time_col] == "time_ns" \
                    else round(_number(t, path, line, "time") * 1e9)
            if name not in names:
                missing += 1
                continue
            poses[name] = (pose, stamp)
    period_ns = round(period_s * 1e9)
    importer = _Importer(output, camera, compressed=compressed,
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


# --------------------------------------------------------------------------- Bielefeld


@dataclass(frozen=True, slots=True)
class BielefeldDb:
    """The values of a Bielefeld ``.db`` file: grid spacing ``w`` (db units), the grid index
    ranges ``xmin..xmax`` and ``ymin..ymax``, ``vert_res`` (degrees of elevation per image row)
    and ``horizon`` (the row, counted from 0 at the top, that looks at elevation 0)."""

    w: float
    xmin: float
    xmax: float
    ymin: float
    ymax: float
    vert_res: float
    horizon: float

    def elevation_range(self, rows: int) -> tuple[float, float] | None:
        """(min, max) elevation in degrees of the last and the first of ``rows`` rows, or None
        when the values do not give a usable range."""
        if not (self.vert_res > 0 and math.isfinite(self.horizon)):
            return None
        top = self.horizon * self.vert_res
        bottom = (self.horizon - (rows - 1)) * self.vert_res
        if not -90.0 <= bottom < top <= 90.0:
            return None
        return bottom, top


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def read_bielefeld_db(path: str | Path) -> BielefeldDb:
    """Parse a ``.db`` file: the first line holding 7 numbers, read as
    ``w xmin xmax ymin ymax vertRes horizon`` (a line of those names is skipped)."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise RecorderError(f"cannot read Bielefeld db file {path}: {exc.strerror}") from None
    for line in text.splitlines():
        tokens = line.replace(",", " ").split()
        if len(tokens) >= 7 and all(_NUMBER.fullmatch(t) for t in tokens[:7]):
            v = [float(t) for t in tokens[:7]]
            if not v[0] > 0:
                raise RecorderError(f"{path}: grid spacing w={tokens[0]} must be positive")
            return BielefeldDb(*v)
    raise RecorderError(f"{path}: no line with the 7 numbers 'w xmin xmax ymin ymax vertRes "
                        "horizon'")


_CV_NAME = re.compile(r"^cv_(-?\d+)_(-?\d+)", re.IGNORECASE)


def import_bielefeld(db_file: str | Path, output: str | Path, *,
                     images_dir: str | Path | None = None, unit_m: float | None = None,
                     elevation_min_deg: float | None = None,
                     elevation_max_deg: float | None = None, yaw_rad: float = 0.0,
                     period_s: float = 0.2, start_ns: int = DEFAULT_START_NS,
                     compressed: str | None = None, odometry_from_truth: bool = False,
                     chunk_size: int = 1 << 20) -> ImportStats:
    """The Bielefeld panoramic database (one ``.db`` file and ``cv_<x>_<y>*.pgm``) -> a log.

    Parameters
    ----------
    db_file : str or Path
        The ``.db`` file (values ``w xmin xmax ymin ymax vertRes horizon``).
    output : str or Path
        The ``.mcap`` log to write.
    images_dir : str or Path, optional
        Where the ``cv_*`` images are; default: the db file's folder.
    unit_m : float, optional
        Metres per db unit. Positions are ``(x_index * w, y_index * w) * unit_m``. Default:
        an assumption, logged: ``w >= 1`` is taken as centimetres (0.01; the databases' grids
        are 10-50 cm), a smaller ``w`` as metres (1.0). Give it to be sure.
    elevation_min_deg, elevation_max_deg : float, optional
        The panoramas' elevation range. Default: derived as ``horizon * vertRes`` for row 0 and
        ``(horizon - (rows - 1)) * vertRes`` for the last row, i.e. taking ``vertRes`` as
        degrees per row and ``horizon`` as the 0-based row of elevation 0 (an assumption, logged);
        when that gives no valid range both must be given.
    yaw_rad : float
        Heading of every image (the database's images are all taken facing the same way,
        assumed to be along the grid's +x axis: 0).
    period_s, start_ns : float, int
        Frame stamps ``start_ns + i * period_s``; frames in row-major grid order (y, then x).

    Returns
    -------
    ImportStats
    """
    db_path = Path(db_file)
    db = read_bielefeld_db(db_path)
    folder = Path(images_dir) if images_dir is not None else db_path.parent
    if not folder.is_dir():
        raise RecorderError(f"no such image folder: {folder}")
    entries = []
    for p in folder.iterdir():
        m = _CV_NAME.match(p.name)
        if m and p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
            entries.append((int(m.group(2)), int(m.group(1)), p))
    if not entries:
        raise RecorderError(f"no cv_<x>_<y>*.pgm images in {folder}")
    entries.sort()
    outside = [p.name for y, x, p in entries
               if not (db.xmin <= x <= db.xmax and db.ymin <= y <= db.ymax)]
    if outside:
        log.warning("%d image(s) have grid indices outside the db ranges x %g..%g, y %g..%g "
                    "(e.g. %s); imported anyway", len(outside), db.xmin, db.xmax, db.ymin,
                    db.ymax, outside[0])
    if unit_m is None:
        unit_m = 0.01 if db.w >= 1 else 1.0
        log.info("Bielefeld db: grid spacing w=%g taken as %s (give unit_m to change)", db.w,
                 "centimetres" if unit_m == 0.01 else "metres")
    if not unit_m > 0:
        raise RecorderError(f"unit_m must be positive, got {unit_m}")
    first = None
    for _, _, p in entries:
        first = read_image(p)
        if first is not None:
            break
    if first is None:
        raise RecorderError(f"none of the {len(entries)} cv_* images in {folder} is readable")
    rows, cols = first.shape[:2]
    if elevation_min_deg is None or elevation_max_deg is None:
        derived = db.elevation_range(rows)
        if derived is None:
            raise RecorderError(
                f"{db_path}: vertRes={db.vert_res:g}, horizon={db.horizon:g} give no valid "
                f"elevation range for {rows} rows; give elevation_min_deg and elevation_max_deg")
        lo, hi = derived
        log.info("Bielefeld db: elevation %.2f..%.2f deg from vertRes=%g deg/row and horizon "
                 "row %g", lo, hi, db.vert_res, db.horizon)
        elevation_min_deg = lo if elevation_min_deg is None else elevation_min_deg
        elevation_max_deg = hi if elevation_max_deg is None else elevation_max_deg
    camera = CameraModel.panoramic(rows, cols, elevation_min_deg, elevation_max_deg)
    step_m = db.w * unit_m
    period_ns = round(period_s * 1e9)
    importer = _Importer(output, camera, compressed=compressed,
                         odometry_from_truth=odometry_from_truth, source=f"bielefeld:{db_path}",
                         chunk_size=chunk_size)
    try:
        for i, (y, x, p) in enumerate(entries):
            importer.add(p, start_ns + i * period_ns, Pose2D(x * step_m, y * step_m, yaw_rad))
    except BaseException:
        importer.abort()
        raise
    return importer.finish({"importer": "bielefeld", "grid_step_m": repr(step_m),
                            "unit_m": repr(unit_m)})


# --------------------------------------------------------------------------- BoB robotics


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
    header, rows = _read_csv(entries_path, "BoB database")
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
            raise RecorderError("a BoB database needs a camera model, or elevation_min_deg and "
                                "elevation_max_deg for a panoramic one sized from the images")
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
    importer = _Importer(output, camera, compressed=compressed,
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
            values = [_maybe_number(fields[c], entries_path, line, header[c])
                      for c in (cx, cy, ch)]
            pose = None
            if None not in values:  # BoB writes unknown values as empty fields (pandas NaN)
                x_mm, y_mm, heading_deg = values
                yaw = math.remainder(sign * math.radians(heading_deg), 2 * math.pi)
                pose = Pose2D(x_mm / 1000.0, y_mm / 1000.0, yaw)
            stamp = start_ns + i * period_ns
            if ct is not None and len(fields) > ct and fields[ct]:
                stamp = start_ns + round(_number(fields[ct], entries_path, line, header[ct]) * 1e6)
            importer.add(image_path, stamp, pose)
    except BaseException:
        importer.abort()
        raise
    return importer.finish({"importer": "bob"})
