"""Rigid multi-sphere clumps: gather member forces, integrate the body, move the members.

One thread per clump; the members of clump c are the contiguous particles
``clump_member_first[c] .. clump_member_first[c] + (clump_offset_start[c+1] - clump_offset_start[c]) - 1``, so
the gather needs no atomics.

Integration (one step of length h, forces F and torque T from the positions at the start of the step):

- translation, symplectic Euler like the free spheres: v ← v + (F/M + g) h, x ← x + v h;
- rotation, kick then drift: the body-frame angular momentum π gets the torque kick π ← π + Rᵀ(q) T h, then
  the torque-free motion is advanced by the symmetric splitting of the free-rotor Hamiltonian
  H = Σ_k π_k² / (2 I_k) into its three principal-axis parts, composed as
  R₁(h/2) R₂(h/2) R₃(h) R₂(h/2) R₁(h/2). Each part is solved exactly: about body axis e_k with angle
  θ = π_k h / I_k the orientation turns q ← q ⊗ exp(e_k θ / 2) and the body momentum turns the other way,
  π ← Rot(e_k, −θ) π, so the world angular momentum R(q) π is unchanged.

The splitting is symplectic and time-reversible: |π| and the world angular momentum are kept exactly (to
rounding) by every sub-step, and the kinetic energy error is O(h²) and bounded (no drift).
Reference: Dullweber, Leimkuhler & McLachlan (1997), "Symplectic splitting methods for rigid body molecular
dynamics", J. Chem. Phys. 107, 5840 (the "NO_SQUISH" scheme of Miller et al. (2002), J. Chem. Phys. 116, 8649,
is the same splitting in quaternion momenta).
"""

import warp as wp

from warpdem.kernels.contact_law import ParticleState
from warpdem.kernels.integrate import outside_domain

wp.set_module_options({"enable_backward": False})


@wp.func
def _turn_plane(a: float, b: float, theta: float):
    """(a, b) turned by −θ in their plane, as (a + (s b − h a), b − (s a + h b)) with s = sin θ and
    h = 1 − cos θ = 2 sin²(θ/2): adding a small, accurately computed change keeps the length unbiased in float32
    (cos θ itself rounds to 1 for small θ, and the length would then grow by θ²/2 every sub-step)."""
    s = wp.sin(theta)
    sh = wp.sin(0.5 * theta)
    h = 2.0 * sh * sh
    return a + (s * b - h * a), b - (s * a + h * b)


@wp.func
def _rotor_about_axis(q: wp.quat, momentum: wp.vec3, axis: int, inv_moment: float, h: float):
    """Exact flow of H_k = π_k² / (2 I_k) for time h about body axis k (0, 1 or 2).

    Returns (orientation q ⊗ exp(e_k θ/2), body momentum Rot(e_k, −θ) π) with θ = π_k h / I_k [rad].
    """
    i = (axis + 1) % 3
    j = (axis + 2) % 3
    theta = momentum[axis] * inv_moment * h
    e = wp.vec3(0.0)
    e[axis] = 1.0
    q_new = wp.mul(q, wp.quat_from_axis_angle(e, theta))
    a, b = _turn_plane(momentum[i], momentum[j], theta)
    momentum_new = wp.vec3(0.0)
    momentum_new[axis] = momentum[axis]
    momentum_new[i] = a
    momentum_new[j] = b
    return q_new, momentum_new


@wp.func
def free_rotor_step(q: wp.quat, momentum: wp.vec3, inv_moments: wp.vec3, h: float):
    """Torque-free rigid rotation over h [s] by the symmetric principal-axis splitting
    R₁(h/2) R₂(h/2) R₃(h) R₂(h/2) R₁(h/2) (Dullweber, Leimkuhler & McLachlan 1997).

    q: orientation body → world (x, y, z, w); momentum: body-frame angular momentum π [kg m²/s];
    inv_moments: 1 / principal moments [1/(kg m²)]. Returns (normalised q, π).
    """
    half = 0.5 * h
    q, momentum = _rotor_about_axis(q, momentum, 0, inv_moments[0], half)
    q, momentum = _rotor_about_axis(q, momentum, 1, inv_moments[1], half)
    q, momentum = _rotor_about_axis(q, momentum, 2, inv_moments[2], h)
    q, momentum = _rotor_about_axis(q, momentum, 1, inv_moments[1], half)
    q, momentum = _rotor_about_axis(q, momentum, 0, inv_moments[0], half)
    return wp.normalize(q), momentum


