"""Normal contact law: Hertz with EDEM's viscous damping."""

import warp as wp

wp.set_module_options({"enable_backward": False})

SQRT_5_6 = wp.constant(0.9128709291752769)  # sqrt(5/6)


@wp.func
def hertz_normal(
    overlap: float,
    approach_speed: float,
    youngs_eff: float,
    radius_eff: float,
    mass_eff: float,
    damping: float,
):
    """Hertz normal force with velocity damping (EDEM Hertz–Mindlin no-slip).

    F_n = 4/3 E* sqrt(R*) δ^1.5 + 2 sqrt(5/6) |β| sqrt(S_n m*) v_n,   S_n = 2 E* sqrt(R* δ)

    Args: overlap δ [m] (> 0), approach_speed v_n [m/s] (positive when the bodies approach), effective Young's
    modulus E* [Pa], effective radius R* [m], effective mass m* [kg], damping |β| from
    :meth:`warpdem.engine.contact_model.ContactModel.damping` (which makes the restitution exactly e).
    Returns (F_n ≥ 0 [N], repulsive; S_n [N/m], the normal tangent stiffness).

    References: Hertz (1882); Tsuji, Tanaka & Ishida (1992) for the δ^¼ damping; the sqrt(5/6) factor as in the
    EDEM theory guide. The force is not allowed to pull (max with 0); ``hertz_damping_ratio`` accounts for that.
    """
    a = wp.sqrt(radius_eff * overlap)
    stiffness = 2.0 * youngs_eff * a
    elastic = (4.0 / 3.0) * youngs_eff * a * overlap
    viscous = 2.0 * SQRT_5_6 * damping * wp.sqrt(stiffness * mass_eff) * approach_speed
    return wp.max(elastic + viscous, 0.0), stiffness
