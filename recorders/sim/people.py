"""People walking through a scene: moving occluders, a pure function of the frame index."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from recorders.sim.scene import Person, Scene

__all__ = ["walking_people"]


def walking_people(scene: Scene, count: int, seed: int = 0,
                   step_m: float = 0.24) -> Callable[[int], tuple[Person, ...]]:
    """People walking straight across the room, bouncing off the walls.

    Parameters
    ----------
    scene : Scene
    count : int
        Number of people.
    seed : int
        Start positions, headings and clothes.
    step_m : float
        Distance walked per frame, metres (1.2 m/s at 5 frames/s).

    Returns
    -------
    callable
        ``people(frame_index) -> tuple of Person``, a pure function of the frame index. People
        may pass through furniture; the renderer hides one that stands over the camera.
    """
    rng = np.random.default_rng([seed, 0x9E0])
    margin = 0.4
    lo = np.asarray(scene.room.lo[:2]) + margin
    hi = np.asarray(scene.room.hi[:2]) - margin
    span = np.maximum(hi - lo, 1e-3)
    start = lo + rng.uniform(0, 1, (count, 2)) * span
    heading = rng.uniform(-np.pi, np.pi, count)
    velocity = step_m * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    shirts = rng.uniform(0.1, 0.8, (count, 3))
    heights = rng.uniform(1.6, 1.9, count)

    def people(frame_index: int) -> tuple[Person, ...]:
        q = np.mod(start + frame_index * velocity - lo, 2 * span)
        q = lo + np.where(q > span, 2 * span - q, q)
        return tuple(
            Person(float(x), float(y), height_m=float(h), shirt=tuple(float(c) for c in shirt))
            for (x, y), h, shirt in zip(q, heights, shirts)
        )

    return people
