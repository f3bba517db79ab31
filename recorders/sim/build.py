"""The scenes of the papers' image sets: a room around the set's grid, furniture along its walls
outside the grid, posters, doors, windows and lamps, drawn from a seeded style per set.

``build_scene`` makes the same geometry for every lighting of a (set, seed); only lights and
emission differ (:func:`recorders.sim.lighting.add_lights`).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from appmap.errors import AppmapError
from recorders.sim import textures as tex
from recorders.sim.lighting import add_lights, sun_direction
from recorders.sim.scene import (
    LIGHTINGS,
    Box,
    Decal,
    Material,
    Scene,
    Vec3,
    Window,
    inward,
)
from recorders.sim.sets import ImageSet, get_set

__all__ = ["build_scene"]

_CLEARANCE_M = 0.3  # free space between the grid and any furniture


@dataclass(frozen=True)
class _Style:
    height_m: float
    margins_m: tuple[float, float, float, float]  # -x, +x, -y, +y beyond the grid
    floor: str
    wall: str
    kinds: tuple[str, ...]
    kinds_high_x: tuple[str, ...] = ()  # furniture for the +x half (the combined area)
    posters: tuple[str, ...] = ("astronaut", "coffee", "chelsea", "rocket")
    window_walls: tuple[int, ...] = (0, 1, 2, 3)
    corridor: bool = False
    rug: bool = False


_STYLES = {
    "lab1": _Style(3.0, (1.2, 1.0, 1.3, 1.1), "vinyl", "plaster",
                   ("bench", "shelf", "cabinet", "bench", "locker"),
                   posters=("hubble_deep_field", "immunohistochemistry", "retina", "text")),
    "lab2": _Style(3.2, (1.3, 1.2, 1.4, 1.2), "vinyl", "plaster",
                   ("bench", "shelf", "cabinet", "locker", "bench"),
                   posters=("hubble_deep_field", "colorwheel", "cell", "page", "moon")),
    "office": _Style(2.7, (1.1, 1.3, 1.0, 1.2), "carpet", "paint",
                     ("desk", "shelf", "cabinet", "shelf"),
                     posters=("astronaut", "rocket", "coins", "clock")),
    "hall": _Style(3.6, (1.5, 1.5, 1.4, 1.5), "stone", "brick",
                   ("bench", "cabinet", "plant", "shelf"),
                   posters=("rocket", "hubble_deep_field", "logo")),
    "corridor1": _Style(2.6, (2.6, 2.4, 0.5, 0.55), "vinyl", "paint", ("radiator",),
                        posters=("page", "text", "coins", "camera"), window_walls=(0, 1),
                        corridor=True),
    "corridor2": _Style(2.6, (2.5, 2.7, 0.55, 0.5), "tiles", "plaster", ("radiator",),
                        posters=("page", "text", "colorwheel", "clock"), window_walls=(0, 1),
                        corridor=True),
    "living-room": _Style(2.6, (1.2, 1.3, 1.3, 1.2), "parquet", "paint",
                          ("sofa", "shelf", "cabinet", "plant"),
                          posters=("astronaut", "chelsea", "coffee", "rocket"), rug=True),
    "kitchen": _Style(2.5, (1.1, 1.2, 1.1, 1.2), "checker", "kitchen",
                      ("counter", "fridge", "counter", "counter"),
                      posters=("coffee", "chelsea")),
    "combined": _Style(2.6, (1.2, 1.3, 1.3, 1.2), "checker", "paint",
                       ("counter", "fridge", "counter"), ("sofa", "shelf", "cabinet", "plant"),
                       posters=("astronaut", "chelsea", "coffee", "rocket"), rug=True),
}


def _materials(rng: np.random.Generator) -> dict[str, Material]:
    """The scene's palette, drawn once per (set, seed)."""
    s = int(rng.integers(0, 2**31))
    hue = rng.uniform(0.85, 1.0, 3)
    paint = tuple(float(c) for c in np.clip(hue * rng.uniform(0.7, 0.85), 0, 1))
    return {
        "vinyl": Material(tex.tiles((256, 256), s + 1, (4, 4), (0.55, 0.56, 0.52), (0.4, 0.4, 0.38),
                                    1, 0.05), 1.2),
        "tiles": Material(tex.tiles((256, 256), s + 2, (4, 4), (0.7, 0.66, 0.6), (0.3, 0.3, 0.3)),
                          1.2),
        "stone": Material(tex.tint(tex.photo("gravel"), (0.3, 0.28, 0.26), (0.8, 0.77, 0.72)),
                          1.5),
        "carpet": Material(tex.noise((128, 128), s + 3, (0.35, 0.4, 0.5), 0.15, 6.0), 0.6),
        "parquet": Material(tex.wood((256, 256), s + 4, planks=6, rings=3), 1.0),
        "checker": Material(tex.checker((64, 64), (2, 2), (0.85, 0.84, 0.8), (0.25, 0.22, 0.2)),
                            0.6),
        "plaster": Material(tex.noise((256, 256), s + 5, (0.78, 0.76, 0.7), 0.06, 40.0), 2.0),
        "paint": Material(tex.noise((256, 256), s + 6, paint, 0.04, 50.0), 2.0),
        "brick": Material(tex.tint(tex.photo("brick"), (0.35, 0.16, 0.1), (0.85, 0.55, 0.4)),
                          1.2),
        "kitchen": Material(tex.tiles((128, 128), s + 7, (4, 4), (0.9, 0.9, 0.85),
                                      (0.6, 0.6, 0.6), 1, 0.03), 0.6),
        "ceiling": Material(tex.tiles((128, 128), s + 8, (2, 2), (0.86, 0.86, 0.84),
                                      (0.6, 0.6, 0.6), 1, 0.02), 1.2),
        "wood": Material(tex.wood((256, 256), s + 9, rings=6), 0.8),
        "dark_wood": Material(tex.wood((256, 256), s + 10, (0.42, 0.26, 0.14), (0.22, 0.12, 0.06)),
                              0.8),
        "metal": Material(tex.noise((64, 64), s + 11, (0.55, 0.58, 0.6), 0.03, 8.0), 0.5),
        "white": Material(tex.noise((64, 64), s + 12, (0.8, 0.8, 0.78), 0.02, 8.0), 0.5),
        "fabric": Material(tex.noise((64, 64), s + 13, tuple(rng.uniform(0.2, 0.6, 3)), 0.12,
                                     3.0), 0.3),
        "stone_top": Material(tex.tint(tex.photo("gravel"), (0.15, 0.15, 0.16), (0.5, 0.5, 0.5)),
                              0.8),
        "green": Material(tex.tint(tex.photo("grass"), (0.05, 0.2, 0.05), (0.3, 0.6, 0.25)), 0.4),
        "lamp": Material(tex.plain((0.9, 0.9, 0.88)), 1.0),
    }


