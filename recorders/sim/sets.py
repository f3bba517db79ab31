"""The papers' image sets (CONVENTIONS section 4) and the grid positions the robot drives.

A set is a rectangular grid of ``nx`` by ``ny`` capture positions ``step_m`` apart, with its
origin at (0, 0) in the map frame and ``x`` along ``nx``. The robot visits the grid as a
serpentine drive: row by row (constant ``iy``), alternating direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from appmap.errors import AppmapError
from appmap.records import readonly

__all__ = [
    "ImageSet",
    "GridPositions",
    "IMAGE_SETS",
    "SET_NAMES",
    "SUBGRID_LETTERS",
    "get_set",
    "grid_positions",
]

#: The papers' names of the sub-grids of the Bielefeld sets, finest first.
SUBGRID_LETTERS = ("A", "B", "C", "D")


@dataclass(frozen=True, slots=True)
class ImageSet:
    """One image set: a grid of capture positions and the panorama size of its images.

    Attributes
    ----------
    name : str
        The set's name on the command line (``appmap record sim --set NAME``).
    nx, ny : int
        Number of positions along map ``x`` and ``y``.
    step_m : float
        Distance between neighbouring positions, metres.
    pano_rows, pano_cols : int
        Size of the set's panoramas.
    subgrid_steps_m : tuple of float
        Steps of the sub-grids A, B, ... the papers select from the full grid (empty if none).
    """

    name: str
    nx: int
    ny: int
    step_m: float
    pano_rows: int
    pano_cols: int = 256
    subgrid_steps_m: tuple[float, ...] = ()

    @property
    def extent_m(self) -> tuple[float, float]:
        """Size of the grid along x and y, metres (first to last position)."""
        return ((self.nx - 1) * self.step_m, (self.ny - 1) * self.step_m)

    def __len__(self) -> int:
        return self.nx * self.ny


_BIELEFELD_SUBGRIDS_M = (0.1, 0.2, 0.3, 0.4)

IMAGE_SETS: tuple[ImageSet, ...] = (
    ImageSet("lab1", 10, 15, 0.30, 56),
    ImageSet("lab2", 10, 20, 0.50, 56),
    ImageSet("office", 6, 8, 0.50, 56),
    ImageSet("hall", 12, 9, 0.10, 56),
    ImageSet("corridor1", 22, 10, 0.10, 56),
    ImageSet("corridor2", 35, 10, 0.10, 56),
    ImageSet("living-room", 22, 11, 0.10, 41, subgrid_steps_m=_BIELEFELD_SUBGRIDS_M),
    ImageSet("kitchen", 12, 9, 0.10, 41, subgrid_steps_m=_BIELEFELD_SUBGRIDS_M),
    ImageSet("combined", 36, 11, 0.10, 41, subgrid_steps_m=_BIELEFELD_SUBGRIDS_M),
)

SET_NAMES: tuple[str, ...] = tuple(s.name for s in IMAGE_SETS)


def get_set(name: str) -> ImageSet:
    """Return the image set called ``name``.

    Raises
    ------
    AppmapError
        If there is no such set; the message lists the valid names.
    """
    for image_set in IMAGE_SETS:
        if image_set.name == name:
            return image_set
    raise AppmapError(f"unknown image set {name!r}; valid sets: {', '.join(SET_NAMES)}")


@dataclass(frozen=True, slots=True)
class GridPositions:
    """Capture positions in driving order.

    Attributes
    ----------
    ix, iy : (n,) int64
        Integer indices in the set's full grid.
    xy : (n, 2) float64
        Positions in the map frame, metres.
    """

    ix: np.ndarray = field(repr=False)
    iy: np.ndarray = field(repr=False)
    xy: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("ix", "iy", "xy"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    def __len__(self) -> int:
        return self.xy.shape[0]


def grid_positions(image_set: ImageSet, step_m: float | None = None) -> GridPositions:
    """The set's positions as a serpentine drive, optionally on a coarser sub-grid.

    Parameters
    ----------
    image_set : ImageSet
    step_m : float, optional
        Step of a sub-grid, an integer multiple of ``image_set.step_m`` (e.g. 0.3 m for
        sub-grid C of the Bielefeld sets): every k-th index from 0 along both axes.
        Default: the full grid.

    Returns
    -------
    GridPositions
        ``nx * ny`` positions for the full grid. Row ``iy = 0`` is driven towards +x,
        the next row back towards -x, and so on.
    """
    k = 1
    if step_m is not None:
        ratio = step_m / image_set.step_m
        k = int(round(ratio))
        if k < 1 or abs(ratio - k) > 1e-6:
            raise AppmapError(
                f"sub-grid step {step_m} m is not a multiple of set {image_set.name!r}'s "
                f"step {image_set.step_m} m"
            )
    xs = np.arange(0, image_set.nx, k)
    ys = np.arange(0, image_set.ny, k)
    ix = np.concatenate([xs if row % 2 == 0 else xs[::-1] for row in range(len(ys))])
    iy = np.repeat(ys, len(xs))
    xy = np.stack([ix, iy], axis=1).astype(np.float64) * image_set.step_m
    return GridPositions(ix=ix.astype(np.int64), iy=iy.astype(np.int64), xy=xy)
