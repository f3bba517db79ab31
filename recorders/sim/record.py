"""``appmap record sim``: drive a simulated robot through a scene and write the log.

The robot visits the image set's grid as a serpentine drive, a free random trajectory, or a
smooth wiggly route (once across the room, or a loop driven one and a half times, so that it
revisits), the renderer draws the omnidirectional frame at each true pose, and wheel odometry
is integrated from noisy increments so it drifts as real odometry does: scale noise, lateral
slip, yaw noise, and one of a few drift models (:data:`DRIFTS`: a yaw bias per metre, a
heading random walk without bias, a scale error, wheel-slip bursts). Ground truth, odometry,
TF and frames are written per CONVENTIONS section 1 with the ``appmap.camera`` record.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError
from appmap.image.codec import encode_compressed
from appmap.log.writer import LogWriter
from appmap.records import Pose2D
from recorders.sim import render as sim_render
from recorders.sim.build import build_scene
from recorders.sim.people import walking_people
from recorders.sim.scene import LIGHTINGS
from recorders.sim.sets import get_set, grid_positions

__all__ = ["SimOptions", "OdometryNoise", "DRIFTS", "TRAJECTORIES", "drive_poses",
           "integrate_odometry", "record_sim", "START_NS", "FRAME_PERIOD_NS", "sim_camera"]

START_NS = 1_700_000_000_000_000_000
FRAME_PERIOD_NS = 200_000_000


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel odometry error per step.

    Attributes
    ----------
    scale_std : float
        Relative scale noise of each step (std, fraction of the step).
    lateral_std : float
        Lateral slip (std, fraction of the step).
    yaw_std_rad : float
        Yaw noise (std, radians per step): the heading's random walk.
    yaw_bias_rad_per_m : float
        Yaw bias, radians per metre driven.
    scale_bias : float
        Systematic scale error (relative: 0.05 reports every step 5 % long).
    slip_per_m : float
        Wheel-slip bursts per metre driven (Poisson); during a burst of ``slip_steps`` steps
        the wheels spin: the odometry reports ``1 + slip_gain`` times the true forward motion
        and a yaw error of ``slip_yaw_rad`` (a random sign per burst) spread over the burst.
    slip_steps, slip_gain, slip_yaw_rad : int, float, float
        See ``slip_per_m``.
    """

    scale_std: float = 0.02
    lateral_std: float = 0.01
    yaw_std_rad: float = math.radians(0.3)
    yaw_bias_rad_per_m: float = math.radians(1.0)
    scale_bias: float = 0.0
    slip_per_m: float = 0.0
    slip_steps: int = 4
    slip_gain: float = 0.5
    slip_yaw_rad: float = math.radians(3.0)


#: Odometry drift models of ``appmap record sim --odometry-drift``: the simulator's default
#: (2 % scale noise, 0.3 deg per step, 1 deg/m yaw bias), a heading random walk without bias
#: (1 deg per step), a 5 % scale error with no bias, and wheel-slip bursts (one per 2 m: four
#: steps at 1.5x and 3 deg of yaw each) with no bias.
DRIFTS = {
    "bias": OdometryNoise(),
    "walk": OdometryNoise(yaw_std_rad=math.radians(1.0), yaw_bias_rad_per_m=0.0),
    "scale": OdometryNoise(scale_bias=0.05, yaw_bias_rad_per_m=0.0),
    "slip": OdometryNoise(yaw_bias_rad_per_m=0.0, slip_per_m=0.5),
}

#: Trajectories of ``appmap record sim --trajectory``.
TRAJECTORIES = ("grid", "random", "route", "loop")
#: How a route or loop is driven: steps of one length, or a speed that swings (``_route_drive``)
PACES = ("steady", "varying")


