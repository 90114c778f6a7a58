"""Particle–particle contacts in two kernels: find the touching pairs and keep their history slots, then
compute the forces slot by slot (each particle gathers its own result on CUDA; on the CPU each pair is computed
once, :func:`particle_particle_forces`).

Every particle owns ``slots.count`` contact slots keyed by partner id (:mod:`warpdem.kernels.contact_slots`),
packed: its partners fill its first slots, so the force kernel walks only as many slots as it has partners.
Each side of a pair computes the same contact with mirrored vectors, so the two forces are equal and opposite to
rounding. More contacts than slots increments ``overflow_out``: the host turns that into an
error; a contact is never dropped silently.

Why two kernels: the grid search (27 cells) and the contact law in one kernel needed 255 registers and spilled on
sm_90, which starved the GPU of warps. Split, each is light, and the force kernel loops over known partners.

Neighbour skin (a Verlet list kept in the slots): with ``skin`` > 0 the slots hold every partner closer than
R_i + R_j + skin, and the grid search runs only when some particle has moved more than skin / 2 since the last
search (:func:`flag_neighbor_search`), as LIGGGHTS' ``neigh_modify check yes`` does. A slot whose partner is in
the skin but not touching carries no history (zeroed each step it does not touch).
"""

import warp as wp

from warpdem.kernels.broadphase import CellGrid, cell_coord, cell_hash
from warpdem.kernels.contact_law import (
    ContactTables,
    ParticleModel,
    ParticleState,
    contact_response,
    pair_parameters,
    reaction_torque,
    read_sphere,
    sphere_geometry,
)
from warpdem.kernels.contact_slots import (
    ContactSlots,
    acquire_slot,
    clear_history,
    find_slot,
    pack_touched_slots,
    read_history,
    slot_address,
    write_history,
)

wp.set_module_options({"enable_backward": False})


