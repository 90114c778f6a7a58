"""Particle–plane contacts: infinite analytic walls, per world, with the same contact law as particles."""

import warp as wp

from warpdem.kernels.contact_law import (
    ContactTables,
    ParticleModel,
    ParticleState,
    add_particle_result,
    contact_response,
    pair_parameters,
    read_sphere,
    wall_geometry,
)
from warpdem.kernels.contact_slots import (
    ContactSlots,
    acquire_slot,
    find_slot,
    pack_touched_slots,
    read_history,
    slot_address,
    write_history,
)

wp.set_module_options({"enable_backward": False})


@wp.struct
class Planes:
    """The analytic walls of a model; world w owns planes world_plane_start[w] .. world_plane_start[w+1]-1."""

    world_plane_start: wp.array(dtype=wp.int32)
    """Shape [world_count + 1]."""
    point: wp.array(dtype=wp.vec3)
    """A point on each plane [m], shape [plane_count]."""
    normal: wp.array(dtype=wp.vec3)
    """Unit normal towards the particles' side, shape [plane_count]."""
    velocity: wp.array(dtype=wp.vec3)
    """Velocity of the plane's surface [m/s], shape [plane_count]."""
    material: wp.array(dtype=wp.int32)
    """Material index, shape [plane_count]."""


@wp.func
def touches_a_plane(planes: Planes, world: int, x: wp.vec3, radius: float):
    """Whether a sphere of ``radius`` [m] at ``x`` [m] overlaps any plane of ``world``."""
    for p in range(planes.world_plane_start[world], planes.world_plane_start[world + 1]):
        if radius - wp.dot(x - planes.point[p], planes.normal[p]) > 0.0:
            return True
    return False


@wp.kernel
def particle_plane_contacts(
    # Model:
    particles: ParticleModel,
    contact: ContactTables,
    planes: Planes,
    # State in:
    particle_state_in: ParticleState,
    # Contacts in/out:
    slots: ContactSlots,
    # State in/out:
    particle_force_out: wp.array(dtype=wp.vec3),
    particle_torque_out: wp.array(dtype=wp.vec3),
    particle_contact_count_out: wp.array(dtype=wp.int32),
    overflow_out: wp.array(dtype=wp.int32),
    # Model:
    first: int,
    last: int,
):
    """Adds the force and torque of every plane of its world that particle i overlaps (:func:`contact_response`
    with the normal from the particle into the wall and the plane's surface velocity) to the particle–particle
    result; ``slots`` are keyed by plane index. [first, last): the particle range of this launch (a CPU thread's
    share; all particles on CUDA). An inactive particle does no work and writes nothing: activating a slot
    frees its wall slots (:func:`warpdem.kernels.insertion.write_sphere_slot`), so what it held before is never
    read again. A particle that touches no plane and held no wall contact (most of a bed) reads only its
    position, radius and world: the overlap test comes first (:func:`touches_a_plane`)."""
    i = first + wp.tid()
    if particle_state_in.active[i] == 0:
        return
    world = particles.world[i]
    if not touches_a_plane(planes, world, particle_state_in.q[i], particles.radius[i]):
        if slots.key[slot_address(slots, i, 0)] < 0:
            return  # no wall contact now or before: nothing to add, nothing to release
    touched = int(0)
    sphere = read_sphere(particles, particle_state_in, i)
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    count = int(0)
    for p in range(planes.world_plane_start[world], planes.world_plane_start[world + 1]):
        wall_n = planes.normal[p]
        overlap = sphere.radius - wp.dot(sphere.position - planes.point[p], wall_n)
        if overlap <= 0.0:
            continue
        slot, free = find_slot(slots, i, p)
        slot = acquire_slot(slots, i, slot, free, p, overflow_out)
        if slot < 0:
            continue
        touched = touched | (1 << slot)
        count += 1
        n = -wall_n
        v_rel = sphere.velocity + wp.cross(sphere.angular_velocity, n * sphere.radius) - planes.velocity[p]
        geometry = wall_geometry(n, overlap, v_rel, sphere, wp.vec3(0.0))
        params = pair_parameters(contact, sphere.world, sphere.material, planes.material[p])
        address = slot_address(slots, i, slot)
        f, t, history = contact_response(geometry, params, read_history(slots, address))
        write_history(slots, address, history)
        force = force + f
        torque = torque + t
    if count > 0:
        add_particle_result(particle_force_out, particle_torque_out, particle_contact_count_out, i, force, torque,
                            count)
    pack_touched_slots(slots, i, touched)


# -- launches ----------------------------------------------------------------------------------------------------
def launch_particle_plane_contacts(solver, key: str, *, particles: ParticleModel, contact: ContactTables,
                                   planes: Planes, particle_state_in: ParticleState, slots: ContactSlots,
                                   particle_force_out: wp.array, particle_torque_out: wp.array,
                                   particle_contact_count_out: wp.array, overflow_out: wp.array) -> None:
    """:func:`particle_plane_contacts` over the particle ranges, as the step's stage ``key`` (``solver.launch``)."""
    solver.launch(key, particle_plane_contacts, particle_force_out.shape[0], inputs=dict(
        particles=particles, contact=contact, planes=planes, particle_state_in=particle_state_in, slots=slots,
        particle_force_out=particle_force_out, particle_torque_out=particle_torque_out,
        particle_contact_count_out=particle_contact_count_out, overflow_out=overflow_out), split=True)
