"""What one insertion into the map did (:class:`MapUpdate`), for the pipeline and viewers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from appmap.mapping.spring import Springs
from appmap.records import readonly

__all__ = ["MapUpdate"]


@dataclass(frozen=True, slots=True)
class MapUpdate:
    """What one :meth:`TopologicalMap.update` did.

    Attributes
    ----------
    node : int
        Index of the new node.
    springs : Springs
        Edges added with it (global node indices): springs of a spring map, or the odometry
        step and accepted loop closures of a pose graph (as scalar springs of their length).
    steps : int
        Relaxation steps (spring maps) or solver iterations (pose graph) of this update.
    energy : (s,) float64
        Energy trace: of the neighbourhood relaxation (the seed's spring map, one value per
        step), or the map's cost after the insertion and, on a global pass, after it (pose
        graph: GTSAM's error of all factors; appearance map: the layout's spring energy with
        the descriptor distances as rest lengths).
    global_pass : bool
        A global pass (whole relaxation, layout or solve) ran after the insertion.
    folded : bool
        Verdict of the latest fold check.
    diverged : bool
        Some relaxation had to recover from divergence.
    removed : (r, 2) int64
        Node pairs whose edge this update removed (``i < j``).
    """

    node: int
    springs: Springs
    steps: int
    energy: np.ndarray = field(repr=False)
    global_pass: bool
    folded: bool
    diverged: bool
    removed: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64), repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "energy", readonly(np.asarray(self.energy, dtype=np.float64)))
        object.__setattr__(self, "removed", readonly(
            np.asarray(self.removed, dtype=np.int64).reshape(-1, 2)))
