"""The contact model on the device: the law registry, per-pair parameters, and the one composed contact response.

Particle–particle, particle–plane and particle–mesh kernels all call :func:`contact_response` with the same
three arguments — the contact's :class:`ContactGeometry`, the :class:`PairParameters` read by
:func:`pair_parameters` from the model's per-world tables, and the contact's :class:`ContactHistory` — so every
contact kind obeys exactly the same physics. The laws compose as LIGGGHTS' sub-models do: a normal law, cohesion,
a tangential law and a rolling law, each a pure ``@wp.func`` in its own file (jax-md's way: the physics takes
physical scalars; how it reads a contact is a short adapter here).

The registry: each kind of law is an enum (:class:`NormalLaw`, :class:`TangentialLaw`, :class:`RollingLaw`,
:class:`CohesionLaw`) and a table from its members to their adapters (:data:`LAWS`); the dispatch in
:func:`contact_response` and :func:`reaction_torque` is generated from those tables (:func:`law_selector`), the
host parses law names from the enums (:mod:`warpdem.engine.contact_model`), and the tests run over them.

Adding a law: its ``@wp.func`` in ``kernels/<kind>_<name>.py``; here one enum value, one adapter and its table
entry (a rolling law also its :class:`RollingReaction`); a normal law its damping and contact time in
:data:`warpdem.engine.contact_model.NORMAL_LAW_HOST`; its closed-form case in :data:`warpdem.tools.verify.LAW_CASES`.
A member without a table entry stops the import, naming it (:func:`check_registry`).
"""

import enum
from typing import Any

import warp as wp

from warpdem.kernels.cohesion_sjkr import sjkr_cohesion
from warpdem.kernels.normal_hertz import hertz_normal
from warpdem.kernels.normal_linear import linear_normal, linear_tangential
from warpdem.kernels.rolling_epsd import rolling_epsd
from warpdem.kernels.rolling_standard import rolling_standard
from warpdem.kernels.tangential_mindlin import mindlin_tangential

wp.set_module_options({"enable_backward": False})


class NormalLaw(enum.IntEnum):
    """Normal force law."""

    HERTZ = 0
    """Hertz with EDEM's viscous damping (:func:`hertz_normal`)."""
    LINEAR = 1
    """Linear spring–dashpot (:func:`linear_normal`)."""


class TangentialLaw(enum.IntEnum):
    """Tangential force law (spring with history, Coulomb limit)."""

    MINDLIN = 0
    """Mindlin no-slip, stiffness 8 G* sqrt(R* δ) (:func:`mindlin_tangential`)."""
    LINEAR = 1
    """Linear spring–dashpot, stiffness k_t = (4 G*/E*) k_n (:func:`linear_tangential`)."""


class RollingLaw(enum.IntEnum):
    """Rolling resistance law."""

    NONE = 0
    STANDARD = 1
    """EDEM standard, constant directional torque (:func:`rolling_standard`)."""
    EPSD = 2
    """Elastic–plastic spring–dashpot, type C (:func:`rolling_epsd`)."""


class CohesionLaw(enum.IntEnum):
    """Cohesion law (a pair whose cohesion energy density is 0 has none)."""

    SJKR = 0
    """Simplified JKR, cohesion energy density × contact area (:func:`sjkr_cohesion`)."""


class RollingReaction(enum.Enum):
    """How the partner's rolling torque follows from a rolling law (the CPU's newton3 path computes a pair once,
    :func:`reaction_torque`)."""

    OPPOSITE = "opposite"
    """The torque acts between the two bodies (a spring–dashpot): the partner's is minus the body's (found as
    the body's torque less the tangential force's moment, so within float rounding of it)."""
    OWN = "own"
    """Each body's torque follows from its own motion: the law is applied again to the contact as the partner
    sees it (:func:`partner_geometry`). Only for a law without history (the pair keeps one slot)."""


