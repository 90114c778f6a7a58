"""Linear spring–dashpot contact (Cundall & Strack 1979): normal and tangential springs of constant stiffness."""

import warp as wp

from warpdem.kernels.tangential_mindlin import coulomb_spring_dashpot

wp.set_module_options({"enable_backward": False})


@wp.func
def linear_normal(overlap: float, approach_speed: float, stiffness: float, mass_eff: float, damping: float):
    """Linear spring–dashpot normal force: F_n = k_n δ + 2 ζ sqrt(k_n m*) v_n.

    Args: overlap δ [m] (> 0), approach_speed v_n [m/s] (positive when the bodies approach), stiffness k_n [N/m],
    effective mass m* [kg], damping ratio ζ from :meth:`warpdem.engine.contact_model.ContactModel.damping`.
    Returns (F_n [N], repulsive; k_n [N/m], the normal tangent stiffness).

    The impact is a damped oscillator, so it has closed forms (the verification case): it lasts
    t_c = π / sqrt(k_n/m* − (c/2m*)²) and rebounds with e = exp(−ζπ / sqrt(1 − ζ²)). The force is not clamped at
    0 (the classical law, LIGGGHTS ``hooke`` without ``limitForce``): the end of the impact may pull weakly, and
    in exchange ζ(e) is exact and independent of speed.

    Reference: Cundall & Strack (1979), Géotechnique 29, 47; Schäfer, Dippel & Wolf (1996), J. Phys. I 6, 5.
    """
    viscous = 2.0 * damping * wp.sqrt(stiffness * mass_eff)
    return stiffness * overlap + viscous * approach_speed, stiffness


@wp.func
def linear_tangential(
    spring: wp.vec3,
    tangential_velocity: wp.vec3,
    normal: wp.vec3,
    normal_force: float,
    stiffness: float,
    mass_eff: float,
    damping: float,
    friction: float,
    dt: float,
):
    """Linear tangential spring–dashpot with history and the Coulomb limit:
    F_t = −k_t ξ − 2 ζ sqrt(k_t m*) v_t, |F_t| ≤ μ_s F_n (see :func:`coulomb_spring_dashpot`).

    ``stiffness`` k_t [N/m]; the contact model passes k_t = (4 G*/E*) k_n, the ratio S_t/S_n of Hertz–Mindlin
    (2(1 − ν)/(2 − ν) for like materials), so the law needs no parameter beyond k_n.
    Returns (F_t [N] on the body, updated ξ [m]).
    """
    viscous = 2.0 * damping * wp.sqrt(stiffness * mass_eff)
    limit = friction * wp.max(normal_force, 0.0)
    return coulomb_spring_dashpot(spring, tangential_velocity, normal, stiffness, viscous, limit, dt)
