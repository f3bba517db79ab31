"""Rendering speed of the simulator on one core.

    python -m benchmarks.bench_render [--set lab1] [--lighting day] [--frames 200]

Prints the scene build and bake time, panoramas per second at 56 x 256 (2 x 2 and 1 x 1
rays per pixel) and catadioptric frames per second for a 400 x 400 donut (2 x 2), over poses
along the set's serpentine drive, with numerical libraries held to one thread.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2

from appmap.records import Pose2D
from recorders.sim.build import build_scene
from recorders.sim.render import (
    ELEVATION_MAX_DEG,
    ELEVATION_MIN_DEG,
    PANORAMA_COLS,
    PANORAMA_ROWS,
    Renderer,
)
from recorders.sim.sets import get_set, grid_positions


def _poses(set_name: str, n: int) -> list[Pose2D]:
    xy = grid_positions(get_set(set_name)).xy
    return [Pose2D(float(xy[i % len(xy), 0]), float(xy[i % len(xy), 1]), 0.37 * i)
            for i in range(n)]


def _rate(render, poses: list[Pose2D]) -> float:
    render(poses[0])  # builds the cached rays
    start = time.perf_counter()
    for pose in poses:
        render(pose)
    return len(poses) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", default="lab1")
    parser.add_argument("--lighting", default="day")
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    start = time.perf_counter()
    scene = build_scene(args.set, args.lighting, seed=0)
    built = time.perf_counter()
    renderer = Renderer(scene)
    baked = time.perf_counter()
    print(f"set {args.set}, lighting {args.lighting}: {len(scene.furniture)} boxes, "
          f"build {built - start:.2f} s, bake {baked - built:.2f} s "
          f"({renderer.texel_count / 1e6:.1f} M texels)")

    poses = _poses(args.set, args.frames)
    for supersample in (2, 1):
        pano = _rate(lambda p, supersample=supersample: renderer.render_panorama(
            p, PANORAMA_ROWS, PANORAMA_COLS, ELEVATION_MIN_DEG, ELEVATION_MAX_DEG,
            supersample=supersample), poses)
        print(f"panorama {PANORAMA_ROWS}x{PANORAMA_COLS} ({supersample}x{supersample} "
              f"supersampled{', the default' if supersample == 2 else ''}): "
              f"{pano:.1f} panoramas/s")

    size = 400
    centre = (size - 1) / 2
    cata = _rate(lambda p: renderer.render_catadioptric(
        p, size, size, centre, centre, 0.12 * size, 0.48 * size, ELEVATION_MIN_DEG,
        ELEVATION_MAX_DEG), poses[: max(5, math.ceil(args.frames / 20))])
    print(f"catadioptric {size}x{size} (2x2 supersampled): {cata:.1f} frames/s")


if __name__ == "__main__":
    main()