@wp.struct
class ContactLaws:
    """The laws of a model (one for every world) and the time step."""

    normal: int
    """:class:`NormalLaw`."""
    tangential: int
    """:class:`TangentialLaw`."""
    rolling: int
    """:class:`RollingLaw`."""
    cohesion: int
    """:class:`CohesionLaw`."""
    rolling_damping: float
    """Viscous damping ratio η_r of the EPSD rolling law [-]."""
    normal_stiffness: float
    """k_n of the linear law [N/m] (0 for Hertz)."""
    dt: float
    """Time step [s]."""


@wp.struct
class ContactTables:
    """The laws of a model and its per-pair tables [world_count · material_count²], index
    :func:`pair_index`; built on the host by :meth:`warpdem.engine.contact_model.ContactModel.tables`."""

    laws: ContactLaws
    material_count: int
    pair_youngs: wp.array(dtype=float)
    """Effective Young's modulus E* [Pa]."""
    pair_shear: wp.array(dtype=float)
    """Effective shear modulus G* [Pa]."""
    pair_damping: wp.array(dtype=float)
    """Damping of the normal law from the pair restitution: |β| (Hertz) or ζ (linear) [-]."""
    pair_sliding: wp.array(dtype=float)
    """Sliding friction μ_s [-]."""
    pair_rolling: wp.array(dtype=float)
    """Rolling friction μ_r [-]."""
    pair_cohesion: wp.array(dtype=float)
    """Cohesion energy density of the simplified JKR law [J/m³] (0 = off)."""


@wp.struct
class PairParameters:
    """Everything the laws need of one material pair in one world (units as in :class:`ContactTables`)."""

    laws: ContactLaws
    youngs: float
    shear: float
    damping: float
    sliding_friction: float
    rolling_friction: float
    cohesion: float


@wp.struct
class ParticleModel:
    """The static particle arrays a contact kernel reads, shape [particle_count] each."""

    radius: wp.array(dtype=float)
    """Radius [m]."""
    inv_mass: wp.array(dtype=float)
    """1 / m [1/kg]."""
    inv_inertia: wp.array(dtype=float)
    """1 / I [1/(kg m²)]."""
    material: wp.array(dtype=wp.int32)
    """Material index."""
    world: wp.array(dtype=wp.int32)
    """World index."""


@wp.struct
class ParticleState:
    """The dynamic particle arrays a contact kernel reads, shape [particle_count] each."""

    q: wp.array(dtype=wp.vec3)
    """Position [m]."""
    qd: wp.array(dtype=wp.vec3)
    """Velocity [m/s]."""
    omega: wp.array(dtype=wp.vec3)
    """Angular velocity [rad/s]."""
    active: wp.array(dtype=wp.int32)
    """1 where the slot holds a particle."""


@wp.struct
class ParticleResult:
    """What the contact stages add up per particle, shape [particle_count] each (:func:`add_particle_result`)."""

    force: wp.array(dtype=wp.vec3)
    """Contact force [N]."""
    torque: wp.array(dtype=wp.vec3)
    """Contact torque about the centre [N m]."""
    contact_count: wp.array(dtype=wp.int32)
    """Contacts of the step [1]."""


@wp.struct
class Sphere:
    """One particle as a contact sees it (read by :func:`read_sphere`)."""

    position: wp.vec3
    """[m]."""
    velocity: wp.vec3
    """[m/s]."""
    angular_velocity: wp.vec3
    """[rad/s]."""
    radius: float
    """[m]."""
    inv_mass: float
    """[1/kg]."""
    inv_inertia: float
    """[1/(kg m²)]."""
    world: int
    material: int


@wp.func
def read_sphere(particles: ParticleModel, state: ParticleState, i: int):
    """Particle i as a :class:`Sphere`."""
    s = Sphere()
    s.position = state.q[i]
    s.velocity = state.qd[i]
    s.angular_velocity = state.omega[i]
    s.radius = particles.radius[i]
    s.inv_mass = particles.inv_mass[i]
    s.inv_inertia = particles.inv_inertia[i]
    s.world = particles.world[i]
    s.material = particles.material[i]
    return s


