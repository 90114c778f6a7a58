"""Tangential contact law: Mindlin no-slip with Coulomb limit and spring history (and the spring–dashpot with
Coulomb limit that every tangential law shares)."""

import warp as wp

from warpdem.kernels.normal_hertz import SQRT_5_6

wp.set_module_options({"enable_backward": False})


@wp.func
def rotate_into_plane(spring: wp.vec3, normal: wp.vec3):
    """Project a history spring onto the plane normal to ``normal`` keeping its length (the contact frame
    turns between steps; the stored displacement must stay tangential)."""
    length = wp.length(spring)
    projected = spring - wp.dot(spring, normal) * normal
    plen = wp.length(projected)
    if plen > 1.0e-30:
        return projected * (length / plen)
    return wp.vec3(0.0)


@wp.func
def coulomb_spring_dashpot(
    spring: wp.vec3,
    tangential_velocity: wp.vec3,
    normal: wp.vec3,
    stiffness: float,
    viscous: float,
    limit: float,
    dt: float,
):
    """Tangential spring–dashpot with history and a Coulomb limit, shared by the tangential laws.

    ξ ← rot(ξ) + v_t dt;  F_t = −k_t ξ − c_t v_t;  |F_t| ≤ limit (= μ_s F_n)

    ``spring`` ξ [m] is turned into the current tangent plane first. At the limit the force is scaled to it and
    the spring reset to match (ξ = −F_t / k_t), so sliding stores no extra elastic energy. ``stiffness`` k_t
    [N/m], ``viscous`` c_t [N s/m]. Returns (F_t [N] on the body, updated ξ [m]).
    """
    xi = rotate_into_plane(spring, normal) + tangential_velocity * dt
    force = -stiffness * xi - viscous * tangential_velocity
    magnitude = wp.length(force)
    if magnitude > limit:
        if magnitude > 0.0:
            force = force * (limit / magnitude)
        else:
            force = wp.vec3(0.0)
        if stiffness > 0.0:
            xi = -force / stiffness
    return force, xi


@wp.func
def mindlin_tangential(
    spring: wp.vec3,
    tangential_velocity: wp.vec3,
    normal: wp.vec3,
    overlap: float,
    normal_force: float,
    shear_eff: float,
    radius_eff: float,
    mass_eff: float,
    damping: float,
    friction: float,
    dt: float,
):
    """Mindlin no-slip tangential force with damping and the Coulomb limit (EDEM Hertz–Mindlin no-slip).

    S_t = 8 G* sqrt(R* δ);  F_t = −S_t ξ − 2 sqrt(5/6) |β| sqrt(S_t m*) v_t;  |F_t| ≤ μ_s F_n

    ``spring`` ξ [m] is the accumulated tangential displacement of the contact (history); it is first turned into
    the current tangent plane, then advanced by v_t dt. At the Coulomb limit the force is scaled to μ_s F_n and the
    spring is reset to match it (ξ = −F_t / S_t), so sliding stores no extra elastic energy.
    ``tangential_velocity`` v_t [m/s] is the velocity of the body's contact point relative to the partner's.
    Returns (F_t [N] on the body, updated ξ [m]).

    Reference: Mindlin (1949); Mindlin & Deresiewicz (1953); EDEM theory guide.
    """
    stiffness = 8.0 * shear_eff * wp.sqrt(radius_eff * overlap)
    viscous = 2.0 * SQRT_5_6 * damping * wp.sqrt(stiffness * mass_eff)
    limit = friction * wp.max(normal_force, 0.0)
    return coulomb_spring_dashpot(spring, tangential_velocity, normal, stiffness, viscous, limit, dt)
