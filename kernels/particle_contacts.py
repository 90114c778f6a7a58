"""Particle–particle contacts in two kernels: find the touching pairs and keep their history slots, then
compute the forces slot by slot. Each particle gathers its own result (no atomics).

Every particle owns ``slot_count`` contact slots (partner id, tangential spring, rolling spring). A slot keeps its
place while its contact lasts; a new contact takes a free slot; a slot whose partner no longer touches is freed and
its history zeroed. Each side of a pair computes the same contact with mirrored vectors, so the two forces are
equal and opposite to rounding. More contacts than slots increments ``overflow_out``: the host turns that into an
error; a contact is never dropped silently.

Why two kernels: the grid search (27 cells) and the contact law in one kernel needed 255 registers and spilled on
sm_90, which starved the GPU of warps. Split, each is light, and the force kernel loops over at most
``slot_count`` known partners.

Neighbour skin (a Verlet list kept in the slots): with ``skin`` > 0 the slots hold every partner closer than
R_i + R_j + skin, and the grid search runs only when some particle has moved more than skin / 2 since the last
search (:func:`flag_neighbor_search`), as LIGGGHTS' ``neigh_modify check yes`` does. A slot whose partner is in
the skin but not touching carries no history (zeroed each step it does not touch).
"""

import warp as wp

from warpdem.kernels.broadphase import cell_coord, cell_hash
from warpdem.kernels.contact_law import ROLLING_EPSD, ROLLING_STANDARD, contact_response
from warpdem.kernels.rolling_standard import rolling_standard

wp.set_module_options({"enable_backward": False})


