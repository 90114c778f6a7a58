"""Sensor stage: grid bin groups, flow gates (plane, cylinder sector and box) and particle probes, per world.

All kernels read plain particle arrays (position wp.vec3 [n], mass or inverse mass float [n], world int32 [n],
active flag int32 [n]) and accumulate into per-world float64 totals with atomics, so results do not depend on
the particle order beyond round-off. A particle counts by its centre. Inverse mass 0 (an immovable particle)
counts as mass 0.
"""

import warp as wp


@wp.func
def particle_mass_of(value: float, mass_is_inverse: int) -> wp.float64:
    """Mass [kg] from the stored value: the mass itself, or its inverse when ``mass_is_inverse`` is 1."""
    if mass_is_inverse == 0:
        return wp.float64(value)
    if value > 0.0:
        return wp.float64(1.0) / wp.float64(value)
    return wp.float64(0.0)


@wp.func
def world_ok(world: int, world_count: int) -> bool:
    return world >= 0 and world < world_count


@wp.kernel
def bin_grid_accumulate(
    # Model:
    grid_lo: wp.vec3,
    cell_size: wp.vec3,
    grid_shape: wp.vec3i,
    world_count: int,
    mass_is_inverse: int,
    # State in:
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_mass_in: wp.array(dtype=float),
    particle_world_in: wp.array(dtype=wp.int32),
    particle_active_in: wp.array(dtype=wp.int32),
    # Data out:
    bin_mass_out: wp.array(dtype=wp.float64),
    bin_count_out: wp.array(dtype=wp.int32),
):
    """Mass [kg] and count of the active particles whose centre lies in each cell of an axis-aligned box grid.

    Cell (ix, iy, iz) spans grid_lo + (i, i + 1) * cell_size per axis (lower face included). Outputs are
    flattened [world_count * nx * ny * nz] in (world, ix, iy, iz) C order and must be zeroed by the caller.
    """
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or not world_ok(w, world_count):
        return
    p = particle_position_in[tid]
    ix = int(wp.floor((p[0] - grid_lo[0]) / cell_size[0]))
    iy = int(wp.floor((p[1] - grid_lo[1]) / cell_size[1]))
    iz = int(wp.floor((p[2] - grid_lo[2]) / cell_size[2]))
    if ix < 0 or iy < 0 or iz < 0 or ix >= grid_shape[0] or iy >= grid_shape[1] or iz >= grid_shape[2]:
        return
    cell = ((w * grid_shape[0] + ix) * grid_shape[1] + iy) * grid_shape[2] + iz
    wp.atomic_add(bin_mass_out, cell, particle_mass_of(particle_mass_in[tid], mass_is_inverse))
    wp.atomic_add(bin_count_out, cell, 1)


@wp.func
def crossing_side(was_in: bool, now_in: bool) -> int:
    """0 when a particle came in (or crossed in the positive direction), 1 when it went out, -1 otherwise."""
    if now_in and not was_in:
        return 0
    if was_in and not now_in:
        return 1
    return -1


@wp.func
def gate_add(
    gate_mass_out: wp.array(dtype=wp.float64),
    gate_count_out: wp.array(dtype=wp.int32),
    world: int,
    side: int,
    mass_value: float,
    mass_is_inverse: int,
):
    wp.atomic_add(gate_mass_out, 2 * world + side, particle_mass_of(mass_value, mass_is_inverse))
    wp.atomic_add(gate_count_out, 2 * world + side, 1)


@wp.kernel
def plane_gate_accumulate(
    # Model:
    gate_point: wp.vec3,
    gate_normal: wp.vec3,
    gate_u: wp.vec3,
    gate_v: wp.vec3,
    gate_half_u: float,
    gate_half_v: float,
    world_count: int,
    mass_is_inverse: int,
    # State in:
    particle_position_prev_in: wp.array(dtype=wp.vec3),
    particle_active_prev_in: wp.array(dtype=wp.int32),
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_mass_in: wp.array(dtype=float),
    particle_world_in: wp.array(dtype=wp.int32),
    particle_active_in: wp.array(dtype=wp.int32),
    # Data out:
    gate_mass_out: wp.array(dtype=wp.float64),
    gate_count_out: wp.array(dtype=wp.int32),
):
    """Mass [kg] and count of particles whose centre crossed a plane rectangle between two samples.

    The rectangle has centre gate_point, unit normal gate_normal and in-plane unit axes gate_u, gate_v with
    half-widths gate_half_u, gate_half_v [m]. A particle active at both samples crosses in the positive
    direction when its signed distance goes from < 0 to >= 0, and the crossing point of the straight segment
    lies inside the rectangle. Outputs [world_count * 2]: index 2 w for positive, 2 w + 1 for negative crossings.
    """
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or particle_active_prev_in[tid] == 0 or not world_ok(w, world_count):
        return
    p0 = particle_position_prev_in[tid]
    p1 = particle_position_in[tid]
    s0 = wp.dot(p0 - gate_point, gate_normal)
    s1 = wp.dot(p1 - gate_point, gate_normal)
    side = crossing_side(s0 >= 0.0, s1 >= 0.0)
    if side < 0:
        return
    x = p0 + (p1 - p0) * (s0 / (s0 - s1)) - gate_point
    if wp.abs(wp.dot(x, gate_u)) > gate_half_u or wp.abs(wp.dot(x, gate_v)) > gate_half_v:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


