"""Particle–plane contacts: infinite analytic walls, per world, with the same contact law as particles."""

import warp as wp

from warpdem.kernels.contact_law import contact_response

wp.set_module_options({"enable_backward": False})


@wp.kernel
def particle_plane_contacts(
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
    # Planes (world w owns planes world_plane_start[w] .. world_plane_start[w+1]-1):
    world_plane_start: wp.array(dtype=wp.int32),
    plane_point: wp.array(dtype=wp.vec3),
    plane_normal: wp.array(dtype=wp.vec3),
    plane_velocity: wp.array(dtype=wp.vec3),
    plane_material: wp.array(dtype=wp.int32),
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_qd_in: wp.array(dtype=wp.vec3),
    particle_omega_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # Contacts in/out (slots [particle_count * slot_count], keyed by plane index):
    slot_count: int,
    wall_key: wp.array(dtype=wp.int32),
    wall_tangential_spring: wp.array(dtype=wp.vec3),
    wall_rolling_spring: wp.array(dtype=wp.vec3),
    # State in/out (adds to the particle–particle result):
    particle_force: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    particle_contact_count: wp.array(dtype=wp.int32),
    overflow_out: wp.array(dtype=wp.int32),
    # Particle range of this launch (a CPU thread's share; all particles on CUDA):
    first: int,
    last: int,
):
    i = first + wp.tid()
    base = i * slot_count
    touched = int(0)
    if particle_active_in[i] != 0:
        world = particle_world[i]
        x_i = particle_q_in[i]
        v_i = particle_qd_in[i]
        w_i = particle_omega_in[i]
        r_i = particle_radius[i]
        im_i = particle_inv_mass[i]
        ii_i = particle_inv_inertia[i]
        pair_row = (world * material_count + particle_material[i]) * material_count
        force = wp.vec3(0.0)
        torque = wp.vec3(0.0)
        count = int(0)
        for p in range(world_plane_start[world], world_plane_start[world + 1]):
            wall_n = plane_normal[p]
            gap = wp.dot(x_i - plane_point[p], wall_n)
            overlap = r_i - gap
            if overlap <= 0.0:
                continue
            slot = int(-1)
            free = int(-1)
            for s in range(slot_count):
                key = wall_key[base + s]
                if key == p:
                    slot = s
                elif key < 0 and free < 0:
                    free = s
            if slot < 0:
                if free < 0:
                    wp.atomic_add(overflow_out, 0, 1)
                    continue
                slot = free
                wall_key[base + slot] = p
                wall_tangential_spring[base + slot] = wp.vec3(0.0)
                wall_rolling_spring[base + slot] = wp.vec3(0.0)
            touched = touched | (1 << slot)
            count += 1
            n = -wall_n
            v_rel = v_i + wp.cross(w_i, n * r_i) - plane_velocity[p]
            pair = pair_row + plane_material[p]
            f, t, ts, rs = contact_response(
                n,
                overlap,
                v_rel,
                w_i,
                w_i,
                r_i,
                0.0,
                r_i,
                1.0 / im_i,
                ii_i,
                1.0 / ii_i + r_i * r_i / im_i,
                pair_youngs[pair],
                pair_shear[pair],
                pair_damping[pair],
                pair_sliding[pair],
                pair_rolling[pair],
                pair_cohesion[pair],
                wall_tangential_spring[base + slot],
                wall_rolling_spring[base + slot],
                rolling_model,
                rolling_damping,
                dt,
            )
            wall_tangential_spring[base + slot] = ts
            wall_rolling_spring[base + slot] = rs
            force = force + f
            torque = torque + t
        particle_force[i] = particle_force[i] + force
        particle_torque[i] = particle_torque[i] + torque
        particle_contact_count[i] = particle_contact_count[i] + count
    for s in range(slot_count):
        if (touched >> s) & 1 == 0:
            if wall_key[base + s] >= 0:
                wall_key[base + s] = -1
                wall_tangential_spring[base + s] = wp.vec3(0.0)
                wall_rolling_spring[base + s] = wp.vec3(0.0)
