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

Unknown sections and keys are refused with the list of known ones; relative paths are read
against the config file's folder.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from appmap.descriptors.registry import DESCRIPTORS, descriptor_params
from appmap.errors import ConfigError
from appmap.params import check_keys, from_mapping
from appmap.image.filters import DEFAULT_FILTER, FILTERS
from recorders.sim.scene import LIGHTINGS
from recorders.sim.sets import SET_NAMES, SUBGRID_LETTERS, get_set

__all__ = [
    "QuerySpec",
    "DescriptorSweep",
    "NamedDescriptor",
    "Variant",
    "DescriptorStudy",
    "MappingStudy",
    "EvaluationConfig",
    "load_evaluation_config",
    "DEFAULT_CACHE",
    "HEADING_BINS_DEG",
]

DEFAULT_CACHE = "~/.cache/appmap/evaluation"
#: Upper edges of the heading error bins (degrees) of the second seed's Fig. 15: "0" (below
#: half a degree), up to 1, 2, 5, 10, and more than 10.
HEADING_BINS_DEG = (0.5, 1.0, 2.0, 5.0, 10.0)

Params = tuple[tuple[str, Any], ...]


def _freeze(values: dict[str, Any] | None) -> Params:
    """A params mapping as a sorted tuple of items (hashable, stable order)."""
    return tuple(sorted((values or {}).items()))


def _check_keys(where: str, values: dict[str, Any], known: set[str] | list[str]) -> None:
    check_keys(f"evaluation config [{where}]", values, known)


def _table(where: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"evaluation config [{where}] must be a table, got {value!r}")
    return dict(value)


def _names(where: str, value: Any, valid: tuple[str, ...] | None = None) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"evaluation config {where} must be a list of names, got {value!r}")
    if valid is not None:
        bad = [v for v in value if v not in valid]
        if bad:
            raise ConfigError(f"evaluation config {where}: unknown {bad}; valid: {list(valid)}")
    return tuple(value)


def _int(where: str, value: Any, low: int = 1) -> int:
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
        _int("query.occluders", self.occluders, 0)
        if self.trajectory not in ("grid", "random"):
            raise ConfigError(f"query trajectory must be grid or random, got {self.trajectory!r}")
        if self.heading not in ("fixed", "random", "drive"):
            raise ConfigError(f"query heading must be fixed, random or drive, got {self.heading!r}")
        offset = tuple(float(v) for v in self.offset_steps)
        if len(offset) != 2 or not all(math.isfinite(v) for v in offset):
            raise ConfigError(f"query offset_steps must be two numbers, got {self.offset_steps!r}")
        object.__setattr__(self, "offset_steps", offset)
        if self.frames is not None:
            _int("query.frames", self.frames)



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
        def plain(value: Any) -> Any:
            if isinstance(value, Path):
                return str(value)
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value
        return plain(asdict(self))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


# -- parsing ---------------------------------------------------------------------------------

def _check_sets(where: str, sets: tuple[str, ...], logs: dict[str, Path]) -> None:
    for name in sets:
        if name not in SET_NAMES and name not in logs:
            raise ConfigError(f"evaluation config {where}: set {name!r} is neither a simulated "
                              f"set ({', '.join(SET_NAMES)}) nor a log in [datasets.logs]")


def _descriptor_params(where: str, name: str, params: dict[str, Any]) -> Params:
    if name not in DESCRIPTORS:
        raise ConfigError(f"evaluation config {where}: unknown descriptor {name!r}; "
                          f"valid: {sorted(DESCRIPTORS)}")
    descriptor_params(name, params)  # refuses unknown keys and bad values now
    return _freeze(params)


def _sweep(where: str, data: dict[str, Any]) -> DescriptorSweep:
    _check_keys(where, data, {"name", "descriptor", "axis", "base", "values", "params"})
    for key in ("name", "descriptor", "axis"):
        if not isinstance(data.get(key), str):
            raise ConfigError(f"evaluation config [{where}] needs a string {key!r}")
    name, descriptor, axis = data["name"], data["descriptor"], data["axis"]
    base = _table(f"{where}.base", data.get("base"))
    if ("values" in data) == ("params" in data):
        raise ConfigError(f"evaluation config [{where}] ({name}) needs either 'values' (of "
                          f"{axis!r}) or 'params' (a list of tables), not both or neither")
    if "values" in data:
        if not isinstance(data["values"], list) or not data["values"]:
            raise ConfigError(f"evaluation config [{where}] ({name}): values must be a list")
        overrides = [{axis: v} for v in data["values"]]
    else:
        if not isinstance(data["params"], list) or not data["params"]:
            raise ConfigError(f"evaluation config [{where}] ({name}): params must be a list")
        overrides = [_table(f"{where}.params", p) for p in data["params"]]
    points = tuple(_descriptor_params(f"[{where}] ({name})", descriptor, {**base, **o})
                   for o in overrides)
    sweep = DescriptorSweep(name, descriptor, axis, points)
    try:
        for point in points:
            sweep.axis_value(point)
    except AttributeError:
        raise ConfigError(f"evaluation config [{where}] ({name}): {descriptor} parameters have "
                          f"no attribute {axis!r} for the x axis") from None
    return sweep