@wp.kernel
def cylinder_gate_accumulate(
    # Model:
    gate_point: wp.vec3,
    gate_axis: wp.vec3,
    gate_u: wp.vec3,
    gate_v: wp.vec3,
    gate_radius: float,
    gate_axial_lo: float,
    gate_axial_hi: float,
    gate_angle_start: float,
    gate_angle_span: float,
    world_count: int,
    mass_is_inverse: int,
    # State in:
    particle_position_prev_in: wp.array(dtype=wp.vec3),
    particle_active_prev_in: wp.array(dtype=wp.int32),
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_mass_in: wp.array(dtype=float),
    particle_world_in: wp.array(dtype=wp.int32),
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
    gate_mass_out: wp.array(dtype=wp.float64),
    gate_count_out: wp.array(dtype=wp.int32),
):
    """Mass [kg] and count of particles whose centre crossed a cylinder sector between two samples.

    The cylinder has radius gate_radius [m] about the axis through gate_point along the unit gate_axis; it spans
    axial coordinates (p - gate_point) . gate_axis in [gate_axial_lo, gate_axial_hi] [m] and the angles
    [gate_angle_start, gate_angle_start + gate_angle_span] [rad] measured from gate_u towards gate_v (unit,
    normal to the axis and to each other). A particle active at both samples crosses outwards (index 2 w) when
    its distance from the axis goes from < gate_radius to >= gate_radius, inwards (2 w + 1) the other way; it
    counts when its crossing point lies in the axial span and the sector: the point of the straight segment
    between the samples where the distance from the axis, interpolated linearly, reaches the radius (first order
    in the step; a sample interval moves a granule a small fraction of the radius). Outputs [world_count * 2].
    """
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or particle_active_prev_in[tid] == 0 or not world_ok(w, world_count):
        return
    d0 = particle_position_prev_in[tid] - gate_point
    d1 = particle_position_in[tid] - gate_point
    r0 = wp.length(d0 - gate_axis * wp.dot(d0, gate_axis))
    r1 = wp.length(d1 - gate_axis * wp.dot(d1, gate_axis))
    side = crossing_side(r0 >= gate_radius, r1 >= gate_radius)
    if side < 0:
        return
    x = d0 + (d1 - d0) * ((gate_radius - r0) / (r1 - r0))
    a = wp.dot(x, gate_axis)
    if a < gate_axial_lo or a > gate_axial_hi:
        return
    phi = wp.atan2(wp.dot(x, gate_v), wp.dot(x, gate_u)) - gate_angle_start
    phi = phi - 2.0 * wp.pi * wp.floor(phi / (2.0 * wp.pi))  # in [0, 2 pi)
    if phi > gate_angle_span:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


@wp.func
def in_box(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> bool:
    return p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2] and p[0] < hi[0] and p[1] < hi[1] and p[2] < hi[2]


@wp.kernel
def box_gate_accumulate(
    # Model:
    box_lo: wp.vec3,
    box_hi: wp.vec3,
    world_count: int,
    mass_is_inverse: int,
    # State in:
    particle_position_prev_in: wp.array(dtype=wp.vec3),
    particle_active_prev_in: wp.array(dtype=wp.int32),
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_mass_in: wp.array(dtype=float),
    particle_world_in: wp.array(dtype=wp.int32),
    particle_active_in: wp.array(dtype=wp.int32),
    # Data out:
    gate_mass_out: wp.array(dtype=wp.float64),
    gate_count_out: wp.array(dtype=wp.int32),
):
    """Mass [kg] and count of particles whose centre entered (index 2 w) or left (2 w + 1) the box
    [box_lo, box_hi) between two samples. A particle activated inside the box since the last sample counts
    as entering; one deactivated is not counted. Outputs [world_count * 2]."""
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or not world_ok(w, world_count):
        return
    was_in = False
    if particle_active_prev_in[tid] != 0:
        was_in = in_box(particle_position_prev_in[tid], box_lo, box_hi)
    side = crossing_side(was_in, in_box(particle_position_in[tid], box_lo, box_hi))
    if side < 0:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


