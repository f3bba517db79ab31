"""Light in the scenes: the lamps, window light and ambient term of each lighting variant, and
the irradiance they give a surface point (Lambertian, with the furniture's shadows).

Lamps are points (inverse-square); a window is an area source of sky light sampled on a small
grid, plus a directional sun beam through its opening.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from recorders.sim.scene import (
    FACE_UV_AXES,
    Box,
    Colour,
    Decal,
    Material,
    PointLight,
    Scene,
    Vec3,
    Window,
    WindowLight,
    inward,
)

__all__ = ["add_lights", "sun_direction", "irradiance"]

_WARM = (1.0, 0.78, 0.52)
_NEUTRAL = (1.0, 0.96, 0.9)
_SKY = (0.85, 0.92, 1.0)
_SUN = (1.0, 0.95, 0.85)
_SKY_SAMPLES = (3, 2)  # a window is an area light sampled on this (u, v) grid
_EPS = 1e-4            # segment ends left out of the shadow tests


# --------------------------------------------------------------------------- the lights


def sun_direction(window: Window, rng: np.random.Generator) -> Vec3:
    axis, sign = inward(window.face)
    elevation = math.radians(float(rng.uniform(25, 45)))
    off = math.radians(float(rng.uniform(-40, 40)))
    d = [0.0, 0.0, -math.sin(elevation)]
    d[axis] = sign * math.cos(elevation) * math.cos(off)
    d[1 - axis] = math.cos(elevation) * math.sin(off)
    return tuple(d)


def add_lights(geometry: Scene, lighting: str, lamp_sites: list[Vec3],
           fixtures: list[tuple[Vec3, Vec3]], n_ceiling: int, lamp_power: float,
           sky_radiance: float, sun_dir: Vec3, mats: dict[str, Material]) -> Scene:
    """Add the lights, lamp fixtures and window glow of one lighting variant.

    ``day``: daylight with sun and every other ceiling lamp (neutral white); ``night``: all
    lamps at 70 %, warm, the window dark; ``lamps-off``: daylight only; ``dim``: an overcast
    dusk at about 40 % of ``day``: sky light at 40 %, no sun, every ceiling lamp on at 25 %.
    """
    sky_gain, sun_gain, on, colour, power = 1.0, 1.0, set(), _NEUTRAL, 0.0
    if lighting == "day":
        on, power = set(range(0, n_ceiling, 2)), lamp_power
    elif lighting == "dim":
        sky_gain, sun_gain = 0.4, 0.0
        on, power = set(range(n_ceiling)), 0.25 * lamp_power
    elif lighting == "night":
        sky_gain = sun_gain = 0.0
        on, colour, power = set(range(len(lamp_sites))), _WARM, 0.7 * lamp_power
    lights = []
    boxes = []
    for i, (site, (lo, hi)) in enumerate(zip(lamp_sites, fixtures)):
        sconce = i >= n_ceiling
        intensity = power * (0.4 if sconce else 1.0) if i in on else 0.0
        lights.append(PointLight(site, colour, intensity))
        glow = tuple(min(1.5, 0.4 * power) * c for c in colour) if i in on else (0.0,) * 3
        lamp = replace(mats["lamp"], emission=glow)
        shade = mats["lamp"]
        faces = [lamp] * 6 if sconce else [shade] * 4 + [lamp, shade]
        boxes.append(Box("sconce" if sconce else "ceiling lamp", lo, hi, tuple(faces)))
    window_lights = []
    decals = list(geometry.decals)
    for window in geometry.windows:
        if sky_gain > 0:
            sky = tuple(sky_radiance * sky_gain * c for c in _SKY)
            sun = tuple(1.2 * sun_gain * c for c in _SUN)
            glass = tuple(1.3 * sky_gain * c for c in _SKY)
        else:
            sky, sun, glass = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.02, 0.025, 0.05)
        window_lights.append(WindowLight(window, sky, sun, sun_dir))
        albedo, glow = _window_texture(glass)
        decals.append(Decal(window.face, window.u_range_m, window.v_range_m, albedo, glow))
    ambient_level = 0.06 * sky_gain if sky_gain > 0 else 0.04
    ambient_colour = _SKY if sky_gain > 0 else _WARM
    ambient = tuple(ambient_level * c for c in ambient_colour)
    return replace(geometry, furniture=geometry.furniture + tuple(boxes), decals=tuple(decals),
                   point_lights=tuple(lights), window_lights=tuple(window_lights),
                   ambient=ambient)


def _window_texture(glass: Colour,
                    frame: Colour = (0.92, 0.92, 0.9)) -> tuple[np.ndarray, np.ndarray]:
    """Albedo and glow of a window: a frame with a cross bar around glowing glass."""
    h, w = 96, 96
    bar = np.zeros((h, w), dtype=bool)
    bar[:5], bar[-5:], bar[:, :5], bar[:, -5:] = True, True, True, True
    bar[h // 2 - 2: h // 2 + 2], bar[:, w // 2 - 2: w // 2 + 2] = True, True
    albedo = np.where(bar[:, :, None], np.float32(frame), np.float32(0.0)).astype(np.float32)
    # the sky is brighter at the top of the opening
    grad = np.linspace(1.15, 0.85, h, dtype=np.float32)[:, None, None]
    glow = np.where(bar[:, :, None], 0.0, grad * np.float32(glass)).astype(np.float32)
    return albedo, glow


# --------------------------------------------------------------------------- irradiance


def _occluded(points: np.ndarray, targets: np.ndarray, boxes: Sequence[Box]) -> np.ndarray:
    """Whether the segment from each point to its target crosses any box.

    points, targets : (m, 3) float; returns (m,) bool.
    """
    blocked = np.zeros(len(points), dtype=bool)
    if len(points) == 0:
        return blocked
    # only boxes overlapping the segments' bounding box can block any of them
    span_lo = np.minimum(points.min(axis=0), targets.min(axis=0))
    span_hi = np.maximum(points.max(axis=0), targets.max(axis=0))
    near_boxes = [b for b in boxes
                  if np.all(np.asarray(b.lo) <= span_hi) and np.all(np.asarray(b.hi) >= span_lo)]
    if not near_boxes:
        return blocked
    p = np.ascontiguousarray(points.T, dtype=np.float32)
    d = np.ascontiguousarray((targets - points).T, dtype=np.float32)
    inv = 1.0 / np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)
    for box in near_boxes:
        t_near = t_far = None
        for a in range(3):
            t1 = (np.float32(box.lo[a]) - p[a]) * inv[a]
            t2 = (np.float32(box.hi[a]) - p[a]) * inv[a]
            n, f = np.minimum(t1, t2), np.maximum(t1, t2)
            t_near = n if t_near is None else np.maximum(t_near, n)
            t_far = f if t_far is None else np.minimum(t_far, f)
        blocked |= (t_near <= t_far) & (t_far > _EPS) & (t_near < 1.0 - _EPS)
    return blocked


def _window_frame(scene: Scene, window) -> tuple[int, float, int, np.ndarray]:
    """(normal axis, plane coordinate, inward sign, (u axis, v axis)) of a window."""
    axis = window.face // 2
    room = scene.room
    plane = room.lo[axis] if window.face % 2 == 0 else room.hi[axis]
    sign = 1 if window.face % 2 == 0 else -1
    return axis, plane, sign, np.asarray(FACE_UV_AXES[axis])


def irradiance(scene: Scene, points: np.ndarray, normals: np.ndarray,
               shadows: bool = True) -> np.ndarray:
    """Irradiance on surface points from the scene's lamps and windows (no ambient term).

    Parameters
    ----------
    scene : Scene
    points : (m, 3) float
        Surface points, metres (move them a little off the surface along the normal).
    normals : (m, 3) float
        Unit normals on the lit side.
    shadows : bool
        Test the furniture for shadows.

    Returns
    -------
    (m, 3) float64
        RGB irradiance; a white Lambertian surface shows this radiance.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    total = np.zeros_like(points)
    occluders = scene.furniture if shadows else ()

    def add(source: np.ndarray, weight: np.ndarray, colour) -> None:
        lit = weight > 0
        if not lit.any():
            return
        if occluders:
            src = source if source.ndim == 1 else source[lit]
            src = np.broadcast_to(src, (int(lit.sum()), 3))
            lit[lit] = ~_occluded(points[lit], src, occluders)
        total[lit] += weight[lit, None] * np.asarray(colour)

    for light in scene.point_lights:
        if light.intensity <= 0:
            continue
        vec = np.asarray(light.position) - points
        d2 = np.maximum(np.einsum("ij,ij->i", vec, vec), 1e-4)
        cos = np.einsum("ij,ij->i", normals, vec) / np.sqrt(d2)
        add(np.asarray(light.position, dtype=np.float64), light.intensity * np.maximum(cos, 0) / d2,
            light.colour)

    for wl in scene.window_lights:
        axis, plane, sign, (ua, va) = _window_frame(scene, wl.window)
        (u0, u1), (v0, v1) = wl.window.u_range_m, wl.window.v_range_m
        if max(wl.sky) > 0:
            nu, nv = _SKY_SAMPLES
            area = (u1 - u0) * (v1 - v0) / (nu * nv)
            for i in range(nu):
                for j in range(nv):
                    sample = np.zeros(3)
                    sample[axis] = plane
                    sample[ua] = u0 + (i + 0.5) * (u1 - u0) / nu
                    sample[va] = v0 + (j + 0.5) * (v1 - v0) / nv
                    vec = sample - points
                    d2 = np.einsum("ij,ij->i", vec, vec)
                    d = np.sqrt(np.maximum(d2, 1e-8))
                    cos_r = np.einsum("ij,ij->i", normals, vec) / d
                    cos_e = -sign * vec[:, axis] / d
                    w = area * np.maximum(cos_r, 0) * np.maximum(cos_e, 0) / np.maximum(d2, area)
                    add(sample, w, wl.sky)
        if max(wl.sun) > 0:
            to_sun = -np.asarray(wl.sun_direction, dtype=np.float64)
            cos = normals @ to_sun
            t = (plane - points[:, axis]) / (to_sun[axis] if abs(to_sun[axis]) > 1e-9 else 1e-9)
            hit = points + t[:, None] * to_sun
            through = ((t > 0) & (hit[:, ua] >= u0) & (hit[:, ua] <= u1)
                       & (hit[:, va] >= v0) & (hit[:, va] <= v1))
            w = np.where(through, np.maximum(cos, 0), 0.0)
            lit = w > 0
            if lit.any() and occluders:
                lit[lit] = ~_occluded(points[lit], hit[lit], occluders)
            total[lit] += w[lit, None] * np.asarray(wl.sun)
    return total
