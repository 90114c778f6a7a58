"""Watchdog stage: per-world scan for blow-ups (non-finite values, runaway speed, deep overlaps, kinetic energy)
and the deactivation of a failed world's particles. Launched once per check interval, not every step."""

import warp as wp

from warpdem.kernels.contact_law import ParticleModel, ParticleState
from warpdem.kernels.contact_slots import ContactSlots, slot_address
from warpdem.kernels.integrate import state_is_finite
from warpdem.kernels.plane_contacts import Planes

wp.set_module_options({"enable_backward": False})


@wp.struct
class WatchdogLimits:
    """What the watchdog counts as a blow-up."""

    speed_limit: float
    """Largest physical speed [m/s]."""
    overlap_fraction: float
    """Largest overlap, as a fraction of the smaller radius [-]."""


@wp.struct
class WatchdogFindings:
    """What the scan and the per-step track found, per world, shape [world_count] each: the lowest index of a
    particle seen non-finite, too fast or overlapping too deep (the particle count: none), the largest speed the
    track saw [m/s], and the scan's sums ½ m v² + ½ I ω² [J] and m [kg] (float64)."""

    first_nonfinite: wp.array(dtype=wp.int32)
    first_fast: wp.array(dtype=wp.int32)
    first_overlap: wp.array(dtype=wp.int32)
    max_speed: wp.array(dtype=float)
    kinetic_energy: wp.array(dtype=wp.float64)
    mass: wp.array(dtype=wp.float64)


@wp.func
def deep_overlap(particles: ParticleModel, planes: Planes, particle_state_in: ParticleState,
                 contact_slots_in: ContactSlots, overlap_fraction: float, i: int, w: int, x: wp.vec3):
    """Whether particle i (at x, world w) overlaps a partner of its contact slots by δ = R_i + R_j − |x_i − x_j|
    or a plane of its world by δ = R_i − (x_i − p)·n more than ``overlap_fraction`` × the smaller radius."""
    r = particles.radius[i]
    deep = bool(False)
    for k in range(contact_slots_in.count):
        j = contact_slots_in.key[slot_address(contact_slots_in, i, k)]
        if j >= 0:
            if particle_state_in.active[j] != 0:
                rj = particles.radius[j]
                delta = r + rj - wp.length(x - particle_state_in.q[j])
                if delta > overlap_fraction * wp.min(r, rj):
                    deep = True
    for p in range(planes.world_plane_start[w], planes.world_plane_start[w + 1]):
        delta = r - wp.dot(x - planes.point[p], planes.normal[p])
        if delta > overlap_fraction * r:
            deep = True
    return deep


@wp.kernel
def watchdog_scan(
    # Model:
    particles: ParticleModel,
    particle_mass: wp.array(dtype=float),
    planes: Planes,
    limits: WatchdogLimits,
    # State in:
    particle_state_in: ParticleState,
    contact_slots_in: ContactSlots,
    world_failed_in: wp.array(dtype=wp.int32),
    # State out (per world; particle indices start at the particle count = none):
    findings_out: WatchdogFindings,
):
    """For each active particle of a world not yet failed: flag a NaN/Inf in x, v or ω; a speed |v| above
    ``limits.speed_limit`` [m/s]; an overlap deeper than ``limits.overlap_fraction`` × the smaller radius
    (:func:`deep_overlap`). The lowest flagged index per world and check kind is kept (atomic min). Sums
    ½ m v² + ½ I ω² [J] and m [kg] per world in float64 (I = 1 / particles.inv_inertia)."""
    i = wp.tid()
    if particle_state_in.active[i] == 0:
        return
    w = particles.world[i]
    if world_failed_in[w] != 0:
        return
    x = particle_state_in.q[i]
    v = particle_state_in.qd[i]
    om = particle_state_in.omega[i]
    if not state_is_finite(x, v, om):
        wp.atomic_min(findings_out.first_nonfinite, w, i)
        return
    speed = wp.length(v)
    if speed > limits.speed_limit:
        wp.atomic_min(findings_out.first_fast, w, i)
    if deep_overlap(particles, planes, particle_state_in, contact_slots_in, limits.overlap_fraction, i, w, x):
        wp.atomic_min(findings_out.first_overlap, w, i)
    m = wp.float64(particle_mass[i])
    inertia = wp.float64(1.0) / wp.float64(particles.inv_inertia[i])
    e = wp.float64(0.5) * m * wp.float64(wp.dot(v, v)) + wp.float64(0.5) * inertia * wp.float64(wp.dot(om, om))
    wp.atomic_add(findings_out.kinetic_energy, w, e)
    wp.atomic_add(findings_out.mass, w, m)