@wp.kernel
def probe_gather(
    # Model:
    probe_particle: wp.array(dtype=wp.int32),
    # State in:
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_velocity_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # Data out:
    probe_position_out: wp.array(dtype=wp.vec3),
    probe_velocity_out: wp.array(dtype=wp.vec3),
    probe_active_out: wp.array(dtype=wp.int32),
):
    """Copy position [m], velocity [m/s] and active flag of the probed particle ids, shapes [k]."""
    i = wp.tid()
    j = probe_particle[i]
    probe_position_out[i] = particle_position_in[j]
    probe_velocity_out[i] = particle_velocity_in[j]
    probe_active_out[i] = particle_active_in[j]


@wp.kernel
def record_landings(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    particle_radius: wp.array(dtype=float),
    particle_mass: wp.array(dtype=float),
    ground_height: wp.array(dtype=wp.float64),
    ground_speed: wp.array(dtype=wp.float64),
    tolerance: wp.float64,
    time: wp.float64,
    previous_time: wp.float64,
    has_previous: int,
    # State in:
    particle_q_prev_in: wp.array(dtype=wp.vec3),
    particle_active_prev_in: wp.array(dtype=wp.int32),
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
    ever_active_out: wp.array(dtype=wp.int32),
    slot_mass_out: wp.array(dtype=wp.float64),
    landed_out: wp.array(dtype=wp.int32),
    landing_time_out: wp.array(dtype=wp.float64),
    landing_s_out: wp.array(dtype=wp.float64),
    landing_mass_out: wp.array(dtype=wp.float64),
):
    """First touch of each particle on its world's ground plane z = ground_height[w] (surface moving at
    -ground_speed[w] ŷ), in ground coordinates s = y + V t [m]: a particle has landed when its lowest point is
    within ``tolerance`` [m] of the ground. The touch (gap = 0) is placed on the chord through the previous and
    this sample (ballistic fall between them); one caught within the tolerance before touching is extrapolated,
    by at most one more interval. Also records each slot's mass [kg] when first seen active."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        return
    if ever_active_out[i] == 0:
        ever_active_out[i] = 1
        slot_mass_out[i] = wp.float64(particle_mass[i])
    if landed_out[i] != 0:
        return
    w = particle_world[i]
    zg = ground_height[w]
    r = wp.float64(particle_radius[i])
    q = particle_q_in[i]
    gap = wp.float64(q[2]) - r - zg
    if gap > tolerance:
        return
    t_land = time
    y_land = wp.float64(q[1])
    if has_previous != 0 and particle_active_prev_in[i] != 0:
        p = particle_q_prev_in[i]
        prev_gap = wp.float64(p[2]) - r - zg
        f = wp.float64(1.0)
        if prev_gap > gap:
            f = wp.clamp(prev_gap / (prev_gap - gap), wp.float64(0.0), wp.float64(2.0))
        t_land = previous_time + f * (time - previous_time)
        y_land = wp.float64(p[1]) + f * (wp.float64(q[1]) - wp.float64(p[1]))
    landed_out[i] = 1
    landing_time_out[i] = t_land
    landing_s_out[i] = y_land + ground_speed[w] * t_land
    landing_mass_out[i] = wp.float64(particle_mass[i])


@wp.kernel
def count_active_particles(
    # State in:
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
    active_count_out: wp.array(dtype=wp.int32),
):
    """Active particles [1] (zeroed by the caller)."""
    if particle_active_in[wp.tid()] != 0:
        wp.atomic_add(active_count_out, 0, 1)


@wp.kernel
def accumulate_sphere_steps(
    # Model:
    steps: int,
    # State in:
    active_count_in: wp.array(dtype=wp.int32),
    # State out:
    sphere_steps_out: wp.array(dtype=wp.float64),
):
    """Add active particles × steps to the running sphere-step sum [1] (one thread; float64 is exact to 2^53)."""
    sphere_steps_out[0] = sphere_steps_out[0] + wp.float64(active_count_in[0]) * wp.float64(steps)