@wp.kernel
def update_contact_slots(
    # Model:
    particle_radius: wp.array(dtype=float),
    particle_world: wp.array(dtype=wp.int32),
    particle_body: wp.array(dtype=wp.int32),
    # Broad phase:
    inv_cell_size: float,
    table_mask: int,
    particle_count: int,
    sorted_keys: wp.array(dtype=wp.int32),
    sorted_index: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    skin: float,
    world_search_flag: wp.array(dtype=wp.int32),
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # Contacts in/out (slots [particle_count * slot_count]; slot s of particle i at i·particle_stride + s·slot_stride):
    slot_count: int,
    particle_stride: int,
    slot_stride: int,
    contact_partner: wp.array(dtype=wp.int32),
    contact_tangential_spring: wp.array(dtype=wp.vec3),
    contact_rolling_spring: wp.array(dtype=wp.vec3),
    # Out:
    neighbor_reference_q_out: wp.array(dtype=wp.vec3),
    overflow_out: wp.array(dtype=wp.int32),
    # Particle range of this launch (a CPU thread's share; all particles on CUDA):
    first: int,
    last: int,
):
    """Narrow phase and history bookkeeping: every partner closer than R_i + R_j + skin (same world, not the
    same clump) gets a slot; slots of partners that left are freed. Only worlds whose ``world_search_flag`` is
    set are searched: the others keep their lists, so a world's search times, hence its slot order and float
    summation order, do not depend on the other worlds of its batch."""
    i = first + wp.tid()
    if world_search_flag[particle_world[i]] == 0:
        return
    base = i * particle_stride
    touched = int(0)
    inf = float(1.0e30)
    neighbor_reference_q_out[i] = wp.vec3(inf, inf, inf)
    if particle_active_in[i] != 0:
        x_i = particle_q_in[i]
        neighbor_reference_q_out[i] = x_i
        r_i = particle_radius[i]
        world = particle_world[i]
        body = particle_body[i]
        c = cell_coord(x_i, inv_cell_size)
        for cell in range(27):  # one loop, not three nested: the compiler keeps it rolled (fewer registers)
            cc = wp.vec3i(c[0] + cell % 3 - 1, c[1] + (cell // 3) % 3 - 1, c[2] + cell // 9 - 1)
            key = cell_hash(cc, world, table_mask)
            k = cell_start[key]
            if k < 0 or k >= particle_count:
                continue
            while k < particle_count:
                if sorted_keys[k] != key:
                    break
                j = sorted_index[k]
                k += 1
                if j == i or particle_world[j] != world:
                    continue
                if body >= 0 and particle_body[j] == body:
                    continue
                x_j = particle_q_in[j]
                cj = cell_coord(x_j, inv_cell_size)
                if cj[0] != cc[0] or cj[1] != cc[1] or cj[2] != cc[2]:
                    continue
                reach = r_i + particle_radius[j] + skin
                d = x_j - x_i
                if wp.dot(d, d) >= reach * reach:
                    continue
                slot = int(-1)
                free = int(-1)
                for s in range(slot_count):
                    p = contact_partner[base + s * slot_stride]
                    if p == j:
                        slot = s
                        break  # the first free slot matters only when j has none
                    elif p < 0 and free < 0:
                        free = s
                if slot < 0:
                    if free < 0:
                        wp.atomic_add(overflow_out, 0, 1)
                        continue
                    slot = free
                    contact_partner[base + slot * slot_stride] = j
                    contact_tangential_spring[base + slot * slot_stride] = wp.vec3(0.0)
                    contact_rolling_spring[base + slot * slot_stride] = wp.vec3(0.0)
                touched = touched | (1 << slot)
    # free the slots of contacts that ended (history zeroed explicitly on separation)
    for s in range(slot_count):
        if (touched >> s) & 1 == 0:
            if contact_partner[base + s * slot_stride] >= 0:
                contact_partner[base + s * slot_stride] = -1
                contact_tangential_spring[base + s * slot_stride] = wp.vec3(0.0)
                contact_rolling_spring[base + s * slot_stride] = wp.vec3(0.0)


@wp.kernel
def particle_particle_forces(
    # Model:
    particle_radius: wp.array(dtype=float),
    particle_inv_mass: wp.array(dtype=float),
    particle_inv_inertia: wp.array(dtype=float),
    particle_material: wp.array(dtype=wp.int32),
    particle_world: wp.array(dtype=wp.int32),
    material_count: int,
    pair_youngs: wp.array(dtype=float),
    pair_shear: wp.array(dtype=float),
    pair_damping: wp.array(dtype=float),
    pair_sliding: wp.array(dtype=float),
    pair_rolling: wp.array(dtype=float),
    pair_cohesion: wp.array(dtype=float),
    rolling_model: int,
    rolling_damping: float,
    dt: float,
    newton3: int,
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_qd_in: wp.array(dtype=wp.vec3),
    particle_omega_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # Contacts in/out:
    slot_count: int,
    particle_stride: int,
    slot_stride: int,
    contact_partner: wp.array(dtype=wp.int32),
    contact_tangential_spring: wp.array(dtype=wp.vec3),
    contact_rolling_spring: wp.array(dtype=wp.vec3),
    # State out:
    particle_force_out: wp.array(dtype=wp.vec3),
    particle_torque_out: wp.array(dtype=wp.vec3),
    particle_contact_count_out: wp.array(dtype=wp.int32),
    # Particle range of this launch (a CPU thread's share; all particles on CUDA):
    first: int,
    last: int,
):
    """Hertz–Mindlin force and torque on each particle from the partners in its slots.

    ``newton3`` = 0 (GPU): every particle gathers its own result, each pair is computed by both partners, no
    atomics. ``newton3`` = 1 (CPU, one thread): each pair is computed once, by its lower-index partner, which also
    adds the reaction to the other (force −F, torque (R_j n) × F_t plus the partner's own rolling torque) — half
    the contact-law work; the output arrays must be zeroed before the launch. The pair's history then lives in the
    lower-index partner's slot only. Threads that split the particles into ranges [first, last) use newton3 only
    for pairs inside their range; a pair across two ranges is computed by each side for itself (no write
    outside the range, so the threads never race).
    """
    i = first + wp.tid()
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    count = int(0)
    if particle_active_in[i] != 0:
        base = i * particle_stride
        x_i = particle_q_in[i]
        v_i = particle_qd_in[i]
        w_i = particle_omega_in[i]
        r_i = particle_radius[i]
        im_i = particle_inv_mass[i]
        ii_i = particle_inv_inertia[i]
        pair_row = (particle_world[i] * material_count + particle_material[i]) * material_count
        for s in range(slot_count):
            j = contact_partner[base + s * slot_stride]
            if j < 0:
                continue
            reaction = newton3 != 0 and j >= first and j < last
            if reaction and j < i:
                continue  # computed by j
            d = particle_q_in[j] - x_i
            r_j = particle_radius[j]
            dist = wp.length(d)
            overlap = r_i + r_j - dist
            if overlap <= 0.0 or dist <= 0.0:
                # in the skin, not touching: a contact that ends loses its history
                contact_tangential_spring[base + s * slot_stride] = wp.vec3(0.0)
                contact_rolling_spring[base + s * slot_stride] = wp.vec3(0.0)
                continue
            count += 1
            n = d / dist
            w_j = particle_omega_in[j]
            v_rel = (v_i + wp.cross(w_i, n * r_i)) - (particle_qd_in[j] - wp.cross(w_j, n * r_j))
            im_j = particle_inv_mass[j]
            ii_j = particle_inv_inertia[j]
            rolling_inertia = 1.0 / (1.0 / (1.0 / ii_i + r_i * r_i / im_i) + 1.0 / (1.0 / ii_j + r_j * r_j / im_j))
            pair = pair_row + particle_material[j]
            f, t, ts, rs = contact_response(
                n,
                overlap,
                v_rel,
                w_i - w_j,
                w_i,
                r_i,
                r_j,
                r_i * r_j / (r_i + r_j),
                1.0 / (im_i + im_j),
                ii_i,
                rolling_inertia,
                pair_youngs[pair],
                pair_shear[pair],
                pair_damping[pair],
                pair_sliding[pair],
                pair_rolling[pair],
                pair_cohesion[pair],
                contact_tangential_spring[base + s * slot_stride],
                contact_rolling_spring[base + s * slot_stride],
                rolling_model,
                rolling_damping,
                dt,
            )
            contact_tangential_spring[base + s * slot_stride] = ts
            contact_rolling_spring[base + s * slot_stride] = rs
            force = force + f
            torque = torque + t
            if reaction:
                # reaction on j: −F; the tangential part acts at j's contact point, rolling as j's own law gives
                f_t = f - wp.dot(f, n) * n
                roll_i = t - wp.cross(n * r_i, f_t)
                roll_j = -roll_i
                if rolling_model == ROLLING_STANDARD:
                    roll_j = rolling_standard(w_j, -wp.dot(f, n), r_j, pair_rolling[pair], ii_j, dt)
                elif rolling_model != ROLLING_EPSD:
                    roll_j = wp.vec3(0.0)
                wp.atomic_add(particle_force_out, j, -f)
                wp.atomic_add(particle_torque_out, j, wp.cross(n * r_j, f_t) + roll_j)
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
    half_skin: float,
    particle_world: wp.array(dtype=wp.int32),
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    neighbor_reference_q_in: wp.array(dtype=wp.vec3),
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
