"""Indoor scenes made of axis-aligned boxes, textured faces and lights.

Frames: the map frame, metres, ``z`` up, the floor at ``z = 0``; the image set's grid starts at
the origin and extends along +x and +y (``recorders.sim.sets``).

A scene is

- the **room**, one box seen from inside (floor, ceiling, four walls);
- **furniture**, boxes seen from outside (tables, shelves, cabinets, lamp fixtures), always
  outside the grid area so the robot never drives through them;
- **decals**, textured rectangles on the room's faces (posters, doors, rugs, windows), with an
  optional emitted radiance (window glass);
- **lights**: point lamps (Lambertian, inverse-square) and window light (the window as an area
  source of sky light, plus a directional sun beam through the opening), and an ambient term.

Faces of a box are numbered ``0..5`` as ``-x, +x, -y, +y, -z, +z``. A face's texture
coordinates are ``(u, v)`` in metres along the axes ``FACE_UV_AXES[face // 2]`` (walls: ``u``
horizontal, ``v = z``; floor and ceiling: ``u = x``, ``v = y``). Textures on vertical faces
appear upright and unmirrored to a viewer in front of the face.

The scenes of the papers' image sets are built by :func:`recorders.sim.build.build_scene`, the
lights of each lighting variant by :mod:`recorders.sim.lighting`, and people walking through
them by :func:`recorders.sim.people.walking_people`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


__all__ = [
    "FACE_NAMES",
    "FACE_UV_AXES",
    "LIGHTINGS",
    "Material",
    "Box",
    "Decal",
    "PointLight",
    "Window",
    "WindowLight",
    "Person",
    "Scene",
    "inward",
]

Vec3 = tuple[float, float, float]
Colour = tuple[float, float, float]

FACE_NAMES = ("-x", "+x", "-y", "+y", "-z", "+z")
#: For a face's normal axis (0, 1, 2), the world axes of its texture coordinates (u, v).
FACE_UV_AXES = ((1, 2), (0, 2), (0, 1))

#: Lighting variants understood by ``build_scene``.
LIGHTINGS = ("day", "night", "lamps-off", "dim")



@dataclass(frozen=True, eq=False)
class Material:
    """How one face looks.

    Attributes
    ----------
    texture : (h, w, 3) float32
        Albedo in [0, 1].
    repeat_m : float
        Metres covered by the texture's width; it tiles over the face (height by aspect).
    stretch : bool
        Stretch the texture once over the whole face instead of tiling it (shelf fronts).
    emission : RGB
        Radiance the face emits whatever the lighting (a lit lamp shade).
    """

    texture: np.ndarray = field(repr=False)
    repeat_m: float = 1.0
    stretch: bool = False
    emission: Colour = (0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box ``lo <= p <= hi`` (metres) with one material per face."""

    name: str
    lo: Vec3
    hi: Vec3
    materials: tuple[Material, ...] = field(repr=False)

    def __post_init__(self) -> None:
        if len(self.materials) != 6:
            raise ValueError(f"box {self.name!r} needs 6 materials, got {len(self.materials)}")
        if not all(high > low for low, high in zip(self.lo, self.hi)):
            raise ValueError(f"box {self.name!r} is empty: lo {self.lo}, hi {self.hi}")


@dataclass(frozen=True, eq=False)
class Decal:
    """A textured rectangle on one of the room's faces.

    Attributes
    ----------
    face : int
        Room face, 0..5.
    u_range_m, v_range_m : (float, float)
        Extent in the face's world coordinates (``FACE_UV_AXES``), metres.
    texture : (h, w, 3) float32
        Albedo, stretched over the rectangle, row 0 at the top for walls.
    glow : (h, w, 3) float32 or None
        Emitted radiance over the same rectangle (window glass), not affected by lights.
    """

    face: int
    u_range_m: tuple[float, float]
    v_range_m: tuple[float, float]
    texture: np.ndarray = field(repr=False)
    glow: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class PointLight:
    """A lamp: irradiance ``intensity * colour * cos(theta) / d**2`` (no cut-off)."""

    position: Vec3
    colour: Colour
    intensity: float


@dataclass(frozen=True)
class Window:
    """An opening in a wall of the room: room face 0..3 and its rectangle (metres)."""

    face: int
    u_range_m: tuple[float, float]
    v_range_m: tuple[float, float]


@dataclass(frozen=True)
class WindowLight:
    """Daylight through a window.

    Attributes
    ----------
    window : Window
    sky : RGB
        Radiance of the opening as an area source (Lambertian emitter).
    sun : RGB
        Irradiance of the sun beam on a surface facing it; zero for none.
    sun_direction : (3,) float
        Unit direction the sunlight travels (into the room, downwards).
    """

    window: Window
    sky: Colour
    sun: Colour = (0.0, 0.0, 0.0)
    sun_direction: Vec3 = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class Person:
    """A moving occluder: a vertical cylinder standing on the floor at (x, y), metres."""

    x: float
    y: float
    radius_m: float = 0.2
    height_m: float = 1.75
    shirt: Colour = (0.55, 0.12, 0.1)
    trousers: Colour = (0.12, 0.14, 0.3)
    skin: Colour = (0.8, 0.6, 0.48)


@dataclass(frozen=True, eq=False)
class Scene:
    """A room, its furniture, decals and lights (see the module docstring)."""

    name: str
    lighting: str
    seed: int
    room: Box
    furniture: tuple[Box, ...]
    decals: tuple[Decal, ...]
    windows: tuple[Window, ...]
    point_lights: tuple[PointLight, ...]
    window_lights: tuple[WindowLight, ...]
    ambient: Colour

    @property
    def boxes(self) -> tuple[Box, ...]:
        """The room first, then the furniture."""
        return (self.room, *self.furniture)


def inward(face: int) -> tuple[int, int]:
    """(axis, sign) of the inward normal of a room face."""
    return face // 2, 1 if face % 2 == 0 else -1
