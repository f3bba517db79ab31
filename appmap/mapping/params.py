"""Settings of the map, in three frozen sections (``[map]``, ``[map.appearance]``,
``[map.odometry]``, ``[map.seed]`` in a config file).

Everything else the map needs is learnt from the data as it comes (descriptor scales, the
descriptor-distance-to-metres calibration, the noise of the heading the descriptor measures),
so the map works in any descriptor's units.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from appmap.errors import ConfigError
from appmap.mapping.spring import SpringParams, StiffnessLaw

__all__ = ["METHODS", "AppearanceParams", "MapParams", "OdometryParams", "SeedParams"]

#: ``MapParams.method``: this project's map, or the first seed's incremental map as published.
METHODS = ("project", "seed")


def _paper_stage(s_tot: int) -> SpringParams:
    return SpringParams(xi=0.1, s_tot=s_tot, damping=1.0, drag=0.0)


@dataclass(frozen=True, slots=True)
class AppearanceParams:
    """The appearance graph and the appearance-only layout (:mod:`appmap.mapping.appearance`).

    Attributes
    ----------
    max_k : int
        Largest neighbourhood: each node keeps its ``max_k`` nearest nodes in descriptor
        space; the graph uses the smallest ``k <= max_k`` whose symmetric k-nearest-neighbour
        graph is connected (at least ``min_k``).
    min_k : int
        Smallest neighbourhood.
    order_prior : bool
        Frames of one drive (consecutive stamps) that look as alike as neighbours do are
        neighbours: the consecutive pair joins the graph (a route stays one chain).
    """

    max_k: int = 12
    min_k: int = 4
    order_prior: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.min_k <= self.max_k:
            raise ConfigError(f"map.appearance: need 1 <= min_k <= max_k, got {self.min_k}, "
                              f"{self.max_k}")


@dataclass(frozen=True, slots=True)
class OdometryParams:
    """The pose graph of a map with odometry (:mod:`appmap.mapping.posegraph`).

    The noise of every factor (the odometry's heading drift, the heading measurement's
    parallax and noise, the range's scale and scatter) is learnt from the log
    (:mod:`appmap.mapping.noise`); nothing here sets it.

    Attributes
    ----------
    closures : int
        Loop-closure candidates per new node: its nearest earlier nodes in descriptor space
        (0: dead reckoning).
    """

    closures: int = 4

    def __post_init__(self) -> None:
        if self.closures < 0:
            raise ConfigError(f"map.odometry.closures must be >= 0, got {self.closures}")


@dataclass(frozen=True, slots=True)
class SeedParams:
    """The first seed's incremental spring map, eqs. 4-5 as published
    (:mod:`appmap.mapping.seed`; ``method = "seed"``, ``configs/seed_map.toml``).

    Attributes
    ----------
    k : int
        Springs per new node, to its ``k`` nearest nodes in descriptor space under the
        threshold.
    threshold : float
        Times the running median nearest-neighbour distance.
    law : StiffnessLaw
        Stiffness against the descriptor distance (scale: the running nearest-neighbour
        median).
    hops, max_active : int
        After the new particle relaxed alone, the nodes within ``hops`` spring hops (at most
        ``max_active``) relax with the nodes they are tied to fixed; the published map
        relaxes the whole system (both larger than any map).
    global_period : int
        Relax the whole map every ``max(global_period, n / 4)`` insertions (0: never, as
        published).
    place, local, whole : SpringParams
        Relaxation of the new particle alone, of its neighbourhood, and of a global pass
        (published: unit masses, damping 1, ``dT = xi (1 - s / s_tot)``, ``xi = 0.1``).
    """

    k: int = 8
    threshold: float = 1.8
    law: StiffnessLaw = StiffnessLaw.INVERSE
    hops: int = 1_000_000
    max_active: int = 1_000_000
    global_period: int = 0
    place: SpringParams = field(default_factory=lambda: _paper_stage(200))
    local: SpringParams = field(default_factory=lambda: _paper_stage(1000))
    whole: SpringParams = field(default_factory=lambda: _paper_stage(1000))

    def __post_init__(self) -> None:
        object.__setattr__(self, "law", StiffnessLaw(self.law))
        for name in ("place", "local", "whole"):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, SpringParams.from_dict(value))
            elif not isinstance(value, SpringParams):
                raise ConfigError(f"map.seed.{name} must be spring parameters, got {value!r}")
        if self.k < 1 or self.max_active < 1 or self.hops < 0 or self.global_period < 0:
            raise ConfigError(f"map.seed: need k >= 1, max_active >= 1, hops >= 0, "
                              f"global_period >= 0; got {self.k}, {self.max_active}, "
                              f"{self.hops}, {self.global_period}")
        if not self.threshold > 0:
            raise ConfigError(f"map.seed.threshold must be > 0, got {self.threshold}")


_SECTIONS = {"appearance": AppearanceParams, "odometry": OdometryParams, "seed": SeedParams}


@dataclass(frozen=True, slots=True)
class MapParams:
    """Configuration of :class:`appmap.mapping.TopologicalMap`.

    Attributes
    ----------
    use_odometry : bool
        Build a pose graph from the odometry when the frames have it; False (or a log
        without odometry) builds from appearance alone, as the seeds do.
    method : str
        ``project`` (this project's map) or ``seed`` (the first seed's spring map as
        published, appearance only).
    appearance, odometry, seed : the sections above.
    """

    use_odometry: bool = True
    method: str = "project"
    appearance: AppearanceParams = AppearanceParams()
    odometry: OdometryParams = OdometryParams()
    seed: SeedParams = SeedParams()

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"map.method must be one of {list(METHODS)}, got {self.method!r}")
        for name, cls in _SECTIONS.items():
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, _section(cls, f"map.{name}", value))
            elif not isinstance(value, cls):
                raise ConfigError(f"map.{name} must be a table, got {value!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MapParams:
        """Build from plain values (sections as tables), refusing unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown map parameters {unknown}; known: {sorted(known)}")
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad map parameters: {exc}") from None


def _section(cls: type, where: str, values: dict[str, Any]):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"config [{where}]: unknown keys {unknown}; known: {sorted(known)}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config [{where}]: {exc}") from None
