"""The camera model of CONVENTIONS section 2: panoramic or catadioptric frames.

A model is read from the log's ``appmap.camera`` metadata record (string keys and values),
from a TOML or JSON file with the same keys, or built from command-line flags.
"""

from __future__ import annotations

import enum
import json
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from appmap.errors import CameraModelError
from appmap.params import check_keys

__all__ = ["Projection", "Mirror", "CameraModel", "METADATA_NAME", "MAX_FRAME_PIXELS",
           "load_camera_file"]

METADATA_NAME = "appmap.camera"

#: The largest frame read anywhere (2^25 pixels, 33.5 Mpx): an 8K equirectangular panorama
#: (7680 x 3840, 29.5 Mpx) fits, and a raw RGB frame of this size (96 MiB) fits in a log message
#: (``appmap.log.damage.MAX_MESSAGE_BYTES``). Larger images are refused before they are decoded.
MAX_FRAME_PIXELS = 1 << 25


class Projection(enum.Enum):
    PANORAMIC = "panoramic"
    CATADIOPTRIC = "catadioptric"


class Mirror(enum.Enum):
    #: Elevation linear in image radius.
    EQUIANGULAR = "equiangular"


_PANORAMIC_KEYS = ("rows", "cols", "elevation_min_deg", "elevation_max_deg")
_CATADIOPTRIC_KEYS = (
    "width", "height", "center_x", "center_y", "radius_inner", "radius_outer",
    "elevation_min_deg", "elevation_max_deg",
)


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Geometry of the frames in a log.

    For ``PANORAMIC`` frames ``rows``/``cols`` give the frame size. For ``CATADIOPTRIC``
    frames ``width``/``height`` give the image size and the ring between ``radius_inner`` and
    ``radius_outer`` (pixels) around (``center_x``, ``center_y``) holds the view, elevation
    ``elevation_min_deg`` at the inner radius and ``elevation_max_deg`` at the outer one.
    """

    projection: Projection
    elevation_min_deg: float
    elevation_max_deg: float
    rows: int = 0
    cols: int = 0
    width: int = 0
    height: int = 0
    center_x: float = 0.0
    center_y: float = 0.0
    radius_inner: float = 0.0
    radius_outer: float = 0.0
    mirror: Mirror = Mirror.EQUIANGULAR

    def __post_init__(self) -> None:
        if not (math.isfinite(self.elevation_min_deg) and math.isfinite(self.elevation_max_deg)):
            raise CameraModelError("camera model: elevation range must be finite numbers")
        if not -90.0 <= self.elevation_min_deg < self.elevation_max_deg <= 90.0:
            raise CameraModelError(
                f"camera model: need -90 <= elevation_min_deg < elevation_max_deg <= 90, got "
                f"{self.elevation_min_deg} and {self.elevation_max_deg}"
            )
        if self.projection is Projection.PANORAMIC:
            if self.rows < 2 or self.cols < 8:
                raise CameraModelError(
                    f"camera model: panoramic frames need rows >= 2 and cols >= 8, got "
                    f"{self.rows}x{self.cols}"
                )
        else:
            if self.width < 8 or self.height < 8:
                raise CameraModelError(
                    f"camera model: catadioptric image size {self.width}x{self.height} too small"
                )
            if not 0 <= self.radius_inner < self.radius_outer:
                raise CameraModelError(
                    f"camera model: need 0 <= radius_inner < radius_outer, got "
                    f"{self.radius_inner} and {self.radius_outer}"
                )
        height, width = self.image_shape
        if height * width > MAX_FRAME_PIXELS:
            raise CameraModelError(
                f"camera model: frames of {width}x{height} are over the limit of "
                f"{MAX_FRAME_PIXELS} pixels (an 8K panorama fits); check the camera model")

    @property
    def image_shape(self) -> tuple[int, int]:
        """(height, width) of the frames this model describes."""
        if self.projection is Projection.PANORAMIC:
            return (self.rows, self.cols)
        return (self.height, self.width)

    @classmethod
    def panoramic(cls, rows: int, cols: int, elevation_min_deg: float,
                  elevation_max_deg: float) -> CameraModel:
        return cls(Projection.PANORAMIC, float(elevation_min_deg), float(elevation_max_deg),
                   rows=int(rows), cols=int(cols))

    @classmethod
    def catadioptric(cls, width: int, height: int, center_x: float, center_y: float,
                     radius_inner: float, radius_outer: float, elevation_min_deg: float,
                     elevation_max_deg: float) -> CameraModel:
        return cls(Projection.CATADIOPTRIC, float(elevation_min_deg), float(elevation_max_deg),
                   width=int(width), height=int(height), center_x=float(center_x),
                   center_y=float(center_y), radius_inner=float(radius_inner),
                   radius_outer=float(radius_outer))

    @classmethod
    def from_mapping(cls, values: dict[str, object], source: str = "camera model") -> CameraModel:
        """Build from string keys to string (or number) values, as in the metadata record."""
        check_keys(source, values, [f.name for f in fields(cls)], CameraModelError)
        try:
            projection = Projection(str(values.get("projection", "panoramic")).strip().lower())
        except ValueError:
            raise CameraModelError(
                f"{source}: projection {values.get('projection')!r} is not one of "
                f"{[p.value for p in Projection]}"
            ) from None
        keys = _PANORAMIC_KEYS if projection is Projection.PANORAMIC else _CATADIOPTRIC_KEYS
        missing = [k for k in keys if k not in values]
        if missing:
            raise CameraModelError(f"{source}: {projection.value} camera needs keys {missing}")
        kwargs: dict[str, object] = {}
        for key in keys:
            try:
                number = float(str(values[key]).strip())
            except ValueError:
                raise CameraModelError(f"{source}: {key}={values[key]!r} is not a number") from None
            if not math.isfinite(number):
                raise CameraModelError(f"{source}: {key}={values[key]!r} is not finite")
            integer = key in ("rows", "cols", "width", "height")
            kwargs[key] = int(round(number)) if integer else number
        if "mirror" in values:
            try:
                kwargs["mirror"] = Mirror(str(values["mirror"]).strip().lower())
            except ValueError:
                raise CameraModelError(
                    f"{source}: mirror {values['mirror']!r} is not supported; supported: "
                    f"{[m.value for m in Mirror]}"
                ) from None
        return cls(projection=projection, **kwargs)  # type: ignore[arg-type]

    def to_metadata(self) -> dict[str, str]:
        """String keys to string values, for the ``appmap.camera`` metadata record."""
        keys = _PANORAMIC_KEYS if self.projection is Projection.PANORAMIC else _CATADIOPTRIC_KEYS
        out = {"projection": self.projection.value}
        for key in keys:
            value = getattr(self, key)
            out[key] = str(value) if isinstance(value, int) else repr(float(value))
        if self.projection is Projection.CATADIOPTRIC:
            out["mirror"] = self.mirror.value
        return out


def load_camera_file(path: str | Path) -> CameraModel:
    """Read a camera model from a TOML or JSON file with the metadata record's keys."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CameraModelError(f"cannot read camera file {path}: {exc.strerror}") from None
    try:
        values = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise CameraModelError(f"camera file {path} is not valid TOML/JSON: {exc}") from None
    if "camera" in values and isinstance(values["camera"], dict):
        values = values["camera"]
    if not isinstance(values, dict):
        raise CameraModelError(f"camera file {path}: expected a table of keys")
    return CameraModel.from_mapping(values, source=f"camera file {path}")
