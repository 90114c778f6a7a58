"""Particle–mesh contacts: spheres against triangle meshes of kinematic bodies, per world.

Each particle is moved into the frame of every body of its world (the BVH is built once, in the body frame).
Three kernels share a step:

- :func:`find_mesh_work` checks every particle's list of the triangles whose closest point lay within R + skin
  of it, body by body (a Verlet list for triangles): the list is stale once the particle has moved more than its
  allowance in the frame of any body of its world since the list was built (a turning body moves a particle at
  rest in the world through the body's frame). The allowance is the clearance c of the triangles left out
  (none comes nearer than R + c, c ≥ skin) less half the skin: where the body was searched
  (``wp.mesh_query_aabb`` over a box reaching R farther than the list, so c is between skin and R + skin),
  and where the particle lay farther than R + skin outside the body's bounding sphere (not searched; c is that
  distance less R). A triangle within R of the particle now was nearer than R + c − skin/2 when the list was
  built, so it is listed: a list that is not stale holds every triangle the particle can touch, with half the
  skin to spare for rounding. A particle far from every wall moves up to R between rebuilds, not skin / 2.
  Stale lists go to a work list of rebuilds, particles with a list to a work list of contacts.
- :func:`rebuild_mesh_candidates` rebuilds the stale lists, one thread per listed particle.
- :func:`particle_mesh_contacts` tests only the listed triangles of the particles with a list (closest point,
  Ericson §5.1.5) and turns the touched ones (closest point within R) into contacts with surfaces by two rules:

1. Domination (topology free): triangle c is redundant when its closest point P_c lies on another touched
   triangle g. g's own closest point is then at least as near, so c only sees g's surface through a shared
   edge or vertex (a flat triangulated plane, a convex ridge, a vertex of valence 6). Coincident closest
   points keep the lowest triangle index. Exactly one contact survives on a flat or convex surface.
2. Smooth concave facets: of survivors whose normals differ by less than the merge angle (a tessellated drum
   seen from inside), only the deepest is kept; wider angles (a 90° corner) are separate walls.

Each body's part of a list is sorted by face index, so the contacts found, their order and hence a particle's
forces, torques and springs depend only on the touched triangles, never on when a list was rebuilt (the skin, a
restart); the bodies' reaction sums follow the order of the contact list, to rounding.

History slots are per particle, keyed by body and by the contact normal in the body frame (matched within the
merge angle and updated every step), so the tangential spring survives a contact moving across triangles of
one surface. Springs are stored in the body frame, so they turn with a rotating body. A particle whose lists are
empty holds no mesh slot (the rebuild that empties them frees its slots), so it skips the contact kernel.

Inactive particles do no work and write nothing; one seen inactive while it still holds lists has its lists
and mesh slots cleared once, so a slot activated again starts clean. The work lists are compacted (an atomic
counter per list) so that on CUDA the rebuilds and the contacts, a few particles each step, run in full warps
instead of one busy thread among idle ones; a particle's results do not depend on its place in a list (on the
CPU, one thread, the lists are in particle order).

CUDA lessons: one BVH traversal at a time per thread (a second traversal nested in the first corrupted the
first on CUDA); the SAH tree is built on the host for every device (:class:`warpdem.engine.bodies.MeshBodiesStage`);
per-thread local arrays stay small — candidates live in the list in global memory, a survivor is kept as its
face and distance, and closest points and normals are recomputed where needed (the former 32 × 3 candidate
and 8 × 3 survivor matrices put 1088 bytes per thread on the stack on sm_90).
"""

import warp as wp

