"""Integration: gravity and symplectic (semi-implicit) Euler for spheres; particles leaving the domain."""

import warp as wp

from warpdem.kernels.contact_law import ParticleModel

wp.set_module_options({"enable_backward": False})


@wp.func
def state_is_finite(x: wp.vec3, v: wp.vec3, w: wp.vec3):
    """Whether position, velocity and spin are all finite (one sum: any NaN or Inf makes it non-finite)."""
    return wp.isfinite(x[0] + x[1] + x[2] + v[0] + v[1] + v[2] + w[0] + w[1] + w[2])


@wp.func
def outside_domain(x: wp.vec3, domain_lower: wp.vec3, domain_upper: wp.vec3):
    """Whether the point x lies outside the box [domain_lower, domain_upper] (spheres and clump members)."""
    outside = False
    for a in range(3):
        if x[a] < domain_lower[a] or x[a] > domain_upper[a]:
            outside = True
    return outside


@wp.struct
class Integrator:
    """What the integration of a step reads besides the particles: the time step, gravity and the domain box
    outside which a particle is deactivated."""

    dt: float
    """Time step [s]."""
    gravity: wp.vec3
    """[m/s²]."""
    domain_lower: wp.vec3
    """Lower corner of the domain box [m]."""
    domain_upper: wp.vec3
    """Upper corner of the domain box [m]."""


@wp.kernel
def integrate_spheres(
    # Model:
    particles: ParticleModel,
    particle_body: wp.array(dtype=wp.int32),
    integrator: Integrator,
    # State in:
    particle_force_in: wp.array(dtype=wp.vec3),
    particle_torque_in: wp.array(dtype=wp.vec3),
    # State in/out:
    particle_q_out: wp.array(dtype=wp.vec3),
    particle_qd_out: wp.array(dtype=wp.vec3),
    particle_omega_out: wp.array(dtype=wp.vec3),
    particle_active_out: wp.array(dtype=wp.int32),
    # State out:
    world_left_domain_out: wp.array(dtype=wp.int32),
):
    """v ← v + (F/m + g) dt;  x ← x + v dt;  ω ← ω + τ/I dt (sphere: isotropic inertia). A particle whose
    centre leaves the box [domain_lower, domain_upper] is deactivated and counted for its world. Clump members
    (body ≥ 0) are moved by the clump stage instead."""
    i = wp.tid()
    if particle_active_out[i] == 0 or particle_body[i] >= 0:
        return
    dt = integrator.dt
    v = particle_qd_out[i] + (particle_force_in[i] * particles.inv_mass[i] + integrator.gravity) * dt
    x = particle_q_out[i] + v * dt
    particle_qd_out[i] = v
    particle_q_out[i] = x
    particle_omega_out[i] = particle_omega_out[i] + particle_torque_in[i] * (particles.inv_inertia[i] * dt)
    if outside_domain(x, integrator.domain_lower, integrator.domain_upper):
        particle_active_out[i] = 0
        wp.atomic_add(world_left_domain_out, particles.world[i], 1)


@wp.kernel
def find_invalid_particles(
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_qd_in: wp.array(dtype=wp.vec3),
    particle_omega_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
    first_invalid_out: wp.array(dtype=wp.int32),
):
    """Lowest index of an active particle with a NaN or Inf in position, velocity or spin (stays at the initial
    value, the particle count, when all are finite)."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        return
    if not state_is_finite(particle_q_in[i], particle_qd_in[i], particle_omega_in[i]):
        wp.atomic_min(first_invalid_out, 0, i)


# -- launches ----------------------------------------------------------------------------------------------------
def launch_integrate_spheres(solver, key: str, *, particles: ParticleModel, particle_body: wp.array,
                             integrator: Integrator, particle_force_in: wp.array, particle_torque_in: wp.array,
                             particle_q_out: wp.array, particle_qd_out: wp.array, particle_omega_out: wp.array,
                             particle_active_out: wp.array, world_left_domain_out: wp.array) -> None:
    """:func:`integrate_spheres`, one thread per particle, as the step's stage ``key`` (``solver.launch``)."""
    solver.launch(key, integrate_spheres, particle_q_out.shape[0], inputs=dict(
        particles=particles, particle_body=particle_body, integrator=integrator,
        particle_force_in=particle_force_in, particle_torque_in=particle_torque_in, particle_q_out=particle_q_out,
        particle_qd_out=particle_qd_out, particle_omega_out=particle_omega_out,
        particle_active_out=particle_active_out, world_left_domain_out=world_left_domain_out))


def launch_find_invalid_particles(device, *, particle_q_in: wp.array, particle_qd_in: wp.array,
                                  particle_omega_in: wp.array, particle_active_in: wp.array,
                                  first_invalid_out: wp.array) -> None:
    """:func:`find_invalid_particles` on ``device``, one thread per particle (a host check between launches,
    never inside the step)."""
    wp.launch(find_invalid_particles, particle_q_in.shape[0], device=device,
              inputs=[particle_q_in, particle_qd_in, particle_omega_in, particle_active_in, first_invalid_out])
