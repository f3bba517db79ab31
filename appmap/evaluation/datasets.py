"""The logs an evaluation needs: recorded once with the simulator into a cache folder, or the
user's own; and their working panoramas, cached beside them.

A :class:`LogSpec` names one log (a set under some conditions). Recording is deterministic
(the simulator is seeded), so a log is recorded only when its cache file is missing; files are
written under a temporary name and renamed into place, so concurrent workers and interrupted
runs never leave a half-written log behind.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from appmap.atomic import AtomicFile, atomic_path, atomic_write_text
from appmap.config import load_config
from appmap.errors import AppmapError
from appmap.pipeline import Preprocessor
from appmap.records import readonly
from appmap.log.replay import Replay

__all__ = ["LogSpec", "PanoramaSet", "log_path", "ensure_log", "load_panoramas",
           "PrepareTask", "prepare"]

log = logging.getLogger(__name__)

#: Bumped when the cache layout or the simulator's output changes meaning.
_CACHE_VERSION = 1


@dataclass(frozen=True)
class LogSpec:
    """One log: an image set recorded under given conditions.

    Attributes
    ----------
    set_name : str
        One of the simulator's sets, or a label of ``[datasets.logs]``.
    lighting, noise, occluders, trajectory, heading : see :class:`~appmap.evaluation.config.QuerySpec`
    offset_steps : (float, float)
        Grid shift as a fraction of the set's step.
    frames : int or None
    seed : int
        The simulator's seed: the scene's geometry and textures, and the trajectory, sensor
        noise and people drawn in it (a query log of the same seed shows the same scene).
    """

    set_name: str
    lighting: str = "day"
    noise: float = 0.01
    occluders: int = 0
    trajectory: str = "grid"
    heading: str = "fixed"
    offset_steps: tuple[float, float] = (0.0, 0.0)
    frames: int | None = None
    seed: int = 0

    @property
    def label(self) -> str:
        """The set name followed by what differs from the map conditions, e.g.
        ``living-room:lighting=night`` (the key of ``[datasets.logs]``)."""
        base = LogSpec(self.set_name)
        diffs = [f"{k}={v}" for k, v in asdict(self).items()
                 if k not in ("set_name", "seed") and getattr(base, k) != v]
        if self.seed:
            diffs.insert(0, f"seed={self.seed}")
        return ":".join([self.set_name, *diffs])

    @property
    def key(self) -> str:
        """A short stable hash of the spec (the cache file name)."""
        text = json.dumps({"v": _CACHE_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def sim_options(self):
        """The simulator's options for this log."""
        from recorders.sim.record import SimOptions
        from recorders.sim.sets import get_set
        step = get_set(self.set_name).step_m
        return SimOptions(self.set_name, lighting=self.lighting, seed=self.seed,
                          trajectory=self.trajectory, frames=self.frames, noise=self.noise,
                          heading=self.heading, occluders=self.occluders,
                          offset=(self.offset_steps[0] * step, self.offset_steps[1] * step))


def log_path(spec: LogSpec, cache: Path, logs: dict[str, Path] | None = None) -> Path:
    """Where the log of ``spec`` is: the user's log for its label, else the cache file."""
    if logs and spec.label in logs:
        return Path(logs[spec.label])
    return Path(cache) / "logs" / f"{spec.set_name}-{spec.key}.mcap"


def _record(spec: LogSpec, path: Path) -> None:
    from recorders.sim.record import record_sim
    record_sim(spec.sim_options(), path)


def ensure_log(spec: LogSpec, cache: Path, logs: dict[str, Path] | None = None) -> Path:
    """The log of ``spec``, recorded into the cache first if it is not there.

    Raises
    ------
    AppmapError
        When the spec names no simulated set and no user log has its label.
    """
    path = log_path(spec, cache, logs)
    if path.is_file():
        return path
    from recorders.sim.sets import SET_NAMES
    if spec.set_name not in SET_NAMES:
        raise AppmapError(f"no log for {spec.label!r}: it is not a simulated set and "
                          f"[datasets.logs] has no entry with that label")
    path.parent.mkdir(parents=True, exist_ok=True)
    log.info("recording %s into %s", spec.label, path)
    with atomic_path(path, suffix=".mcap") as tmp:
        _record(spec, tmp)
    atomic_write_text(path.with_suffix(".json"), json.dumps(asdict(spec), indent=2,
                                                            sort_keys=True))
    return path


