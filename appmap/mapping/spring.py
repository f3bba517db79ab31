"""The mass-spring-damper physics behind the topological map (first seed, eqs. 4-5).

Every image is a particle of unit mass in the plane; springs join particles whose images look
alike. :func:`relax` integrates the paper's equations of motion

.. math::

    \\vec F_i = \\sum_{S_{ij}} -k_{ij}\\,\\vec\\rho_{ij} - \\kappa\\,(\\vec v_i - \\vec v_j),\\qquad
    \\vec r_i \\mathrel{+}= \\vec v_i\\,\\Delta T + \\tfrac12 \\vec a_i\\,\\Delta T^2,\\qquad
    \\vec v_i \\mathrel{+}= \\vec a_i\\,\\Delta T,

with the step :math:`\\Delta T = \\xi\\,(1 - s/s_{tot})` (eq. 5), until the system is at rest.

One spring record covers both kinds of spring the map needs. With
:math:`\\vec e = \\vec r_i - \\vec r_j`, :math:`l = |\\vec e|` and :math:`\\hat e = \\vec e / l`,
its deviation from rest is

.. math::  \\vec\\rho = \\vec e - \\vec d - l_0\\,\\hat e ,

so a *scalar* spring (rest length :math:`l_0`, offset :math:`\\vec d = 0`) is Hooke's law along
the spring, :math:`|\\vec\\rho| = |l - l_0|`, and a *vector* spring (:math:`l_0 = 0`, rest
displacement :math:`\\vec d`, e.g. an odometry step) pulls :math:`\\vec r_i - \\vec r_j` towards
:math:`\\vec d`. The potential is :math:`\\tfrac12 \\sum k\\,|\\vec\\rho|^2`.

Functions are pure: arrays in, new arrays and frozen records out. Internally a layout is a
complex vector (``x + iy``), which halves the number of array operations per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from appmap.mapping.params import SpringParams, StiffnessLaw
from appmap.records import readonly

__all__ = [
    "RelaxResult",
    "Springs",
    "energy",
    "relax",
    "stable_step",
    "stiffness",
]


def stiffness(distance: np.ndarray, law: StiffnessLaw, k0: float = 1.0,
              scale: float = 1.0) -> np.ndarray:
    """Stiffness of springs standing for descriptor distances ``distance``.

    Parameters
    ----------
    distance : (m,) float
        Non-negative distances (descriptor units, the same as ``scale``).
    law : StiffnessLaw
    k0 : float
        Stiffness at zero distance (force per unit length, unit masses).
    scale : float
        Distance over which the stiffness falls; must be > 0.

    Returns
    -------
    (m,) float64
    """
    d = np.asarray(distance, dtype=np.float64)
    if not scale > 0:
        raise ValueError(f"stiffness scale must be > 0, got {scale}")
    law = StiffnessLaw(law)
    if law is StiffnessLaw.INVERSE:
        return k0 * scale / (scale + d)
    if law is StiffnessLaw.GAUSSIAN:
        return k0 * np.exp(-0.5 * (d / scale) ** 2)
    return np.full(d.shape, float(k0))


def _index(values, name: str) -> np.ndarray:
    array = np.asarray(values)
    if (array.size and not np.issubdtype(array.dtype, np.integer)
            and not np.all(np.equal(np.mod(array, 1), 0))):
        raise ValueError(f"spring end {name} must be integers, got {array.dtype}")
    return np.ascontiguousarray(array, dtype=np.int64).reshape(-1)


@dataclass(frozen=True, slots=True)
class Springs:
    """A set of ``m`` springs between particles ``i[s]`` and ``j[s]`` (see the module text).

    Attributes
    ----------
    i, j : (m,) int64
        Ends of each spring (particle indices, ``i != j``).
    rest : (m,) float64
        Rest length ``l0`` (layout units); 0 for a vector spring.
    stiffness : (m,) float64
        ``k`` (force per unit length for unit masses), >= 0.
    offset : (m, 2) float64
        Rest displacement ``d`` of ``r_i - r_j`` (layout units); zeros for a scalar spring.
    """

    i: np.ndarray
    j: np.ndarray
    rest: np.ndarray
    stiffness: np.ndarray
    offset: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        i, j = _index(self.i, "i"), _index(self.j, "j")
        m = i.shape[0]
        rest = np.ascontiguousarray(self.rest, dtype=np.float64).reshape(-1)
        k = np.ascontiguousarray(self.stiffness, dtype=np.float64).reshape(-1)
        offset = (np.zeros((m, 2)) if self.offset is None
                  else np.ascontiguousarray(self.offset, dtype=np.float64).reshape(-1, 2))
        if not (j.shape[0] == rest.shape[0] == k.shape[0] == offset.shape[0] == m):
            raise ValueError(f"spring arrays disagree: i {i.shape}, j {j.shape}, rest "
                             f"{rest.shape}, stiffness {k.shape}, offset {offset.shape}")
        if m:
            if np.any(i == j):
                raise ValueError(f"spring joins a particle to itself: {int(i[i == j][0])}")
            if min(i.min(), j.min()) < 0:
                raise ValueError("spring ends must be >= 0")
            if not (np.all(np.isfinite(rest)) and np.all(np.isfinite(k))
                    and np.all(np.isfinite(offset))):
                raise ValueError("spring rest lengths, stiffnesses and offsets must be finite")
            if rest.min() < 0 or k.min() < 0:
                raise ValueError(f"rest lengths and stiffnesses must be >= 0, got min rest "
                                 f"{rest.min()}, min stiffness {k.min()}")
        for name, value in (("i", i), ("j", j), ("rest", rest), ("stiffness", k),
                            ("offset", offset)):
            object.__setattr__(self, name, readonly(value))

    # -- construction
    @classmethod
    def _trusted(cls, i: np.ndarray, j: np.ndarray, rest: np.ndarray, stiffness: np.ndarray,
                 offset: np.ndarray) -> Springs:
        """Wrap arrays already known to be valid (int64, float64, contiguous), unchecked;
        for callers that build many small spring sets from validated storage."""
        obj = object.__new__(cls)
        for name, value in (("i", i), ("j", j), ("rest", rest), ("stiffness", stiffness),
                            ("offset", offset)):
            object.__setattr__(obj, name, readonly(value))
        return obj

    @classmethod
    def empty(cls) -> Springs:
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))

    @classmethod
    def scalar(cls, i, j, rest, stiffness) -> Springs:
        """Hooke springs with rest lengths ``rest`` (m,) and stiffness (m,) or scalar."""
        rest = np.asarray(rest, dtype=np.float64).reshape(-1)
        return cls(i, j, rest, np.broadcast_to(np.asarray(stiffness, np.float64), rest.shape))

    @classmethod
    def vector(cls, i, j, offset, stiffness) -> Springs:
        """Vector springs holding ``r_i - r_j`` at ``offset`` (m, 2)."""
        offset = np.asarray(offset, dtype=np.float64).reshape(-1, 2)
        m = offset.shape[0]
        return cls(i, j, np.zeros(m), np.broadcast_to(np.asarray(stiffness, np.float64), (m,)),
                   offset)

    @classmethod
    def from_distances(cls, i, j, distance, params: SpringParams = SpringParams(),
                       scale: float = 1.0) -> Springs:
        """Scalar springs standing for distances ``distance`` (m,), the seed's construction.

        Springs whose distance is not below ``params.threshold`` are dropped; the rest length
        is ``scale * distance`` and the stiffness follows ``params.law`` of the distance.
        """
        distance = np.asarray(distance, dtype=np.float64).reshape(-1)
        keep = distance < params.threshold
        i, j = _index(i, "i")[keep], _index(j, "j")[keep]
        d = distance[keep]
        return cls.scalar(i, j, scale * d, stiffness(d, params.law, params.k0, params.law_scale))

    @staticmethod
    def concat(*parts: Springs) -> Springs:
        """All springs of ``parts``, in order."""
        if not parts:
            return Springs.empty()
        return Springs(np.concatenate([p.i for p in parts]), np.concatenate([p.j for p in parts]),
                       np.concatenate([p.rest for p in parts]),
                       np.concatenate([p.stiffness for p in parts]),
                       np.concatenate([p.offset for p in parts]))

    def take(self, index) -> Springs:
        """The springs selected by ``index`` (integer array or boolean mask)."""
        return Springs(self.i[index], self.j[index], self.rest[index], self.stiffness[index],
                       self.offset[index])

    def __len__(self) -> int:
        return int(self.i.shape[0])

    @property
    def pairs(self) -> np.ndarray:
        """(m, 2) int64 ``[i, j]`` per spring."""
        return np.stack([self.i, self.j], axis=1)

    @property
    def is_vector(self) -> np.ndarray:
        """(m,) bool: springs with no rest length (vector springs)."""
        return self.rest == 0


@dataclass(frozen=True, slots=True)
class RelaxResult:
    """What :func:`relax` returns.

    Attributes
    ----------
    positions, velocities : (n, 2) float64
        Final state (layout units, per unit time); always finite.
    steps : int
        Integration steps in the final trajectory (restarted steps not counted).
    energy : (steps + 1,) float64
        Total energy (kinetic + spring) at the start and after each step of that trajectory.
    converged : bool
        The system came to rest (see :class:`SpringParams`) within ``s_tot`` steps.
    diverged : bool
        Divergence was detected at least once (non-finite values, energy growth, runaway speed).
    recovered : bool
        Every divergence was recovered from by restarting from the last good state with a
        smaller ``xi``; False when ``diverged`` and the retries ran out.
    retries : int
        Number of restarts.
    xi : float
        ``xi`` in force at the end (``params.xi * backoff ** retries``).
    """

    positions: np.ndarray = field(repr=False)
    velocities: np.ndarray = field(repr=False)
    steps: int
    energy: np.ndarray = field(repr=False)
    converged: bool
    diverged: bool
    recovered: bool
    retries: int
    xi: float

    def __post_init__(self) -> None:
        for name in ("positions", "velocities", "energy"):
            object.__setattr__(self, name, readonly(getattr(self, name)))


def as_layout(positions, name: str = "positions") -> np.ndarray:
    """A copy of ``positions`` as a contiguous (n, 2) float64 layout, checked finite."""
    pos = np.array(positions, dtype=np.float64, copy=True, order="C")
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"{name} must be (n, 2), got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{name} has non-finite values")
    return pos


def check_ends(springs: Springs, n: int) -> None:
    """Raise ValueError when a spring ends beyond the ``n`` particles."""
    if len(springs) and max(springs.i.max(), springs.j.max()) >= n:
        raise ValueError(f"spring end {max(springs.i.max(), springs.j.max())} out of range for "
                         f"{n} particles")


def _median(values: np.ndarray) -> float:
    """Median of a non-empty 1-D array (the upper middle value for an even count)."""
    middle = values.shape[0] // 2
    return float(np.partition(values, middle)[middle])


def _fixed_mask(fixed, n: int) -> np.ndarray:
    if fixed is None:
        return np.zeros(n, dtype=bool)
    mask = np.asarray(fixed, dtype=bool).reshape(-1)
    if mask.shape[0] != n:
        raise ValueError(f"fixed mask has {mask.shape[0]} entries for {n} particles")
    return mask


_RE_IM = np.array([0, 1])


class _System:
    """Spring arrays prepared once for the time loop (complex layout, scatter indices)."""

    __slots__ = (
        "d",
        "drag",
        "free",
        "has_offset",
        "has_rest",
        "k",
        "kappa",
        "kd",
        "l0",
        "n",
        "si",
        "sj",
        "to_i",
        "to_j",
    )

    def __init__(self, springs: Springs, n: int, free: np.ndarray | None, params: SpringParams):
        self.n = n
        self.si, self.sj = springs.i, springs.j
        self.k = springs.stiffness
        self.l0 = springs.rest
        self.d = springs.offset.view(np.complex128)[:, 0] if len(springs) else np.zeros(0, complex)
        self.has_rest = bool(np.any(self.l0 > 0))
        self.has_offset = bool(np.any(self.d != 0))
        self.kd = self.k * self.d
        # Force on i is -f and on j is +f, scattered on interleaved (re, im) slots.
        self.to_j = (2 * self.sj[:, None] + _RE_IM).reshape(-1)
        self.to_i = (2 * self.si[:, None] + _RE_IM).reshape(-1)
        self.free = free  # float mask, or None when nothing is fixed
        self.kappa = params.damping
        self.drag = params.drag

    def forces(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
        """Acceleration (n,) complex and spring potential for layout ``z``, velocities ``w``."""
        if self.si.shape[0] == 0:
            acc = -self.drag * w if self.drag else np.zeros(self.n, complex)
            return (acc * self.free if self.free is not None else acc), 0.0
        e = z.take(self.si) - z.take(self.sj)
        if self.has_rest:
            length = np.abs(e)
            np.maximum(length, 1e-300, out=length)
            rho = (1.0 - self.l0 / length) * e
        else:
            rho = e
        if self.has_offset:
            rho -= self.d
        f = self.k * rho
        potential = 0.5 * float(np.vdot(rho, f).real)
        if self.kappa:
            dw = w.take(self.si) - w.take(self.sj)
            if self.kappa != 1.0:
                dw *= self.kappa
            f += dw
        fv = f.view(np.float64)
        acc = np.bincount(self.to_j, fv, 2 * self.n)
        acc -= np.bincount(self.to_i, fv, 2 * self.n)
        acc = acc.view(np.complex128)
        if self.drag:
            acc -= self.drag * w
        if self.free is not None:
            acc *= self.free
        return acc, potential

    def separate(self, z: np.ndarray, scale: float) -> None:
        """Move apart the ends of springs with a rest length that coincide (their direction,
        hence their force, is undefined): the free end steps ``1e-6 * scale`` along +x."""
        if not self.has_rest:
            return
        same = z.take(self.si) == z.take(self.sj)
        if not same.any():
            return
        stuck = np.flatnonzero(same & (self.l0 > 0))
        for s in stuck:
            a, b = int(self.si[s]), int(self.sj[s])
            if z[a] != z[b]:
                continue
            free_a = self.free is None or self.free[a] > 0
            free_b = self.free is None or self.free[b] > 0
            if free_a:
                z[a] += 1e-6 * scale
            elif free_b:
                z[b] -= 1e-6 * scale


def energy(positions: np.ndarray, velocities: np.ndarray | None, springs: Springs) -> float:
    """Kinetic plus spring potential energy (unit masses).

    Parameters
    ----------
    positions : (n, 2) float
    velocities : (n, 2) float or None (at rest)
    springs : Springs

    Returns
    -------
    float
        ``sum |v|^2 / 2 + sum k |rho|^2 / 2``.
    """
    pos = as_layout(positions)
    check_ends(springs, pos.shape[0])
    kinetic = 0.0
    if velocities is not None:
        vel = as_layout(velocities, "velocities")
        kinetic = 0.5 * float(np.sum(vel * vel))
    z = pos.view(np.complex128)[:, 0]
    _, potential = _System(springs, pos.shape[0], None, SpringParams()).forces(
        z, np.zeros_like(z))
    return kinetic + potential


def stable_step(springs: Springs, n: int, params: SpringParams,
                fixed: np.ndarray | None = None) -> float:
    """Largest step for which the integrator of :func:`relax` is stable, from Gershgorin bounds.

    For a mode with squared frequency ``w2`` and damping ``c`` the update of eq. 4 is stable
    when ``dT * c < 2`` and ``dT * w2 < 2 c`` (Jury's test on its 2x2 transition matrix).
    With per-spring stiffness ``k``, relative damping ``kappa`` and drag ``g``, the damping
    eigenvalues are below ``2 kappa deg_max + g`` and, for uniform stiffness, the second
    condition holds for every mode when ``dT < 2 kappa / k_max + 2 g / w2_max`` with
    ``w2_max = 2 max_i sum_k``. A heuristic for mixed stiffnesses and for the geometric
    stiffness of scalar springs; :func:`relax` still watches for divergence.

    Parameters
    ----------
    springs : Springs
    n : int
        Number of particles.
    params : SpringParams
    fixed : (n,) bool or None

    Returns
    -------
    float
        Step bound (time units), before ``params.step_safety``; ``inf`` when nothing bounds it.
    """
    if len(springs) == 0:
        return 2.0 / params.drag if params.drag else math.inf
    free = ~_fixed_mask(fixed, n)
    if not free.any():
        return math.inf
    si, sj, k = springs.i, springs.j, springs.stiffness
    degree = (np.bincount(si, minlength=n) + np.bincount(sj, minlength=n))[free].max()
    if degree == 0:
        return 2.0 / params.drag if params.drag else math.inf
    w2_max = 2.0 * (np.bincount(si, k, n) + np.bincount(sj, k, n))[free].max()
    k_max = k.max()  # over every spring: a bound, if a loose one
    c_max = 2.0 * params.damping * degree + params.drag
    bound = 2.0 / c_max if c_max > 0 else math.inf
    if k_max > 0 and w2_max > 0:
        bound = min(bound, 2.0 * params.damping / k_max + 2.0 * params.drag / w2_max)
    return float(bound)


def relax(positions: np.ndarray, springs: Springs, params: SpringParams = SpringParams(),
          fixed: np.ndarray | None = None, velocities: np.ndarray | None = None) -> RelaxResult:
    """Let the mass-spring-damper system evolve until it is at rest (seed eqs. 4-5).

    Parameters
    ----------
    positions : (n, 2) float
        Start layout (layout units).
    springs : Springs
        Springs between the ``n`` particles.
    params : SpringParams
    fixed : (n,) bool or None
        Particles that do not move (their velocity is zero and stays zero).
    velocities : (n, 2) float or None
        Start velocities; zero when None.

    Returns
    -------
    RelaxResult
        Final layout and the energy trace; never contains NaN or inf.

    Notes
    -----
    Divergence (a non-finite value, the energy rising above ``params.growth`` times its lowest
    value, or a particle jumping more than ten layout spans in one step) restarts the motion
    from the last good state, saved every ``params.window`` steps, at rest and with ``xi``
    multiplied by ``params.backoff``.
    """
    pos = as_layout(positions)
    n = pos.shape[0]
    check_ends(springs, n)
    fixed_mask = _fixed_mask(fixed, n)
    z = pos.view(np.complex128)[:, 0].copy()
    w = (np.zeros(n, np.complex128) if velocities is None
         else as_layout(velocities, "velocities").view(np.complex128)[:, 0].copy())
    free = None
    if fixed_mask.any():
        free = (~fixed_mask).astype(np.float64)
        w *= free
    system = _System(springs, n, free, params)

    lengths = springs.rest + np.abs(system.d)  # one of the two is zero
    lengths = lengths[lengths > 0]
    span = float(np.ptp(pos, axis=0).max()) if n else 0.0
    scale = _median(lengths) if lengths.size else (span or 1.0)
    k_med = _median(springs.stiffness) if len(springs) else 1.0
    speed_tol = params.speed_tol * scale
    force_tol = params.force_tol * max(k_med, 1e-300) * scale
    jump_limit = 10.0 * (span + scale)
    h_cap = (params.step_safety * stable_step(springs, n, params, fixed_mask)
             if params.limit_step else math.inf)

    system.separate(z, scale)
    acc, potential = system.forces(z, w)
    e0 = potential + 0.5 * float(np.vdot(w, w).real)
    energies = [e0]
    e_best = e0
    floor = 1e-12 * e0 + 1e-300
    checkpoint = (0, z.copy(), w.copy())
    xi, s, retries, diverged, gave_up = params.xi, 0, 0, False, False
    check = 4  # steps between at-rest and runaway tests (the energy is tested every step)

    def at_rest() -> bool:
        return (float(np.abs(w).max(initial=0.0)) <= speed_tol
                and float(np.abs(acc).max(initial=0.0)) <= force_tol)

    converged = at_rest()
    while not converged and s < params.s_tot:
        h = min(xi * (1.0 - s / params.s_tot), h_cap)
        z += h * w + (0.5 * h * h) * acc
        w += h * acc
        s += 1
        acc, potential = system.forces(z, w)
        e = potential + 0.5 * float(np.vdot(w, w).real)
        bad = not (math.isfinite(e) and e <= params.growth * e_best + floor)
        if not bad and s % check == 0:
            bad = float(np.abs(w).max(initial=0.0)) * h > jump_limit
        if bad:
            diverged = True
            retries += 1
            s, z, w = checkpoint[0], checkpoint[1].copy(), np.zeros_like(checkpoint[2])
            del energies[s + 1:]
            acc, potential = system.forces(z, w)
            energies[s] = potential
            e_best = min(e_best, potential)
            if retries > params.max_retries:
                gave_up = True
                break
            xi *= params.backoff
            continue
        energies.append(e)
        e_best = min(e_best, e)
        if s % params.window == 0:
            checkpoint = (s, z.copy(), w.copy())
        if s % check == 0 or s == params.s_tot:
            converged = at_rest()

    out_pos = np.ascontiguousarray(z).view(np.float64).reshape(n, 2).copy()
    out_vel = np.ascontiguousarray(w).view(np.float64).reshape(n, 2).copy()
    return RelaxResult(positions=out_pos, velocities=out_vel, steps=s,
                       energy=np.asarray(energies, dtype=np.float64), converged=bool(converged),
                       diverged=diverged, recovered=diverged and not gave_up, retries=retries,
                       xi=float(xi))