@wp.struct
class ContactGeometry:
    """One contact as body i sees it."""

    normal: wp.vec3
    """Unit contact normal pointing from body i towards its partner."""
    overlap: float
    """δ [m] > 0."""
    relative_velocity: wp.vec3
    """Velocity of i's contact point minus the partner's [m/s]."""
    relative_angular_velocity: wp.vec3
    """ω_i − ω_partner [rad/s] (EPSD rolling)."""
    angular_velocity: wp.vec3
    """ω_i [rad/s] (standard rolling)."""
    radius: float
    """R_i [m], the lever arm of the tangential force."""
    partner_radius: float
    """R_j [m], 0 for a wall."""
    radius_eff: float
    """R* [m]."""
    mass_eff: float
    """m* [kg]."""
    inv_inertia: float
    """1 / I_i [1/(kg m²)]."""
    rolling_inertia: float
    """Equivalent rolling inertia I_r [kg m²] (EPSD)."""


@wp.struct
class ContactHistory:
    """The history of one contact, carried in its slot from step to step."""

    tangential_spring: wp.vec3
    """Tangential displacement ξ [m]."""
    rolling_spring: wp.vec3
    """EPSD rolling spring torque M_k [N m]."""


@wp.func
def pair_index(material_count: int, world: int, material_a: int, material_b: int):
    """Index of (world, a, b) in the pair tables: (w·M + a)·M + b."""
    return (world * material_count + material_a) * material_count + material_b


@wp.func
def pair_parameters(tables: ContactTables, world: int, material_a: int, material_b: int):
    """The :class:`PairParameters` of materials a, b in ``world``."""
    k = pair_index(tables.material_count, world, material_a, material_b)
    p = PairParameters()
    p.laws = tables.laws
    p.youngs = tables.pair_youngs[k]
    p.shear = tables.pair_shear[k]
    p.damping = tables.pair_damping[k]
    p.sliding_friction = tables.pair_sliding[k]
    p.rolling_friction = tables.pair_rolling[k]
    p.cohesion = tables.pair_cohesion[k]
    return p


@wp.func
def sphere_geometry(normal: wp.vec3, overlap: float, relative_velocity: wp.vec3, sphere: Sphere, partner: Sphere):
    """:class:`ContactGeometry` of ``sphere`` i against sphere ``partner`` j: R* = R_i R_j / (R_i + R_j),
    m* = 1/(1/m_i + 1/m_j), I_r the series combination of each sphere's inertia about its contact point
    (Ai et al. 2011)."""
    g = ContactGeometry()
    g.normal = normal
    g.overlap = overlap
    g.relative_velocity = relative_velocity
    g.relative_angular_velocity = sphere.angular_velocity - partner.angular_velocity
    g.angular_velocity = sphere.angular_velocity
    g.radius = sphere.radius
    g.partner_radius = partner.radius
    g.radius_eff = sphere.radius * partner.radius / (sphere.radius + partner.radius)
    g.mass_eff = 1.0 / (sphere.inv_mass + partner.inv_mass)
    g.inv_inertia = sphere.inv_inertia
    g.rolling_inertia = 1.0 / (
        1.0 / (1.0 / sphere.inv_inertia + sphere.radius * sphere.radius / sphere.inv_mass)
        + 1.0 / (1.0 / partner.inv_inertia + partner.radius * partner.radius / partner.inv_mass)
    )
    return g


@wp.func
def wall_geometry(normal: wp.vec3, overlap: float, relative_velocity: wp.vec3, sphere: Sphere,
                  wall_angular_velocity: wp.vec3):
    """:class:`ContactGeometry` of ``sphere`` i against a wall (infinite mass and radius): R* = R_i, m* = m_i."""
    g = ContactGeometry()
    g.normal = normal
    g.overlap = overlap
    g.relative_velocity = relative_velocity
    g.relative_angular_velocity = sphere.angular_velocity - wall_angular_velocity
    g.angular_velocity = sphere.angular_velocity
    g.radius = sphere.radius
    g.partner_radius = 0.0
    g.radius_eff = sphere.radius
    g.mass_eff = 1.0 / sphere.inv_mass
    g.inv_inertia = sphere.inv_inertia
    g.rolling_inertia = 1.0 / sphere.inv_inertia + sphere.radius * sphere.radius / sphere.inv_mass
    return g