def _descriptor_study(data: dict[str, Any], logs: dict[str, Path]) -> DescriptorStudy:
    known = {f.name for f in fields(DescriptorStudy)} - {"sweeps"} | {"sweep"}
    _check_keys("descriptors", data, known)
    defaults = DescriptorStudy()
    sets = _names("descriptors.sets", data.get("sets", defaults.sets))
    _check_sets("descriptors.sets", sets, logs)
    grids = _names("descriptors.grids", data.get("grids", defaults.grids), SUBGRID_LETTERS)
    cols = _int("descriptors.cols", data.get("cols", defaults.cols), 8)
    rotations = _int("descriptors.rotations", data.get("rotations", defaults.rotations))
    if cols % rotations:
        raise ConfigError(f"descriptors.rotations {rotations} must divide cols {cols}")
    filter_name = data.get("filter", defaults.filter)
    if filter_name not in FILTERS:
        raise ConfigError(f"descriptors.filter {filter_name!r} unknown; valid: {list(FILTERS)}")
    bins = data.get("heading_bins_deg", list(defaults.heading_bins_deg))
    if (not isinstance(bins, list) or not bins
            or any(not isinstance(b, (int, float)) or b <= 0 for b in bins)
            or sorted(bins) != bins):
        raise ConfigError(f"descriptors.heading_bins_deg must be increasing positive numbers, "
                          f"got {bins!r}")
    sweeps = tuple(_sweep(f"descriptors.sweep {i}", _table("descriptors.sweep", s))
                   for i, s in enumerate(data.get("sweep", [])))
    compare = []
    for i, entry in enumerate(data.get("compare", [])):
        entry = _table("descriptors.compare", entry)
        where = f"descriptors.compare {i}"
        _check_keys(where, entry, {"name", "descriptor", "params"})
        if not isinstance(entry.get("name"), str) or not isinstance(entry.get("descriptor"), str):
            raise ConfigError(f"evaluation config [{where}] needs a name and a descriptor")
        compare.append(NamedDescriptor(entry["name"], entry["descriptor"], _descriptor_params(
            where, entry["descriptor"], _table(f"{where}.params", entry.get("params")))))
    names = [c.name for c in compare] + [s.name for s in sweeps]
    if len(set(names)) != len(names):
        raise ConfigError(f"evaluation config: sweep and compare names must be unique, got {names}")
    variants = []
    for i, entry in enumerate(data.get("variants", [])):
        entry = _table("descriptors.variants", entry)
        where = f"descriptors.variants {i}"
        _check_keys(where, entry, {f.name for f in fields(Variant)})
        if not isinstance(entry.get("name"), str):
            raise ConfigError(f"evaluation config [{where}] needs a name")
        query = from_mapping(QuerySpec, _table(f"{where}.query", entry.get("query")),
                             f"evaluation config [{where}.query]")
        v_rot = _int(f"{where}.rotations", entry.get("rotations", rotations))
        if cols % v_rot:
            raise ConfigError(f"{where}.rotations {v_rot} must divide cols {cols}")
        v_sets = _names(f"{where}.sets", entry.get("sets", []))
        _check_sets(f"{where}.sets", v_sets, logs)
        v_desc = _names(f"{where}.descriptors", entry.get("descriptors", []),
                        tuple(c.name for c in compare))
        variants.append(Variant(entry["name"], query, v_rot, v_sets,
                                _names(f"{where}.grids", entry.get("grids", []), SUBGRID_LETTERS),
                                v_desc))
    if variants and not compare:
        raise ConfigError("evaluation config: [[descriptors.variants]] need [[descriptors.compare]]"
                          " entries (the descriptor settings to test under them)")
    if len({v.name for v in variants}) != len(variants) or any(v.name == "self" for v in variants):
        raise ConfigError("evaluation config: variant names must be unique and not 'self'")
    return DescriptorStudy(
        enabled=bool(data.get("enabled", True)), sets=sets, grids=grids, rotations=rotations,
        rows=_int("descriptors.rows", data.get("rows", defaults.rows), 2), cols=cols,
        filter=filter_name,
        neighbours=_int("descriptors.neighbours", data.get("neighbours", defaults.neighbours)),
        heading_bins_deg=tuple(float(b) for b in bins),
        query_stride=_int("descriptors.query_stride",
                          data.get("query_stride", defaults.query_stride)),
        timing_queries=_int("descriptors.timing_queries",
                            data.get("timing_queries", defaults.timing_queries), 0),
        sweeps=sweeps, compare=tuple(compare), variants=tuple(variants),
        self_test=bool(data.get("self_test", True)))


