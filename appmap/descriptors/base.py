"""What every global-appearance descriptor offers the pipeline.

A descriptor turns panoramas (``(n, rows, cols)`` float32, CONVENTIONS orientation) into two
parts: a rotation-invariant *position* vector used to find the nearest map node, and an
*orientation* record used to recover the heading relative to a chosen node.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from appmap.records import readonly

__all__ = ["DescriptorBatch", "Descriptor"]


@dataclass(frozen=True, slots=True)
class DescriptorBatch:
    """Descriptors of ``n`` panoramas.

    position : (n, d) float32
        Rotation-invariant vector; nodes are compared by Euclidean distance.
    orientation : (n, ...) array
        Whatever the descriptor needs to recover heading (phases, projections, cells).
    """

    position: np.ndarray = field(repr=False)
    orientation: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if self.position.ndim != 2 or self.position.shape[0] != self.orientation.shape[0]:
            raise ValueError(
                f"position {self.position.shape} and orientation {self.orientation.shape} disagree"
            )
        object.__setattr__(self, "position", readonly(self.position))
        object.__setattr__(self, "orientation", readonly(self.orientation))

    def __len__(self) -> int:
        return self.position.shape[0]


class Descriptor(Protocol):
    """A descriptor built once from its parameters (expensive setup lives in ``__init__``)."""

    name: ClassVar[str]
    #: True when ``fit`` must see the map's panoramas before ``describe`` (rotational PCA).
    needs_fit: ClassVar[bool]

    def fit(self, panoramas: np.ndarray) -> None:
        """Learn from the map's panoramas ``(n, rows, cols)``; a no-op for fixed descriptors."""

    def describe(self, panoramas: np.ndarray) -> DescriptorBatch:
        """Describe ``(n, rows, cols)`` float32 panoramas."""

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw (radians, counter-clockwise, in (-pi, pi]) from one
        orientation row of each."""

    def state(self) -> dict[str, np.ndarray]:
        """Arrays learned by ``fit`` (for map files); empty for fixed descriptors."""

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what ``state`` returned."""
