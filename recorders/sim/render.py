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

import numpy as np

from appmap.errors import AppmapError
from appmap.records import Pose2D
from recorders.sim.atlas import MAX_LEVELS, Atlas, bake_face, faces_of, mips
from recorders.sim.lighting import irradiance
from recorders.sim.projections import (
    Rays,
    azimuth_slices,
    box_azimuths,
    catadioptric_rays,
    panorama_rays,
)
from recorders.sim.scene import Person, Scene

__all__ = [
    "CAMERA_HEIGHT_M",
    "ELEVATION_MIN_DEG",
    "ELEVATION_MAX_DEG",
    "PANORAMA_ROWS",
    "PANORAMA_COLS",
    "TEXEL_M",
    "Renderer",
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
_LEVEL_BIAS = -0.5  # added to the footprint's log2 before picking a mip level
_EPS = 1e-4
_GAMMA_LUT_SIZE = 4096
_GAMMA_LUT = (255.0 * np.linspace(0.0, 1.0, _GAMMA_LUT_SIZE) ** (1 / 2.2)).astype(np.float32)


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
            for f, face in enumerate(faces_of(box, inside)):
                faces.append(face)
                pyramids.append(mips(bake_face(scene, box, face, f, inside, texel_m)))
        self._atlas = Atlas(pyramids, faces)
        self._levels = np.array([len(p) for p in pyramids])
        self._axis = np.array([f.axis for f in faces], dtype=np.int64)
        self._lo_u = np.array([f.lo_uv[0] for f in faces], dtype=np.float32)
        self._lo_v = np.array([f.lo_uv[1] for f in faces], dtype=np.float32)
        self._room_lo = np.asarray(scene.room.lo, dtype=np.float32)
        self._room_hi = np.asarray(scene.room.hi, dtype=np.float32)
        self._box_lo = [np.asarray(b.lo, dtype=np.float32) for b in scene.furniture]
        self._box_hi = [np.asarray(b.hi, dtype=np.float32) for b in scene.furniture]
        self._rays: dict[tuple, Rays] = {}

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
        rays = self._cached(key, lambda: panorama_rays(rows, cols, elevation_min_deg,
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
        rays = self._cached(key, lambda: catadioptric_rays(
            width, height, center_x, center_y, radius_inner, radius_outer, elevation_min_deg,
            elevation_max_deg, supersample))
        return self._render(rays, pose, camera_height_m, occluders, noise_std, rng)

    # ----------------------------------------------------------------- internals

    def _cached(self, key: tuple, make) -> Rays:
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

    def _render(self, rays: Rays, pose: Pose2D, camera_height_m: float,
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

    def _trace(self, rays: Rays, origin: np.ndarray, yaw: float,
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
            start, length = box_azimuths(lo, hi, float(o[0]), float(o[1]))
            for sl in azimuth_slices(rays, start - yaw, length):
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
        level = np.clip(np.floor(level + 0.5 + _LEVEL_BIAS), 0, MAX_LEVELS - 1).astype(np.int64)
        rgb = self._atlas.sample(face, level, u, v)
        if person_hit is not None:
            rgb[person_hit, :3] = person_rgb
        return rgb

    def _people(self, rays: Rays, origin: np.ndarray, yaw: float, d: np.ndarray,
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
            for sl in azimuth_slices(rays, mid - half - yaw, 2 * half):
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
