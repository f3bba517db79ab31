"""Reading an evaluation config file (TOML) into :class:`appmap.evaluation.config.
EvaluationConfig`: every section and key checked (unknown ones refused with the list of known
ones), relative paths read against the file's folder. The format is described in
:mod:`appmap.evaluation.config`.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from appmap.descriptors.registry import DESCRIPTORS, descriptor_params
from appmap.errors import ConfigError
from appmap.evaluation.config import (
    DEFAULT_CACHE,
    DescriptorStudy,
    DescriptorSweep,
    EvaluationConfig,
    MappingStudy,
    NamedDescriptor,
    Params,
    QuerySpec,
    Variant,
    check_int,
)
from appmap.image.filters import FILTERS
from appmap.params import check_keys, from_mapping, read_toml
from recorders.sim.sets import SET_NAMES, SUBGRID_LETTERS

__all__ = ["load_evaluation_config", "parse_evaluation_config"]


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
    cols = check_int("descriptors.cols", data.get("cols", defaults.cols), 8)
    rotations = check_int("descriptors.rotations", data.get("rotations", defaults.rotations))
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
        v_rot = check_int(f"{where}.rotations", entry.get("rotations", rotations))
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
        rows=check_int("descriptors.rows", data.get("rows", defaults.rows), 2), cols=cols,
        filter=filter_name,
        neighbours=check_int("descriptors.neighbours", data.get("neighbours", defaults.neighbours)),
        heading_bins_deg=tuple(float(b) for b in bins),
        query_stride=check_int("descriptors.query_stride",
                          data.get("query_stride", defaults.query_stride)),
        timing_queries=check_int("descriptors.timing_queries",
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
        seeds=check_int("mapping.seeds", data.get("seeds", d.seeds)),
        coefficients=check_int("mapping.coefficients", data.get("coefficients", d.coefficients)),
        rows=check_int("mapping.rows", data.get("rows", d.rows), 2),
        cols=check_int("mapping.cols", data.get("cols", d.cols), 8), filter=filter_name,
        sizes=check_int("mapping.sizes", data.get("sizes", d.sizes)),
        s_tot=check_int("mapping.s_tot", data.get("s_tot", d.s_tot)),
        place_steps=check_int("mapping.place_steps", data.get("place_steps", d.place_steps)),
        local_steps=check_int("mapping.local_steps", data.get("local_steps", d.local_steps)),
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
    seed = check_int("evaluation.seed", ev.get("seed", 0), 0)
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
    data = read_toml(path, "evaluation config")
    return parse_evaluation_config(data, path.resolve().parent, path.resolve())
