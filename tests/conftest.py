"""Shared fixtures: small logs written with the project's own writer, in a temp folder."""

from __future__ import annotations

import atexit
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("CI", "1")  # keeps Rerun's analytics off in tests
# the map cache of every test run (and of the commands it starts) in a folder of its own,
# never the user's
_CACHE = tempfile.mkdtemp(prefix="appmap-test-cache-")
os.environ["XDG_CACHE_HOME"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)

from appmap.image.camera import METADATA_NAME, CameraModel  # noqa: E402
from appmap.log.writer import LogWriter  # noqa: E402
from appmap.mapping.quality import align_similarity  # noqa: E402
from appmap.records import Pose2D  # noqa: E402
from tests.synthetic import smooth_panorama  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"                       # the sample logs
TEST_DATA = Path(__file__).resolve().parent / "data"   # fixtures and oracles of the tests


def write_log(path: Path, frames: list[np.ndarray], camera: CameraModel | None,
              poses: list[Pose2D] | None = None, period_ns: int = 100_000_000,
              chunk_size: int = 1 << 20) -> Path:
    with LogWriter(path, chunk_size=chunk_size) as w:
        if camera is not None:
            w.add_metadata(METADATA_NAME, camera.to_metadata())
        for i, image in enumerate(frames):
            t = 1_000_000_000 + i * period_ns
            w.write_image(t, image)
            if poses is not None:
                w.write_odometry(t, poses[i])
                w.write_truth(t, poses[i])
    return path


@pytest.fixture
def tiny_log(tmp_path: Path) -> Path:
    cam = CameraModel.panoramic(56, 256, -45, 25)
    frames = [smooth_panorama(seed=i) for i in range(12)]
    poses = [Pose2D(0.1 * i, 0.0, 0.05 * i) for i in range(12)]
    return write_log(tmp_path / "tiny.mcap", frames, cam, poses)


def heading_arrows(rrd: Path) -> dict[int, tuple[np.ndarray, np.ndarray] | None]:
    """The ``map/heading`` arrows of a recording by frame: (origin, vector) in the map frame
    (3-D), or None for a row that logged no arrow."""
    from rerun.chunk import RrdReader
    out: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}
    for chunk in RrdReader(rrd).store().stream():
        if str(chunk.entity_path) != "/map/heading" or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for frame, origins, vectors in zip(batch.column("frame").to_pylist(),
                                           batch.column("Arrows3D:origins").to_pylist(),
                                           batch.column("Arrows3D:vectors").to_pylist()):
            out[frame] = ((np.asarray(origins[0]), np.asarray(vectors[0]))
                          if vectors else None)
    return out


def map_rotation(xy: np.ndarray, truth_xy: np.ndarray) -> float:
    """The angle (rad) of the proper rotation that best brings map points onto ground truth."""
    rotation = align_similarity(xy, truth_xy, allow_reflection=False)[2]
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def angle_errors_deg(arrows: dict, truth_yaw: dict[int, float], turn: float) -> np.ndarray:
    """Per drawn arrow: its direction turned by ``turn`` less the frame's true yaw, degrees in
    (-180, 180]."""
    frames = sorted(f for f, arrow in arrows.items() if arrow is not None)
    yaw = np.array([math.atan2(arrows[f][1][1], arrows[f][1][0]) for f in frames])
    true = np.array([truth_yaw[f] for f in frames])
    return np.degrees(np.angle(np.exp(1j * (yaw + turn - true))))
