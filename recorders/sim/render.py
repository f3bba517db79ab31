"""A ray-casting renderer of ``Scene``s for panoramic and catadioptric cameras.

Lighting is Lambertian, so the light leaving a surface does not depend on the viewer: the
renderer *bakes* it once per scene into a texture atlas (albedo times irradiance plus emission,
with shadows from the furniture, on a coarse light map) and a render only casts rays and looks
the atlas up. Each face keeps a mip pyramid; a ray picks the level matching its footprint
(distance times angular pixel size over the square root of the incidence cosine) and samples it
bilinearly. People (``Person``) are intersected and lit per render, since they move.

Rays are kept sorted by azimuth in the robot frame, so that a box is tested only against the
rays inside the azimuth interval it covers from the camera.

Output images are RGB uint8 after a fixed exposure and a 1/2.2 gamma (no auto-exposure: a dimmer
lighting gives a darker image).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from appmap.errors import AppmapError
from appmap.records import Pose2D
from recorders.sim.scene import (  # walking_people: re-exported for the recorder
    FACE_UV_AXES,
    Box,
    Decal,
    Material,
    Person,
    Scene,
    walking_people,
)

__all__ = [
    "CAMERA_HEIGHT_M",
    "ELEVATION_MIN_DEG",
    "ELEVATION_MAX_DEG",
    "PANORAMA_ROWS",
    "PANORAMA_COLS",
    "TEXEL_M",
    "Renderer",
    "irradiance",
    "walking_people",
]

#: Height of the camera's viewpoint above the floor for a small robot, metres.
CAMERA_HEIGHT_M = 0.5
#: Default elevation range of the simulated omnidirectional camera, degrees.
ELEVATION_MIN_DEG = -45.0
ELEVATION_MAX_DEG = 25.0
#: The papers' panorama size.
PANORAMA_ROWS = 56
PANORAMA_COLS = 256
#: Size of a texel of the finest level of the baked atlas, metres.
TEXEL_M = 0.01
#: Spacing of the light map on which irradiance (with shadows) is computed, metres.
LIGHTMAP_M = 0.1

_MAX_LEVELS = 9
_LEVEL_BIAS = -0.5  # added to the footprint's log2 before picking a mip level
_SKY_SAMPLES = (3, 2)  # a window is an area light sampled on this (u, v) grid
_EPS = 1e-4
_GAMMA_LUT_SIZE = 4096
_GAMMA_LUT = (255.0 * np.linspace(0.0, 1.0, _GAMMA_LUT_SIZE) ** (1 / 2.2)).astype(np.float32)


# --------------------------------------------------------------------------- lighting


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


# --------------------------------------------------------------------------- baking


@dataclass(frozen=True)
class _Face:
    axis: int  # normal axis
    sign: int  # +1 or -1: direction of the visible side's normal along ``axis``
    plane: float
    lo_uv: tuple[float, float]
    size_uv: tuple[float, float]


def _faces(box: Box, inside: bool) -> list[_Face]:
    faces = []
    for f in range(6):
        axis, side = divmod(f, 2)
        ua, va = FACE_UV_AXES[axis]
        plane = box.hi[axis] if side else box.lo[axis]
        outward = 1 if side else -1
        faces.append(_Face(axis, -outward if inside else outward, plane,
                           (box.lo[ua], box.lo[va]),
                           (box.hi[ua] - box.lo[ua], box.hi[va] - box.lo[va])))
    return faces


def _orient(image: np.ndarray, face: _Face) -> np.ndarray:
    """Turn an image (row 0 on top, column 0 on the viewer's left) into a face's (v, u) array."""
    image = image[::-1]
    if face.axis != 2:
        normal = np.zeros(3)
        normal[face.axis] = face.sign
        right = np.cross((0.0, 0.0, 1.0), normal)
        if right[FACE_UV_AXES[face.axis][0]] < 0:
            image = image[:, ::-1]
    return image


def _resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    width, height = max(1, width), max(1, height)
    if image.shape[1] == width and image.shape[0] == height:
        return np.ascontiguousarray(image, dtype=np.float32)
    shrink = width < image.shape[1] or height < image.shape[0]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(image, dtype=np.float32), (width, height),
                      interpolation=interp)


def _albedo(material: Material, face: _Face, nu: int, nv: int, texel_m: float) -> np.ndarray:
    if material.stretch:
        return _resize(_orient(material.texture, face), nu, nv)
    t = _orient(material.texture, face)
    tw = max(1, round(material.repeat_m / texel_m))
    th = max(1, round(material.repeat_m * t.shape[0] / t.shape[1] / texel_m))
    t = _resize(t, tw, th)
    # anchored to the world so that textures line up across neighbouring faces
    iu = (np.floor(face.lo_uv[0] / texel_m).astype(int) + np.arange(nu)) % tw
    iv = (np.floor(face.lo_uv[1] / texel_m).astype(int) + np.arange(nv)) % th
    return t[iv[:, None], iu[None, :]]


def _paste(layer: np.ndarray, decal_image: np.ndarray, face: _Face, decal: Decal,
           texel_m: float) -> None:
    nv, nu = layer.shape[:2]
    i0 = int(round((decal.u_range_m[0] - face.lo_uv[0]) / texel_m))
    i1 = int(round((decal.u_range_m[1] - face.lo_uv[0]) / texel_m))
    j0 = int(round((decal.v_range_m[0] - face.lo_uv[1]) / texel_m))
    j1 = int(round((decal.v_range_m[1] - face.lo_uv[1]) / texel_m))
    if i1 <= i0 or j1 <= j0:
        return
    patch = _resize(_orient(decal_image, face), i1 - i0, j1 - j0)
    a0, a1, b0, b1 = max(i0, 0), min(i1, nu), max(j0, 0), min(j1, nv)
    if a1 > a0 and b1 > b0:
        layer[b0:b1, a0:a1] = patch[b0 - j0 : b1 - j0, a0 - i0 : a1 - i0]


def _light_map(scene: Scene, face: _Face, nu: int, nv: int) -> np.ndarray:
    """Irradiance on a coarse grid over the face, resized to (nv, nu, 3)."""
    su, sv = face.size_uv
    mu = max(2, math.ceil(su / LIGHTMAP_M))
    mv = max(2, math.ceil(sv / LIGHTMAP_M))
    ua, va = FACE_UV_AXES[face.axis]
    gu = face.lo_uv[0] + (np.arange(mu) + 0.5) * su / mu
    gv = face.lo_uv[1] + (np.arange(mv) + 0.5) * sv / mv
    pts = np.zeros((mv, mu, 3))
    pts[:, :, ua] = gu[None, :]
    pts[:, :, va] = gv[:, None]
    pts[:, :, face.axis] = face.plane + face.sign * 1e-3
    normal = np.zeros(3)
    normal[face.axis] = face.sign
    pts = pts.reshape(-1, 3)
    e = irradiance(scene, pts, np.broadcast_to(normal, pts.shape)).reshape(mv, mu, 3)
    return cv2.resize(e.astype(np.float32), (nu, nv), interpolation=cv2.INTER_LINEAR)


def _hidden(face: _Face, room: Box) -> bool:
    """A furniture face lying on the room's boundary (against a wall or the floor)."""
    bound = room.lo[face.axis] if face.sign < 0 else room.hi[face.axis]
    return abs(face.plane - bound) < 1e-6


def _bake_face(scene: Scene, box: Box, face: _Face, f: int, inside: bool,
               texel_m: float) -> np.ndarray:
    """Outgoing radiance of one face, (nv, nu, 3) float32."""
    if not inside and _hidden(face, scene.room):
        return np.zeros((1, 1, 3), dtype=np.float32)
    su, sv = face.size_uv
    nu = max(2, math.ceil(su / texel_m))
    nv = max(2, math.ceil(sv / texel_m))
    material = box.materials[f]
    albedo = np.array(_albedo(material, face, nu, nv, texel_m), dtype=np.float32)
    glow = np.zeros_like(albedo)
    if inside:
        for decal in scene.decals:
            if decal.face == f:
                _paste(albedo, decal.texture, face, decal, texel_m)
                if decal.glow is not None:
                    _paste(glow, decal.glow, face, decal, texel_m)
    light = _light_map(scene, face, nu, nv) + np.float32(scene.ambient)
    return albedo * light + glow + np.float32(material.emission)


def _mips(image: np.ndarray) -> list[np.ndarray]:
    levels = [image]
    while len(levels) < _MAX_LEVELS and max(levels[-1].shape[:2]) > 1:
        h, w = levels[-1].shape[:2]
        levels.append(_resize(levels[-1], max(1, w // 2), max(1, h // 2)).reshape(
            max(1, h // 2), max(1, w // 2), 3))
    return levels


class _Atlas:
    """All faces' mip levels in one flat texel array, with per (face, level) tables."""

    def __init__(self, pyramids: list[list[np.ndarray]], faces: list[_Face]):
        n_faces = len(pyramids)
        self.offset = np.zeros((n_faces, _MAX_LEVELS), dtype=np.int64)
        self.width = np.zeros((n_faces, _MAX_LEVELS), dtype=np.int64)
        self.height = np.zeros((n_faces, _MAX_LEVELS), dtype=np.int64)
        self.scale_u = np.zeros((n_faces, _MAX_LEVELS), dtype=np.float32)
        self.scale_v = np.zeros((n_faces, _MAX_LEVELS), dtype=np.float32)
        chunks, start = [], 0
        for i, (levels, face) in enumerate(zip(pyramids, faces)):
            for k in range(_MAX_LEVELS):
                level = levels[min(k, len(levels) - 1)]
                h, w = level.shape[:2]
                if k < len(levels):
                    flat = np.zeros((h * w, 4), dtype=np.float32)  # 16-byte rows gather fast
                    flat[:, :3] = level.reshape(-1, 3)
                    chunks.append(flat)
                    here = start
                    start += h * w
                self.offset[i, k] = here
                self.width[i, k], self.height[i, k] = w, h
                self.scale_u[i, k] = w / max(face.size_uv[0], 1e-9)
                self.scale_v[i, k] = h / max(face.size_uv[1], 1e-9)
        self.texels = np.ascontiguousarray(np.concatenate(chunks), dtype=np.float32)
        if len(self.texels) >= 2**31:
            raise AppmapError(f"texture atlas too large ({len(self.texels)} texels); raise texel_m")
        # flat int32 / float32 copies indexed by face * _MAX_LEVELS + level, for fast gathers
        self._width = self.width.ravel().astype(np.int32)
        self._height = self.height.ravel().astype(np.int32)
        self._offset = self.offset.ravel().astype(np.int32)
        self._scale_u = self.scale_u.ravel()
        self._scale_v = self.scale_v.ravel()

    def sample(self, face: np.ndarray, level: np.ndarray, u: np.ndarray, v: np.ndarray,
               bilinear: bool = True) -> np.ndarray:
        """Texture lookup, bilinear or nearest.

        Parameters
        ----------
        face, level : (n,) int
        u, v : (n,) float32
            Metres from the face's (u, v) corner.
        bilinear : bool

        Returns
        -------
        (n, 4) float32
            RGB and an unused fourth column.
        """
        key = (face * _MAX_LEVELS + level).astype(np.int32)
        w = np.take(self._width, key)
        h = np.take(self._height, key)
        off = np.take(self._offset, key)
        x = u * np.take(self._scale_u, key)
        y = v * np.take(self._scale_v, key)
        t = self.texels
        if not bilinear:
            xi = np.clip(x.astype(np.int32), 0, w - 1)
            yi = np.clip(y.astype(np.int32), 0, h - 1)
            return np.take(t, off + yi * w + xi, axis=0)
        x -= 0.5
        y -= 0.5
        x0f = np.floor(x)
        y0f = np.floor(y)
        fx = (x - x0f)[:, None]
        fy = (y - y0f)[:, None]
        x0 = x0f.astype(np.int32)
        y0 = y0f.astype(np.int32)
        x1 = np.clip(x0 + 1, 0, w - 1)
        y1 = np.clip(y0 + 1, 0, h - 1)
        x0 = np.clip(x0, 0, w - 1)
        y0 = np.clip(y0, 0, h - 1)
        r0 = off + y0 * w
        r1 = off + y1 * w
        top = np.take(t, r0 + x0, axis=0)
        top += (np.take(t, r0 + x1, axis=0) - top) * fx
        bottom = np.take(t, r1 + x0, axis=0)
        bottom += (np.take(t, r1 + x1, axis=0) - bottom) * fx
        top += (bottom - top) * fy
        return top


# --------------------------------------------------------------------------- rays


@dataclass(frozen=True)
class _Rays:
    """Camera rays in the robot frame, sorted by azimuth in [0, 2 pi).

    azimuth : (n,) float64, radians.
    cos_az, sin_az, cos_el, sin_el, alpha : (n,) float32; alpha is the angular footprint (rad).
    pixel : (n,) int64 flat output pixel of each ray; ``samples`` rays per pixel at most.
    """

    azimuth: np.ndarray
    cos_az: np.ndarray
    sin_az: np.ndarray
    cos_el: np.ndarray
    sin_el: np.ndarray
    alpha: np.ndarray
    pixel: np.ndarray
    shape: tuple[int, int]
    samples: int


def _make_rays(azimuth, elevation, alpha, pixel, shape, samples) -> _Rays:
    azimuth = np.mod(azimuth, 2 * np.pi)
    order = np.argsort(azimuth, kind="stable")
    el = elevation[order]
    az = azimuth[order].astype(np.float64)
    return _Rays(az, np.cos(az).astype(np.float32), np.sin(az).astype(np.float32),
                 np.cos(el).astype(np.float32),
                 np.sin(el).astype(np.float32), alpha[order].astype(np.float32),
                 pixel[order].astype(np.int64), shape, samples)


def _offsets(ss: int) -> np.ndarray:
    return (np.arange(ss) + 0.5) / ss - 0.5


def _panorama_rays(rows: int, cols: int, emin_deg: float, emax_deg: float, ss: int) -> _Rays:
    if rows < 2 or cols < 1:
        raise AppmapError(f"panorama needs at least 2 rows and 1 column, got {rows}x{cols}")
    emin, emax = math.radians(emin_deg), math.radians(emax_deg)
    off = _offsets(ss)
    r = (np.arange(rows)[:, None] + off[None, :]).reshape(-1)  # rows*ss sub-rows
    c = (np.arange(cols)[:, None] + off[None, :]).reshape(-1)
    el = emax + (emin - emax) * r / (rows - 1)
    az = 2 * np.pi * c / cols
    pixel = (np.arange(rows).repeat(ss)[None, :] * cols
             + np.arange(cols).repeat(ss)[:, None])  # (cols*ss, rows*ss)
    el_grid = np.broadcast_to(el[None, :], pixel.shape)
    az_grid = np.broadcast_to(az[:, None], pixel.shape)
    d_el = abs(emax - emin) / (rows - 1) / ss
    alpha = np.sqrt(d_el * np.maximum(2 * np.pi / cols / ss * np.cos(el_grid), 1e-4 * d_el))
    return _make_rays(az_grid.reshape(-1), el_grid.reshape(-1), alpha.reshape(-1),
                      pixel.reshape(-1), (rows, cols), ss * ss)


def _catadioptric_rays(width: int, height: int, cx: float, cy: float, r_in: float,
                       r_out: float, emin_deg: float, emax_deg: float, ss: int) -> _Rays:
    if not 0 <= r_in < r_out:
        raise AppmapError(
            f"catadioptric radii must satisfy 0 <= inner < outer, got {r_in}, {r_out}")
    emin, emax = math.radians(emin_deg), math.radians(emax_deg)
    off = _offsets(ss)
    u = (np.arange(width)[:, None] + off[None, :]).reshape(-1)
    v = (np.arange(height)[:, None] + off[None, :]).reshape(-1)
    uu, vv = np.meshgrid(u, v)  # (height*ss, width*ss)
    pixel = (np.arange(height).repeat(ss)[:, None] * width + np.arange(width).repeat(ss)[None, :])
    dx, dy = uu - cx, -(vv - cy)
    rho = np.hypot(dx, dy)
    ring = (rho >= r_in) & (rho <= r_out)
    az = np.arctan2(dy[ring], dx[ring])
    el = emin + (emax - emin) * (rho[ring] - r_in) / (r_out - r_in)
    d_el = abs(emax - emin) / (r_out - r_in) / ss
    d_az = np.cos(el) / np.maximum(rho[ring], 0.5) / ss
    alpha = np.sqrt(d_el * np.maximum(d_az, 1e-4 * d_el))
    return _make_rays(az, el, alpha, pixel[ring], (height, width), ss * ss)


def _azimuth_slices(rays: _Rays, start: float, length: float) -> list[slice]:
    """Index ranges of the rays with robot-frame azimuth in ``[start, start + length]``."""
    n = len(rays.azimuth)
    if length >= 2 * np.pi:
        return [slice(0, n)]
    s = start % (2 * np.pi)
    e = s + length
    a = int(np.searchsorted(rays.azimuth, s, side="left"))
    if e <= 2 * np.pi:
        return [slice(a, int(np.searchsorted(rays.azimuth, e, side="right")))]
    b = int(np.searchsorted(rays.azimuth, e - 2 * np.pi, side="right"))
    return [slice(a, n), slice(0, b)]


def _box_azimuths(lo, hi, x: float, y: float) -> tuple[float, float]:
    """World azimuth interval (start, length) of a box seen from (x, y)."""
    if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
        return 0.0, 4 * np.pi
    corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
    mid = math.atan2(0.5 * (lo[1] + hi[1]) - y, 0.5 * (lo[0] + hi[0]) - x)
    ang = np.arctan2(corners[:, 1] - y, corners[:, 0] - x) - mid
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    return mid + float(ang.min()) - 1e-4, float(ang.max() - ang.min()) + 2e-4


# --------------------------------------------------------------------------- renderer


class Renderer:
    """Renders a scene; construction bakes the lighting (a fraction of a second).

    Parameters
    ----------
    scene : Scene
    texel_m : float
        Texel size of the finest baked level, metres.
    """

    def __init__(self, scene: Scene, texel_m: float = TEXEL_M):
        self.scene = scene
        self.texel_m = texel_m
        faces, pyramids = [], []
        for b, box in enumerate(scene.boxes):
            inside = b == 0
            for f, face in enumerate(_faces(box, inside)):
                faces.append(face)
                pyramids.append(_mips(_bake_face(scene, box, face, f, inside, texel_m)))
        self._atlas = _Atlas(pyramids, faces)
        self._levels = np.array([len(p) for p in pyramids])
        self._axis = np.array([f.axis for f in faces], dtype=np.int64)
        self._lo_u = np.array([f.lo_uv[0] for f in faces], dtype=np.float32)
        self._lo_v = np.array([f.lo_uv[1] for f in faces], dtype=np.float32)
        self._room_lo = np.asarray(scene.room.lo, dtype=np.float32)
        self._room_hi = np.asarray(scene.room.hi, dtype=np.float32)
        self._box_lo = [np.asarray(b.lo, dtype=np.float32) for b in scene.furniture]
        self._box_hi = [np.asarray(b.hi, dtype=np.float32) for b in scene.furniture]
        self._rays: dict[tuple, _Rays] = {}

    # ----------------------------------------------------------------- public

    @property
    def texel_count(self) -> int:
        """Number of texels in the baked atlas (all faces, all mip levels)."""
        return int(self._atlas.texels.shape[0])

    def render_panorama(
        self,
        pose: Pose2D,
        rows: int = PANORAMA_ROWS,
        cols: int = PANORAMA_COLS,
        elevation_min_deg: float = ELEVATION_MIN_DEG,
        elevation_max_deg: float = ELEVATION_MAX_DEG,
        camera_height_m: float = CAMERA_HEIGHT_M,
        *,
        supersample: int = 2,
        occluders: Sequence[Person] = (),
        noise_std: float = 0.0,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """A panorama in the CONVENTIONS orientation.

        Column ``c`` looks at world azimuth ``yaw + 2 pi c / cols`` (counter-clockwise from the
        robot's forward axis); row ``r`` at elevation
        ``emax + (emin - emax) * r / (rows - 1)``, row 0 the highest.

        Parameters
        ----------
        pose : Pose2D
            Robot pose in the map frame (metres, radians).
        rows, cols : int
        elevation_min_deg, elevation_max_deg : float
        camera_height_m : float
        supersample : int
            ``s`` gives ``s x s`` rays per pixel, averaged (anti-aliasing of edges; the mip
            levels take care of textures, so 1 is about 2.5 times faster and still fair).
        occluders : sequence of Person
            Moving people in the scene for this frame.
        noise_std : float
            Standard deviation of additive Gaussian sensor noise, fraction of full scale
            (0.01 is 2.55 grey levels).
        rng : numpy Generator or int, optional
            Source of the noise, or its seed; ``None`` is seed 0, so that a render is
            reproducible unless a running generator is passed.

        Returns
        -------
        (rows, cols, 3) uint8
            RGB.
        """
        key = ("pano", rows, cols, elevation_min_deg, elevation_max_deg, supersample)
        rays = self._cached(key, lambda: _panorama_rays(rows, cols, elevation_min_deg,
                                                        elevation_max_deg, supersample))
        return self._render(rays, pose, camera_height_m, occluders, noise_std, rng)

    def render_catadioptric(
        self,
        pose: Pose2D,
        width: int,
        height: int,
        center_x: float,
        center_y: float,
        radius_inner: float,
        radius_outer: float,
        elevation_min_deg: float = ELEVATION_MIN_DEG,
        elevation_max_deg: float = ELEVATION_MAX_DEG,
        camera_height_m: float = CAMERA_HEIGHT_M,
        *,
        supersample: int = 2,
        occluders: Sequence[Person] = (),
        noise_std: float = 0.0,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """A catadioptric "donut" frame of an equiangular mirror (CONVENTIONS section 2).

        Pixel ``(u, v)`` (origin at the centre of the top-left pixel) sees azimuth
        ``atan2(-(v - center_y), u - center_x)`` from the robot's forward axis and the
        elevation linear in its radius, ``elevation_min_deg`` at ``radius_inner`` and
        ``elevation_max_deg`` at ``radius_outer``. Pixels outside the ring are black.

        Parameters
        ----------
        pose : Pose2D
        width, height : int
            Image size, pixels.
        center_x, center_y, radius_inner, radius_outer : float
            Pixels.
        elevation_min_deg, elevation_max_deg, camera_height_m : float
        supersample : int
            ``s x s`` rays per pixel (anti-aliasing, including the ring's edges).
        occluders, noise_std, rng
            As for ``render_panorama``.

        Returns
        -------
        (height, width, 3) uint8
            RGB.
        """
        key = ("cata", width, height, center_x, center_y, radius_inner, radius_outer,
               elevation_min_deg, elevation_max_deg, supersample)
        rays = self._cached(key, lambda: _catadioptric_rays(
            width, height, center_x, center_y, radius_inner, radius_outer, elevation_min_deg,
            elevation_max_deg, supersample))
        return self._render(rays, pose, camera_height_m, occluders, noise_std, rng)

    # ----------------------------------------------------------------- internals

    def _cached(self, key: tuple, make) -> _Rays:
        rays = self._rays.get(key)
        if rays is None:
            if len(self._rays) >= 16:
                self._rays.pop(next(iter(self._rays)))
            rays = self._rays[key] = make()
        return rays

    def _check_origin(self, origin: np.ndarray) -> None:
        if np.any(origin <= self._room_lo) or np.any(origin >= self._room_hi):
            raise AppmapError(
                f"camera at {origin.tolist()} is outside room {self.scene.name!r} "
                f"({self._room_lo.tolist()} to {self._room_hi.tolist()})"
            )
        for b, (lo, hi) in enumerate(zip(self._box_lo, self._box_hi)):
            if np.all(origin > lo) and np.all(origin < hi):
                raise AppmapError(
                    f"camera at {origin.tolist()} is inside {self.scene.furniture[b].name!r}")

    def _render(self, rays: _Rays, pose: Pose2D, camera_height_m: float,
                occluders: Sequence[Person], noise_std: float,
                rng: np.random.Generator | int | None) -> np.ndarray:
        origin = np.array([pose.x, pose.y, camera_height_m], dtype=np.float32)
        self._check_origin(origin)
        radiance = self._trace(rays, origin, pose.yaw_rad, occluders)
        n_pixels = rays.shape[0] * rays.shape[1]
        image = np.empty((n_pixels, 3), dtype=np.float32)
        for ch in range(3):
            image[:, ch] = np.bincount(rays.pixel, weights=radiance[:, ch], minlength=n_pixels)
        image *= np.float32(1.0 / rays.samples)
        idx = (np.clip(image, 0.0, 1.0) * (_GAMMA_LUT_SIZE - 1) + 0.5).astype(np.int32)
        out = _GAMMA_LUT[idx]
        if noise_std > 0:
            if not isinstance(rng, np.random.Generator):
                rng = np.random.default_rng(0 if rng is None else rng)
            out += rng.normal(0.0, 255.0 * noise_std, out.shape).astype(np.float32)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8).reshape(*rays.shape, 3)

    def _trace(self, rays: _Rays, origin: np.ndarray, yaw: float,
               occluders: Sequence[Person]) -> np.ndarray:
        """Linear RGB radiance (n, 4) float32 (the last column unused) seen along each ray.

        Directions are kept as (3, n) so that each axis is one contiguous array.
        """
        n = len(rays.azimuth)
        cy, sy = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
        d = np.empty((3, n), dtype=np.float32)
        d[0] = rays.cos_el * (rays.cos_az * cy - rays.sin_az * sy)
        d[1] = rays.cos_el * (rays.sin_az * cy + rays.cos_az * sy)
        d[2] = rays.sin_el
        d_safe = np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)
        inv = 1.0 / d_safe
        o = origin

        # the room, from inside: the nearest exit plane
        positive = d_safe > 0
        bound = np.where(positive, self._room_hi[:, None], self._room_lo[:, None])
        t_axes = (bound - o[:, None]) * inv
        t = np.minimum(np.minimum(t_axes[0], t_axes[1]), t_axes[2])
        axis = np.where(t_axes[0] == t, 0, np.where(t_axes[1] == t, 1, 2))
        exit_hi = np.where(axis == 0, positive[0], np.where(axis == 1, positive[1], positive[2]))
        face = 2 * axis + exit_hi

        # furniture, from outside: only the rays in each box's azimuth interval
        for b, (lo, hi) in enumerate(zip(self._box_lo, self._box_hi)):
            start, length = _box_azimuths(lo, hi, float(o[0]), float(o[1]))
            for sl in _azimuth_slices(rays, start - yaw, length):
                if sl.stop <= sl.start:
                    continue
                near, far = [], []
                for a in range(3):
                    t1 = (lo[a] - o[a]) * inv[a, sl]
                    t2 = (hi[a] - o[a]) * inv[a, sl]
                    near.append(np.minimum(t1, t2))
                    far.append(np.maximum(t1, t2))
                t_near = np.maximum(np.maximum(near[0], near[1]), near[2])
                t_far = np.minimum(np.minimum(far[0], far[1]), far[2])
                hit = np.flatnonzero((t_near <= t_far) & (t_near > 0) & (t_near < t[sl]))
                if len(hit) == 0:
                    continue
                tn = t_near[hit]
                entry = np.where(near[0][hit] == tn, 0, np.where(near[1][hit] == tn, 1, 2))
                rows = sl.start + hit
                # entering against the direction of travel: through the +side when going -
                backwards = d_safe[entry, rows] < 0
                t[rows] = tn
                face[rows] = 6 * (b + 1) + 2 * entry + backwards

        person_hit, person_rgb = self._people(rays, origin, yaw, d, t, occluders)

        px, py, pz = o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]
        ax = self._axis[face]
        u = np.where(ax == 0, py, px) - self._lo_u[face]
        v = np.where(ax == 2, py, pz) - self._lo_v[face]
        cos_inc = np.abs(np.where(ax == 0, d[0], np.where(ax == 1, d[1], d[2])))
        footprint = t * rays.alpha / np.sqrt(np.maximum(cos_inc, 0.02))
        level = np.log2(np.maximum(footprint, 1e-6) / self.texel_m)
        level = np.clip(np.floor(level + 0.5 + _LEVEL_BIAS), 0, _MAX_LEVELS - 1).astype(np.int64)
        rgb = self._atlas.sample(face, level, u, v)
        if person_hit is not None:
            rgb[person_hit, :3] = person_rgb
        return rgb

    def _people(self, rays: _Rays, origin: np.ndarray, yaw: float, d: np.ndarray,
                t: np.ndarray, occluders: Sequence[Person]):
        """Intersect people (vertical cylinders); updates ``t`` in place where they are nearer.

        Returns the indices of rays that see a person and their radiance, or (None, None).
        """
        if not occluders:
            return None, None
        who = np.full(len(t), -1, dtype=np.int64)
        for k, person in enumerate(occluders):
            cx, cy, r = person.x - origin[0], person.y - origin[1], person.radius_m
            dist = math.hypot(cx, cy)
            if dist <= r:
                continue  # standing on the robot: not seen
            half = math.asin(min(1.0, r / dist)) + 1e-4
            mid = math.atan2(cy, cx)
            for sl in _azimuth_slices(rays, mid - half - yaw, 2 * half):
                if sl.stop <= sl.start:
                    continue
                dx, dy, dz = d[0, sl], d[1, sl], d[2, sl]
                a = np.maximum(dx * dx + dy * dy, 1e-12)
                b = -2 * (cx * dx + cy * dy)
                c = cx * cx + cy * cy - r * r
                disc = b * b - 4 * a * c
                tc = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
                z = origin[2] + tc * dz
                hit = (disc >= 0) & (tc > 0) & (z >= 0) & (z <= person.height_m) & (tc < t[sl])
                t[sl] = np.where(hit, tc, t[sl])
                who[sl] = np.where(hit, k, who[sl])
        rays_hit = np.flatnonzero(who >= 0)
        if len(rays_hit) == 0:
            return None, None
        p = origin + t[rays_hit, None] * d[:, rays_hit].T
        centres = np.array([[q.x, q.y] for q in occluders])[who[rays_hit]]
        normal = np.zeros_like(p)
        normal[:, :2] = p[:, :2] - centres
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
        albedo = np.empty_like(p)
        for k, person in enumerate(occluders):
            mine = who[rays_hit] == k
            z = p[mine, 2]
            h = person.height_m
            albedo[mine] = np.where((z < 0.5 * h)[:, None], person.trousers,
                                    np.where((z < 0.85 * h)[:, None], person.shirt, person.skin))
        light = irradiance(self.scene, p + 1e-3 * normal, normal) + np.asarray(self.scene.ambient)
        return rays_hit, (albedo * light).astype(np.float32)
