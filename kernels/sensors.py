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
    # State out:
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


def launch_bin_grid_accumulate(device, *, grid_lo, cell_size, grid_shape, world_count: int, mass_is_inverse: int,
                               particle_position_in: wp.array, particle_mass_in: wp.array,
                               particle_world_in: wp.array, particle_active_in: wp.array, bin_mass_out: wp.array,
                               bin_count_out: wp.array) -> None:
    """:func:`bin_grid_accumulate`, one thread per particle, on ``device``; ``grid_lo`` and ``cell_size`` [m] and
    ``grid_shape`` (cells per axis) as 3 numbers each."""
    wp.launch(bin_grid_accumulate, particle_position_in.shape[0],
              inputs=[wp.vec3(*grid_lo), wp.vec3(*cell_size), wp.vec3i(*grid_shape), int(world_count),
                      int(mass_is_inverse), particle_position_in, particle_mass_in, particle_world_in,
                      particle_active_in, bin_mass_out, bin_count_out], device=device)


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


@wp.struct
class PlaneGateGeometry:
    """A rectangle in a plane: centre ``point`` [m], unit ``normal`` (the positive direction), in-plane unit axes
    ``u``, ``v`` and half-widths ``half_u``, ``half_v`` along them [m]."""

    point: wp.vec3
    normal: wp.vec3
    u: wp.vec3
    v: wp.vec3
    half_u: float
    half_v: float


