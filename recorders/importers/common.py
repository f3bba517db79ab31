"""What the importers share: the writer of frames with ground truth that counts what it skips,
image files read safely, and the CSV tables and times the databases come with.

Frames are written as ``sensor_msgs/msg/Image`` (or CompressedImage when asked) with
``geometry_msgs/msg/PoseStamped`` ground truth on ``/ground_truth/pose`` at the same stamp, and
optionally ``nav_msgs/msg/Odometry`` equal to the truth (noise-free). Unreadable or wrongly
sized image files are skipped and counted with a warning; they never stop the import. An
image's size is read from its file header before it is decoded
(:func:`appmap.image.codec.image_file_size`), so that a file of another size, or one over
``appmap.image.camera.MAX_FRAME_PIXELS``, is never decoded. Times written in a table are read
as exact decimals into integer nanoseconds (:func:`appmap.records.parse_stamp_ns`): an image and
its pose are never a rounding apart.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError
from appmap.image.codec import check_pixels, encode_compressed, image_file_size
from appmap.log.writer import LogWriter
from appmap.records import Pose2D, parse_stamp_ns
from recorders.errors import RecorderError

__all__ = ["ImportStats", "Importer", "read_image", "panoramic_camera_for", "list_images",
           "read_csv", "number", "maybe_number", "table_stamp_ns", "IMAGE_SUFFIXES",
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


class Importer:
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
            "recorder": "appmap recorders.importers",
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
        with contextlib.suppress(OSError):
            self.writer.close()


def list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def read_csv(path: Path, what: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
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


def number(text: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RecorderError(f"{path}:{line}: {column}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise RecorderError(f"{path}:{line}: {column}={text!r} is not finite")
    return value


def maybe_number(text: str, path: Path, line: int, column: str) -> float | None:
    """A number, or None for an empty field or NaN; other text is an error."""
    if text.strip() == "" or text.strip().lower() == "nan":
        return None
    return number(text, path, line, column)


def table_stamp_ns(text: str, path: Path, line: int, column: str, unit_ns: int) -> int:
    """A time of a table (``unit_ns`` nanoseconds per unit: 10**9 for seconds, 10**6 for
    milliseconds, 1 for nanoseconds) as exact integer nanoseconds."""
    try:
        return parse_stamp_ns(text, unit_ns)
    except ValueError:
        raise RecorderError(f"{path}:{line}: {column}={text!r} is not a finite time") from None
