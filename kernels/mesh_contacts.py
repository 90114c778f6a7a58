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
    read_history,
    release_untouched_slots,
    slot_address,
)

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


@wp.struct
class MeshBodyModel:
    """The static arrays of the mesh bodies; world w owns bodies world_body_start[w] .. world_body_start[w+1]-1."""

    world_body_start: wp.array(dtype=wp.int32)
    """Shape [world_count + 1]."""
    mesh: wp.array(dtype=wp.uint64)
    """Warp mesh id of each body (BVH in the body frame), shape [body_count]."""
    material: wp.array(dtype=wp.int32)
    """Material index, shape [body_count]."""
    bound_center: wp.array(dtype=wp.vec3)
    """Centre of a sphere bounding the mesh, body frame [m], shape [body_count]."""
    bound_radius: wp.array(dtype=float)
    """Radius of that sphere [m], shape [body_count]."""
    reference_point: wp.array(dtype=wp.vec3)
    """Point (body frame) about which the reaction torque is summed [m], shape [body_count]."""
    merge_cos: float
    """Cosine of the merge angle of rule 2 and of slot matching."""


@wp.struct
class MeshBodyState:
    """Pose and twist of each body this step (from ``update_body_poses``), shape [body_count] each."""

    transform: wp.array(dtype=wp.transform)
    """Body frame → world."""
    center: wp.array(dtype=wp.vec3)
    """The rotation centre in the world [m]."""
    linear_velocity: wp.array(dtype=wp.vec3)
    """Velocity of the centre [m/s]."""
    angular_velocity: wp.array(dtype=wp.vec3)
    """Angular velocity [rad/s]."""


@wp.func
def touched_surfaces(mesh: wp.uint64, x: wp.vec3, radius: float, overflow: wp.array(dtype=wp.int32)):
    """The surfaces a sphere of ``radius`` at x (body frame) touches, after rule 1: (closest points, normals from
    the sphere to the surface, distances, count)."""
    lower = x - wp.vec3(radius)
    upper = x + wp.vec3(radius)
    tol = 2.0e-6 * (wp.length(x) + radius)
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
            wp.atomic_add(overflow, 0, 1)
            break
        p = triangle_closest(mesh, face, x)
        d = wp.length(x - p)
        if d >= radius:
            continue
        if candidates == CANDIDATE_CAPACITY:
            wp.atomic_add(overflow, 0, 1)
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
            wp.atomic_add(overflow, 0, 1)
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
    return points, normals, dists, survivors


@wp.func
def merged_away(normals: mat_survivor3, dists: vec_survivor, survivors: int, s: int, merge_cos: float):
    """Rule 2: survivor s is dropped when another survivor within the merge angle is deeper (ties: lower index)."""
    for u in range(survivors):
        if u != s and wp.dot(normals[s], normals[u]) > merge_cos:
            if dists[u] < dists[s] or (dists[u] == dists[s] and u < s):
                return True
    return False


@wp.func
def find_surface_slot(slots: ContactSlots, slot_normal: wp.array(dtype=wp.vec3), particle: int, body: int,
                      normal: wp.vec3, merge_cos: float, touched: int):
    """(the untouched slot of ``body`` whose stored normal is nearest ``normal`` within the merge angle, or −1;
    the first free slot or −1): a contact keeps its slot while it slides across triangles of one surface."""
    slot = int(-1)
    best = merge_cos
    free = int(-1)
    for k in range(slots.count):
        if (touched >> k) & 1 != 0:
            continue
        address = slot_address(slots, particle, k)
        key = slots.key[address]
        if key == body:
            c = wp.dot(slot_normal[address], normal)
            if c > best:
                best = c
                slot = k
        elif key < 0 and free < 0:
            free = k
    return slot, free