@dataclass(frozen=True)
class SimOptions:
    set_name: str
    projection: str = "panoramic"
    lighting: str = "day"
    #: the noise seed: sensor noise, odometry noise, random headings and walks, people
    seed: int = 0
    trajectory: str = "grid"
    frames: int | None = None
    rows: int | None = None
    cols: int = 256
    size: int = 400
    compressed: str = "none"
    noise: float = 0.01
    heading: str = "drive"
    occluders: int = 0
    offset: tuple[float, float] = (0.0, 0.0)
    #: a route's or loop's speed: "steady" or "varying" (:data:`PACES`)
    pace: str = "steady"
    odometry: OdometryNoise = OdometryNoise()
    camera_height_m: float = sim_render.CAMERA_HEIGHT_M
    #: the room's seed (geometry, furniture, textures); None: ``seed``, as before there was
    #: a seed of its own for it (the evaluations' logs stay the same)
    scene_seed: int | None = None

    @property
    def room_seed(self) -> int:
        return self.seed if self.scene_seed is None else int(self.scene_seed)


def _grid_drive(image_set, heading: str, rng: np.random.Generator,
                offset: tuple[float, float]) -> list[Pose2D]:
    grid = grid_positions(image_set)
    xy = np.asarray(grid.xy, dtype=np.float64) + np.asarray(offset, dtype=np.float64)
    poses = []
    for i, (x, y) in enumerate(xy):
        if heading == "random":
            yaw = rng.uniform(-math.pi, math.pi)
        elif heading == "fixed":  # every image facing +x, as in the papers' image sets
            yaw = 0.0
        else:
            nxt = xy[i + 1] if i + 1 < len(xy) else xy[i] + (xy[i] - xy[i - 1])
            yaw = math.atan2(nxt[1] - y, nxt[0] - x)
        poses.append(Pose2D(float(x), float(y), float(yaw)))
    return poses


def _random_drive(image_set, frames: int, heading: str, rng: np.random.Generator,
                  offset: tuple[float, float]) -> list[Pose2D]:
    """A smooth random walk over the grid's area, steps of about a third of the grid step."""
    ex, ey = image_set.extent_m
    ex, ey = max(ex, image_set.step_m), max(ey, image_set.step_m)
    step = max(0.03, image_set.step_m / 3.0)
    x, y = ex / 2, ey / 2
    yaw = rng.uniform(-math.pi, math.pi)
    poses = []
    for _ in range(frames):
        shown = {"random": rng.uniform(-math.pi, math.pi), "fixed": 0.0}.get(heading, yaw)
        poses.append(Pose2D(x + offset[0], y + offset[1], shown))
        yaw += rng.normal(0.0, 0.35)
        nx, ny = x + step * math.cos(yaw), y + step * math.sin(yaw)
        if not (0 <= nx <= ex and 0 <= ny <= ey):  # turn back towards the middle
            yaw = math.atan2(ey / 2 - y, ex / 2 - x) + rng.normal(0.0, 0.3)
            nx, ny = x + step * math.cos(yaw), y + step * math.sin(yaw)
        x, y = float(np.clip(nx, 0, ex)), float(np.clip(ny, 0, ey))
        yaw = math.remainder(yaw, 2 * math.pi)
    return poses