@wp.kernel
def plane_gate_accumulate(
    # Model:
    gate: PlaneGateGeometry,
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
    """Mass [kg] and count of particles whose centre crossed a plane rectangle between two samples.

    The rectangle is ``gate`` (:class:`PlaneGateGeometry`). A particle active at both samples crosses in the positive
    direction when its signed distance goes from < 0 to >= 0, and the crossing point of the straight segment
    lies inside the rectangle. Outputs [world_count * 2]: index 2 w for positive, 2 w + 1 for negative crossings.
    """
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or particle_active_prev_in[tid] == 0 or not world_ok(w, world_count):
        return
    p0 = particle_position_prev_in[tid]
    p1 = particle_position_in[tid]
    s0 = wp.dot(p0 - gate.point, gate.normal)
    s1 = wp.dot(p1 - gate.point, gate.normal)
    side = crossing_side(s0 >= 0.0, s1 >= 0.0)
    if side < 0:
        return
    x = p0 + (p1 - p0) * (s0 / (s0 - s1)) - gate.point
    if wp.abs(wp.dot(x, gate.u)) > gate.half_u or wp.abs(wp.dot(x, gate.v)) > gate.half_v:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


@wp.struct
class CylinderGateGeometry:
    """A sector of a cylinder of ``radius`` [m] about the axis through ``point`` [m] along the unit ``axis``,
    spanning the axial coordinates (p − point)·axis in [axial_lo, axial_hi] [m] and the angles [angle_start,
    angle_start + angle_span] [rad] measured from the unit ``u`` towards the unit ``v`` (normal to the axis and
    to each other)."""

    point: wp.vec3
    axis: wp.vec3
    u: wp.vec3
    v: wp.vec3
    radius: float
    axial_lo: float
    axial_hi: float
    angle_start: float
    angle_span: float


@wp.kernel
def cylinder_gate_accumulate(
    # Model:
    gate: CylinderGateGeometry,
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

    The sector is ``gate`` (:class:`CylinderGateGeometry`). A particle active at both samples crosses outwards
    (index 2 w) when its distance from the axis goes from < gate.radius to >= gate.radius, inwards (2 w + 1) the other way; it
    counts when its crossing point lies in the axial span and the sector: the point of the straight segment
    between the samples where the distance from the axis, interpolated linearly, reaches the radius (first order
    in the step; a sample interval moves a granule a small fraction of the radius). Outputs [world_count * 2].
    """
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or particle_active_prev_in[tid] == 0 or not world_ok(w, world_count):
        return
    d0 = particle_position_prev_in[tid] - gate.point
    d1 = particle_position_in[tid] - gate.point
    r0 = wp.length(d0 - gate.axis * wp.dot(d0, gate.axis))
    r1 = wp.length(d1 - gate.axis * wp.dot(d1, gate.axis))
    side = crossing_side(r0 >= gate.radius, r1 >= gate.radius)
    if side < 0:
        return
    x = d0 + (d1 - d0) * ((gate.radius - r0) / (r1 - r0))
    a = wp.dot(x, gate.axis)
    if a < gate.axial_lo or a > gate.axial_hi:
        return
    phi = wp.atan2(wp.dot(x, gate.v), wp.dot(x, gate.u)) - gate.angle_start
    phi = phi - 2.0 * wp.pi * wp.floor(phi / (2.0 * wp.pi))  # in [0, 2 pi)
    if phi > gate.angle_span:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


@wp.func
def in_box(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> bool:
    return p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2] and p[0] < hi[0] and p[1] < hi[1] and p[2] < hi[2]


@wp.struct
class BoxGateGeometry:
    """The box [lo, hi) [m]."""

    lo: wp.vec3
    hi: wp.vec3


@wp.kernel
def box_gate_accumulate(
    # Model:
    gate: BoxGateGeometry,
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
    """Mass [kg] and count of particles whose centre entered (index 2 w) or left (2 w + 1) the box
    [gate.lo, gate.hi) between two samples. A particle activated inside the box since the last sample counts
    as entering; one deactivated is not counted. Outputs [world_count * 2]."""
    tid = wp.tid()
    w = particle_world_in[tid]
    if particle_active_in[tid] == 0 or not world_ok(w, world_count):
        return
    was_in = False
    if particle_active_prev_in[tid] != 0:
        was_in = in_box(particle_position_prev_in[tid], gate.lo, gate.hi)
    side = crossing_side(was_in, in_box(particle_position_in[tid], gate.lo, gate.hi))
    if side < 0:
        return
    gate_add(gate_mass_out, gate_count_out, w, side, particle_mass_in[tid], mass_is_inverse)


def launch_gate(device, kernel, gate, *, world_count: int, mass_is_inverse: int, particle_position_prev_in: wp.array,
                particle_active_prev_in: wp.array, particle_position_in: wp.array, particle_mass_in: wp.array,
                particle_world_in: wp.array, particle_active_in: wp.array, gate_mass_out: wp.array,
                gate_count_out: wp.array) -> None:
    """One of the gate kernels, which take the same parameters after their geometry ``gate``, one thread per
    particle, on ``device`` (the launches below name the kernel)."""
    wp.launch(kernel, particle_position_in.shape[0],
              inputs=[gate, int(world_count), int(mass_is_inverse), particle_position_prev_in, particle_active_prev_in,
                      particle_position_in, particle_mass_in, particle_world_in, particle_active_in, gate_mass_out,
                      gate_count_out], device=device)


def launch_plane_gate_accumulate(device, *, gate: PlaneGateGeometry, **sample) -> None:
    """:func:`plane_gate_accumulate` on ``device``; ``sample``: the keyword arguments of :func:`launch_gate`."""
    launch_gate(device, plane_gate_accumulate, gate, **sample)


def launch_cylinder_gate_accumulate(device, *, gate: CylinderGateGeometry, **sample) -> None:
    """:func:`cylinder_gate_accumulate` on ``device``; ``sample``: the keyword arguments of :func:`launch_gate`."""
    launch_gate(device, cylinder_gate_accumulate, gate, **sample)


def launch_box_gate_accumulate(device, *, gate: BoxGateGeometry, **sample) -> None:
    """:func:`box_gate_accumulate` on ``device``; ``sample``: the keyword arguments of :func:`launch_gate`."""
    launch_gate(device, box_gate_accumulate, gate, **sample)


@wp.kernel
def probe_gather(
    # Model:
    probe_particle: wp.array(dtype=wp.int32),
    # State in:
    particle_position_in: wp.array(dtype=wp.vec3),
    particle_velocity_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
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


def launch_probe_gather(device, *, probe_particle: wp.array, particle_position_in: wp.array,
                        particle_velocity_in: wp.array, particle_active_in: wp.array, probe_position_out: wp.array,
                        probe_velocity_out: wp.array, probe_active_out: wp.array) -> None:
    """:func:`probe_gather`, one thread per probed particle, on ``device``."""
    wp.launch(probe_gather, probe_particle.shape[0],
              inputs=[probe_particle, particle_position_in, particle_velocity_in, particle_active_in,
                      probe_position_out, probe_velocity_out, probe_active_out], device=device)


@wp.struct
class LandingGround:
    """Each world's ground: the plane z = height[w] [m] whose surface moves at −speed[w] ŷ [m/s] (shape
    [world_count], float64); a particle touches it when its lowest point is within ``tolerance`` [m]."""

    height: wp.array(dtype=wp.float64)
    speed: wp.array(dtype=wp.float64)
    tolerance: wp.float64


@wp.struct
class Landings:
    """Per particle slot, shape [particle_count]: whether it was ever active and its mass then [kg], whether it
    landed, and when [s], where in ground coordinates s = y + V t [m] and with what mass [kg] (float64)."""

    ever_active: wp.array(dtype=wp.int32)
    slot_mass: wp.array(dtype=wp.float64)
    landed: wp.array(dtype=wp.int32)
    time: wp.array(dtype=wp.float64)
    s: wp.array(dtype=wp.float64)
    mass: wp.array(dtype=wp.float64)


@wp.kernel
def record_landings(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    particle_radius: wp.array(dtype=float),
    particle_mass: wp.array(dtype=float),
    ground: LandingGround,
    time: wp.float64,
    previous_time: wp.float64,
    has_previous: int,
    # State in:
    particle_q_prev_in: wp.array(dtype=wp.vec3),
    particle_active_prev_in: wp.array(dtype=wp.int32),
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State in/out:
    landings_out: Landings,
):
    """First touch of each particle on its world's ground plane (:class:`LandingGround`), in ground coordinates
    s = y + V t [m]: a particle has landed when its lowest point is within ``ground.tolerance`` [m] of the
    ground. The touch (gap = 0) is placed on the chord through the previous and
    this sample (ballistic fall between them); one caught within the tolerance before touching is extrapolated,
    by at most one more interval. Also records each slot's mass [kg] when first seen active."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        return
    if landings_out.ever_active[i] == 0:
        landings_out.ever_active[i] = 1
        landings_out.slot_mass[i] = wp.float64(particle_mass[i])
    if landings_out.landed[i] != 0:
        return
    w = particle_world[i]
    zg = ground.height[w]
    r = wp.float64(particle_radius[i])
    q = particle_q_in[i]
    gap = wp.float64(q[2]) - r - zg
    if gap > ground.tolerance:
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
    landings_out.landed[i] = 1
    landings_out.time[i] = t_land
    landings_out.s[i] = y_land + ground.speed[w] * t_land
    landings_out.mass[i] = wp.float64(particle_mass[i])


def launch_record_landings(device, *, particle_world: wp.array, particle_radius: wp.array, particle_mass: wp.array,
                           ground: LandingGround, time: float, previous_time: float, has_previous: int,
                           particle_q_prev_in: wp.array, particle_active_prev_in: wp.array, particle_q_in: wp.array,
                           particle_active_in: wp.array, landings_out: Landings) -> None:
    """:func:`record_landings`, one thread per particle of ``particle_q_in``, on ``device`` (a host hook between
    steps); ``time`` and ``previous_time`` [s]."""
    wp.launch(record_landings, particle_q_in.shape[0],
              inputs=[particle_world, particle_radius, particle_mass, ground, wp.float64(time),
                      wp.float64(previous_time), int(has_previous), particle_q_prev_in, particle_active_prev_in,
                      particle_q_in, particle_active_in, landings_out], device=device)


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


def launch_count_active_particles(device, *, particle_active_in: wp.array, active_count_out: wp.array) -> None:
    """:func:`count_active_particles`, one thread per particle, on ``device``."""
    wp.launch(count_active_particles, particle_active_in.shape[0], inputs=[particle_active_in, active_count_out],
              device=device)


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


def launch_accumulate_sphere_steps(device, *, steps: int, active_count_in: wp.array,
                                   sphere_steps_out: wp.array) -> None:
    """:func:`accumulate_sphere_steps`, one thread, on ``device``."""
    wp.launch(accumulate_sphere_steps, 1, inputs=[int(steps), active_count_in, sphere_steps_out], device=device)
