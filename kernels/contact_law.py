"""The contact model on the device: law selectors, per-pair parameters, and the one composed contact response.

Particle–particle, particle–plane and particle–mesh kernels all call :func:`contact_response` with the same
three arguments — the contact's :class:`ContactGeometry`, the :class:`PairParameters` read by
:func:`pair_parameters` from the model's per-world tables, and the contact's :class:`ContactHistory` — so every
contact kind obeys exactly the same physics. The laws compose as LIGGGHTS' sub-models do: a normal law, a
tangential law, a rolling law and cohesion, each a pure ``@wp.func`` in its own file.

Adding a law: write it in a new file, add its value to the enum below and a branch here, and give
:class:`warpdem.engine.contact_model.ContactModel` its damping mapping and contact time.
"""

import enum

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


@wp.struct
class ContactLaws:
    """The laws of a model (one for every world) and the time step."""

    normal: int
    """:class:`NormalLaw`."""
    tangential: int
    """:class:`TangentialLaw`."""
    rolling: int
    """:class:`RollingLaw`."""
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


@wp.func
def contact_response(geometry: ContactGeometry, params: PairParameters, history: ContactHistory):
    """Force and torque on body i from one contact, and the updated history.

    normal (Hertz or linear) − cohesion → tangential (Mindlin or linear, Coulomb-limited) → rolling (none,
    standard or EPSD). Returns (force on i [N], torque on i about its centre [N m], updated history).
    """
    n = geometry.normal
    v_n = wp.dot(geometry.relative_velocity, n)
    v_t = geometry.relative_velocity - v_n * n
    laws = params.laws
    f_n = float(0.0)
    s_n = float(0.0)
    if laws.normal == NormalLaw.LINEAR:
        f_n, s_n = linear_normal(geometry.overlap, v_n, laws.normal_stiffness, geometry.mass_eff, params.damping)
    else:
        f_n, s_n = hertz_normal(geometry.overlap, v_n, params.youngs, geometry.radius_eff, geometry.mass_eff,
                                params.damping)
    f_n = f_n - sjkr_cohesion(geometry.overlap, geometry.radius, geometry.partner_radius, params.cohesion)
    f_t = wp.vec3(0.0)
    t_spring = wp.vec3(0.0)
    if laws.tangential == TangentialLaw.LINEAR:
        f_t, t_spring = linear_tangential(history.tangential_spring, v_t, n, f_n,
                                          4.0 * params.shear / params.youngs * s_n, geometry.mass_eff,
                                          params.damping, params.sliding_friction, laws.dt)
    else:
        f_t, t_spring = mindlin_tangential(history.tangential_spring, v_t, n, geometry.overlap, f_n, params.shear,
                                           geometry.radius_eff, geometry.mass_eff, params.damping,
                                           params.sliding_friction, laws.dt)
    out = ContactHistory()
    out.tangential_spring = t_spring
    out.rolling_spring = history.rolling_spring
    force = f_t - f_n * n
    torque = wp.cross(n * geometry.radius, f_t)
    if laws.rolling == RollingLaw.STANDARD:
        torque = torque + rolling_standard(geometry.angular_velocity, f_n, geometry.radius,
                                           params.rolling_friction, geometry.inv_inertia, laws.dt)
    elif laws.rolling == RollingLaw.EPSD:
        t_roll, r_spring = rolling_epsd(history.rolling_spring, geometry.relative_angular_velocity, n, f_n, s_n,
                                        geometry.radius_eff, geometry.rolling_inertia, params.rolling_friction,
                                        laws.rolling_damping, laws.dt)
        torque = torque + t_roll
        out.rolling_spring = r_spring
    return force, torque, out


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
    is what j's own law gives — the opposite of i's for EPSD (a spring between the two), j's own spin for the
    standard law."""
    n = geometry.normal
    f_t = force - wp.dot(force, n) * n
    roll_j = wp.vec3(0.0)
    if params.laws.rolling == RollingLaw.STANDARD:
        roll_j = rolling_standard(partner.angular_velocity, -wp.dot(force, n), partner.radius,
                                  params.rolling_friction, partner.inv_inertia, params.laws.dt)
    elif params.laws.rolling == RollingLaw.EPSD:
        roll_j = wp.cross(n * geometry.radius, f_t) - torque
    return wp.cross(n * geometry.partner_radius, f_t) + roll_j