@wp.func
def add_particle_result(force_out: wp.array(dtype=wp.vec3), torque_out: wp.array(dtype=wp.vec3),
                        count_out: wp.array(dtype=wp.int32), i: int, force: wp.vec3, torque: wp.vec3, count: int):
    """Add one stage's contact force, torque and count to particle i's (no atomics: one thread per particle)."""
    force_out[i] = force_out[i] + force
    torque_out[i] = torque_out[i] + torque
    count_out[i] = count_out[i] + count


# -- the laws as a contact sees them ----------------------------------------------------------------------------
# Every adapter of every kind takes the same five arguments: the contact, the pair, the normal force and normal
# tangent stiffness the laws before it gave (0 for the normal law itself) and its own history spring (zero for a
# law without one). Normal laws return (F_n [N], S_n [N/m]); cohesion laws the attraction F_c [N] (subtracted
# from F_n); tangential laws (F_t on i [N], updated ξ [m]); rolling laws (torque on i [N m], updated M_k [N m]).


@wp.func
def approach_speed(geometry: ContactGeometry):
    """v_n [m/s], positive when the bodies approach."""
    return wp.dot(geometry.relative_velocity, geometry.normal)


@wp.func
def tangential_velocity(geometry: ContactGeometry):
    """v_t [m/s]: the relative velocity of the contact points in the tangent plane."""
    return geometry.relative_velocity - approach_speed(geometry) * geometry.normal


@wp.func
def _hertz(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
           spring: wp.vec3):
    return hertz_normal(geometry.overlap, approach_speed(geometry), params.youngs, geometry.radius_eff,
                        geometry.mass_eff, params.damping)


@wp.func
def _linear_normal(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
                   spring: wp.vec3):
    return linear_normal(geometry.overlap, approach_speed(geometry), params.laws.normal_stiffness, geometry.mass_eff,
                         params.damping)


@wp.func
def _sjkr(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
          spring: wp.vec3):
    return sjkr_cohesion(geometry.overlap, geometry.radius, geometry.partner_radius, params.cohesion)


@wp.func
def _mindlin(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
             spring: wp.vec3):
    return mindlin_tangential(spring, tangential_velocity(geometry), geometry.normal, geometry.overlap, normal_force,
                              params.shear, geometry.radius_eff, geometry.mass_eff, params.damping,
                              params.sliding_friction, params.laws.dt)


@wp.func
def _linear_tangential(geometry: ContactGeometry, params: PairParameters, normal_force: float,
                       normal_stiffness: float, spring: wp.vec3):
    # k_t = (4 G*/E*) k_n: the ratio S_t / S_n of Hertz–Mindlin (see linear_tangential)
    return linear_tangential(spring, tangential_velocity(geometry), geometry.normal, normal_force,
                             4.0 * params.shear / params.youngs * normal_stiffness, geometry.mass_eff, params.damping,
                             params.sliding_friction, params.laws.dt)


@wp.func
def _no_rolling(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
                spring: wp.vec3):
    return wp.vec3(0.0), spring


@wp.func
def _rolling_standard(geometry: ContactGeometry, params: PairParameters, normal_force: float,
                      normal_stiffness: float, spring: wp.vec3):
    torque = rolling_standard(geometry.angular_velocity, normal_force, geometry.radius, params.rolling_friction,
                              geometry.inv_inertia, params.laws.dt)
    return torque, spring


@wp.func
def _rolling_epsd(geometry: ContactGeometry, params: PairParameters, normal_force: float, normal_stiffness: float,
                  spring: wp.vec3):
    return rolling_epsd(spring, geometry.relative_angular_velocity, geometry.normal, normal_force, normal_stiffness,
                        geometry.radius_eff, geometry.rolling_inertia, params.rolling_friction,
                        params.laws.rolling_damping, params.laws.dt)