def launch_watchdog_scan(device, *, particles: ParticleModel, particle_mass: wp.array, planes: Planes,
                         limits: WatchdogLimits, particle_state_in: ParticleState, contact_slots_in: ContactSlots,
                         world_failed_in: wp.array, findings_out: WatchdogFindings) -> None:
    """:func:`watchdog_scan`, one thread per particle, on ``device`` (between steps)."""
    wp.launch(watchdog_scan, particle_mass.shape[0],
              inputs=[particles, particle_mass, planes, limits, particle_state_in, contact_slots_in, world_failed_in,
                      findings_out], device=device)


@wp.kernel
def watchdog_track(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    speed_limit: float,
    # State in:
    particle_state_in: ParticleState,
    world_failed_in: wp.array(dtype=wp.int32),
    # State in/out:
    particle_was_active_out: wp.array(dtype=wp.int32),
    # State out (per world, kept until the next scan reads and resets them):
    findings_out: WatchdogFindings,
):
    """Every step, after integration (no host read): flag particles of healthy worlds that are non-finite or
    faster than ``speed_limit`` [m/s] — also those that left the domain in this step (active before, not
    now), so a particle blown out of the domain between two scans is still seen. Keeps the largest speed per
    world."""
    i = wp.tid()
    now = particle_state_in.active[i]
    was = particle_was_active_out[i]
    particle_was_active_out[i] = now
    if now == 0 and was == 0:
        return
    w = particle_world[i]
    if world_failed_in[w] != 0:
        return
    x = particle_state_in.q[i]
    v = particle_state_in.qd[i]
    om = particle_state_in.omega[i]
    if not state_is_finite(x, v, om):
        wp.atomic_min(findings_out.first_nonfinite, w, i)
        return
    speed = wp.length(v)
    if speed > speed_limit:
        wp.atomic_min(findings_out.first_fast, w, i)
        wp.atomic_max(findings_out.max_speed, w, speed)


def launch_watchdog_track(device, *, particle_world: wp.array, speed_limit: float, particle_state_in: ParticleState,
                          world_failed_in: wp.array, particle_was_active_out: wp.array,
                          findings_out: WatchdogFindings) -> None:
    """:func:`watchdog_track`, one thread per particle, on ``device``: a plain launch inside the step (graph
    capturable), not a recorded one, so it reads ``speed_limit`` [m/s] anew every step."""
    wp.launch(watchdog_track, particle_world.shape[0],
              inputs=[particle_world, float(speed_limit), particle_state_in, world_failed_in, particle_was_active_out,
                      findings_out], device=device)


@wp.kernel
def deactivate_failed_worlds(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    particle_body: wp.array(dtype=wp.int32),
    # State in:
    world_failed_in: wp.array(dtype=wp.int32),
    # State in/out:
    particle_active_out: wp.array(dtype=wp.int32),
    # State out:
    world_failed_count_out: wp.array(dtype=wp.int32),
):
    """Deactivate every active particle of a failed world; count the free spheres so removed per world
    (clumps are counted by :func:`deactivate_failed_clumps`)."""
    i = wp.tid()
    if particle_active_out[i] == 0:
        return
    w = particle_world[i]
    if world_failed_in[w] == 0:
        return
    particle_active_out[i] = 0
    if particle_body[i] < 0:
        wp.atomic_add(world_failed_count_out, w, 1)


def launch_deactivate_failed_worlds(device, *, particle_world: wp.array, particle_body: wp.array,
                                    world_failed_in: wp.array, particle_active_out: wp.array,
                                    world_failed_count_out: wp.array) -> None:
    """:func:`deactivate_failed_worlds`, one thread per particle, on ``device`` (between steps)."""
    wp.launch(deactivate_failed_worlds, particle_world.shape[0],
              inputs=[particle_world, particle_body, world_failed_in, particle_active_out, world_failed_count_out],
              device=device)


@wp.kernel
def deactivate_failed_clumps(
    # Model:
    clump_world: wp.array(dtype=wp.int32),
    # State in:
    world_failed_in: wp.array(dtype=wp.int32),
    # State in/out:
    clump_active_out: wp.array(dtype=wp.int32),
    # State out:
    world_failed_count_out: wp.array(dtype=wp.int32),
):
    """Deactivate the active clumps of a failed world and count them per world."""
    c = wp.tid()
    if clump_active_out[c] == 0:
        return
    w = clump_world[c]
    if world_failed_in[w] == 0:
        return
    clump_active_out[c] = 0
    wp.atomic_add(world_failed_count_out, w, 1)


def launch_deactivate_failed_clumps(device, *, clump_world: wp.array, world_failed_in: wp.array,
                                    clump_active_out: wp.array, world_failed_count_out: wp.array) -> None:
    """:func:`deactivate_failed_clumps`, one thread per clump, on ``device`` (between steps)."""
    wp.launch(deactivate_failed_clumps, clump_world.shape[0],
              inputs=[clump_world, world_failed_in, clump_active_out, world_failed_count_out], device=device)