# --------------------------------------------------------------------------- geometry helpers


def _wall_box(room_lo, room_hi, wall: int, u0: float, u1: float, depth: float,
              z0: float, z1: float) -> tuple[Vec3, Vec3]:
    """The box against room wall ``wall`` (0..3) spanning ``[u0, u1]`` along it."""
    lo = [0.0, 0.0, z0]
    hi = [0.0, 0.0, z1]
    axis, sign = inward(wall)
    along = 1 - axis
    lo[along], hi[along] = u0, u1
    if sign > 0:
        lo[axis], hi[axis] = room_lo[axis], room_lo[axis] + depth
    else:
        lo[axis], hi[axis] = room_hi[axis] - depth, room_hi[axis]
    return tuple(lo), tuple(hi)


def _front_face(wall: int) -> int:
    """The face of a box against ``wall`` that faces into the room."""
    axis, sign = inward(wall)
    return 2 * axis + (1 if sign > 0 else 0)


def _box(name: str, lo, hi, side: Material, front: Material | None = None,
         front_face: int | None = None, top: Material | None = None) -> Box:
    mats = [side] * 6
    if top is not None:
        mats[5] = top
    if front is not None and front_face is not None:
        mats[front_face] = front
    return Box(name, tuple(float(v) for v in lo), tuple(float(v) for v in hi), tuple(mats))