NORMAL_LAWS = {NormalLaw.HERTZ: _hertz, NormalLaw.LINEAR: _linear_normal}
COHESION_LAWS = {CohesionLaw.SJKR: _sjkr}
TANGENTIAL_LAWS = {TangentialLaw.MINDLIN: _mindlin, TangentialLaw.LINEAR: _linear_tangential}
ROLLING_LAWS = {RollingLaw.NONE: _no_rolling, RollingLaw.STANDARD: _rolling_standard, RollingLaw.EPSD: _rolling_epsd}
ROLLING_REACTIONS = {RollingLaw.NONE: RollingReaction.OWN, RollingLaw.STANDARD: RollingReaction.OWN,
                     RollingLaw.EPSD: RollingReaction.OPPOSITE}
LAWS = {NormalLaw: NORMAL_LAWS, CohesionLaw: COHESION_LAWS, TangentialLaw: TANGENTIAL_LAWS, RollingLaw: ROLLING_LAWS}
"""Every law: its kind's enum → {member: adapter}. The one registry the dispatch, the host and the tests read."""


def check_registry(kind: type[enum.IntEnum], table: dict, what: str) -> None:
    """Refuse a ``table`` that does not hold exactly one entry per member of ``kind``, naming the members."""
    # members of different IntEnums with one value are equal as keys: check the key's type, not only its value
    missing = [m.name for m in kind if m not in table]
    extra = [str(k) for k in table if not isinstance(k, kind)]
    problems = ([f"no entry for {', '.join(missing)}"] if missing else []) + (
        [f"not a member: {', '.join(extra)}"] if extra else [])
    if problems:
        raise TypeError(f"{what} of {kind.__name__}: " + "; ".join(problems))


for _kind, _table in LAWS.items():
    check_registry(_kind, _table, "the law adapters")
check_registry(RollingLaw, ROLLING_REACTIONS, "the rolling reactions (ROLLING_REACTIONS)")


# -- dispatch generated from the registry ---------------------------------------------------------------------
# Each select is a closure over its law, so it needs its own name (Warp keys functions by name); the arguments are
# generic (Any), so that one factory serves the laws of every kind and the rolling reactions.
def _fall_through(name: str, law):
    @wp.func(name=name)
    def select(selector: int, a: Any, b: Any, c: Any, d: Any, e: Any):
        return law(a, b, c, d, e)

    return select


def _branch(name: str, value: int, law, otherwise):
    @wp.func(name=name)
    def select(selector: int, a: Any, b: Any, c: Any, d: Any, e: Any):
        if selector == value:
            return law(a, b, c, d, e)
        return otherwise(selector, a, b, c, d, e)

    return select


def law_selector(name: str, table: dict):
    """A ``@wp.func`` ``select(selector, a, b, c, d, e)`` returning ``table[selector](a, b, c, d, e)`` (every
    entry of a table takes the same five arguments): one comparison per member, the lowest member the
    fall-through (the host admits only members). Generated, so that a law added to a table is dispatched."""
    members = sorted(table)
    select = _fall_through(f"{name}_{members[0].name.lower()}", table[members[0]])
    for member in members[1:]:
        select = _branch(f"{name}_{member.name.lower()}", int(member), table[member], select)
    return select


normal_law = law_selector("normal_law", NORMAL_LAWS)
cohesion_law = law_selector("cohesion_law", COHESION_LAWS)
tangential_law = law_selector("tangential_law", TANGENTIAL_LAWS)
rolling_law = law_selector("rolling_law", ROLLING_LAWS)


