"""Configuration of ``appmap evaluate``: one frozen section per study, from TOML.

Example (every key optional; see ``evaluations/small.toml`` and ``evaluations/papers.toml``)::

    [evaluation]
    cache = "~/.cache/appmap/evaluation"   # recorded simulator logs and panorama caches
    seed = 0                               # scene seed of the simulated sets

    [datasets.logs]                        # your own logs instead of simulated ones
    "living-room" = "/data/bielefeld/living-room.mcap"

    [descriptors]
    sets = ["living-room", "kitchen", "combined"]
    grids = ["A", "B", "C", "D"]
    rotations = 16                         # test rotations of every image (whole columns)
    rows = 41

    [[descriptors.sweep]]                  # one curve per sweep: a descriptor, its main
    name = "fourier-coefficients"          # parameter on the x axis
    descriptor = "fourier"
    axis = "coefficients"
    values = [2, 5, 8, 15, 32, 64]

    [[descriptors.compare]]                # the settings used under the variants
    name = "fourier-16"
    descriptor = "fourier"
    params = { coefficients = 16 }

    [[descriptors.variants]]               # queries recorded under other conditions
    name = "night"
    query = { lighting = "night" }

    [mapping]
    sets = ["lab1", "lab2", "office", "hall", "corridor1", "corridor2"]
    xi = [0.5, 0.1, 0.01]
    seeds = 3

The file is read by :func:`appmap.evaluation.config_file.load_evaluation_config`: unknown
sections and keys are refused with the list of known ones; relative paths are read against the
config file's folder.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from appmap.descriptors.registry import descriptor_params
from appmap.errors import ConfigError
from appmap.image.filters import DEFAULT_FILTER
from appmap.params import to_plain
from recorders.sim.scene import LIGHTINGS
from recorders.sim.sets import SUBGRID_LETTERS

__all__ = [
    "QuerySpec",
    "DescriptorSweep",
    "NamedDescriptor",
    "Variant",
    "DescriptorStudy",
    "MappingStudy",
    "EvaluationConfig",
    "check_int",
    "DEFAULT_CACHE",
    "HEADING_BINS_DEG",
]

DEFAULT_CACHE = "~/.cache/appmap/evaluation"
#: Upper edges of the heading error bins (degrees) of the second seed's Fig. 15: "0" (below
#: half a degree), up to 1, 2, 5, 10, and more than 10.
HEADING_BINS_DEG = (0.5, 1.0, 2.0, 5.0, 10.0)

Params = tuple[tuple[str, Any], ...]


def check_int(where: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"evaluation config {where} must be an integer >= {low}, got {value!r}")
    return value


@dataclass(frozen=True)
class QuerySpec:
    """How the query (test) images of a variant differ from the map's images.

    Attributes
    ----------
    lighting : str
        One of ``recorders.sim.scene.LIGHTINGS``.
    noise : float
        Standard deviation of the simulated sensor noise (fraction of full scale; the map's
        images use the simulator default 0.01).
    occluders : int
        People walking through the scene.
    trajectory : str
        ``grid`` (the set's grid) or ``random`` (a free random walk over its area).
    heading : str
        ``fixed`` (facing +x, as the papers' sets), ``random`` or ``drive``.
    offset_steps : (float, float)
        Shift of the grid, as a fraction of the set's step along x and y (off-grid queries).
    frames : int or None
        Frames of a random trajectory (None: as many as the set has images).

    The query log has the map log's simulator seed, so it shows the same scene; its sensor
    noise is drawn from the same stream (scaled by ``noise``).
    """

    lighting: str = "day"
    noise: float = 0.01
    occluders: int = 0
    trajectory: str = "grid"
    heading: str = "fixed"
    offset_steps: tuple[float, float] = (0.0, 0.0)
    frames: int | None = None

    def __post_init__(self) -> None:
        if self.lighting not in LIGHTINGS:
            raise ConfigError(f"query lighting {self.lighting!r} unknown; valid: {list(LIGHTINGS)}")
        if not (isinstance(self.noise, (int, float)) and self.noise >= 0):
            raise ConfigError(f"query noise must be >= 0, got {self.noise!r}")
        check_int("query.occluders", self.occluders, 0)
        if self.trajectory not in ("grid", "random"):
            raise ConfigError(f"query trajectory must be grid or random, got {self.trajectory!r}")
        if self.heading not in ("fixed", "random", "drive"):
            raise ConfigError(f"query heading must be fixed, random or drive, got {self.heading!r}")
        offset = tuple(float(v) for v in self.offset_steps)
        if len(offset) != 2 or not all(math.isfinite(v) for v in offset):
            raise ConfigError(f"query offset_steps must be two numbers, got {self.offset_steps!r}")
        object.__setattr__(self, "offset_steps", offset)
        if self.frames is not None:
            check_int("query.frames", self.frames)


@dataclass(frozen=True)
class DescriptorSweep:
    """One descriptor with its main parameter varied (one curve of the time, memory and
    recall plots).

    Attributes
    ----------
    name : str
    descriptor : str
        ``fourier``, ``pca`` or ``gist``.
    axis : str
        Attribute of the descriptor's params dataclass on the x axis (``coefficients``,
        ``rotations``, ``components``, ``filters`` for Gist masks, ``vertical_cells``).
    points : tuple of Params
        Full parameter sets, one per point of the curve (``base`` merged with each value).
    """

    name: str
    descriptor: str
    axis: str
    points: tuple[Params, ...]

    def axis_value(self, params: Params) -> float:
        """The x value of one point."""
        built = descriptor_params(self.descriptor, dict(params))
        value = getattr(built, self.axis)
        return float(value if value is not None else 0)


@dataclass(frozen=True)
class NamedDescriptor:
    """A descriptor with fixed parameters, as used under the variants."""

    name: str
    descriptor: str
    params: Params = ()


@dataclass(frozen=True)
class Variant:
    """Queries recorded under other conditions than the map, localized against it.

    Attributes
    ----------
    name : str
    query : QuerySpec
    rotations : int
        Test rotations of every query image (1: only the recorded heading).
    sets, grids : tuple of str
        Empty: those of the descriptor study.
    descriptors : tuple of str
        Names of ``compare`` entries (empty: all).
    """

    name: str
    query: QuerySpec
    rotations: int = 16
    sets: tuple[str, ...] = ()
    grids: tuple[str, ...] = ()
    descriptors: tuple[str, ...] = ()


@dataclass(frozen=True)
class DescriptorStudy:
    """The descriptor comparison of the second seed (and the variants beyond it).

    Attributes
    ----------
    enabled : bool
    sets : tuple of str
        Image sets (simulated, or from ``[datasets.logs]``).
    grids : tuple of str
        Sub-grids whose images make the map: A-D are 1-4 times the set's step.
    rotations : int
        Test rotations of every image, by ``cols / rotations`` whole columns; must divide
        ``cols``.
    rows, cols : int
        Working panorama size.
    filter : str
        Homomorphic filter preset.
    neighbours : int
        Recall and precision at the 1st .. this neighbour.
    heading_bins_deg : tuple of float
        Upper edges of the heading error bins; a last bin holds larger errors.
    query_stride : int
        Use every this-th test image (1: all of them).
    timing_queries : int
        Queries localized one by one for the time measurements.
    sweeps : tuple of DescriptorSweep
    compare : tuple of NamedDescriptor
    variants : tuple of Variant
    self_test : bool
        Run the papers' test (the map's own images, rotated) for the sweeps.
    """

    enabled: bool = True
    sets: tuple[str, ...] = ("living-room", "kitchen", "combined")
    grids: tuple[str, ...] = SUBGRID_LETTERS
    rotations: int = 16
    rows: int = 41
    cols: int = 256
    filter: str = DEFAULT_FILTER
    neighbours: int = 3
    heading_bins_deg: tuple[float, ...] = HEADING_BINS_DEG
    query_stride: int = 1
    timing_queries: int = 100
    sweeps: tuple[DescriptorSweep, ...] = ()
    compare: tuple[NamedDescriptor, ...] = ()
    variants: tuple[Variant, ...] = ()
    self_test: bool = True


@dataclass(frozen=True)
class MappingStudy:
    """The batch against incremental mapping comparison of the first seed.

    Attributes
    ----------
    enabled : bool
    sets : tuple of str
    xi : tuple of float
        Step constants of eq. 5 tried, with the seed's equations as they stand (relative
        damping only, no step cap; a divergence is recovered by halving xi).
    project_defaults : bool
        Also build both maps with this project's default relaxation (xi reported as null).
    seeds : int
        Scenes per set (scene seeds ``seed .. seed + seeds - 1``); the batch map's random
        start layout uses the same seed.
    coefficients : int
        Fourier coefficients per row (the first seed uses 16).
    rows, cols : int
        Working panorama size (56 x 256 in the first seed).
    filter : str
    sizes : int
        Map sizes (prefixes of the drive at whole grid rows) timed for the batch build.
    s_tot, place_steps, local_steps : int
        Steps of the global relaxation (batch, and the incremental map's global passes), of
        the new particle alone and of its neighbourhood.
    damping : float
        The seed's relative damping ``kappa``.
    incremental : dict
        Further :class:`appmap.mapping.SeedParams` keys of the seed's incremental map.
    batch : dict
        Further :class:`appmap.mapping.SeedParams` keys of the batch map.
    """

    enabled: bool = True
    sets: tuple[str, ...] = ("lab1", "lab2", "office", "hall", "corridor1", "corridor2")
    xi: tuple[float, ...] = (0.5, 0.1, 0.01)
    project_defaults: bool = True
    seeds: int = 3
    coefficients: int = 16
    rows: int = 56
    cols: int = 256
    filter: str = DEFAULT_FILTER
    sizes: int = 6
    s_tot: int = 1000
    place_steps: int = 200
    local_steps: int = 300
    damping: float = 1.0
    incremental: Params = (("global_period", 16),)
    batch: Params = ()


@dataclass(frozen=True)
class EvaluationConfig:
    """The whole evaluation.

    Attributes
    ----------
    cache : Path
        Folder of recorded simulator logs and panorama caches (shared by the workers).
    seed : int
        Scene seed of the simulated sets.
    logs : tuple of (str, Path)
        Log labels (see :meth:`appmap.evaluation.datasets.LogSpec.label`) mapped to the user's
        own logs, used instead of recording.
    descriptors : DescriptorStudy
    mapping : MappingStudy
    results_md : Path or None
        Where the Markdown report goes (None: ``results.md`` in the output folder).
    source : Path or None
        The file this came from.
    """

    cache: Path = Path(DEFAULT_CACHE).expanduser()
    seed: int = 0
    logs: tuple[tuple[str, Path], ...] = ()
    descriptors: DescriptorStudy = DescriptorStudy()
    mapping: MappingStudy = MappingStudy()
    results_md: Path | None = None
    source: Path | None = None

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain values (for writing next to the outputs)."""
        return to_plain(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)
