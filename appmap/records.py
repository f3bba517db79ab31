"""Small immutable records that travel between the pipeline's stages.

Times are integer nanoseconds (``stamp_ns``); angles carry their unit in the name.
Arrays are made read-only on construction so a stage cannot change another's data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Pose2D", "Frame", "Panorama", "readonly"]


def readonly(array: np.ndarray) -> np.ndarray:
    """Return ``array`` with its write flag cleared (a view when it was writable)."""
    view = array.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position in metres, yaw in radians about +z (counter-clockwise)."""

    x: float
    y: float
    yaw_rad: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.x, self.y, self.yaw_rad)):
            raise ValueError(f"pose has non-finite values: {self.x}, {self.y}, {self.yaw_rad}")

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame as decoded from a log, with the poses paired to it.

    ``image`` is (H, W) or (H, W, 3) uint8/uint16, channels RGB.
    """

    index: int
    stamp_ns: int
    image: np.ndarray = field(repr=False)
    odom: Pose2D | None = None
    truth: Pose2D | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "image", readonly(self.image))


@dataclass(frozen=True, slots=True)
class Panorama:
    """A grey panorama in the CONVENTIONS orientation: row 0 highest elevation,
    column 0 forward, azimuth counter-clockwise with the column index.

    ``pixels`` is (rows, cols) float32 in [0, 1].
    """

    stamp_ns: int
    pixels: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if self.pixels.ndim != 2:
            raise ValueError(f"panorama must be 2-D, got shape {self.pixels.shape}")
        object.__setattr__(self, "pixels", readonly(np.asarray(self.pixels, dtype=np.float32)))
