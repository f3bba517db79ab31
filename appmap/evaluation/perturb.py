"""Query-side perturbations: what another camera, calibration or exposure does to a log.

A perturbation rewrites a log (frames, and for calibration errors the camera record) into a
new MCAP log with the same odometry and ground truth, so that the perturbed queries go
through the real reader and pipeline like any other log.  Kinds (``Perturbation.kind``):

calibration errors (the camera record no longer matches the frames)
    ``elevation`` DEG: the frames see ``DEG`` higher than the record says (panoramic: the image
    content moves down by ``DEG`` of elevation; catadioptric: the record's elevation range is
    off by ``-DEG``); ``span`` DEG: the record's elevation range is ``2 DEG`` too narrow
    (panoramic: the content is stretched about the middle row); ``row-offset`` ROWS and
    ``column-offset`` COLS: the image content moves by a fraction of a pixel (panoramic), as two
    calibrations that place pixel centres differently do; ``mirror-centre`` PX and
    ``mirror-radii`` PX: the catadioptric record's centre (``+PX`` in x, ``-PX`` in y) or both
    radii (``+PX``) are off;
imaging
    ``blur`` SIGMA px (Gaussian), ``jpeg`` QUALITY, ``gamma`` EXPONENT, ``exposure`` GAIN
    (clipped at full scale), ``vignetting`` STRENGTH (gain ``1 - s r^2``, ``r`` the radius from
    the optical axis as a fraction of its largest value in the image), ``noise`` STD (Gaussian,
    fraction of full scale), ``resolution`` ROWSxCOLS (panoramic: the frames resampled).

Frames are written as raw ``mono8``/``rgb8`` images (``jpeg`` as JPEG ``CompressedImage``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel, Projection
from appmap.errors import ConfigError
from appmap.image.codec import encode_compressed
from appmap.log.writer import LogWriter
from appmap.log.replay import Replay

__all__ = ["KINDS", "Perturbation", "parse_perturbation", "perturb_log", "perturb_frame"]

#: Kind -> (unit, which projections it applies to).
KINDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "elevation": ("deg", ("panoramic", "catadioptric")),
    "span": ("deg", ("panoramic", "catadioptric")),
    "row-offset": ("rows", ("panoramic",)),
    "column-offset": ("cols", ("panoramic",)),
    "mirror-centre": ("px", ("catadioptric",)),
    "mirror-radii": ("px", ("catadioptric",)),
    "blur": ("px", ("panoramic", "catadioptric")),
    "jpeg": ("quality", ("panoramic", "catadioptric")),
    "gamma": ("", ("panoramic", "catadioptric")),
    "exposure": ("x", ("panoramic", "catadioptric")),
    "vignetting": ("", ("panoramic", "catadioptric")),
    "noise": ("std", ("panoramic", "catadioptric")),
    "resolution": ("", ("panoramic",)),
}


@dataclass(frozen=True, slots=True)
class Perturbation:
    """One perturbation: a kind of ``KINDS`` and its value (``resolution``: (rows, cols))."""

    kind: str
    value: float | tuple[int, int]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"unknown perturbation {self.kind!r}; known: {sorted(KINDS)}")

    @property
    def name(self) -> str:
        if self.kind == "resolution":
            rows, cols = self.value  # type: ignore[misc]
            return f"resolution {rows}x{cols}"
        unit = KINDS[self.kind][0]
        value = float(self.value)  # type: ignore[arg-type]
        if unit in ("deg", "rows", "cols", "px") and self.kind != "blur":
            return f"{self.kind} {value:+g} {unit}"  # an error: its sign matters
        if unit == "x":
            return f"{self.kind} x{value:g}"
        return f"{self.kind} {value:g}{' ' + unit if unit else ''}"

    @property
    def slug(self) -> str:
        """The name as a file-name part: ``elevation_m2_deg``."""
        kind, _, rest = self.name.partition(" ")
        return "_".join([kind, *rest.replace("+", "p").replace("-", "m").split()])

    def applies_to(self, projection: Projection) -> bool:
        return projection.value in KINDS[self.kind][1]


def parse_perturbation(text: str) -> Perturbation:
    """``"blur=1.5"``, ``"resolution=25x120"`` -> :class:`Perturbation`."""
    kind, sep, value = str(text).partition("=")
    kind = kind.strip()
    if not sep:
        raise ConfigError(f"perturbation {text!r} must read KIND=VALUE, e.g. blur=1.5")
    try:
        if kind == "resolution":
            rows, cols = (int(v) for v in value.lower().split("x"))
            return Perturbation(kind, (rows, cols))
        return Perturbation(kind, float(value))
    except ValueError:
        raise ConfigError(f"perturbation {text!r}: bad value {value!r}") from None


def _remap_rows(image: np.ndarray, shift_rows: float, scale: float) -> np.ndarray:
    """Content moved down by ``shift_rows`` and stretched by ``scale`` about the middle row;
    columns moved by nothing (see :func:`_roll_columns`)."""
    rows, cols = image.shape[:2]
    middle = (rows - 1) / 2.0
    src_y = (np.arange(rows) - middle - shift_rows) / scale + middle
    map_y = np.broadcast_to(src_y[:, None], (rows, cols)).astype(np.float32)
    map_x = np.broadcast_to(np.arange(cols, dtype=np.float32)[None, :], (rows, cols))
    return cv2.remap(image, np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _roll_columns(image: np.ndarray, shift_cols: float) -> np.ndarray:
    """Content moved right by a fraction of a column (exact band-limited shift, circular)."""
    cols = image.shape[1]
    spectrum = np.fft.rfft(image, axis=1)
    k = np.arange(spectrum.shape[1])
    phase = np.exp(-2j * np.pi * k * shift_cols / cols)
    phase = phase[None, :, None] if image.ndim == 3 else phase[None, :]
    return np.fft.irfft(spectrum * phase, n=cols, axis=1).astype(np.float32)


def _vignetting(image: np.ndarray, strength: float, camera: CameraModel) -> np.ndarray:
    h, w = image.shape[:2]
    if camera.projection is Projection.PANORAMIC:
        # the optical axis of a panoramic camera is vertical: falloff towards the top and
        # bottom rows, the larger away from the horizon
        r = np.abs(np.linspace(-1.0, 1.0, h))[:, None] * np.ones((1, w))
    else:
        yy, xx = np.mgrid[:h, :w]
        r = np.hypot(xx - camera.center_x, yy - camera.center_y)
        r /= max(float(r.max()), 1e-9)
    gain = (1.0 - strength * r * r).astype(np.float32)
    return image * (gain[:, :, None] if image.ndim == 3 else gain)


def perturb_frame(image: np.ndarray, camera: CameraModel, p: Perturbation,
                  rng: np.random.Generator) -> np.ndarray:
    """One frame (uint8/uint16/float, grey or RGB) -> float32 in [0, 1] of the perturbed
    frame (its size changes only for ``resolution``)."""
    scale = 255.0 if image.dtype == np.uint8 else (65535.0 if image.dtype == np.uint16 else 1.0)
    img = image.astype(np.float32) / np.float32(scale)
    v = p.value
    panoramic = camera.projection is Projection.PANORAMIC
    if p.kind == "elevation" and panoramic:
        pitch = (camera.elevation_max_deg - camera.elevation_min_deg) / (camera.rows - 1)
        img = _remap_rows(img, float(v) / pitch, 1.0)
    elif p.kind == "span" and panoramic:
        span = camera.elevation_max_deg - camera.elevation_min_deg
        img = _remap_rows(img, 0.0, (span + 2.0 * float(v)) / span)
    elif p.kind == "row-offset":
        img = _remap_rows(img, float(v), 1.0)
    elif p.kind == "column-offset":
        img = _roll_columns(img, float(v))
    elif p.kind == "blur":
        img = cv2.GaussianBlur(img, (0, 0), float(v), borderType=cv2.BORDER_REFLECT)
    elif p.kind == "gamma":
        img = np.clip(img, 0.0, 1.0) ** np.float32(v)
    elif p.kind == "exposure":
        img = img * np.float32(v)
    elif p.kind == "vignetting":
        img = _vignetting(img, float(v), camera)
    elif p.kind == "noise":
        img = img + rng.normal(0.0, float(v), img.shape).astype(np.float32)
    elif p.kind == "resolution":
        rows, cols = v  # type: ignore[misc]
        shrink = rows < img.shape[0] or cols < img.shape[1]
        img = cv2.resize(img, (cols, rows),
                         interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return np.clip(img, 0.0, 1.0)


def _perturbed_camera(camera: CameraModel, p: Perturbation) -> CameraModel:
    """The camera record a perturbed log carries."""
    v = p.value
    if camera.projection is Projection.CATADIOPTRIC:
        if p.kind == "elevation":  # the frames see v higher: the record says v lower
            return replace(camera, elevation_min_deg=camera.elevation_min_deg - float(v),
                           elevation_max_deg=camera.elevation_max_deg - float(v))
        if p.kind == "span":
            return replace(camera, elevation_min_deg=camera.elevation_min_deg + float(v),
                           elevation_max_deg=camera.elevation_max_deg - float(v))
        if p.kind == "mirror-centre":
            return replace(camera, center_x=camera.center_x + float(v),
                           center_y=camera.center_y - float(v))
        if p.kind == "mirror-radii":
            return replace(camera, radius_inner=camera.radius_inner + float(v),
                           radius_outer=camera.radius_outer + float(v))
    if p.kind == "resolution":
        rows, cols = v  # type: ignore[misc]
        return replace(camera, rows=int(rows), cols=int(cols))
    return camera


def perturb_log(source: str | Path, target: str | Path, p: Perturbation,
                seed: int = 0) -> Path:
    """Write ``target``: the frames of ``source`` perturbed by ``p``, with the same stamps,
    odometry and ground truth, and the camera record the perturbation implies."""
    replay = Replay(source)
    camera = replay.camera
    if not p.applies_to(camera.projection):
        raise ConfigError(f"perturbation {p.name} does not apply to a {camera.projection.value} "
                          f"camera ({source})")
    rng = np.random.default_rng(seed)
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with LogWriter(target) as writer:
        writer.add_metadata(METADATA_NAME, _perturbed_camera(camera, p).to_metadata())
        for frame in replay:
            pixels = perturb_frame(np.asarray(frame.image), camera, p, rng)
            out = np.round(pixels * 255.0).astype(np.uint8)
            if p.kind == "jpeg":
                writer.write_compressed_image(
                    frame.stamp_ns, encode_compressed(out, "jpeg", int(round(float(p.value)))),
                    "jpeg")
            else:
                writer.write_image(frame.stamp_ns, out)
            if frame.odom is not None:
                writer.write_odometry(frame.stamp_ns, frame.odom)
            if frame.truth is not None:
                writer.write_truth(frame.stamp_ns, frame.truth)
    return target