@wp.kernel
def particle_mesh_contacts(
    # Model:
    particles: ParticleModel,
    contact: ContactTables,
    bodies: MeshBodyModel,
    # State in:
    particle_state_in: ParticleState,
    body_state_in: MeshBodyState,
    # Contacts in/out (keyed by body; normal and springs in the body frame):
    slots: ContactSlots,
    slot_normal: wp.array(dtype=wp.vec3),
    # State out (added to the particles' result; the bodies' reaction, per step and integrated over time):
    particle_force_out: wp.array(dtype=wp.vec3),
    particle_torque_out: wp.array(dtype=wp.vec3),
    particle_contact_count_out: wp.array(dtype=wp.int32),
    body_force_out: wp.array(dtype=wp.vec3),
    body_torque_out: wp.array(dtype=wp.vec3),
    body_impulse_out: wp.array(dtype=wp.vec3d),
    body_angular_impulse_out: wp.array(dtype=wp.vec3d),
    overflow_out: wp.array(dtype=wp.int32),
):
    """Adds the force and torque of every mesh contact of particle i (one thread per particle, no atomics on
    particles) and the reaction on each body (atomics per particle and body). The normal passed to
    ``contact_response`` points from the particle to the wall; the wall's velocity at the contact point
    v + ω × (p − c) enters the relative velocity; EPSD rolling sees ω_i − ω_body."""
    i = wp.tid()
    touched = int(0)
    if particle_state_in.active[i] != 0:
        sphere = read_sphere(particles, particle_state_in, i)
        x_i = sphere.position
        r_i = sphere.radius
        force = wp.vec3(0.0)
        torque = wp.vec3(0.0)
        count = int(0)
        dt = contact.laws.dt
        for b in range(bodies.world_body_start[sphere.world], bodies.world_body_start[sphere.world + 1]):
            pose = body_state_in.transform[b]
            x = wp.transform_point(wp.transform_inverse(pose), x_i)
            if wp.length(x - bodies.bound_center[b]) > bodies.bound_radius[b] + r_i:
                continue
            points, normals, dists, survivors = touched_surfaces(bodies.mesh[b], x, r_i, overflow_out)
            body_f = wp.vec3(0.0)
            body_t = wp.vec3(0.0)
            ref = wp.transform_point(pose, bodies.reference_point[b])
            params = pair_parameters(contact, sphere.world, sphere.material, bodies.material[b])
            rotation = wp.transform_get_rotation(pose)
            for s in range(survivors):
                n_s = normals[s]
                if merged_away(normals, dists, survivors, s, bodies.merge_cos):
                    continue
                slot, free = find_surface_slot(slots, slot_normal, i, b, n_s, bodies.merge_cos, touched)
                slot = acquire_slot(slots, i, slot, free, b, overflow_out)
                if slot < 0:
                    continue
                touched = touched | (1 << slot)
                address = slot_address(slots, i, slot)
                slot_normal[address] = n_s
                count += 1
                n = wp.transform_vector(pose, n_s)
                p_world = wp.transform_point(pose, points[s])
                w_body = body_state_in.angular_velocity[b]
                v_wall = body_state_in.linear_velocity[b] + wp.cross(w_body, p_world - body_state_in.center[b])
                v_rel = sphere.velocity + wp.cross(sphere.angular_velocity, n * r_i) - v_wall
                geometry = wall_geometry(n, r_i - dists[s], v_rel, sphere, w_body)
                history = read_history(slots, address)  # springs stored in the body frame
                history.tangential_spring = wp.transform_vector(pose, history.tangential_spring)
                history.rolling_spring = wp.transform_vector(pose, history.rolling_spring)
                f, t, history = contact_response(geometry, params, history)
                slots.tangential_spring[address] = wp.quat_rotate_inv(rotation, history.tangential_spring)
                slots.rolling_spring[address] = wp.quat_rotate_inv(rotation, history.rolling_spring)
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
        add_particle_result(particle_force_out, particle_torque_out, particle_contact_count_out, i, force, torque,
                            count)
    release_untouched_slots(slots, i, touched)