def _route_drive(image_set, frames: int | None, loop: bool, rng: np.random.Generator,
                 offset: tuple[float, float], pace: str = "steady") -> list[Pose2D]:
    """A smooth wiggly drive with the heading along travel, steps of about a third of the
    grid step: ``loop`` False, once across the room's long side; True, around a closed
    wiggly loop one and a half times (the second half-lap revisits the first). ``pace``
    "steady": every step as long; "varying": the speed swings smoothly between 0.4 and 1.6
    times its mean, three times over the drive (a robot driven by hand, frames at a steady
    rate)."""
    ex, ey = image_set.extent_m
    ex, ey = max(ex, image_set.step_m), max(ey, image_set.step_m)
    step = max(0.02, image_set.step_m / 3.0)
    phase = rng.uniform(0, 2 * math.pi, size=2)
    s = np.linspace(0.0, 1.0, 4000)
    if loop:
        a = 2 * math.pi * 1.5 * s
        wiggle = 1.0 + 0.12 * np.sin(5 * a + phase[0])  # the same on every lap
        x = ex / 2 + 0.4 * ex * wiggle * np.cos(a)
        y = ey / 2 + 0.4 * ey * wiggle * np.sin(a)
    else:
        x = 0.05 * ex + 0.9 * ex * s
        y = ey / 2 + 0.3 * ey * (np.sin(2 * math.pi * 2.0 * s + phase[0])
                                 + 0.4 * np.sin(2 * math.pi * 5.0 * s + phase[1])) / 1.4
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    count = frames or int(arc[-1] / step) + 1
    at = np.linspace(0.0, arc[-1], count)
    if pace == "varying" and count > 2:
        u = np.arange(count - 1) / (count - 1)
        speed = 1.0 + 0.6 * np.sin(2 * math.pi * 3.0 * u + rng.uniform(0, 2 * math.pi))
        at = arc[-1] * np.concatenate([[0.0], np.cumsum(speed)]) / np.sum(speed)
    elif pace != "steady":
        raise AppmapError(f"unknown pace {pace!r}; use one of {', '.join(PACES)}")
    px, py = np.interp(at, arc, x), np.interp(at, arc, y)
    yaw = np.arctan2(np.gradient(py), np.gradient(px))
    return [Pose2D(float(a + offset[0]), float(b + offset[1]), float(c))
            for a, b, c in zip(px, py, yaw)]


def drive_poses(options: SimOptions) -> list[Pose2D]:
    """The true poses of the drive, in the map frame."""
    image_set = get_set(options.set_name)
    rng = np.random.default_rng(options.seed + 1)
    if options.trajectory == "grid":
        return _grid_drive(image_set, options.heading, rng, options.offset)
    if options.trajectory == "random":
        frames = options.frames or len(image_set)
        return _random_drive(image_set, frames, options.heading, rng, options.offset)
    if options.trajectory in ("route", "loop"):
        return _route_drive(image_set, options.frames, options.trajectory == "loop", rng,
                            options.offset, options.pace)
    raise AppmapError(f"unknown trajectory {options.trajectory!r}; use one of "
                      f"{', '.join(TRAJECTORIES)}")


def integrate_odometry(truth: list[Pose2D], noise: OdometryNoise,
                       rng: np.random.Generator) -> list[Pose2D]:
    """Odometry poses (frame ``odom``, starting at the origin) from noisy true increments."""
    odom = [Pose2D(0.0, 0.0, 0.0)]
    x = y = yaw = 0.0
    burst, burst_yaw = 0, 0.0
    for a, b in zip(truth[:-1], truth[1:]):
        c, s = math.cos(a.yaw_rad), math.sin(a.yaw_rad)
        dx, dy = b.x - a.x, b.y - a.y
        fwd, lat = c * dx + s * dy, -s * dx + c * dy
        dyaw = math.remainder(b.yaw_rad - a.yaw_rad, 2 * math.pi)
        dist = math.hypot(fwd, lat)
        fwd *= 1.0 + noise.scale_bias + rng.normal(0.0, noise.scale_std)
        lat += rng.normal(0.0, noise.lateral_std) * dist
        dyaw += rng.normal(0.0, noise.yaw_std_rad) + noise.yaw_bias_rad_per_m * dist
        if burst == 0 and noise.slip_per_m > 0 and rng.random() < noise.slip_per_m * dist:
            burst = max(1, noise.slip_steps)
            burst_yaw = float(rng.choice([-1.0, 1.0])) * noise.slip_yaw_rad / burst
        if burst > 0:
            fwd *= 1.0 + noise.slip_gain
            dyaw += burst_yaw
            burst -= 1
        x += math.cos(yaw) * fwd - math.sin(yaw) * lat
        y += math.sin(yaw) * fwd + math.cos(yaw) * lat
        yaw = math.remainder(yaw + dyaw, 2 * math.pi)
        odom.append(Pose2D(x, y, yaw))
    return odom


