"""``appmap record bielefeld``: the Bielefeld panoramic image database (Moeller et al.) into a
log: a ``.db`` text file whose values are ``w xmin xmax ymin ymax vertRes horizon`` and unwarped
panoramas named ``cv_<x>_<y>...pgm`` for grid indices x, y.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

from appmap.image.camera import CameraModel
from appmap.records import Pose2D
from recorders.errors import RecorderError
from recorders.importers.common import (
    DEFAULT_START_NS,
    IMAGE_SUFFIXES,
    Importer,
    ImportStats,
    read_image,
)

__all__ = ["BielefeldDb", "read_bielefeld_db", "import_bielefeld"]

log = logging.getLogger(__name__)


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
        log.warning("Bielefeld db: grid spacing w=%g taken as %s (--unit-m to say otherwise)",
                    db.w, "centimetres" if unit_m == 0.01 else "metres")
    if not unit_m > 0:
        raise RecorderError(f"--unit-m (unit_m) must be positive, got {unit_m}")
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
                f"elevation range for {rows} rows; give --elevation-min and --elevation-max "
                f"(elevation_min_deg, elevation_max_deg)")
        lo, hi = derived
        log.info("Bielefeld db: elevation %.2f..%.2f deg from vertRes=%g deg/row and horizon "
                 "row %g", lo, hi, db.vert_res, db.horizon)
        elevation_min_deg = lo if elevation_min_deg is None else elevation_min_deg
        elevation_max_deg = hi if elevation_max_deg is None else elevation_max_deg
    camera = CameraModel.panoramic(rows, cols, elevation_min_deg, elevation_max_deg)
    step_m = db.w * unit_m
    period_ns = round(period_s * 1e9)
    importer = Importer(output, camera, compressed=compressed,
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