@wp.struct
class ClumpModel:
    """The static clump arrays (C = clump_count): clump c's members are the contiguous particles member_first[c]
    … member_first[c] + offset_start[c + 1] − offset_start[c] − 1, their body-frame offsets start at
    offset_start[c]."""

    member_first: wp.array(dtype=wp.int32)
    """Index of the first member particle, shape [C]."""
    offset_start: wp.array(dtype=wp.int32)
    """First member offset of each clump, shape [C + 1]."""
    member_offset: wp.array(dtype=wp.vec3)
    """Member centres in the principal body frame [m], shape [members]."""
    inv_mass: wp.array(dtype=float)
    """1 / M [1/kg], shape [C]."""
    inv_moments: wp.array(dtype=wp.vec3)
    """Inverse principal moments [1/(kg m²)], shape [C]."""
    world: wp.array(dtype=wp.int32)
    """World of each clump, shape [C]."""


@wp.struct
class ClumpState:
    """The dynamic clump arrays, shape [C] each."""

    position: wp.array(dtype=wp.vec3)
    """Centre of mass [m]."""
    orientation: wp.array(dtype=wp.quat)
    """Rotation principal body frame → world (x, y, z, w)."""
    velocity: wp.array(dtype=wp.vec3)
    """Velocity of the centre of mass [m/s]."""
    angular_momentum: wp.array(dtype=wp.vec3)
    """Angular momentum π in the body frame [kg m²/s]."""
    active: wp.array(dtype=wp.int32)
    """1 while the clump is in the domain."""


@wp.kernel
def integrate_clumps(
    # Model:
    clumps: ClumpModel,
    gravity: wp.vec3,
    domain_lower: wp.vec3,
    domain_upper: wp.vec3,
    dt: float,
    # State in:
    particle_force_in: wp.array(dtype=wp.vec3),
    particle_torque_in: wp.array(dtype=wp.vec3),
    # State in/out (the clumps, and their members' motion and active flags):
    clump_state_out: ClumpState,
    member_state_out: ParticleState,
    # State out:
    world_left_domain_out: wp.array(dtype=wp.int32),
):
    """Advance every active clump by dt [s] (scheme in the module docstring) and put its members at
    x + R(q) b_k with velocity v + ω × R(q) b_k and spin ω. A clump with any member centre outside the box
    [domain_lower, domain_upper] is deactivated with all its members and counted once for its world."""
    c = wp.tid()
    if clump_state_out.active[c] == 0:
        return
    first = clumps.member_first[c]
    o0 = clumps.offset_start[c]
    count = clumps.offset_start[c + 1] - o0
    x = clump_state_out.position[c]
    q = clump_state_out.orientation[c]

    # gather: total force, and torque about the centre of mass Σ (r_k − x) × F_k + τ_k
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    for k in range(count):
        i = first + k
        f = particle_force_in[i]
        force = force + f
        torque = torque + wp.cross(member_state_out.q[i] - x, f) + particle_torque_in[i]

    v = clump_state_out.velocity[c] + (force * clumps.inv_mass[c] + gravity) * dt
    x = x + v * dt
    inv_moments = clumps.inv_moments[c]
    momentum = clump_state_out.angular_momentum[c] + wp.quat_rotate_inv(q, torque) * dt
    q, momentum = free_rotor_step(q, momentum, inv_moments, dt)
    omega = wp.quat_rotate(q, wp.cw_mul(momentum, inv_moments))

    clump_state_out.position[c] = x
    clump_state_out.velocity[c] = v
    clump_state_out.orientation[c] = q
    clump_state_out.angular_momentum[c] = momentum

    outside = bool(False)
    for k in range(count):
        i = first + k
        r = wp.quat_rotate(q, clumps.member_offset[o0 + k])
        p = x + r
        member_state_out.q[i] = p
        member_state_out.qd[i] = v + wp.cross(omega, r)
        member_state_out.omega[i] = omega
        if outside_domain(p, domain_lower, domain_upper):
            outside = True
    if outside:
        clump_state_out.active[c] = 0
        for k in range(count):
            member_state_out.active[first + k] = 0
        wp.atomic_add(world_left_domain_out, clumps.world[c], 1)


def launch_integrate_clumps(solver, key: str, *, clumps: ClumpModel, gravity, domain_lower, domain_upper, dt: float,
                            particle_force_in: wp.array, particle_torque_in: wp.array, clump_state_out: ClumpState,
                            member_state_out: ParticleState, world_left_domain_out: wp.array) -> None:
    """:func:`integrate_clumps`, one thread per clump of ``clumps``, as the step's stage ``key``
    (``solver.launch``: recorded, graph capturable); ``gravity`` [m/s²] and the domain corners [m] as 3 numbers,
    ``dt`` [s]."""
    solver.launch(key, integrate_clumps, clumps.inv_mass.shape[0],
                  inputs=[clumps, wp.vec3(*gravity), wp.vec3(*domain_lower), wp.vec3(*domain_upper), float(dt),
                          particle_force_in, particle_torque_in, clump_state_out, member_state_out,
                          world_left_domain_out])