@wp.func
def contact_response(geometry: ContactGeometry, params: PairParameters, history: ContactHistory):
    """Force and torque on body i from one contact, and the updated history.

    normal − cohesion → tangential (Coulomb-limited by that normal force) → rolling, each the law the pair's
    :class:`ContactLaws` selects. Returns (force on i [N], torque on i about its centre [N m], updated history).
    """
    laws = params.laws
    no_spring = wp.vec3(0.0)
    f_n, s_n = normal_law(laws.normal, geometry, params, 0.0, 0.0, no_spring)
    f_n = f_n - cohesion_law(laws.cohesion, geometry, params, f_n, s_n, no_spring)
    f_t, t_spring = tangential_law(laws.tangential, geometry, params, f_n, s_n, history.tangential_spring)
    t_roll, r_spring = rolling_law(laws.rolling, geometry, params, f_n, s_n, history.rolling_spring)
    out = ContactHistory()
    out.tangential_spring = t_spring
    out.rolling_spring = r_spring
    n = geometry.normal
    force = f_t - f_n * n
    torque = wp.cross(n * geometry.radius, f_t) + t_roll
    return force, torque, out


# -- the partner's torque of a pair computed once (newton3) ------------------------------------------------------
@wp.func
def partner_geometry(geometry: ContactGeometry, partner: Sphere):
    """The contact as the partner sphere j sees it: normal and relative motion reversed, j's own spin, radius
    and inertia (the pair quantities R*, m*, I_r are symmetric)."""
    g = ContactGeometry()
    g.normal = -geometry.normal
    g.overlap = geometry.overlap
    g.relative_velocity = -geometry.relative_velocity
    g.relative_angular_velocity = -geometry.relative_angular_velocity
    g.angular_velocity = partner.angular_velocity
    g.radius = geometry.partner_radius
    g.partner_radius = geometry.radius
    g.radius_eff = geometry.radius_eff
    g.mass_eff = geometry.mass_eff
    g.inv_inertia = partner.inv_inertia
    g.rolling_inertia = geometry.rolling_inertia
    return g


@wp.func
def _opposite_reaction(geometry: ContactGeometry, params: PairParameters, force: wp.vec3, torque: wp.vec3,
                       partner: Sphere):
    # minus i's rolling torque, which is i's torque less the tangential force's moment (R_i n) × F_t
    n = geometry.normal
    f_t = force - wp.dot(force, n) * n
    return wp.cross(n * geometry.radius, f_t) - torque


def _own_reaction(name: str, law):
    @wp.func(name=name)
    def reaction(geometry: ContactGeometry, params: PairParameters, force: wp.vec3, torque: wp.vec3,
                 partner: Sphere):
        # the law on j's side of the contact, with the contact's normal force (from i's output) and stiffness
        view = partner_geometry(geometry, partner)
        f_n, s_n = normal_law(params.laws.normal, view, params, 0.0, 0.0, wp.vec3(0.0))
        t_roll, spring = law(view, params, -wp.dot(force, geometry.normal), s_n, wp.vec3(0.0))
        return t_roll

    return reaction


ROLLING_REACTION_LAWS = {
    law: _opposite_reaction if ROLLING_REACTIONS[law] == RollingReaction.OPPOSITE
    else _own_reaction(f"rolling_reaction_{law.name.lower()}", ROLLING_LAWS[law])
    for law in RollingLaw
}
"""{rolling law: the partner's rolling torque (geometry, params, force on i, torque on i, partner sphere)}."""
rolling_reaction = law_selector("rolling_reaction", ROLLING_REACTION_LAWS)


@wp.func
def reaction_torque(
    geometry: ContactGeometry,
    params: PairParameters,
    force: wp.vec3,
    torque: wp.vec3,
    partner: Sphere,
):
    """Torque on the partner sphere j of a contact whose force and torque on i are ``force``, ``torque``
    (:func:`contact_response`): the tangential force acts at j's contact point, (R_j n) × F_t; the rolling torque
    is what the law's :class:`RollingReaction` says (minus i's, or the law on j's side)."""
    n = geometry.normal
    f_t = force - wp.dot(force, n) * n
    roll_j = rolling_reaction(params.laws.rolling, geometry, params, force, torque, partner)
    return wp.cross(n * geometry.partner_radius, f_t) + roll_j
