"""Particle–mesh contacts: spheres against triangle meshes of kinematic bodies, per world.

Each particle is moved into the frame of every body of its world (the BVH is built once, in the body frame),
the triangles within its radius are found with ``wp.mesh_query_aabb`` and their closest points computed.
Two rules turn the triangles touched into contacts with surfaces:

1. Domination (topology free): triangle c is redundant when its closest point P_c lies on another touched
   triangle g. g's own closest point is then at least as near, so c only sees g's surface through a shared
   edge or vertex (a flat triangulated plane, a convex ridge, a vertex of valence 6). Coincident closest
   points keep the lowest triangle index. Exactly one contact survives on a flat or convex surface.
2. Smooth concave facets: of survivors whose normals differ by less than the merge angle (a tessellated drum
   seen from inside), only the deepest is kept; wider angles (a 90° corner) are separate walls.

History slots are per particle, keyed by body and by the contact normal in the body frame (matched within the
merge angle and updated every step), so the tangential spring survives a contact moving across triangles of
one surface. Springs are stored in the body frame, so they turn with a rotating body.
"""

import warp as wp

from warpdem.kernels.contact_law import contact_response

wp.set_module_options({"enable_backward": False})

SURVIVOR_CAPACITY = 8
# triangles within one sphere's radius of its centre (candidates of rule 1); more is an overflow (host error)
CANDIDATE_CAPACITY = 32
# a query box of one sphere's size meets a few dozen triangles of a sane mesh; a traversal that returns more is
# stopped and counted as an overflow (an error on the host), so a broken tree cannot hang the device
MAX_QUERY_TRIANGLES = 4096
mat_survivor3 = wp.types.matrix(shape=(SURVIVOR_CAPACITY, 3), dtype=float)
vec_survivor = wp.types.vector(SURVIVOR_CAPACITY, dtype=float)
vec_survivor_i = wp.types.vector(SURVIVOR_CAPACITY, dtype=wp.int32)
mat_candidate3 = wp.types.matrix(shape=(CANDIDATE_CAPACITY, 3), dtype=float)
vec_candidate = wp.types.vector(CANDIDATE_CAPACITY, dtype=float)
vec_candidate_i = wp.types.vector(CANDIDATE_CAPACITY, dtype=wp.int32)


@wp.func
def closest_point_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Closest point of the triangle (a, b, c) to p [m], by its Voronoi regions (vertex, edge, face).

    Reference: Ericson, Real-Time Collision Detection (2005), §5.1.5.
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def triangle_closest(mesh: wp.uint64, face: int, p: wp.vec3):
    """Closest point [m] of triangle ``face`` of ``mesh`` to p (both in the body frame)."""
    m = wp.mesh_get(mesh)
    a = m.points[m.indices[3 * face]]
    b = m.points[m.indices[3 * face + 1]]
    c = m.points[m.indices[3 * face + 2]]
    return closest_point_triangle(p, a, b, c)


@wp.func
def triangle_normal(mesh: wp.uint64, face: int):
    """Unit normal of triangle ``face`` by its winding (body frame)."""
    m = wp.mesh_get(mesh)
    a = m.points[m.indices[3 * face]]
    b = m.points[m.indices[3 * face + 1]]
    c = m.points[m.indices[3 * face + 2]]
    return wp.normalize(wp.cross(b - a, c - a))


