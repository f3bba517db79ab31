"""Processing configuration: one frozen section per stage, from TOML, overridable by flags.

Example file (every key optional)::

    [unwarp]
    rows = 56
    cols = 256

    [filter]
    preset = "contrast"      # see appmap.image.filters.FILTERS

    [descriptor]
    name = "fourier"         # fourier | pca | gist
    [descriptor.fourier]
    coefficients = 16

    [localize]
    k = 3
    verify = true            # re-rank the descriptor's shortlist (appmap.localize.verify)

    [map]                    # keys of appmap.mapping.MapParams; sections [map.appearance],
                             # [map.odometry], [map.seed]
    use_odometry = true

    [input]
    pose_tolerance_s = 0.2

Unknown sections and keys are refused with the list of known ones.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from appmap.errors import ConfigError
from appmap.params import check_keys, read_toml, to_plain
from appmap.image.filters import DEFAULT_FILTER, FILTERS
from appmap.mapping.params import MapParams
from appmap.image.unwarp import WorkingSize
from appmap.localize.verify import HARMONICS

__all__ = ["ProcessConfig", "load_config", "DEFAULT_FILTER"]
_SECTIONS = ("unwarp", "filter", "descriptor", "localize", "map", "input")


@dataclass(frozen=True)
class ProcessConfig:
    working: WorkingSize = WorkingSize()
    filter: str = DEFAULT_FILTER
    descriptor: str = "fourier"
    #: parameters of each descriptor, by descriptor name
    descriptor_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    k: int = 3
    pose_tolerance_s: float = 0.2
    map: MapParams = MapParams()
    #: re-rank the descriptor's shortlist by rotation-aligned comparison (appmap.localize.verify)
    verify: bool = True

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ConfigError(f"localize.k must be >= 1, got {self.k}")
        if not isinstance(self.verify, bool):
            raise ConfigError(f"localize.verify must be true or false, got {self.verify!r}")
        if self.pose_tolerance_s < 0:
            raise ConfigError(f"input.pose_tolerance_s must be >= 0, got {self.pose_tolerance_s}")

    @property
    def use_odometry(self) -> bool:
        return bool(self.map.use_odometry)

    def params_of(self, name: str | None = None) -> dict[str, Any]:
        return dict(self.descriptor_params.get(name or self.descriptor, {}))

    def identity(self) -> dict[str, Any]:
        """What must match between a map and the queries localized against it."""
        from appmap.descriptors.registry import make_descriptor
        desc = make_descriptor(self.descriptor, self.params_of())
        params = getattr(desc, "params", None)
        return {
            "working_rows": self.working.rows,
            "working_cols": self.working.cols,
            "filter": self.filter,
            "descriptor": self.descriptor,
            "descriptor_params": to_plain(params) if params is not None else {},
            "verify_harmonics": HARMONICS if self.verify else 0,
        }

    def with_identity(self, saved: dict[str, Any]) -> ProcessConfig:
        """This configuration with what a saved map fixes (the :meth:`identity` it was made
        with: working size, filter, descriptor and its parameters, verification) taken from
        the map, so that a query against it needs none of the map's flags repeated."""
        import dataclasses
        name = str(saved.get("descriptor", self.descriptor))
        params = dict(self.descriptor_params)
        if "descriptor_params" in saved:
            params[name] = dict(saved["descriptor_params"])
        return dataclasses.replace(
            self,
            working=WorkingSize(int(saved.get("working_rows", self.working.rows)),
                                int(saved.get("working_cols", self.working.cols))),
            filter=str(saved.get("filter", self.filter)), descriptor=name,
            descriptor_params=params,
            verify=bool(saved["verify_harmonics"]) if "verify_harmonics" in saved
            else self.verify)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration, in the file's layout (for writing next to outputs)."""
        return {
            "unwarp": {"rows": self.working.rows, "cols": self.working.cols},
            "filter": {"preset": self.filter},
            "descriptor": {"name": self.descriptor, **{k: dict(v) for k, v in
                                                       self.descriptor_params.items()}},
            "localize": {"k": self.k, "verify": self.verify},
            "map": to_plain(self.map),
            "input": {"pose_tolerance_s": self.pose_tolerance_s},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _map_params(values: dict[str, Any], base: MapParams) -> MapParams:
    check_keys("config [map]", values, [f.name for f in fields(MapParams)])
    try:
        return MapParams.from_dict({**to_plain(base), **values})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config [map]: {exc}") from None


def filter_given(path: str | Path | None, filter_name: str | None = None) -> bool:
    """Whether the illumination filter was chosen: by ``--filter`` (``filter_name``) or by the
    config file's ``[filter] preset``. Where it was not, localizing against a map log chooses
    it (:mod:`appmap.localize.lighting`)."""
    if filter_name is not None:
        return True
    if path is None:
        return False
    section = read_toml(path, "config file").get("filter", {})
    return isinstance(section, dict) and "preset" in section


def load_config(path: str | Path | None = None, **overrides: Any) -> ProcessConfig:
    """Read a TOML file (optional) and apply command-line overrides (None means unset).

    Overrides: rows, cols, filter, descriptor, descriptor_params (dict for the chosen
    descriptor), k, verify, use_odometry, pose_tolerance_s.
    """
    data: dict[str, Any] = {}
    if path is not None:
        data = read_toml(path, "config file")
    check_keys("config (top level)", data, set(_SECTIONS))
    unwarp = data.get("unwarp", {})
    check_keys("config [unwarp]", unwarp, {"rows", "cols"})
    filt = data.get("filter", {})
    check_keys("config [filter]", filt, {"preset"})
    desc = dict(data.get("descriptor", {}))
    from appmap.descriptors.registry import DESCRIPTORS
    check_keys("config [descriptor]", desc, {"name", *DESCRIPTORS})
    loc = data.get("localize", {})
    check_keys("config [localize]", loc, {"k", "verify"})
    inp = data.get("input", {})
    check_keys("config [input]", inp, {"pose_tolerance_s"})

    name = overrides.get("descriptor") or desc.pop("name", "fourier")
    desc.pop("name", None)
    if name not in DESCRIPTORS:
        raise ConfigError(f"unknown descriptor {name!r}; choose one of {sorted(DESCRIPTORS)}")
    params = {k: dict(v) for k, v in desc.items()}
    if overrides.get("descriptor_params"):
        params.setdefault(name, {}).update(overrides["descriptor_params"])

    map_values = dict(data.get("map", {}))
    if overrides.get("use_odometry") is not None:
        map_values["use_odometry"] = bool(overrides["use_odometry"])

    def pick(key: str, section: dict[str, Any], default: Any) -> Any:
        value = overrides.get(key)
        return section.get(key, default) if value is None else value

    try:
        working = WorkingSize(int(pick("rows", unwarp, 56)), int(pick("cols", unwarp, 256)))
        filter_name = str(overrides.get("filter") or filt.get("preset", DEFAULT_FILTER))
        if filter_name not in FILTERS:
            raise ConfigError(f"unknown filter {filter_name!r}; choose one of "
                              f"{', '.join(FILTERS)}")
        config = ProcessConfig(
            working=working, filter=filter_name, descriptor=name, descriptor_params=params,
            k=int(pick("k", loc, 3)), verify=pick("verify", loc, True),
            pose_tolerance_s=float(pick("pose_tolerance_s", inp, 0.2)),
            map=_map_params(map_values, MapParams()),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad configuration value: {exc}") from None
    config.identity()  # validates the descriptor parameters now, not at the first frame
    return config
