"""The contact model on the host: which laws a model uses, and everything derived from them.

One :class:`ContactModel` per :class:`warpdem.engine.types.Model` (``model.contact``) owns the effective moduli of a
material pair, the mapping from a pair's restitution to the damping of its normal law, the contact time of an
impact and the time-step advice that follows, and builds the Warp struct every contact kernel reads
(:class:`warpdem.kernels.contact_law.ContactTables`). The laws themselves live in ``warpdem.kernels`` (one file
each), are registered by enum in :data:`warpdem.kernels.contact_law.LAWS` and composed in
:func:`warpdem.kernels.contact_law.contact_response`; what the host needs of a normal law (its damping mapping,
its contact time) is its entry of :data:`NORMAL_LAW_HOST`.

Example (a linear spring–dashpot model instead of the default Hertz–Mindlin)::

    model, state = builder.finalize(contact_model=ContactModel(normal="linear", normal_stiffness=2e5))
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from warpdem.errors import ParameterError, check_range
from warpdem.kernels.contact_law import (CohesionLaw, ContactLaws, ContactTables, NormalLaw, RollingLaw,
                                        TangentialLaw, check_registry)
from warpdem.engine.materials import Material
from warpdem.engine.timestep import DEFAULT_IMPACT_SPEED, TimeStepAdvice, rayleigh_time

# the Model arrays the kernels read through ContactTables, shape [world_count · material_count²] each
PAIR_TABLES = ("pair_youngs", "pair_shear", "pair_damping", "pair_sliding", "pair_rolling", "pair_cohesion")
HERTZ_TIME_FACTOR = 2.868  # t_c = 2.868 (m*² / (R* E*² v))^(1/5) (Johnson 1985, §11.4)


def law_names(kind: type[enum.IntEnum]) -> tuple[str, ...]:
    """The names a user gives the laws of ``kind`` (the lower-case member names, in enum order): the choices of
    every parameter that selects one (``rolling_model`` of the scenes…)."""
    return tuple(m.name.lower() for m in kind)


ROLLING_MODELS = law_names(RollingLaw)
"""The accepted ``rolling_model`` values."""


def _law(kind: type[enum.IntEnum], value, field: str):
    """``value`` as a member of ``kind``: the member itself or its lower-case name."""
    if isinstance(value, kind):
        return value
    if isinstance(value, str) and value.upper() in kind.__members__:
        return kind[value.upper()]
    names = ", ".join(repr(name) for name in law_names(kind))
    raise ParameterError(field, value, f"one of {names}")


@functools.lru_cache(maxsize=256)
def hertz_damping_ratio(restitution: float) -> float:
    """Damping factor |β| of the Hertz–Mindlin law that gives exactly ``restitution`` e (e = 1 gives 0).

    EDEM's Hertz–Mindlin uses β = ln e / sqrt(ln² e + π²) with F_n^d = 2 sqrt(5/6) |β| sqrt(S_n m*) v_n. That
    relation is exact only if the damped normal force may turn attractive at the end of the impact. warpdem does
    not let a Hertz contact pull (F_n ≥ 0), because the attractive tail would add a spurious friction impulse
    μ ∫ F_n (3 % extra rebound spin at e = 0.5 in Chung & Ooi's oblique tests) and glue resting particles. With
    the clamp, the restitution is still independent of impact speed and depends on β alone, so β is found once
    per e by integrating the dimensionless impact m δ'' = −δ^1.5 − c sqrt(1.5 δ^0.5) δ' (m = 1, k = 1) and
    solving e_out(β) = e. For e ≥ 0.9 the two β differ by ≤ 2.3 %; at e = 0.1 the clamped law needs β ≈ 1.24
    vs 0.59.
    """
    e = float(restitution)
    if e >= 1.0:
        return 0.0
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    def rebound(beta: float) -> float:
        c = 2.0 * math.sqrt(5.0 / 6.0) * beta

        def rhs(_t, y):
            d = max(y[0], 0.0)
            force = d**1.5 + c * math.sqrt(1.5 * math.sqrt(d)) * y[1]
            return [y[1], -max(force, 0.0)]

        def separated(_t, y):
            return y[0]

        separated.terminal = True
        separated.direction = -1
        sol = solve_ivp(rhs, [0.0, 1e3], [0.0, 1.0], events=separated, rtol=1e-10, atol=1e-12, max_step=0.02)
        if not sol.t_events[0].size:  # captured: no rebound
            return 0.0
        return -float(sol.y_events[0][0][1])

    ln_e = math.log(e)
    guess = abs(ln_e / math.sqrt(ln_e * ln_e + math.pi * math.pi))
    hi = max(4.0 * guess, 1.0)
    while rebound(hi) > e:
        hi *= 2.0
    return float(brentq(lambda b: rebound(b) - e, 0.0, hi, xtol=1e-10))


def linear_damping_ratio(restitution: float) -> float:
    """Damping ratio ζ of the linear spring–dashpot that gives ``restitution`` e: ζ = −ln e / sqrt(π² + ln² e),
    exact because the linear law is not clamped (e = exp(−ζπ / sqrt(1 − ζ²)))."""
    e = float(restitution)
    if e >= 1.0:
        return 0.0
    ln_e = math.log(e)
    return -ln_e / math.sqrt(math.pi * math.pi + ln_e * ln_e)


def hertz_contact_time(radius_eff: float, mass_eff: float, youngs_eff: float, impact_speed: float,
                       normal_stiffness: float | None) -> float:
    """t_c = 2.868 (m*² / (R* E*² v))^(1/5) [s] (Johnson 1985, §11.4)."""
    return HERTZ_TIME_FACTOR * (mass_eff**2 / (radius_eff * youngs_eff**2 * impact_speed)) ** 0.2


def linear_contact_time(radius_eff: float, mass_eff: float, youngs_eff: float, impact_speed: float,
                        normal_stiffness: float | None) -> float:
    """t_c = π sqrt(m*/k_n) [s], whatever the speed (half a period of the undamped oscillator)."""
    return math.pi * math.sqrt(mass_eff / normal_stiffness)


@dataclass(frozen=True)
class NormalLawHost:
    """What the host needs of a normal law."""

    damping: Callable[[float], float]
    """The damping of the law (stored in ``pair_damping``) that makes a normal impact rebound with restitution e."""
    contact_time: Callable[..., float]
    """Duration of an elastic impact [s] from (R* [m], m* [kg], E* [Pa], impact speed [m/s], k_n [N/m] or None)."""
    tangential: TangentialLaw
    """The tangential law that goes with it unless one is named."""
    takes_stiffness: bool
    """True when its stiffness k_n is a parameter (``normal_stiffness``, required), False when it follows from E*
    and R* (``normal_stiffness`` refused)."""


NORMAL_LAW_HOST = {
    NormalLaw.HERTZ: NormalLawHost(hertz_damping_ratio, hertz_contact_time, TangentialLaw.MINDLIN, False),
    NormalLaw.LINEAR: NormalLawHost(linear_damping_ratio, linear_contact_time, TangentialLaw.LINEAR, True),
}
"""{normal law: its host side}; every :class:`NormalLaw` has one (checked on import)."""
check_registry(NormalLaw, NORMAL_LAW_HOST, "the host side of the normal laws (NORMAL_LAW_HOST)")


@dataclass
class ContactModel:
    """The contact laws of a model (one for every world of a batch; the pair parameters vary per world).

    Each law is a member of its enum or its lower-case name (:func:`law_names`). ``normal``: a :class:`NormalLaw`,
    'hertz' (EDEM's Hertz–Mindlin no-slip, the default) or 'linear' (spring–dashpot of stiffness
    ``normal_stiffness`` k_n [N/m], required for a law that takes one and refused otherwise). ``tangential``: a
    :class:`TangentialLaw`; by default the one that goes with the normal law. ``rolling``: a :class:`RollingLaw`
    (:data:`ROLLING_MODELS`); ``rolling_damping``: the viscous damping ratio η_r of EPSD [-]. ``cohesion``: a
    :class:`CohesionLaw` (a pair's cohesion energy density 0 switches it off). These defaults are the only ones:
    ``ModelBuilder.finalize`` and ``Model.rolling_model`` pass on only what they are given.
    """

    normal: NormalLaw | str = NormalLaw.HERTZ
    rolling: RollingLaw | str = RollingLaw.EPSD
    rolling_damping: float = 0.3
    normal_stiffness: float | None = None
    tangential: TangentialLaw | str | None = None
    cohesion: CohesionLaw | str = CohesionLaw.SJKR

    def __post_init__(self):
        self.normal = _law(NormalLaw, self.normal, "contact_model.normal")
        self.rolling = _law(RollingLaw, self.rolling, "rolling_model")
        self.cohesion = _law(CohesionLaw, self.cohesion, "contact_model.cohesion")
        host = NORMAL_LAW_HOST[self.normal]
        self.tangential = _law(TangentialLaw, host.tangential if self.tangential is None else self.tangential,
                               "contact_model.tangential")
        self.rolling_damping = check_range("rolling_damping", self.rolling_damping, 0.0, None)
        name = self.normal.name.lower()
        if host.takes_stiffness:
            if self.normal_stiffness is None:
                raise ParameterError("contact_model.normal_stiffness", None, "a stiffness k_n > 0 [N/m]",
                                     f"the {name} law needs one")
            self.normal_stiffness = check_range("contact_model.normal_stiffness", self.normal_stiffness, 0.0,
                                                None, lo_open=True)
        elif self.normal_stiffness is not None:
            raise ParameterError("contact_model.normal_stiffness", self.normal_stiffness,
                                 f"None for the {name} law (its stiffness follows from E* and R*)")

    # -- pair properties ------------------------------------------------------------------------------------------
    @staticmethod
    def effective_youngs_modulus(a: Material, b: Material) -> float:
        """E* = 1 / ((1 − ν₁²)/E₁ + (1 − ν₂²)/E₂) [Pa] (Hertz)."""
        return 1.0 / ((1.0 - a.poisson_ratio**2) / a.E + (1.0 - b.poisson_ratio**2) / b.E)

    @staticmethod
    def effective_shear_modulus(a: Material, b: Material) -> float:
        """G* = 1 / (2(2 − ν₁)(1 + ν₁)/E₁ + 2(2 − ν₂)(1 + ν₂)/E₂) [Pa] (Mindlin, as EDEM)."""
        return 1.0 / (
            2.0 * (2.0 - a.poisson_ratio) * (1.0 + a.poisson_ratio) / a.E
            + 2.0 * (2.0 - b.poisson_ratio) * (1.0 + b.poisson_ratio) / b.E
        )

    def damping(self, restitution: float) -> float:
        """The damping of the normal law that makes a normal impact rebound with ``restitution`` e [-]
        (Hertz: |β| of :func:`hertz_damping_ratio`; linear: ζ of :func:`linear_damping_ratio`)."""
        return NORMAL_LAW_HOST[self.normal].damping(float(restitution))

    # -- time ------------------------------------------------------------------------------------------------------
    def contact_time(self, radius_eff: float, mass_eff: float, youngs_eff: float, impact_speed: float) -> float:
        """Duration of an elastic normal impact [s] (damping only lengthens it, so this is the bound for dt).

        Hertz: :func:`hertz_contact_time`; linear: :func:`linear_contact_time`.
        """
        return NORMAL_LAW_HOST[self.normal].contact_time(radius_eff, mass_eff, youngs_eff, impact_speed,
                                                         self.normal_stiffness)

    def sample_advice(self, samples: Iterable[tuple], impact_speed: float = DEFAULT_IMPACT_SPEED) -> TimeStepAdvice:
        """Time-step advice for particles described as (radius [m], mass [kg], Material, E* [Pa] of each particle
        material they touch, E* of each wall material they touch): the smallest Rayleigh time, and the shortest
        contact time of a sphere–sphere (R*, m* halved: two such spheres) or sphere–wall contact at
        ``impact_speed``."""
        t_r = t_c = math.inf
        for radius, mass, material, particle_youngs, wall_youngs in samples:
            r, mass = float(radius), float(mass)
            t_r = min(t_r, rayleigh_time(r, material.density, material.G, material.poisson_ratio))
            for e in particle_youngs:
                t_c = min(t_c, self.contact_time(r / 2.0, mass / 2.0, float(e), impact_speed))
            for e in wall_youngs:
                t_c = min(t_c, self.contact_time(r, mass, float(e), impact_speed))
        return TimeStepAdvice(rayleigh_time=t_r, contact_time=t_c, impact_speed=impact_speed)

    def advise(self, model, impact_speed: float = DEFAULT_IMPACT_SPEED, radius: float | None = None) -> TimeStepAdvice:
        """Time-step advice for ``model``: the smallest particle of each material (or, given ``radius`` [m],
        that particle scaled to this radius at its density: reserved slots carry the largest radius of a size
        distribution) against the particle materials of its world, the planes of its world and the walls its
        stages add (``Stage.wall_materials``)."""
        mats = model.materials.materials
        pr = model.particle_radius.numpy()
        mass = model.particle_mass.numpy()
        pm = model.particle_material.numpy()
        pw = model.particle_world.numpy()
        youngs = model.pair_youngs.numpy().reshape(model.world_count, model.material_count, model.material_count)
        walls = {(int(w), int(m)) for w, m in zip(model.plane_world, model.plane_material.numpy())}
        for ext in model.extensions:
            walls |= set(getattr(ext, "wall_materials", lambda _m: ())(model))
        samples = []
        for m in np.unique(pm):
            sel = pm == m
            i = np.flatnonzero(sel)[np.argmin(pr[sel])]
            r, m_i = float(pr[i]), float(mass[i])
            if radius is not None:
                r, m_i = float(radius), m_i * (float(radius) / r) ** 3
            for w in np.unique(pw[sel]):
                partners = np.unique(pm[pw == w])
                wall_mats = np.array(sorted(b for ww, b in walls if ww == w), dtype=int)
                samples.append((r, m_i, mats[int(m)], youngs[w, m, partners], youngs[w, m, wall_mats]))
        return self.sample_advice(samples, impact_speed)

    # -- device ----------------------------------------------------------------------------------------------------
    def tables(self, model, dt: float) -> ContactTables:
        """The Warp struct of this model's laws and ``model``'s pair arrays (referenced, not copied: an in-place
        change of ``model.pair_*`` reaches every kernel), for a step of ``dt`` [s]."""
        laws = ContactLaws()
        laws.normal = int(self.normal)
        laws.tangential = int(self.tangential)
        laws.rolling = int(self.rolling)
        laws.cohesion = int(self.cohesion)
        laws.rolling_damping = float(self.rolling_damping)
        laws.normal_stiffness = float(self.normal_stiffness or 0.0)
        laws.dt = float(dt)
        t = ContactTables()
        t.laws = laws
        t.material_count = int(model.material_count)
        for name in PAIR_TABLES:
            setattr(t, name, getattr(model, name))
        return t