def _furniture(kind: str, wall: int, u0: float, u1: float, band: float, room_lo, room_hi,
               mats: dict[str, Material], rng: np.random.Generator) -> tuple[list[Box], float]:
    """Boxes of one piece of furniture against ``wall`` and its height (metres)."""
    ff = _front_face(wall)
    s = int(rng.integers(0, 2**31))
    width = u1 - u0

    def at(depth, z0, z1, shrink=0.0):
        return _wall_box(room_lo, room_hi, wall, u0 + shrink, u1 - shrink, depth, z0, z1)

    if kind in ("bench", "desk"):
        depth = min(band, 0.8 if kind == "bench" else 0.7)
        top_h = 0.9 if kind == "bench" else 0.74
        top_mat = mats["stone_top"] if kind == "bench" else mats["wood"]
        side_mat = mats["metal"] if kind == "bench" else mats["wood"]
        boxes = [_box(f"{kind} top", *at(depth, top_h - 0.04, top_h), side_mat, top=top_mat)]
        for end in (0, 1):
            a = u0 if end == 0 else u1 - 0.04
            boxes.append(_box(f"{kind} leg", *_wall_box(room_lo, room_hi, wall, a, a + 0.04,
                                                         depth, 0.0, top_h - 0.04), side_mat))
        return boxes, top_h
    if kind == "shelf":
        depth, h = min(band, 0.4), float(rng.uniform(1.8, 2.1))
        front = Material(tex.books((512, max(64, int(256 * width))), s, shelves=5), stretch=True)
        return [_box("shelf", *at(depth, 0.0, h), mats["wood"], front, ff)], h
    if kind in ("cabinet", "locker", "counter"):
        h = {"cabinet": float(rng.uniform(0.8, 1.1)), "locker": 1.9, "counter": 0.9}[kind]
        depth = min(band, 0.6 if kind == "counter" else 0.5)
        doors = max(1, round(width / 0.5))
        door_col = (0.8, 0.8, 0.78) if kind != "cabinet" else (0.55, 0.4, 0.25)
        front = Material(tex.stripes((64, 64 * doors), 2 * doors, door_col,
                                     tuple(0.85 * c for c in door_col)), stretch=True)
        side = mats["metal"] if kind == "locker" else mats["white" if kind == "counter" else "wood"]
        top = mats["stone_top"] if kind == "counter" else side
        boxes = [_box(kind, *at(depth, 0.0, h), side, front, ff, top)]
        if kind == "counter" and room_hi[2] > 2.3:  # wall cupboard above the counter
            boxes.append(_box("wall cupboard", *at(min(depth, 0.35), 1.5, 2.2), mats["white"],
                              front, ff))
            h = 2.2
        return boxes, h
    if kind == "fridge":
        depth = min(band, 0.65)
        return [_box("fridge", *at(depth, 0.0, 1.8, max(0.0, (width - 0.6) / 2)),
                     mats["white"])], 1.8
    if kind == "sofa":
        depth = min(band, 0.85)
        boxes = [_box("sofa seat", *at(depth, 0.0, 0.45), mats["fabric"]),
                 _box("sofa back", *at(min(depth, 0.2), 0.45, 0.85), mats["fabric"])]
        return boxes, 0.85
    if kind == "radiator":
        depth = min(band, 0.12)
        front = Material(tex.stripes((32, 128), 24, (0.9, 0.9, 0.88), (0.6, 0.6, 0.58)),
                         stretch=True)
        return [_box("radiator", *at(depth, 0.15, 0.75), mats["white"], front, ff)], 0.75
    if kind == "plant":
        depth = min(band, 0.45)
        half = min(width, depth) / 2
        lo, hi = at(depth, 0.0, 0.45)
        c = [(low + high) / 2 for low, high in zip(lo, hi)]
        pot = _box("plant pot", (c[0] - half * 0.6, c[1] - half * 0.6, 0.0),
                   (c[0] + half * 0.6, c[1] + half * 0.6, 0.4), mats["dark_wood"])
        leaves = _box("plant", (c[0] - half, c[1] - half, 0.4), (c[0] + half, c[1] + half, 1.3),
                      mats["green"])
        return [pot, leaves], 1.3
    raise ValueError(f"unknown furniture kind {kind!r}")