def _mapping_study(data: dict[str, Any], logs: dict[str, Path]) -> MappingStudy:
    _check_keys("mapping", data, {f.name for f in fields(MappingStudy)})
    d = MappingStudy()
    sets = _names("mapping.sets", data.get("sets", d.sets))
    _check_sets("mapping.sets", sets, logs)
    xi = data.get("xi", list(d.xi))
    if not isinstance(xi, list) or any(not isinstance(v, (int, float)) or v <= 0 for v in xi):
        raise ConfigError(f"mapping.xi must be a list of positive numbers, got {xi!r}")
    filter_name = data.get("filter", d.filter)
    if filter_name not in FILTERS:
        raise ConfigError(f"mapping.filter {filter_name!r} unknown; valid: {list(FILTERS)}")
    from appmap.mapping import SeedParams
    known_map = {f.name for f in fields(SeedParams)}
    incremental = _table("mapping.incremental", data.get("incremental", dict(d.incremental)))
    batch = _table("mapping.batch", data.get("batch", dict(d.batch)))
    for where, values in (("mapping.incremental", incremental), ("mapping.batch", batch)):
        _check_keys(where, values, known_map)
    damping = data.get("damping", d.damping)
    if not isinstance(damping, (int, float)) or damping < 0:
        raise ConfigError(f"mapping.damping must be >= 0, got {damping!r}")
    return MappingStudy(
        enabled=bool(data.get("enabled", True)), sets=sets, xi=tuple(float(v) for v in xi),
        project_defaults=bool(data.get("project_defaults", d.project_defaults)),
        seeds=_int("mapping.seeds", data.get("seeds", d.seeds)),
        coefficients=_int("mapping.coefficients", data.get("coefficients", d.coefficients)),
        rows=_int("mapping.rows", data.get("rows", d.rows), 2),
        cols=_int("mapping.cols", data.get("cols", d.cols), 8), filter=filter_name,
        sizes=_int("mapping.sizes", data.get("sizes", d.sizes)),
        s_tot=_int("mapping.s_tot", data.get("s_tot", d.s_tot)),
        place_steps=_int("mapping.place_steps", data.get("place_steps", d.place_steps)),
        local_steps=_int("mapping.local_steps", data.get("local_steps", d.local_steps)),
        damping=float(damping), incremental=_freeze(incremental), batch=_freeze(batch))


def parse_evaluation_config(data: dict[str, Any], base_dir: Path | None = None,
                            source: Path | None = None) -> EvaluationConfig:
    """Build the configuration from already parsed TOML values.

    Parameters
    ----------
    data : dict
        The file's tables.
    base_dir : Path or None
        Folder that relative paths are read against (the config file's).
    source : Path or None
        The config file, recorded in the result.

    Raises
    ------
    ConfigError
        For unknown keys (listing the known ones) and bad values.
    """
    _check_keys("top level", data, {"evaluation", "datasets", "descriptors", "mapping", "report"})
    base = base_dir or Path.cwd()

    def resolve(value: Any, where: str) -> Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"evaluation config {where} must be a path, got {value!r}")
        path = Path(value).expanduser()
        return path if path.is_absolute() else (base / path).resolve()

    ev = _table("evaluation", data.get("evaluation"))
    _check_keys("evaluation", ev, {"cache", "seed"})
    cache = resolve(ev.get("cache", DEFAULT_CACHE), "evaluation.cache")
    seed = _int("evaluation.seed", ev.get("seed", 0), 0)
    ds = _table("datasets", data.get("datasets"))
    _check_keys("datasets", ds, {"logs"})
    logs = {str(k): resolve(v, f"datasets.logs.{k}")
            for k, v in _table("datasets.logs", ds.get("logs")).items()}
    for label, path in logs.items():
        if not path.is_file():
            raise ConfigError(f"evaluation config datasets.logs.{label}: no such log {path}")
    rep = _table("report", data.get("report"))
    _check_keys("report", rep, {"results_md"})
    results_md = resolve(rep["results_md"], "report.results_md") if "results_md" in rep else None
    return EvaluationConfig(
        cache=cache, seed=seed, logs=tuple(sorted(logs.items())),
        descriptors=_descriptor_study(_table("descriptors", data.get("descriptors")), logs),
        mapping=_mapping_study(_table("mapping", data.get("mapping")), logs),
        results_md=results_md, source=source)


def load_evaluation_config(path: str | Path) -> EvaluationConfig:
    """Read an evaluation config file (TOML).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    EvaluationConfig

    Raises
    ------
    ConfigError
        When the file is missing, not TOML, or has unknown keys or bad values.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no such evaluation config: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read evaluation config {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"evaluation config {path} is not valid TOML: {exc}") from None
    return parse_evaluation_config(data, path.resolve().parent, path.resolve())