@wp.kernel
def update_contact_slots(
    # Model:
    particles: ParticleModel,
    particle_body: wp.array(dtype=wp.int32),
    skin: float,
    # State in:
    grid_in: CellGrid,
    world_search_flag_in: wp.array(dtype=wp.int32),
    particle_state_in: ParticleState,
    # Contacts in/out:
    slots: ContactSlots,
    # State out:
    neighbor_reference_q_out: wp.array(dtype=wp.vec3),
    overflow_out: wp.array(dtype=wp.int32),
    # Model:
    first: int,
    last: int,
):
    """Narrow phase and history bookkeeping: every partner closer than R_i + R_j + ``skin`` [m] (same world, not
    the same clump: ``particle_body``) gets a slot; slots of partners that left are freed, the list stays packed
    (:func:`pack_touched_slots`). Only worlds whose ``world_search_flag_in`` is set are searched: the others keep
    their lists, so a world's search times, hence its slot order and float summation order, do not depend on the
    other worlds of its batch. [first, last): the particle range of this launch (a CPU thread's share; all
    particles on CUDA)."""
    i = first + wp.tid()
    world = particles.world[i]
    if world_search_flag_in[world] == 0:
        return
    touched = int(0)
    inf = float(1.0e30)
    neighbor_reference_q_out[i] = wp.vec3(inf, inf, inf)
    if particle_state_in.active[i] != 0:
        x_i = particle_state_in.q[i]
        neighbor_reference_q_out[i] = x_i
        r_i = particles.radius[i]
        body = particle_body[i]
        n = grid_in.particle_count
        c = cell_coord(x_i, grid_in.inv_cell_size)
        for cell in range(27):  # one loop, not three nested: the compiler keeps it rolled (fewer registers)
            cc = wp.vec3i(c[0] + cell % 3 - 1, c[1] + (cell // 3) % 3 - 1, c[2] + cell // 9 - 1)
            key = cell_hash(cc, world, grid_in.table_size - 1)
            k = grid_in.cell_start[key]
            if k < 0 or k >= n:
                continue
            while k < n:
                if grid_in.sorted_key[k] != key:
                    break
                j = grid_in.sorted_particle[k]
                k += 1
                if j == i or particles.world[j] != world:
                    continue
                if body >= 0 and particle_body[j] == body:
                    continue
                x_j = particle_state_in.q[j]
                cj = cell_coord(x_j, grid_in.inv_cell_size)
                if cj[0] != cc[0] or cj[1] != cc[1] or cj[2] != cc[2]:
                    continue
                reach = r_i + particles.radius[j] + skin
                d = x_j - x_i
                if wp.dot(d, d) >= reach * reach:
                    continue
                slot, free = find_slot(slots, i, j)
                slot = acquire_slot(slots, i, slot, free, j, overflow_out)
                if slot >= 0:
                    touched = touched | (1 << slot)
    pack_touched_slots(slots, i, touched)


@wp.kernel
def particle_particle_forces(
    # Model:
    particles: ParticleModel,
    contact: ContactTables,
    newton3: int,
    # State in:
    particle_state_in: ParticleState,
    # Contacts in/out:
    slots: ContactSlots,
    # State out:
    particle_force_out: wp.array(dtype=wp.vec3),
    particle_torque_out: wp.array(dtype=wp.vec3),
    particle_contact_count_out: wp.array(dtype=wp.int32),
    # Model:
    first: int,
    last: int,
):
    """Force and torque on each particle from the partners in its slots (:func:`contact_response`).

    ``newton3`` = 0 (GPU): every particle gathers its own result, each pair is computed by both partners, no
    atomics. ``newton3`` = 1 (CPU, one thread): each pair is computed once, by its lower-index partner, which also
    adds the reaction to the other (force −F, torque from :func:`reaction_torque`) — half the contact-law work;
    the output arrays must be zeroed before the launch. The pair's history then lives in the lower-index
    partner's slot only. Threads that split the particles into ranges [first, last) (a CPU thread's share; all
    particles on CUDA) use newton3 only for pairs inside their range; a pair across two ranges is computed by
    each side for itself (no write outside the range, so the threads never race). The walk over a particle's
    slots ends at its first free slot (the lists are packed).
    """
    i = first + wp.tid()
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    count = int(0)
    st = particle_state_in
    if st.active[i] != 0:
        sphere = read_sphere(particles, st, i)
        for s in range(slots.count):
            address = slot_address(slots, i, s)
            j = slots.key[address]
            if j < 0:
                break  # the end of the packed list: the particle's slots are walked only as far as it has partners
            reaction = newton3 != 0 and j >= first and j < last
            if reaction and j < i:
                continue  # computed by j
            d = st.q[j] - sphere.position
            dist = wp.length(d)
            overlap = sphere.radius + particles.radius[j] - dist
            if overlap <= 0.0 or dist <= 0.0:
                # in the skin, not touching: a contact that ends loses its history
                clear_history(slots, address)
                continue
            count += 1
            n = d / dist
            partner = read_sphere(particles, st, j)
            v_rel = (sphere.velocity + wp.cross(sphere.angular_velocity, n * sphere.radius)) - (
                partner.velocity - wp.cross(partner.angular_velocity, n * partner.radius))
            geometry = sphere_geometry(n, overlap, v_rel, sphere, partner)
            params = pair_parameters(contact, sphere.world, sphere.material, partner.material)
            f, t, history = contact_response(geometry, params, read_history(slots, address))
            write_history(slots, address, history)
            force = force + f
            torque = torque + t
            if reaction:
                wp.atomic_add(particle_force_out, j, -f)
                wp.atomic_add(particle_torque_out, j, reaction_torque(geometry, params, f, t, partner))
                wp.atomic_add(particle_contact_count_out, j, 1)
    if newton3 != 0:
        wp.atomic_add(particle_force_out, i, force)
        wp.atomic_add(particle_torque_out, i, torque)
        wp.atomic_add(particle_contact_count_out, i, count)
    else:
        particle_force_out[i] = force
        particle_torque_out[i] = torque
        particle_contact_count_out[i] = count


@wp.kernel
def flag_neighbor_search(
    # Model:
    half_skin: float,
    particle_world: wp.array(dtype=wp.int32),
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    neighbor_reference_q_in: wp.array(dtype=wp.vec3),
    # State out:
    search_flag_out: wp.array(dtype=wp.int32),
    world_search_flag_out: wp.array(dtype=wp.int32),
):
    """Flag the particle's world (and the batch) when an active particle moved more than half the skin since the
    last search (a newly activated particle has an infinite reference, so it always triggers one)."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        return
    d = particle_q_in[i] - neighbor_reference_q_in[i]
    if not (wp.dot(d, d) <= half_skin * half_skin):
        world_search_flag_out[particle_world[i]] = 1
        search_flag_out[0] = 1


# -- launches ----------------------------------------------------------------------------------------------------
def launch_update_contact_slots(solver, key: str, *, particles: ParticleModel, particle_body: wp.array, skin: float,
                                grid_in: CellGrid, world_search_flag_in: wp.array,
                                particle_state_in: ParticleState, slots: ContactSlots,
                                neighbor_reference_q_out: wp.array, overflow_out: wp.array) -> None:
    """:func:`update_contact_slots` over the particle ranges, as the step's stage ``key`` (``solver.launch``)."""
    solver.launch(key, update_contact_slots, particle_body.shape[0], inputs=dict(
        particles=particles, particle_body=particle_body, skin=skin, grid_in=grid_in,
        world_search_flag_in=world_search_flag_in, particle_state_in=particle_state_in, slots=slots,
        neighbor_reference_q_out=neighbor_reference_q_out, overflow_out=overflow_out), split=True)


def launch_particle_particle_forces(solver, key: str, *, particles: ParticleModel, contact: ContactTables,
                                    newton3: int, particle_state_in: ParticleState, slots: ContactSlots,
                                    particle_force_out: wp.array, particle_torque_out: wp.array,
                                    particle_contact_count_out: wp.array) -> None:
    """:func:`particle_particle_forces` over the particle ranges, as the step's stage ``key``."""
    solver.launch(key, particle_particle_forces, particle_force_out.shape[0], inputs=dict(
        particles=particles, contact=contact, newton3=newton3, particle_state_in=particle_state_in, slots=slots,
        particle_force_out=particle_force_out, particle_torque_out=particle_torque_out,
        particle_contact_count_out=particle_contact_count_out), split=True)


def launch_flag_neighbor_search(solver, key: str, *, half_skin: float, particle_world: wp.array,
                                particle_q_in: wp.array, particle_active_in: wp.array,
                                neighbor_reference_q_in: wp.array, search_flag_out: wp.array,
                                world_search_flag_out: wp.array) -> None:
    """:func:`flag_neighbor_search`, one thread per particle, as the step's stage ``key``."""
    solver.launch(key, flag_neighbor_search, particle_world.shape[0], inputs=dict(
        half_skin=half_skin, particle_world=particle_world, particle_q_in=particle_q_in,
        particle_active_in=particle_active_in, neighbor_reference_q_in=neighbor_reference_q_in,
        search_flag_out=search_flag_out, world_search_flag_out=world_search_flag_out))
