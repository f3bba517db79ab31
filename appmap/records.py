"""Small immutable records that travel between the pipeline's stages.

Times are integer nanoseconds (``stamp_ns``); angles carry their unit in the name.
Arrays are made read-only on construction so a stage cannot change another's data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation

import numpy as np

__all__ = ["Pose2D", "Frame", "readonly", "parse_stamp_ns"]


def parse_stamp_ns(text: str, unit_ns: int = 1_000_000_000) -> int:
    """A time written in decimal, ``unit_ns`` nanoseconds per unit (seconds by default), as
    exact integer nanoseconds (half-way cases to even): ``"1700000000.123456789"`` is
    ``1700000000123456789``, which a float of seconds cannot hold (its step there is 238 ns).

    Raises
    ------
    ValueError
        For text that is not a finite decimal number.
    """
    try:
        value = Decimal(str(text).strip())
    except InvalidOperation:
        raise ValueError(f"{text!r} is not a number") from None
    if not value.is_finite():
        raise ValueError(f"{text!r} is not finite")
    return int((value * unit_ns).to_integral_value(rounding=ROUND_HALF_EVEN))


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