def _describe(noise: OdometryNoise) -> str:
    names = [name for name, value in DRIFTS.items() if value == noise]
    return names[0] if names else repr(noise)


def sim_camera(options: SimOptions) -> CameraModel:
    image_set = get_set(options.set_name)
    emin, emax = sim_render.ELEVATION_MIN_DEG, sim_render.ELEVATION_MAX_DEG
    if options.projection == "panoramic":
        return CameraModel.panoramic(options.rows or image_set.pano_rows, options.cols, emin, emax)
    if options.projection == "catadioptric":
        size = options.size
        centre = (size - 1) / 2.0
        return CameraModel.catadioptric(size, size, centre, centre, 0.12 * size, 0.48 * size,
                                        emin, emax)
    raise AppmapError(f"unknown projection {options.projection!r}; use panoramic or catadioptric")


def record_sim(options: SimOptions, output: str | Path,
               progress: Callable[[int, int], None] | None = None) -> str:
    """Render the drive into ``output``; returns a one-line description of what was written.

    ``progress(done, total)`` is called after each frame."""
    if options.lighting not in LIGHTINGS:
        raise AppmapError(f"unknown lighting {options.lighting!r}; choose one of {list(LIGHTINGS)}")
    image_set = get_set(options.set_name)
    camera = sim_camera(options)
    truth = drive_poses(options)
    rng = np.random.default_rng(options.seed + 2)
    odom = integrate_odometry(truth, options.odometry, rng)
    scene = build_scene(image_set, options.lighting, options.room_seed)
    renderer = sim_render.Renderer(scene)
    noise_rng = np.random.default_rng(options.seed + 3)
    people = walking_people(scene, options.occluders, options.seed) \
        if options.occluders else None
    with LogWriter(output) as writer:
        writer.add_metadata(METADATA_NAME, camera.to_metadata())
        writer.add_metadata("appmap.sim", {
            "set": image_set.name, "nx": image_set.nx, "ny": image_set.ny,
            "step_m": image_set.step_m, "lighting": options.lighting, "seed": options.seed,
            "trajectory": options.trajectory, "heading": options.heading,
            "offset_m": f"{options.offset[0]},{options.offset[1]}",
            "occluders": options.occluders, "noise": options.noise,
            "odometry": _describe(options.odometry),
            # only when it differs, so that the logs made before it existed stay the same
            **({"scene_seed": options.room_seed} if options.room_seed != options.seed else {}),
        })
        for i, (pose, odo) in enumerate(zip(truth, odom)):
            stamp = START_NS + i * FRAME_PERIOD_NS
            occluders = people(i) if people else ()
            if camera.projection.value == "panoramic":
                image = renderer.render_panorama(
                    pose, camera.rows, camera.cols, camera.elevation_min_deg,
                    camera.elevation_max_deg, noise_std=options.noise, rng=noise_rng,
                    occluders=occluders, camera_height_m=options.camera_height_m)
            else:
                image = renderer.render_catadioptric(
                    pose, camera.width, camera.height, camera.center_x, camera.center_y,
                    camera.radius_inner, camera.radius_outer, camera.elevation_min_deg,
                    camera.elevation_max_deg, noise_std=options.noise, rng=noise_rng,
                    occluders=occluders, camera_height_m=options.camera_height_m)
            if options.compressed == "none":
                writer.write_image(stamp, image)
            else:
                writer.write_compressed_image(stamp, encode_compressed(image, options.compressed),
                                              options.compressed)
            writer.write_odometry(stamp, odo)
            writer.write_truth(stamp, pose)
            if progress is not None:
                progress(i + 1, len(truth))
    return (f"{len(truth)} frames of set {image_set.name} ({options.projection}, "
            f"{options.lighting} light)")
