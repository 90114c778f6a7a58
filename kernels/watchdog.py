"""Watchdog stage: per-world scan for blow-ups (non-finite values, runaway speed, deep overlaps, kinetic energy)
and the deactivation of a failed world's particles. Launched once per check interval, not every step."""

import warp as wp

from warpdem.kernels.integrate import state_is_finite

wp.set_module_options({"enable_backward": False})


@wp.kernel
def watchdog_scan(
    # Model:
    particle_radius: wp.array(dtype=float),
    particle_mass: wp.array(dtype=float),
    particle_inv_inertia: wp.array(dtype=float),
    particle_world: wp.array(dtype=wp.int32),
    contact_slot_count: int,
    contact_particle_stride: int,
    contact_slot_stride: int,
    world_plane_start: wp.array(dtype=wp.int32),
    plane_point: wp.array(dtype=wp.vec3),
    plane_normal: wp.array(dtype=wp.vec3),
    speed_limit: float,
    overlap_fraction: float,
    # State in:
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    particle_active: wp.array(dtype=wp.int32),
    contact_partner: wp.array(dtype=wp.int32),
    world_failed: wp.array(dtype=wp.int32),
    # Out (per world; particle indices start at the particle count = none):
    world_first_nonfinite_out: wp.array(dtype=wp.int32),
    world_first_fast_out: wp.array(dtype=wp.int32),
    world_first_overlap_out: wp.array(dtype=wp.int32),
    world_kinetic_energy_out: wp.array(dtype=wp.float64),
    world_mass_out: wp.array(dtype=wp.float64),
):
    """For each active particle of a world not yet failed: flag a NaN/Inf in x, v or ω; a speed |v| above
    ``speed_limit`` [m/s]; an overlap δ = R_i + R_j − |x_i − x_j| (partners in the contact slots) or
    δ = R_i − (x_i − p)·n (the world's planes) above ``overlap_fraction`` × the smaller radius. The lowest
    flagged index per world and check kind is kept (atomic min). Sums ½ m v² + ½ I ω² [J] and m [kg] per world
    in float64 (I = 1 / particle_inv_inertia)."""
    i = wp.tid()
    if particle_active[i] == 0:
        return
    w = particle_world[i]
    if world_failed[w] != 0:
        return
    x = particle_q[i]
    v = particle_qd[i]
    om = particle_omega[i]
    if not state_is_finite(x, v, om):
        wp.atomic_min(world_first_nonfinite_out, w, i)
        return
    speed = wp.length(v)
    if speed > speed_limit:
        wp.atomic_min(world_first_fast_out, w, i)
    r = particle_radius[i]
    deep = int(0)
    for k in range(contact_slot_count):
        j = contact_partner[i * contact_particle_stride + k * contact_slot_stride]
        if j >= 0:
            if particle_active[j] != 0:
                rj = particle_radius[j]
                delta = r + rj - wp.length(x - particle_q[j])
                if delta > overlap_fraction * wp.min(r, rj):
                    deep = 1
    for p in range(world_plane_start[w], world_plane_start[w + 1]):
        delta = r - wp.dot(x - plane_point[p], plane_normal[p])
        if delta > overlap_fraction * r:
            deep = 1
    if deep != 0:
        wp.atomic_min(world_first_overlap_out, w, i)
    m = wp.float64(particle_mass[i])
    inertia = wp.float64(1.0) / wp.float64(particle_inv_inertia[i])
    e = wp.float64(0.5) * m * wp.float64(wp.dot(v, v)) + wp.float64(0.5) * inertia * wp.float64(wp.dot(om, om))
    wp.atomic_add(world_kinetic_energy_out, w, e)
    wp.atomic_add(world_mass_out, w, m)


@wp.kernel
def watchdog_track(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    speed_limit: float,
    # State in:
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    particle_active: wp.array(dtype=wp.int32),
    world_failed: wp.array(dtype=wp.int32),
    # State in/out:
    particle_was_active: wp.array(dtype=wp.int32),
    # Out (per world, kept until the next scan reads and resets them):
    world_first_nonfinite_out: wp.array(dtype=wp.int32),
    world_first_fast_out: wp.array(dtype=wp.int32),
    world_max_speed_out: wp.array(dtype=float),
):
    """Every step, after integration (no host read): flag particles of healthy worlds that are non-finite or
    faster than ``speed_limit`` [m/s] — also those that left the domain in this step (active before, not now),
    so a particle blown out of the domain between two scans is still seen. Keeps the largest speed per world."""
    i = wp.tid()
    now = particle_active[i]
    was = particle_was_active[i]
    particle_was_active[i] = now
    if now == 0 and was == 0:
        return
    w = particle_world[i]
    if world_failed[w] != 0:
        return
    x = particle_q[i]
    v = particle_qd[i]
    om = particle_omega[i]
    if not state_is_finite(x, v, om):
        wp.atomic_min(world_first_nonfinite_out, w, i)
        return
    speed = wp.length(v)
    if speed > speed_limit:
        wp.atomic_min(world_first_fast_out, w, i)
        wp.atomic_max(world_max_speed_out, w, speed)


@wp.kernel
def deactivate_failed_worlds(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    particle_body: wp.array(dtype=wp.int32),
    world_failed: wp.array(dtype=wp.int32),
    # State in/out:
    particle_active: wp.array(dtype=wp.int32),
    # Out:
    world_failed_count_out: wp.array(dtype=wp.int32),
):
    """Deactivate every active particle of a failed world; count the free spheres so removed per world
    (clumps are counted by :func:`deactivate_failed_clumps`)."""
    i = wp.tid()
    if particle_active[i] == 0:
        return
    w = particle_world[i]
    if world_failed[w] == 0:
        return
    particle_active[i] = 0
    if particle_body[i] < 0:
        wp.atomic_add(world_failed_count_out, w, 1)


@wp.kernel
def deactivate_failed_clumps(
    # Model:
    clump_world: wp.array(dtype=wp.int32),
    world_failed: wp.array(dtype=wp.int32),
    # State in/out:
    clump_active: wp.array(dtype=wp.int32),
    # Out:
    world_failed_count_out: wp.array(dtype=wp.int32),
):
    """Deactivate the active clumps of a failed world and count them per world."""
    c = wp.tid()
    if clump_active[c] == 0:
        return
    w = clump_world[c]
    if world_failed[w] == 0:
        return
    clump_active[c] = 0
    wp.atomic_add(world_failed_count_out, w, 1)
