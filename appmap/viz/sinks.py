"""What the pipeline tells a viewer after each stage, and the sink that listens.

The pipeline calls a :class:`Sink` after each stage; :class:`NullSink` is the default, so the
algorithms never know about the viewer and pay nothing when no one watches. The Rerun bridge
(``appmap.viz.rerun_bridge``) is one implementation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from appmap.localize.localizer import Localization
from appmap.records import Frame, Pose2D

__all__ = ["FrameResult", "MapSnapshot", "Summary", "Sink", "NullSink"]


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """The map after an update: node positions (n, 2), edges (m, 2) node indices, and the
    relaxation energy per step of the update (may be empty)."""

    positions: np.ndarray = field(repr=False)
    edges: np.ndarray = field(repr=False)
    energy: np.ndarray = field(repr=False)
    new_node: int
    folded: bool = False


@dataclass(frozen=True, slots=True)
class FrameResult:
    """Everything one frame produced on its way through the stages."""

    frame: Frame
    panorama: np.ndarray = field(repr=False)          # (rows, cols) float32, unwarped
    filtered: np.ndarray = field(repr=False)          # (rows, cols) float32, after the filter
    position: np.ndarray = field(repr=False)          # (d,) position descriptor
    orientation: np.ndarray = field(repr=False)       # orientation record of the descriptor
    localization: Localization | None
    map: MapSnapshot | None
    timings_s: dict[str, float]
    #: ground-truth pose of the best node's frame (None without ground truth)
    best_truth: Pose2D | None = None
    position_error_m: float | None = None
    heading_error_deg: float | None = None
    #: the frame's heading in the map frame, rad: its best node's heading in the map frame
    #: plus the frame's heading relative to that node (None where the node's is unknown)
    map_heading_rad: float | None = None
    #: the frame's pose in the map frame: with the sequence filter its filtered pose, else the
    #: best node's position with ``map_heading_rad`` (None where the heading is unknown)
    pose: Pose2D | None = None
    #: with the sequence filter (``localization`` then ranks nodes by posterior): the
    #: single-frame localization, and the belief as (nodes, probabilities)
    single: Localization | None = None
    belief: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)


@dataclass(frozen=True, slots=True)
class Summary:
    """The end of a run, as printed and logged."""

    frames_in_log: int
    frames_used: int
    skipped: dict[str, int]
    map_nodes: int
    map_edges: int
    lines: tuple[str, ...]
    node_xy: np.ndarray | None = field(default=None, repr=False)    # (n, 2) final map
    edges: np.ndarray | None = field(default=None, repr=False)      # (m, 2) final springs
    truth_xy: np.ndarray | None = field(default=None, repr=False)   # (n, 2) per map node
    #: ground truth of each node brought into the map's frame (similarity alignment)
    truth_in_map: np.ndarray | None = field(default=None, repr=False)


class Sink(Protocol):
    def camera(self, frame_shape: tuple[int, ...]) -> None: ...
    def reference_map(self, positions: np.ndarray, edges: np.ndarray) -> None: ...
    def frame(self, result: FrameResult) -> None: ...
    def warning(self, stamp_ns: int | None, text: str) -> None: ...
    def finish(self, summary: Summary) -> None: ...


class NullSink:
    """Listens to nothing."""

    def camera(self, frame_shape: tuple[int, ...]) -> None:
        pass

    def reference_map(self, positions: np.ndarray, edges: np.ndarray) -> None:
        pass

    def frame(self, result: FrameResult) -> None:
        pass

    def warning(self, stamp_ns: int | None, text: str) -> None:
        pass

    def finish(self, summary: Summary) -> None:
        pass
