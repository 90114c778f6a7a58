"""Air drag on free-falling particles (an effect of the gap-diagnosis library, off unless added).

Quadratic (Newton-regime) drag of a sphere in still air:  F = −½ ρ_air C_d π R² |v| v.
For a 4.3 mm fertilizer granule falling at 1–3 m/s the particle Reynolds number Re = ρ v d / μ is 300–900,
where C_d of a sphere is 0.5–0.7 (Clift, Grace & Weber 1978, standard drag curve) and irregular granules sit
higher; the effect carries C_d per world so a prior sweep is one batch.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def add_air_drag(
    # Model:
    particle_radius: wp.array(dtype=float),
    particle_world: wp.array(dtype=wp.int32),
    world_drag_coefficient: wp.array(dtype=float),
    air_density: float,
    # State in:
    particle_qd_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State in/out:
    particle_force_out: wp.array(dtype=wp.vec3),
):
    """particle_force += −½ ρ_air C_d[world] π R² |v| v  [N]; shapes [particle_count] (C_d: [world_count]).
    Clump members each feel the drag of their own sphere (the clump stage sums the member forces)."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        return
    cd = world_drag_coefficient[particle_world[i]]
    if cd <= 0.0:
        return
    v = particle_qd_in[i]
    r = particle_radius[i]
    particle_force_out[i] = particle_force_out[i] - (0.5 * air_density * cd * 3.141592653589793 * r * r * wp.length(v)) * v


def launch_add_air_drag(solver, key: str, *, particle_radius: wp.array, particle_world: wp.array,
                        world_drag_coefficient: wp.array, air_density: float, particle_qd_in: wp.array,
                        particle_active_in: wp.array, particle_force_out: wp.array) -> None:
    """:func:`add_air_drag`, one thread per particle, as the step's stage ``key`` (``solver.launch``: recorded,
    graph capturable); ``air_density`` [kg/m³]."""
    solver.launch(key, add_air_drag, particle_radius.shape[0],
                  inputs=[particle_radius, particle_world, world_drag_coefficient, float(air_density),
                          particle_qd_in, particle_active_in, particle_force_out])