from warpdem.kernels.contact_law import (
    ContactTables,
    ParticleModel,
    ParticleResult,
    ParticleState,
    Sphere,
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
# a query box of twice a sphere's size (plus the skin) meets a few dozen triangles of a sane mesh; a traversal
# that returns more is stopped and counted as an overflow (an error on the host), so a broken tree cannot hang
# the device
MAX_QUERY_TRIANGLES = 4096
REBUILD_THREADS = 8192
"""Threads of a rebuild launch (at most one per particle): they stride over the rebuild list. A step rebuilds a
few particles' lists (6e-5 per particle on the H100 batch of 17 worlds: ~34 of 544 k), so a launch of one thread
per particle spent 0.37 ms per step scheduling empty blocks of a kernel that reserves shared memory for its BVH
traversal stack; a few thousand threads cover the burst of a factory's new particles in a step or two passes."""
CONTACT_THREADS = 65536
"""Threads of a contact launch (at most one per particle): they stride over the contact list (the particles that
hold a triangle list, ~20 % at paper). About one full wave of this kernel on an H100 (136 registers a thread)."""
vec_survivor = wp.types.vector(SURVIVOR_CAPACITY, dtype=float)
vec_survivor_i = wp.types.vector(SURVIVOR_CAPACITY, dtype=wp.int32)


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


@wp.struct
class MeshBodyReaction:
    """The particles' reaction on each body, shape [body_count] each: the last step's force [N] and torque [N m]
    about the body's reference point (world axes; cleared by ``update_body_poses``), and their time integrals
    since the start [N s], [N m s] in float64 (for means over any interval)."""

    force: wp.array(dtype=wp.vec3)
    torque: wp.array(dtype=wp.vec3)
    impulse: wp.array(dtype=wp.vec3d)
    angular_impulse: wp.array(dtype=wp.vec3d)


@wp.struct
class MeshCandidates:
    """The triangle lists of the particles. Particle i owns entries i·capacity … (i+1)·capacity − 1 of ``face``
    and, for the k-th body of its world, entry k·particle_count + i of ``end`` and ``reference`` (body-major:
    neighbouring threads read neighbouring entries)."""

    capacity: int
    """Triangles a particle's list holds (all bodies of its world together)."""
    body_stride: int
    """The most bodies any world has."""
    particle_count: int
    skin: float
    """A list holds the triangles within R + skin [m]."""
    face: wp.array(dtype=wp.int32)
    """Face index of each entry, shape [particle_count · capacity]; the k-th body's entries end at end[k] (its
    first is end[k−1], or 0), sorted by face."""
    end: wp.array(dtype=wp.int32)
    """End of the k-th body's entries in the particle's list, shape [body_stride · particle_count]."""
    reference: wp.array(dtype=wp.vec4)
    """Per particle and body: its position in the body frame at the last rebuild [m] (x, y, z) and the distance
    it may move in that frame before the next [m] (w; < 0: no list yet), shape [body_stride · particle_count]."""


@wp.struct
class MeshWork:
    """The work lists of one step: the particles whose triangle list is rebuilt, and those with a list (their
    contacts are computed); the counters are zero when a step starts (:func:`finish_mesh_step`)."""

    count: wp.array(dtype=wp.int32)
    """Entries of each list this step: [rebuilds, contacts], shape [2]."""
    rebuild: wp.array(dtype=wp.int32)
    """Particle index of each rebuild, shape [particle_count]."""
    contact: wp.array(dtype=wp.int32)
    """Particle index of each particle with a list, shape [particle_count]."""
    tally: wp.array(dtype=wp.int64)
    """The counts summed over all steps since the start, shape [2] (for benchmarks)."""
    rebuild_threads: int
    """Threads of the rebuild launch, which stride over the rebuild list (:data:`REBUILD_THREADS` at most)."""
    contact_threads: int
    """Threads of the contact launch, which stride over the contact list (:data:`CONTACT_THREADS` at most)."""


@wp.func
def append_work(count: wp.array(dtype=wp.int32), which: int, entries: wp.array(dtype=wp.int32), particle: int):
    """Append ``particle`` to a work list (``count[which]`` its length; a list holds each particle at most once
    a step, so it never outgrows its particle_count entries once the counters are zeroed; the bound guards
    against a launch that skipped the zeroing)."""
    k = wp.atomic_add(count, which, 1)
    if k < entries.shape[0]:
        entries[k] = particle


@wp.func
def body_frame_position(body_state: MeshBodyState, body: int, x: wp.vec3):
    """World point x [m] in the frame of ``body``, R⁻¹ (x − t) (one rotation; the lists' checks and rebuilds use
    this, the contacts their own transform: the half skin covers the rounding between the two)."""
    pose = body_state.transform[body]
    return wp.quat_rotate_inv(wp.transform_get_rotation(pose), x - wp.transform_get_translation(pose))


@wp.func
def forget_candidates(candidates: MeshCandidates, slots: ContactSlots, particle: int):
    """Clear the lists and the mesh slots of ``particle`` (it left, or was never given lists)."""
    for k in range(candidates.body_stride):
        candidates.reference[k * candidates.particle_count + particle] = wp.vec4(0.0, 0.0, 0.0, -1.0)
        candidates.end[k * candidates.particle_count + particle] = 0
    release_untouched_slots(slots, particle, 0)


@wp.func
def list_body_triangles(mesh: wp.uint64, x: wp.vec3, radius: float, skin: float, candidates: MeshCandidates,
                        first: int, count: int, overflow: wp.array(dtype=wp.int32)):
    """Append the faces of ``mesh`` whose closest point to x (body frame) is nearer than ``radius`` + ``skin``
    [m] to the list from entry ``first`` + ``count`` on, kept sorted by face (insertion). The search box reaches
    ``radius`` farther, so the nearest triangle left out is known up to there. Returns (the new count, the
    distance every triangle left out keeps from x less the radius [m], between skin and radius + skin). One BVH
    traversal (see the module docstring)."""
    limit = candidates.capacity
    start = count
    listed = radius + skin
    search = listed + radius
    nearest_left_out = search
    query = wp.mesh_query_aabb(mesh, x - wp.vec3(search), x + wp.vec3(search))
    face = int(0)
    seen = int(0)
    while wp.mesh_query_aabb_next(query, face):
        seen += 1
        if seen > MAX_QUERY_TRIANGLES:
            wp.atomic_add(overflow, 0, 1)
            break
        d = wp.length(x - triangle_closest(mesh, face, x))
        if d >= listed:
            nearest_left_out = wp.min(nearest_left_out, d)
            continue
        if count == limit:
            wp.atomic_add(overflow, 0, 1)
            continue
        k = count
        while k > start and candidates.face[first + k - 1] > face:
            candidates.face[first + k] = candidates.face[first + k - 1]
            k -= 1
        candidates.face[first + k] = face
        count += 1
    return count, nearest_left_out - radius


@wp.kernel
def find_mesh_work(
    # Model:
    particles: ParticleModel,
    bodies: MeshBodyModel,
    # State in:
    particle_state_in: ParticleState,
    body_state_in: MeshBodyState,
    # Contacts in/out (the lists; the mesh slots of a particle that left):
    candidates: MeshCandidates,
    slots: ContactSlots,
    # State out:
    work_out: MeshWork,
):
    """Put particle i on the rebuild list if it moved more than its allowance in any body's frame (or has no
    list yet), else on the contact list if its list is not empty; an inactive particle that still holds lists
    has them and its mesh slots cleared."""
    i = wp.tid()
    n = candidates.particle_count
    if particle_state_in.active[i] == 0:
        if candidates.reference[i][3] >= 0.0:
            forget_candidates(candidates, slots, i)
        return
    world = particles.world[i]
    first_body = bodies.world_body_start[world]
    last_body = bodies.world_body_start[world + 1]
    if last_body == first_body:
        return
    x_i = particle_state_in.q[i]
    for b in range(first_body, last_body):
        ref = candidates.reference[(b - first_body) * n + i]
        d = body_frame_position(body_state_in, b, x_i) - wp.vec3(ref[0], ref[1], ref[2])
        if ref[3] < 0.0 or wp.dot(d, d) > ref[3] * ref[3]:
            append_work(work_out.count, 0, work_out.rebuild, i)
            return
    if candidates.end[(last_body - first_body - 1) * n + i] > 0:
        append_work(work_out.count, 1, work_out.contact, i)


@wp.func
def rebuild_particle(particles: ParticleModel, bodies: MeshBodyModel, particle_state_in: ParticleState,
                     body_state_in: MeshBodyState, candidates: MeshCandidates, slots: ContactSlots,
                     work_out: MeshWork, overflow_out: wp.array(dtype=wp.int32), i: int):
    """Rebuild particle i's triangle lists (:func:`rebuild_mesh_candidates`)."""
    n = candidates.particle_count
    world = particles.world[i]
    first_body = bodies.world_body_start[world]
    x_i = particle_state_in.q[i]
    r_i = particles.radius[i]
    skin = candidates.skin
    first = i * candidates.capacity
    count = int(0)
    for b in range(first_body, bodies.world_body_start[world + 1]):
        x = body_frame_position(body_state_in, b, x_i)
        # every point of the mesh is within bound_radius of bound_center: the clearance bounds the distance
        # to every triangle less the radius
        clearance = wp.length(x - bodies.bound_center[b]) - bodies.bound_radius[b] - r_i
        if clearance < skin:
            count, clearance = list_body_triangles(bodies.mesh[b], x, r_i, skin, candidates, first, count,
                                                   overflow_out)
        # no triangle left out comes nearer than r + clearance (≥ r + skin): half the skin kept for rounding
        allowance = clearance - 0.5 * skin
        candidates.reference[(b - first_body) * n + i] = wp.vec4(x[0], x[1], x[2], allowance)
        candidates.end[(b - first_body) * n + i] = count
    if count > 0:
        append_work(work_out.count, 1, work_out.contact, i)
    else:
        release_untouched_slots(slots, i, 0)  # no triangle in reach: no mesh contact can go on


@wp.kernel
def rebuild_mesh_candidates(
    # Model:
    particles: ParticleModel,
    bodies: MeshBodyModel,
    # State in:
    particle_state_in: ParticleState,
    body_state_in: MeshBodyState,
    # Contacts in/out (the lists; the mesh slots, freed where a list becomes empty):
    candidates: MeshCandidates,
    slots: ContactSlots,
    # State out (the contact list gains the rebuilt lists that are not empty):
    work_out: MeshWork,
    overflow_out: wp.array(dtype=wp.int32),
):
    """Rebuild the triangle lists of the particles of the rebuild list, thread k of ``work_out.rebuild_threads``
    taking entries k, k + threads, …: per body of its world, the triangles within R + skin, or none where it lies farther than R + skin
    outside the body's bounding sphere. A few particles rebuild in a step, so the launch is a few thousand
    threads, not one per particle (see :data:`REBUILD_THREADS`)."""
    k = wp.tid()
    if k == 0:
        work_out.tally[0] = work_out.tally[0] + wp.int64(work_out.count[0])
    entries = wp.min(work_out.count[0], work_out.rebuild.shape[0])
    j = k
    while j < entries:
        rebuild_particle(particles, bodies, particle_state_in, body_state_in, candidates, slots, work_out,
                         overflow_out, work_out.rebuild[j])
        j += work_out.rebuild_threads


@wp.func
def surface_contact(mesh: wp.uint64, face: int, x: wp.vec3, dist: float, tol: float):
    """(closest point [m], unit normal from the sphere centre x to the surface) of a touched triangle ``face``
    at distance ``dist`` [m] from x (body frame); a centre on the surface is pushed out along the face normal.
    Recomputed where needed rather than stored: the same inputs give the same bits."""
    p = triangle_closest(mesh, face, x)
    if dist > tol:
        return p, (p - x) / dist
    return p, -triangle_normal(mesh, face)


@wp.func
def touched_surfaces(mesh: wp.uint64, faces: wp.array(dtype=wp.int32), start: int, stop: int, x: wp.vec3,
                     radius: float, tol: float, overflow: wp.array(dtype=wp.int32)):
    """The triangles a sphere of ``radius`` at x (body frame) touches among the listed faces[start:stop] that
    survive rule 1: (their faces, their distances from x [m], count), in face order."""
    survivor_face = vec_survivor_i()
    survivor_dist = vec_survivor()
    survivors = int(0)
    for c in range(start, stop):
        face = faces[c]
        p = triangle_closest(mesh, face, x)
        d = wp.length(x - p)
        if d >= radius:
            continue
        # rule 1: c is dominated when its closest point lies on another touched triangle g, unless g's own
        # closest point coincides and g has the higher index (g touches too: it is no farther than P_c)
        dominated = bool(False)
        for g in range(start, stop):
            other = faces[g]
            if g != c and wp.length(triangle_closest(mesh, other, p) - p) <= tol:
                p_g = triangle_closest(mesh, other, x)
                if wp.length(x - p_g) < radius and (other < face or wp.length(p_g - p) > tol):
                    dominated = True
        if dominated:
            continue
        if survivors == SURVIVOR_CAPACITY:
            wp.atomic_add(overflow, 0, 1)
            continue
        survivor_face[survivors] = face
        survivor_dist[survivors] = d
        survivors += 1
    return survivor_face, survivor_dist, survivors


@wp.func
def merged_away(mesh: wp.uint64, x: wp.vec3, tol: float, survivor_face: vec_survivor_i, survivor_dist: vec_survivor,
                survivors: int, s: int, normal: wp.vec3, merge_cos: float):
    """Rule 2: survivor s (of unit ``normal``) is dropped when another survivor within the merge angle is deeper
    (ties: lower index)."""
    for u in range(survivors):
        if u != s:
            d_u = survivor_dist[u]
            if d_u < survivor_dist[s] or (d_u == survivor_dist[s] and u < s):
                p_u, n_u = surface_contact(mesh, survivor_face[u], x, d_u, tol)
                if wp.dot(normal, n_u) > merge_cos:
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


@wp.func
def body_surface_contacts(contact: ContactTables, bodies: MeshBodyModel, body_state_in: MeshBodyState,
                          faces: wp.array(dtype=wp.int32), slots: ContactSlots,
                          slot_normal_out: wp.array(dtype=wp.vec3), reaction_out: MeshBodyReaction,
                          overflow_out: wp.array(dtype=wp.int32), sphere: Sphere, i: int, b: int, start: int,
                          stop: int, force: wp.vec3, torque: wp.vec3, count: int, touched: int):
    """The contacts of particle i (``sphere``) with body b among its listed ``faces[start:stop]``: returns
    ``force`` [N], ``torque`` [N m] and ``count`` with this body's contacts added and the ``touched`` slot bits;
    adds the reaction to body b (:func:`particle_mesh_contacts`)."""
    x_i = sphere.position
    r_i = sphere.radius
    pose = body_state_in.transform[b]
    x = wp.transform_point(wp.transform_inverse(pose), x_i)
    mesh = bodies.mesh[b]
    tol = 2.0e-6 * (wp.length(x) + r_i)
    survivor_face, survivor_dist, survivors = touched_surfaces(mesh, faces, start, stop, x, r_i, tol, overflow_out)
    body_f = wp.vec3(0.0)
    body_t = wp.vec3(0.0)
    ref = wp.transform_point(pose, bodies.reference_point[b])
    params = pair_parameters(contact, sphere.world, sphere.material, bodies.material[b])
    rotation = wp.transform_get_rotation(pose)
    for s in range(survivors):
        dist = survivor_dist[s]
        point, n_s = surface_contact(mesh, survivor_face[s], x, dist, tol)
        if merged_away(mesh, x, tol, survivor_face, survivor_dist, survivors, s, n_s, bodies.merge_cos):
            continue
        slot, free = find_surface_slot(slots, slot_normal_out, i, b, n_s, bodies.merge_cos, touched)
        slot = acquire_slot(slots, i, slot, free, b, overflow_out)
        if slot < 0:
            continue
        touched = touched | (1 << slot)
        address = slot_address(slots, i, slot)
        slot_normal_out[address] = n_s
        count += 1
        n = wp.transform_vector(pose, n_s)
        p_world = wp.transform_point(pose, point)
        w_body = body_state_in.angular_velocity[b]
        v_wall = body_state_in.linear_velocity[b] + wp.cross(w_body, p_world - body_state_in.center[b])
        v_rel = sphere.velocity + wp.cross(sphere.angular_velocity, n * r_i) - v_wall
        geometry = wall_geometry(n, r_i - dist, v_rel, sphere, w_body)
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
        dt = contact.laws.dt
        wp.atomic_add(reaction_out.force, b, body_f)
        wp.atomic_add(reaction_out.torque, b, body_t)
        wp.atomic_add(reaction_out.impulse, b, wp.vec3d(body_f) * wp.float64(dt))
        wp.atomic_add(reaction_out.angular_impulse, b, wp.vec3d(body_t) * wp.float64(dt))
    return force, torque, count, touched


@wp.func
def particle_mesh_contact(particles: ParticleModel, contact: ContactTables, bodies: MeshBodyModel,
                          particle_state_in: ParticleState, body_state_in: MeshBodyState,
                          candidates: MeshCandidates, slots: ContactSlots, slot_normal_out: wp.array(dtype=wp.vec3),
                          particle_result_out: ParticleResult, reaction_out: MeshBodyReaction,
                          overflow_out: wp.array(dtype=wp.int32), i: int):
    """The mesh contacts of particle i, which holds a triangle list, body by body of its world
    (:func:`particle_mesh_contacts`)."""
    world = particles.world[i]
    first_body = bodies.world_body_start[world]
    sphere = read_sphere(particles, particle_state_in, i)
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    count = int(0)
    touched = int(0)
    first = i * candidates.capacity
    start = first
    for b in range(first_body, bodies.world_body_start[world + 1]):
        stop = first + candidates.end[(b - first_body) * candidates.particle_count + i]
        if stop == start:
            continue
        force, torque, count, touched = body_surface_contacts(contact, bodies, body_state_in, candidates.face, slots,
                                                              slot_normal_out, reaction_out, overflow_out, sphere, i,
                                                              b, start, stop, force, torque, count, touched)
        start = stop
    add_particle_result(particle_result_out.force, particle_result_out.torque, particle_result_out.contact_count, i,
                        force, torque, count)
    release_untouched_slots(slots, i, touched)


@wp.kernel
def particle_mesh_contacts(
    # Model:
    particles: ParticleModel,
    contact: ContactTables,
    bodies: MeshBodyModel,
    # State in:
    particle_state_in: ParticleState,
    body_state_in: MeshBodyState,
    # Contacts in/out (triangle lists, the particles with one; slots keyed by body, springs in its frame):
    candidates: MeshCandidates,
    work: MeshWork,
    slots: ContactSlots,
    slot_normal_out: wp.array(dtype=wp.vec3),
    # State out (added to the particles' result; the bodies' reaction, per step and integrated over time):
    particle_result_out: ParticleResult,
    reaction_out: MeshBodyReaction,
    overflow_out: wp.array(dtype=wp.int32),
):
    """Adds the force and torque of every mesh contact of particle i (one thread per listed particle at a time, no
    atomics on particles) and the reaction on each body (atomics per particle and body). The normal passed to
    ``contact_response`` points from the particle to the wall; the wall's velocity at the contact point
    v + ω × (p − c) enters the relative velocity; EPSD rolling sees ω_i − ω_body. Thread k takes entries k, k +
    threads, … of the contact list (``work.contact_threads`` threads) and tests only the triangles of its list
    (:func:`find_mesh_work` and :func:`rebuild_mesh_candidates` ran before in the step); a particle with no list
    holds no mesh slot."""
    k = wp.tid()
    if k == 0:
        work.tally[1] = work.tally[1] + wp.int64(work.count[1])
    entries = wp.min(work.count[1], work.contact.shape[0])
    j = k
    while j < entries:
        particle_mesh_contact(particles, contact, bodies, particle_state_in, body_state_in, candidates, slots,
                              slot_normal_out, particle_result_out, reaction_out, overflow_out, work.contact[j])
        j += work.contact_threads


@wp.kernel
def finish_mesh_step(
    # State in/out (the bodies' clock; the work lists, emptied for the next step):
    step_counter_out: wp.array(dtype=wp.int32),
    work: MeshWork,
):
    """End of a step, one thread: step ← step + 1 (the device clock of the kinematic bodies,
    :func:`warpdem.kernels.kinematics.update_body_poses`) and both work lists emptied (one launch for both)."""
    step_counter_out[0] = step_counter_out[0] + 1
    work.count[0] = 0
    work.count[1] = 0


# -- the launches of the mesh stage (warpdem.engine.bodies.MeshBodiesStage), each recorded by the solver --------
def launch_find_mesh_work(solver, key: str, *, particles: ParticleModel, bodies: MeshBodyModel,
                          particle_state_in: ParticleState, body_state_in: MeshBodyState,
                          candidates: MeshCandidates, slots: ContactSlots, work_out: MeshWork) -> None:
    """:func:`find_mesh_work`, one thread per particle, as the step's stage ``key`` (``solver.launch``)."""
    solver.launch(key, find_mesh_work, candidates.particle_count,
                  inputs=[particles, bodies, particle_state_in, body_state_in, candidates, slots, work_out])


def launch_rebuild_mesh_candidates(solver, key: str, *, particles: ParticleModel, bodies: MeshBodyModel,
                                   particle_state_in: ParticleState, body_state_in: MeshBodyState,
                                   candidates: MeshCandidates, slots: ContactSlots, work_out: MeshWork,
                                   overflow_out: wp.array) -> None:
    """:func:`rebuild_mesh_candidates`, ``work_out.rebuild_threads`` threads, as the step's stage ``key``."""
    solver.launch(key, rebuild_mesh_candidates, work_out.rebuild_threads,
                  inputs=[particles, bodies, particle_state_in, body_state_in, candidates, slots, work_out,
                          overflow_out])


def launch_particle_mesh_contacts(solver, key: str, *, particles: ParticleModel, contact: ContactTables,
                                  bodies: MeshBodyModel, particle_state_in: ParticleState,
                                  body_state_in: MeshBodyState, candidates: MeshCandidates, work: MeshWork,
                                  slots: ContactSlots, slot_normal_out: wp.array,
                                  particle_result_out: ParticleResult, reaction_out: MeshBodyReaction,
                                  overflow_out: wp.array) -> None:
    """:func:`particle_mesh_contacts`, ``work.contact_threads`` threads, as the step's stage ``key``."""
    solver.launch(key, particle_mesh_contacts, work.contact_threads,
                  inputs=[particles, contact, bodies, particle_state_in, body_state_in, candidates, work, slots,
                          slot_normal_out, particle_result_out, reaction_out, overflow_out])


def launch_finish_mesh_step(solver, key: str, *, step_counter_out: wp.array, work: MeshWork) -> None:
    """:func:`finish_mesh_step`, one thread, as the step's stage ``key``."""
    solver.launch(key, finish_mesh_step, 1, inputs=[step_counter_out, work])
