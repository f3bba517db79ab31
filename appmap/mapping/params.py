"""Settings of the map, in three frozen sections (``[map]``, ``[map.appearance]``,
``[map.odometry]``, ``[map.seed]`` in a config file).

Everything else the map needs is learnt from the data as it comes (descriptor scales, the
descriptor-distance-to-metres calibration, the noise of the heading the descriptor measures),
so the map works in any descriptor's units.

The first seed's spring relaxation (:mod:`appmap.mapping.spring`) takes its own record,
:class:`SpringParams`, with the :class:`StiffnessLaw` of its springs; the seed's sections hold
one per stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Any

from appmap.errors import ConfigError

__all__ = ["METHODS", "AppearanceParams", "MapParams", "OdometryParams", "SeedParams",
           "SpringParams", "StiffnessLaw"]


class StiffnessLaw(Enum):
    """How a spring's stiffness follows the descriptor distance ``D`` it stands for.

    The seed takes "elastic constants dependent on the Euclidean distance" without giving the
    law; long springs should be weaker because the descriptor distance stops growing linearly
    with the metric distance (its Fig. 4). With ``k0`` and a length ``scale``:

    - ``INVERSE``: ``k = k0 * scale / (scale + D)`` (``k0`` at ``D = 0``, half at ``D = scale``)
    - ``GAUSSIAN``: ``k = k0 * exp(-D**2 / (2 scale**2))``
    - ``CONSTANT``: ``k = k0``
    """

    INVERSE = "inverse"
    GAUSSIAN = "gaussian"
    CONSTANT = "constant"


@dataclass(frozen=True, slots=True)
class SpringParams:
    """Parameters of one relaxation.

    Attributes
    ----------
    xi : float
        Step constant of eq. 5, ``dT = xi * (1 - s / s_tot)`` (time units; masses are 1).
    s_tot : int
        Maximum number of steps.
    damping : float
        The paper's ``kappa``: damping on the relative velocity of a spring's ends.
    drag : float
        Damping on each particle's own velocity, ``-drag * v_i``. Not in the paper (0 there);
        it damps the slow, long-wavelength modes that relative damping barely reaches.
    law, k0, law_scale : StiffnessLaw, float, float
        Stiffness law for springs made by :meth:`Springs.from_distances`.
    threshold : float
        :meth:`Springs.from_distances` keeps only distances below this.
    speed_tol, force_tol : float
        At rest when every particle's speed is below ``speed_tol * L`` and every force below
        ``force_tol * k_med * L`` (``L`` the median rest length or offset, ``k_med`` the
        median stiffness), so the test does not depend on the units of the layout.
    limit_step : bool
        Cap ``dT`` at the stability bound of :func:`stable_step` (not in the paper, which
        tunes ``xi`` by hand; with it, a large ``xi`` is safe by construction).
    step_safety : float
        Fraction of the bound used when ``limit_step``.
    growth : float
        Divergence when the energy exceeds ``growth`` times the lowest energy seen so far
        (damped motion never gains energy).
    window : int
        Steps between saved good states (where a recovery restarts).
    backoff : float
        Factor applied to ``xi`` on each recovery.
    max_retries : int
        Recoveries before giving up (then the last good state is returned).
    """

    xi: float = 0.1
    s_tot: int = 1000
    damping: float = 1.0
    drag: float = 0.0
    law: StiffnessLaw = StiffnessLaw.INVERSE
    k0: float = 1.0
    law_scale: float = 1.0
    threshold: float = math.inf
    speed_tol: float = 1e-4
    force_tol: float = 1e-4
    limit_step: bool = False
    step_safety: float = 0.5
    growth: float = 4.0
    window: int = 20
    backoff: float = 0.5
    max_retries: int = 16

    def __post_init__(self) -> None:
        object.__setattr__(self, "law", StiffnessLaw(self.law))
        positive = {"xi": self.xi, "k0": self.k0, "law_scale": self.law_scale,
                    "threshold": self.threshold, "speed_tol": self.speed_tol,
                    "force_tol": self.force_tol, "step_safety": self.step_safety}
        for name, value in positive.items():
            if not value > 0:
                raise ConfigError(f"spring parameter {name} must be > 0, got {value}")
        if self.s_tot < 1:
            raise ConfigError(f"spring parameter s_tot must be >= 1, got {self.s_tot}")
        if self.damping < 0 or self.drag < 0:
            raise ConfigError(f"damping and drag must be >= 0, got {self.damping}, {self.drag}")
        if not self.growth > 1:
            raise ConfigError(f"spring parameter growth must be > 1, got {self.growth}")
        if not 0 < self.backoff < 1:
            raise ConfigError(f"spring parameter backoff must be in (0, 1), got {self.backoff}")
        if self.window < 1 or self.max_retries < 0:
            raise ConfigError(f"window must be >= 1 and max_retries >= 0, got {self.window}, "
                              f"{self.max_retries}")

    @classmethod
    def from_dict(cls, values: dict) -> SpringParams:
        """Build from plain values (``law`` by its name), refusing unknown keys."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown spring parameters {unknown}; known: {sorted(known)}")
        return cls(**values)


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
