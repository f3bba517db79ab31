"""The baked texture atlas: every face of a scene's boxes lit once (albedo times irradiance plus
emission, with shadows, on a coarse light map), as a mip pyramid per face that a render only
looks up (bilinearly, at the level matching a ray's footprint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from appmap.errors import AppmapError
from recorders.sim.lighting import irradiance
from recorders.sim.scene import FACE_UV_AXES, Box, Decal, Material, Scene

__all__ = ["Face", "faces_of", "bake_face", "mips", "Atlas", "MAX_LEVELS", "LIGHTMAP_M"]

#: Spacing of the light map on which irradiance (with shadows) is computed, metres.
LIGHTMAP_M = 0.1
#: Mip levels kept per face.
MAX_LEVELS = 9


@dataclass(frozen=True)
class Face:
    axis: int  # normal axis
    sign: int  # +1 or -1: direction of the visible side's normal along ``axis``
    plane: float
    lo_uv: tuple[float, float]
    size_uv: tuple[float, float]


def faces_of(box: Box, inside: bool) -> list[Face]:
    faces = []
    for f in range(6):
        axis, side = divmod(f, 2)
        ua, va = FACE_UV_AXES[axis]
        plane = box.hi[axis] if side else box.lo[axis]
        outward = 1 if side else -1
        faces.append(Face(axis, -outward if inside else outward, plane,
                           (box.lo[ua], box.lo[va]),
                           (box.hi[ua] - box.lo[ua], box.hi[va] - box.lo[va])))
    return faces


def _orient(image: np.ndarray, face: Face) -> np.ndarray:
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


def _albedo(material: Material, face: Face, nu: int, nv: int, texel_m: float) -> np.ndarray:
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


def _paste(layer: np.ndarray, decal_image: np.ndarray, face: Face, decal: Decal,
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


def _light_map(scene: Scene, face: Face, nu: int, nv: int) -> np.ndarray:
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


def _hidden(face: Face, room: Box) -> bool:
    """A furniture face lying on the room's boundary (against a wall or the floor)."""
    bound = room.lo[face.axis] if face.sign < 0 else room.hi[face.axis]
    return abs(face.plane - bound) < 1e-6


def bake_face(scene: Scene, box: Box, face: Face, f: int, inside: bool,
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


def mips(image: np.ndarray) -> list[np.ndarray]:
    levels = [image]
    while len(levels) < MAX_LEVELS and max(levels[-1].shape[:2]) > 1:
        h, w = levels[-1].shape[:2]
        levels.append(_resize(levels[-1], max(1, w // 2), max(1, h // 2)).reshape(
            max(1, h // 2), max(1, w // 2), 3))
    return levels


class Atlas:
    """All faces' mip levels in one flat texel array, with per (face, level) tables."""

    def __init__(self, pyramids: list[list[np.ndarray]], faces: list[Face]):
        n_faces = len(pyramids)
        self.offset = np.zeros((n_faces, MAX_LEVELS), dtype=np.int64)
        self.width = np.zeros((n_faces, MAX_LEVELS), dtype=np.int64)
        self.height = np.zeros((n_faces, MAX_LEVELS), dtype=np.int64)
        self.scale_u = np.zeros((n_faces, MAX_LEVELS), dtype=np.float32)
        self.scale_v = np.zeros((n_faces, MAX_LEVELS), dtype=np.float32)
        chunks, start = [], 0
        for i, (levels, face) in enumerate(zip(pyramids, faces)):
            for k in range(MAX_LEVELS):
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
        # flat int32 / float32 copies indexed by face * MAX_LEVELS + level, for fast gathers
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
        key = (face * MAX_LEVELS + level).astype(np.int32)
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