def _free(intervals: list[tuple[float, float, float]], a: float, b: float, below: float) -> bool:
    """Whether ``[a, b]`` is clear of intervals whose height reaches ``below``."""
    return all(b <= i0 or a >= i1 or h < below for i0, i1, h in intervals)


def _photo_decal(name: str, face: int, u_mid: float, v_mid: float, width: float) -> Decal:
    image = tex.photo(name, 256)
    height = width * image.shape[0] / image.shape[1]
    framed = np.pad(image, ((6, 6), (6, 6), (0, 0)), constant_values=0.12)
    return Decal(face, (u_mid - width / 2, u_mid + width / 2),
                 (v_mid - height / 2, v_mid + height / 2), framed)


def _room_bounds(image_set: ImageSet, style: _Style, rng: np.random.Generator):
    ex, ey = image_set.extent_m
    m = np.asarray(style.margins_m) * rng.uniform(0.9, 1.1, 4)
    lo = (-float(m[0]), -float(m[2]), 0.0)
    hi = (ex + float(m[1]), ey + float(m[3]), style.height_m)
    return lo, hi


def build_scene(image_set: ImageSet | str, lighting: str = "day", seed: int = 0) -> Scene:
    """A furnished, lit room around an image set's grid.

    Parameters
    ----------
    image_set : ImageSet or str
        The set (or its name); the room is sized around its grid with a margin of about
        0.5 to 1.5 m (corridors: long and narrow), furniture stands only in the margin.
    lighting : str
        One of ``LIGHTINGS``: ``day`` (window light with a sun beam and every other ceiling
        lamp), ``night`` (all lamps, warmer and dimmer, dark window), ``lamps-off`` (window
        only), ``dim`` (about 40 % of ``day``: overcast sky, all ceiling lamps turned low).
    seed : int
        The same (set, seed) gives the same geometry for every lighting.

    Returns
    -------
    Scene
    """
    if isinstance(image_set, str):
        image_set = get_set(image_set)
    if lighting not in LIGHTINGS:
        raise AppmapError(f"unknown lighting {lighting!r}; valid lightings: {', '.join(LIGHTINGS)}")
    style = _STYLES[image_set.name]
    rng = np.random.default_rng([zlib.crc32(image_set.name.encode()), seed])
    mats = _materials(rng)
    room_lo, room_hi = _room_bounds(image_set, style, rng)
    ex, ey = image_set.extent_m
    height = room_hi[2]

    wall_mat = mats[style.wall]
    room = Box("room", room_lo, room_hi,
               (wall_mat, wall_mat, wall_mat, wall_mat, mats[style.floor], mats["ceiling"]))

    # depth of the band between each wall and the grid (plus clearance) that furniture may use
    band = (-_CLEARANCE_M - room_lo[0], room_hi[0] - ex - _CLEARANCE_M,
            -_CLEARANCE_M - room_lo[1], room_hi[1] - ey - _CLEARANCE_M)
    spans = {  # walls along x run the full length; walls along y stop at the corner bands
        2: (room_lo[0], room_hi[0]), 3: (room_lo[0], room_hi[0]),
        0: (room_lo[1] + max(band[2], 0), room_hi[1] - max(band[3], 0)),
        1: (room_lo[1] + max(band[2], 0), room_hi[1] - max(band[3], 0)),
    }
    def wall_range(wall):
        axis = 1 - inward(wall)[0]
        return room_lo[axis], room_hi[axis]

    # the windows first, so that no furniture stands in front of them; long walls get two
    wall = int(rng.choice(style.window_walls))
    a0, a1 = wall_range(wall)
    n_windows = 2 if a1 - a0 > 6.0 else 1
    windows = []
    for k in range(n_windows):
        s0 = a0 + (a1 - a0) * k / n_windows
        s1 = a0 + (a1 - a0) * (k + 1) / n_windows
        width = float(min(rng.uniform(1.2, 2.0), s1 - s0 - 0.6))
        u0 = float(rng.uniform(s0 + 0.3, max(s0 + 0.3, s1 - 0.3 - width)))
        windows.append(Window(wall, (u0, u0 + width), (0.9, min(2.3, height - 0.25))))

    furniture: list[Box] = []
    occupied: dict[int, list[tuple[float, float, float]]] = {w: [] for w in range(4)}
    for window in windows:
        occupied[window.face].append((*window.u_range_m, 0.0))
    mid_x = 0.5 * (room_lo[0] + room_hi[0])
    for wall in (2, 3, 0, 1):
        if band[wall] < 0.1:
            continue
        u, u_end = spans[wall]
        u += float(rng.uniform(0.05, 0.6))
        while True:
            width = float(rng.uniform(0.6, 1.6))
            if u + width > u_end - 0.02:
                break
            # leave room for a door or a poster, and none in front of the window
            if rng.random() < 0.3 or not _free(occupied[wall], u, u + width, 0.0):
                u += width
                continue
            kinds = style.kinds
            if style.kinds_high_x and wall in (2, 3) and u + width / 2 > mid_x:
                kinds = style.kinds_high_x
            if style.kinds_high_x and wall == 1:
                kinds = style.kinds_high_x
            kind = kinds[int(rng.integers(len(kinds)))]
            boxes, h = _furniture(kind, wall, u, u + width, band[wall], room_lo, room_hi, mats, rng)
            furniture.extend(boxes)
            occupied[wall].append((u, u + width, h))
            u += width + float(rng.uniform(0.05, 0.6))

    decals: list[Decal] = []
    used: dict[int, list[tuple[float, float, float]]] = {w: [] for w in range(4)}
    for window in windows:
        used[window.face].append((*window.u_range_m, 1.0))

    def try_place(wall, width, z0, below, attempts=12):
        a0, a1 = wall_range(wall)
        for _ in range(attempts):
            u0 = float(rng.uniform(a0 + 0.15, max(a0 + 0.16, a1 - width - 0.15)))
            u1 = u0 + width
            if u1 > a1 - 0.1:
                continue
            if _free(occupied[wall], u0, u1, below) and _free(used[wall], u0 - 0.1, u1 + 0.1, 0):
                used[wall].append((u0, u1, 1.0))
                return u0, u1
        return None

    # doors
    n_doors = 3 if style.corridor else 1
    door = tex.wood((128, 64), int(rng.integers(2**31)), (0.5, 0.33, 0.18), (0.32, 0.2, 0.1))
    for _ in range(n_doors):
        wall = int(rng.integers(4))
        place = try_place(wall, 0.9, 0.0, 0.0)
        if place is not None:
            decals.append(Decal(wall, place, (0.0, 2.05), door))
    # posters and pictures
    for name in style.posters:
        wall = int(rng.integers(4))
        width = float(rng.uniform(0.5, 1.1))
        image = tex.photo(name, 256)
        h = width * image.shape[0] / image.shape[1]
        z_mid = float(rng.uniform(1.35, 1.75))
        if z_mid + h / 2 > height - 0.15:
            continue
        place = try_place(wall, width, z_mid - h / 2, z_mid - h / 2 - 0.05)
        if place is not None:
            decals.append(_photo_decal(name, wall, 0.5 * (place[0] + place[1]), z_mid, width))
    if style.kinds_high_x:  # the combined area: kitchen tiles on the low-x half, parquet beyond
        decals.append(Decal(4, (mid_x, room_hi[0]), (room_lo[1], room_hi[1]),
                            _tiled(mats["parquet"], room_hi[0] - mid_x, room_hi[1] - room_lo[1])))

    if style.rug:
        rx, ry = float(rng.uniform(1.2, 2.0)), float(rng.uniform(0.8, 1.4))
        cx, cy = float(rng.uniform(0, ex)), float(rng.uniform(0, ey))
        rug = tex.stripes((64, 128), 10, tuple(rng.uniform(0.2, 0.6, 3)),
                          tuple(rng.uniform(0.4, 0.8, 3)))
        decals.append(Decal(4, (cx - rx / 2, cx + rx / 2), (cy - ry / 2, cy + ry / 2), rug))
    # lamps: ceiling fixtures spread over the room (about one per 10 m2) and one wall sconce
    lamp_sites: list[Vec3] = []
    fixtures: list[tuple[Vec3, Vec3]] = []
    size_x, size_y = room_hi[0] - room_lo[0], room_hi[1] - room_lo[1]
    if style.corridor:
        nx_lamps, ny_lamps = max(2, round(size_x / 2.5)), 1
    else:
        nx_lamps = max(1, round(size_x / 3.2))
        ny_lamps = max(1, round(size_y / 3.2))
        if nx_lamps * ny_lamps < 2:
            nx_lamps, ny_lamps = (2, 1) if size_x >= size_y else (1, 2)
    for i in range(nx_lamps):
        for j in range(ny_lamps):
            cx = room_lo[0] + (i + 0.5) * size_x / nx_lamps + float(rng.uniform(-0.3, 0.3))
            cy = room_lo[1] + (j + 0.5) * size_y / ny_lamps + float(rng.uniform(-0.3, 0.3))
            if style.corridor:
                cy = 0.5 * (room_lo[1] + room_hi[1])
            half = (0.6, 0.15) if style.corridor else (0.25, 0.25)
            fixtures.append(((cx - half[0], cy - half[1], height - 0.08),
                             (cx + half[0], cy + half[1], height)))
            lamp_sites.append((cx, cy, height - 0.12))
    n_ceiling = len(lamp_sites)
    for wall in [int(w) for w in rng.permutation(4)]:
        place = try_place(wall, 0.2, 1.7, 1.7)
        if place is not None:
            axis, sign = inward(wall)
            lo, hi = _wall_box(room_lo, room_hi, wall, place[0], place[1], 0.12, 1.75, 1.95)
            fixtures.append((lo, hi))
            site = [0.5 * (low + high) for low, high in zip(lo, hi)]
            site[axis] += sign * 0.1
            site[2] = 1.72
            lamp_sites.append(tuple(site))
            break
    # lamp power for about 0.6 on the floor when all ceiling lamps are on (a uniform lamp
    # density rho gives 2 pi rho I on an infinite floor), daylight for about 0.3 mid-grid
    lamp_power = max(0.6 * size_x * size_y / (2 * np.pi * n_ceiling), 0.2 * height**2)
    centre = np.array([ex / 2, ey / 2, 0.0])
    sky = 0.0
    for window in windows:
        axis, _ = inward(window.face)
        mid = np.zeros(3)
        mid[axis] = room_lo[axis] if window.face % 2 == 0 else room_hi[axis]
        mid[1 - axis] = 0.5 * sum(window.u_range_m)
        mid[2] = 0.5 * sum(window.v_range_m)
        (u0, u1), (v0, v1) = window.u_range_m, window.v_range_m
        sky += (u1 - u0) * (v1 - v0) / float(np.sum((mid - centre) ** 2))
    sky_radiance = float(np.clip(1.2 / max(sky, 1e-6), 1.5, 8.0))

    sun_dir = sun_direction(windows[0], rng)
    geometry = Scene(image_set.name, lighting, seed, room, tuple(furniture), tuple(decals),
                     tuple(windows), (), (), (0.0, 0.0, 0.0))
    return add_lights(geometry, lighting, lamp_sites, fixtures, n_ceiling, lamp_power, sky_radiance,
                  sun_dir, mats)


def _tiled(material: Material, width_m: float, height_m: float) -> np.ndarray:
    """A decal texture holding ``material`` tiled over ``width_m`` x ``height_m``."""
    t = material.texture
    px_per_m = t.shape[1] / material.repeat_m
    ix = np.arange(max(1, round(width_m * px_per_m))) % t.shape[1]
    iy = np.arange(max(1, round(height_m * px_per_m))) % t.shape[0]
    return np.ascontiguousarray(t[iy[:, None], ix[None, :]])