@dataclass(frozen=True)
class PanoramaSet:
    """The working panoramas of one log after the homomorphic filter, with ground truth.

    Attributes
    ----------
    panoramas : (n, rows, cols) float32
    truth : (n, 3) float64
        x, y (metres) and yaw (radians) of each frame.
    stamps_ns : (n,) int64
    """

    panoramas: np.ndarray
    truth: np.ndarray
    stamps_ns: np.ndarray

    def __post_init__(self) -> None:
        for name in ("panoramas", "truth", "stamps_ns"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    def __len__(self) -> int:
        return self.panoramas.shape[0]


def _panorama_cache(path: Path, cache: Path, rows: int, cols: int, filter_name: str) -> Path:
    stat = path.stat()
    text = json.dumps([_CACHE_VERSION, str(path.resolve()), stat.st_size, stat.st_mtime_ns,
                       rows, cols, filter_name])
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    return Path(cache) / "panoramas" / f"{path.stem}-{rows}x{cols}-{filter_name}-{digest}.npz"


def _read_panoramas(path: Path, rows: int, cols: int, filter_name: str) -> PanoramaSet:
    config = load_config(None, rows=rows, cols=cols, filter=filter_name)
    replay = Replay(path)
    if not replay.has_truth:
        raise AppmapError(f"{path} has no ground truth poses; the evaluation needs them")
    prepare = Preprocessor(config, replay.camera)
    panoramas, truth, stamps = [], [], []
    for frame in replay:
        if frame.truth is None:
            continue
        panoramas.append(prepare(frame.image)[1])
        truth.append((frame.truth.x, frame.truth.y, frame.truth.yaw_rad))
        stamps.append(frame.stamp_ns)
    if not panoramas:
        raise AppmapError(f"{path}: no frame with ground truth could be used")
    skipped = replay.report.frames_in_log - len(panoramas)
    if skipped:
        log.warning("%s: %d frame(s) without usable image or ground truth left out", path,
                    skipped)
    return PanoramaSet(np.stack(panoramas).astype(np.float32), np.asarray(truth, np.float64),
                       np.asarray(stamps, np.int64))


def load_panoramas(path: Path, cache: Path, rows: int, cols: int,
                   filter_name: str) -> PanoramaSet:
    """The filtered working panoramas of a log, from the cache when they are there.

    Parameters
    ----------
    path : Path
        The log.
    cache : Path
        Cache folder.
    rows, cols : int
        Working size.
    filter_name : str
        Homomorphic filter preset.

    Returns
    -------
    PanoramaSet
    """
    target = _panorama_cache(Path(path), cache, rows, cols, filter_name)
    if target.is_file():
        with np.load(target) as data:
            return PanoramaSet(data["panoramas"], data["truth"], data["stamps_ns"])
    result = _read_panoramas(Path(path), rows, cols, filter_name)
    target.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(target, "wb") as out:
        np.savez(out.file, panoramas=result.panoramas, truth=result.truth,
                 stamps_ns=result.stamps_ns)
    return result


@dataclass(frozen=True)
class PrepareTask:
    """Record one log (if needed) and cache its panoramas at the given working sizes
    (``(rows, cols, filter)`` each); ``cost`` is a rough relative cost for scheduling."""

    key: tuple[str, ...]
    spec: LogSpec
    cache: Path
    logs: tuple[tuple[str, Path], ...]
    sizes: tuple[tuple[int, int, str], ...]
    cost: float = field(default=0.0, compare=False)


def prepare(task: PrepareTask) -> tuple[str, int]:
    """Run a :class:`PrepareTask`; returns (log path, frames)."""
    logs = dict(task.logs)
    path = ensure_log(task.spec, task.cache, logs)
    frames = 0
    for rows, cols, filter_name in task.sizes:
        frames = len(load_panoramas(path, task.cache, rows, cols, filter_name))
    return str(path), frames


def grid_indices(truth_xy: np.ndarray, step_m: float) -> np.ndarray:
    """(n, 2) int64 grid indices of positions ``step_m`` apart, from the lowest x and y.

    Raises
    ------
    AppmapError
        When the positions are not on such a grid (more than a fifth of a step off).
    """
    xy = np.asarray(truth_xy, dtype=np.float64)
    rel = (xy - xy.min(axis=0)) / step_m
    idx = np.rint(rel)
    if np.abs(rel - idx).max(initial=0.0) > 0.2:
        raise AppmapError(f"the map log's positions are not on a grid of step {step_m} m")
    return idx.astype(np.int64)