@wp.kernel
def particle_mesh_contacts(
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
    # Bodies (world w owns bodies world_body_start[w] .. world_body_start[w+1]-1):
    world_body_start: wp.array(dtype=wp.int32),
    body_mesh: wp.array(dtype=wp.uint64),
    body_material: wp.array(dtype=wp.int32),
    body_bound_center: wp.array(dtype=wp.vec3),
    body_bound_radius: wp.array(dtype=float),
    body_reference_point: wp.array(dtype=wp.vec3),
    merge_cos: float,
    # Body state in (from update_body_poses):
    body_transform: wp.array(dtype=wp.transform),
    body_center: wp.array(dtype=wp.vec3),
    body_linear_velocity: wp.array(dtype=wp.vec3),
    body_angular_velocity: wp.array(dtype=wp.vec3),
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_qd_in: wp.array(dtype=wp.vec3),
    particle_omega_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # Contacts in/out (slots [particle_count * slot_count]; normal and springs in the body frame):
    slot_count: int,
    slot_body: wp.array(dtype=wp.int32),
    slot_normal: wp.array(dtype=wp.vec3),
    slot_tangential_spring: wp.array(dtype=wp.vec3),
    slot_rolling_spring: wp.array(dtype=wp.vec3),
    # State in/out (adds to the particle–particle and plane result):
    particle_force: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    particle_contact_count: wp.array(dtype=wp.int32),
    # Out (reaction on the bodies; per step, and integrated over time):
    body_force_out: wp.array(dtype=wp.vec3),
    body_torque_out: wp.array(dtype=wp.vec3),
    body_impulse_out: wp.array(dtype=wp.vec3d),
    body_angular_impulse_out: wp.array(dtype=wp.vec3d),
    overflow_out: wp.array(dtype=wp.int32),
):
    """Adds the Hertz–Mindlin force and torque of every mesh contact of particle i (one thread per particle,
    no atomics on particles) and the reaction on each body (atomics per particle and body). The normal passed to
    ``contact_response`` points from the particle to the wall; the wall's velocity at the contact point
    v + ω × (p − c) enters the relative velocity; EPSD rolling sees ω_i − ω_body."""
    i = wp.tid()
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
        for b in range(world_body_start[world], world_body_start[world + 1]):
            pose = body_transform[b]
            x = wp.transform_point(wp.transform_inverse(pose), x_i)
            if wp.length(x - body_bound_center[b]) > body_bound_radius[b] + r_i:
                continue
            mesh = body_mesh[b]
            lower = x - wp.vec3(r_i)
            upper = x + wp.vec3(r_i)
            tol = 2.0e-6 * (wp.length(x) + r_i)
            # the triangles touched (closest point within the radius), in query order; one BVH traversal per
            # particle and body: a second, nested traversal (the first version) corrupted the first one on CUDA
            cand_face = vec_candidate_i()
            cand_point = mat_candidate3()
            cand_dist = vec_candidate()
            candidates = int(0)
            query = wp.mesh_query_aabb(mesh, lower, upper)
            face = int(0)
            seen = int(0)
            while wp.mesh_query_aabb_next(query, face):
                seen += 1
                if seen > MAX_QUERY_TRIANGLES:
                    wp.atomic_add(overflow_out, 0, 1)
                    break
                p = triangle_closest(mesh, face, x)
                d = wp.length(x - p)
                if d >= r_i:
                    continue
                if candidates == CANDIDATE_CAPACITY:
                    wp.atomic_add(overflow_out, 0, 1)
                    continue
                cand_face[candidates] = face
                cand_point[candidates] = p
                cand_dist[candidates] = d
                candidates += 1
            # rule 1: a candidate whose closest point lies on another touched triangle g is dominated, unless g's
            # own closest point coincides and g has the higher index (g touches too: it is no farther than P_c)
            points = mat_survivor3()
            normals = mat_survivor3()
            dists = vec_survivor()
            survivors = int(0)
            for ci in range(candidates):
                face = cand_face[ci]
                p = cand_point[ci]
                d = cand_dist[ci]
                dominated = bool(False)
                for g in range(candidates):
                    if g != ci:
                        if wp.length(triangle_closest(mesh, cand_face[g], p) - p) <= tol:
                            if cand_face[g] < face or wp.length(cand_point[g] - p) > tol:
                                dominated = True
                if dominated:
                    continue
                if survivors == SURVIVOR_CAPACITY:
                    wp.atomic_add(overflow_out, 0, 1)
                    continue
                n_body = wp.vec3(0.0)
                if d > tol:
                    n_body = (p - x) / d
                else:  # centre on the surface: push out along the face normal
                    n_body = -triangle_normal(mesh, face)
                points[survivors] = p
                normals[survivors] = n_body
                dists[survivors] = d
                survivors += 1
            # rule 2 and the contact law
            body_f = wp.vec3(0.0)
            body_t = wp.vec3(0.0)
            ref = wp.transform_point(pose, body_reference_point[b])
            pair = pair_row + body_material[b]
            for s in range(survivors):
                n_s = normals[s]
                keep = bool(True)
                for u in range(survivors):
                    if u != s and wp.dot(n_s, normals[u]) > merge_cos:
                        if dists[u] < dists[s] or (dists[u] == dists[s] and u < s):
                            keep = False
                if not keep:
                    continue
                slot = int(-1)
                best = merge_cos
                free = int(-1)
                for k in range(slot_count):
                    if (touched >> k) & 1 != 0:
                        continue
                    key = slot_body[base + k]
                    if key == b:
                        c = wp.dot(slot_normal[base + k], n_s)
                        if c > best:
                            best = c
                            slot = k
                    elif key < 0 and free < 0:
                        free = k
                if slot < 0:
                    if free < 0:
                        wp.atomic_add(overflow_out, 0, 1)
                        continue
                    slot = free
                    slot_body[base + slot] = b
                    slot_tangential_spring[base + slot] = wp.vec3(0.0)
                    slot_rolling_spring[base + slot] = wp.vec3(0.0)
                touched = touched | (1 << slot)
                slot_normal[base + slot] = n_s
                count += 1
                n = wp.transform_vector(pose, n_s)
                p_world = wp.transform_point(pose, points[s])
                w_body = body_angular_velocity[b]
                v_wall = body_linear_velocity[b] + wp.cross(w_body, p_world - body_center[b])
                v_rel = v_i + wp.cross(w_i, n * r_i) - v_wall
                f, t, ts, rs = contact_response(
                    n,
                    r_i - dists[s],
                    v_rel,
                    w_i - w_body,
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
                    wp.transform_vector(pose, slot_tangential_spring[base + slot]),
                    wp.transform_vector(pose, slot_rolling_spring[base + slot]),
                    rolling_model,
                    rolling_damping,
                    dt,
                )
                slot_tangential_spring[base + slot] = wp.quat_rotate_inv(wp.transform_get_rotation(pose), ts)
                slot_rolling_spring[base + slot] = wp.quat_rotate_inv(wp.transform_get_rotation(pose), rs)
                force = force + f
                torque = torque + t
                # reaction: −f at the particle's contact point and −(rolling couple); about ref that is
                # −[(x − ref) × f + t] with t the torque on the particle about its centre
                body_f = body_f - f
                body_t = body_t - (wp.cross(x_i - ref, f) + t)
            if wp.length_sq(body_f) + wp.length_sq(body_t) > 0.0:
                wp.atomic_add(body_force_out, b, body_f)
                wp.atomic_add(body_torque_out, b, body_t)
                wp.atomic_add(body_impulse_out, b, wp.vec3d(body_f) * wp.float64(dt))
                wp.atomic_add(body_angular_impulse_out, b, wp.vec3d(body_t) * wp.float64(dt))
        particle_force[i] = particle_force[i] + force
        particle_torque[i] = particle_torque[i] + torque
        particle_contact_count[i] = particle_contact_count[i] + count
    for s in range(slot_count):
        if (touched >> s) & 1 == 0:
            if slot_body[base + s] >= 0:
                slot_body[base + s] = -1
                slot_tangential_spring[base + s] = wp.vec3(0.0)
                slot_rolling_spring[base + s] = wp.vec3(0.0)
