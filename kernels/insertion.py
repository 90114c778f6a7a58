"""Insertion stage: point queries against a closed triangle mesh (inside test and clearance to the surface), the
activation of reserved particle slots, and the placement of factory particles on the device.

The mesh queries serve, on the host side, mesh insertion regions (a sphere may be placed only where its centre
is inside the mesh and its radius fits inside the clearance) and the sphere filling of multi-sphere clumps (the
clearance at an interior point is the radius of the largest sphere centred there that stays inside).
"""

import warp as wp

from warpdem.kernels.contact_slots import ContactSlots, slot_address

wp.set_module_options({"enable_backward": False})


@wp.kernel
def mesh_point_clearance(
    # Model:
    mesh_id: wp.uint64,
    max_distance: float,
    # State in:
    point_in: wp.array(dtype=wp.vec3),
    # State out:
    inside_out: wp.array(dtype=wp.int32),
    clearance_out: wp.array(dtype=float),
):
    """Inside flag (1 inside, 0 outside) and distance [m] from each point to the closest mesh surface point.

    Inside/outside uses the generalised winding number (robust to small gaps between triangles); a point
    farther than ``max_distance`` from every triangle is reported outside at distance ``max_distance``.
    Shapes: point_in [n], inside_out [n], clearance_out [n].
    """
    tid = wp.tid()
    p = point_in[tid]
    q = wp.mesh_query_point_sign_winding_number(mesh_id, p, max_distance, 2.0, 0.5)
    if q.result:
        closest = wp.mesh_eval_position(mesh_id, q.face, q.u, q.v)
        clearance_out[tid] = wp.length(p - closest)
        if q.sign < 0.0:
            inside_out[tid] = 1
        else:
            inside_out[tid] = 0
    else:
        clearance_out[tid] = max_distance
        inside_out[tid] = 0


def launch_mesh_point_clearance(device, *, mesh_id, max_distance: float, point_in: wp.array, inside_out: wp.array,
                                clearance_out: wp.array) -> None:
    """:func:`mesh_point_clearance`, one thread per point, on ``device``; ``max_distance`` [m]."""
    wp.launch(mesh_point_clearance, point_in.shape[0], inputs=[mesh_id, float(max_distance), point_in, inside_out,
                                                                clearance_out], device=device)


# ---------------------------------------------------------------------------------------------------------
# Placement of factory particles on the device (warpdem.engine.insertion.DeviceFeeder)
# ---------------------------------------------------------------------------------------------------------
#
# Each world with a factory has a dense grid of cubic cells over its factories' regions (one margin cell on
# every side), cell edge >= the largest sum of radii plus the gap, each cell listing up to `cell_capacity`
# particle slots. A placement round: every pending slot draws a candidate centre in its region and tests it
# against the particles listed in the 27 cells around it (a full cell blocks: never an overlap); the accepted
# candidates are listed in a second grid and each defers to an accepted candidate of its world with a lower
# slot index that it overlaps (of each overlapping pair the first is kept, as the host factory does); the
# survivors are activated and listed with the particles for the next round. ``gap`` [m] is the largest surface
# gap any factory asks for.

REGION_BOX = wp.constant(0)
REGION_CYLINDER = wp.constant(1)


@wp.struct
class SphereSlots:
    """What activating a particle slot writes: the slot's size and mass (Model) and its motion, active flag and
    contact slots (State); the arrays of :class:`warpdem.engine.types.Model` / ``State`` of the same names, and
    the particle–particle and wall contact slots as the contact kernels see them."""

    particle_radius: wp.array(dtype=float)
    particle_mass: wp.array(dtype=float)
    particle_inv_mass: wp.array(dtype=float)
    particle_inv_inertia: wp.array(dtype=float)
    particle_q: wp.array(dtype=wp.vec3)
    particle_qd: wp.array(dtype=wp.vec3)
    particle_omega: wp.array(dtype=wp.vec3)
    particle_active: wp.array(dtype=wp.int32)
    contacts: ContactSlots
    walls: ContactSlots


@wp.func
def write_sphere_slot(slots: SphereSlots, i: int, r: float, density: float, position: wp.vec3, velocity: wp.vec3):
    """Make slot ``i`` an active solid sphere of radius ``r`` [m] and ``density`` [kg/m³] at ``position`` [m]
    with ``velocity`` [m/s]: m = ρ 4/3 π r³, I = 2/5 m r², zero spin, no contact history."""
    m = density * (4.0 / 3.0) * wp.pi * r * r * r
    slots.particle_radius[i] = r
    slots.particle_mass[i] = m
    slots.particle_inv_mass[i] = 1.0 / m
    slots.particle_inv_inertia[i] = 1.0 / (0.4 * m * r * r)
    slots.particle_q[i] = position
    slots.particle_qd[i] = velocity
    slots.particle_omega[i] = wp.vec3(0.0, 0.0, 0.0)
    for s in range(slots.contacts.count):
        slots.contacts.key[slot_address(slots.contacts, i, s)] = -1
    for s in range(slots.walls.count):
        slots.walls.key[slot_address(slots.walls, i, s)] = -1
    slots.particle_active[i] = 1


@wp.kernel
def activate_slots(
    # Model:
    density: float,
    # State in:
    slot_in: wp.array(dtype=wp.int32),
    position_in: wp.array(dtype=wp.vec3),
    velocity_in: wp.array(dtype=wp.vec3),
    radius_in: wp.array(dtype=float),
    # State out:
    slots_out: SphereSlots,
):
    """Make each listed slot ``slot_in[k]`` an active solid sphere of ``radius_in[k]`` [m] and ``density``
    [kg/m³] at ``position_in[k]`` [m] with ``velocity_in[k]`` [m/s] (:func:`write_sphere_slot`; ``slots_out``
    holds the slot's size and mass in the Model and its motion in the State). Shapes: the inputs [k]."""
    k = wp.tid()
    write_sphere_slot(slots_out, slot_in[k], radius_in[k], density, position_in[k], velocity_in[k])


def launch_activate_slots(device, *, density: float, slot_in: wp.array, position_in: wp.array, velocity_in: wp.array,
                          radius_in: wp.array, slots_out: SphereSlots) -> None:
    """:func:`activate_slots`, one thread per listed slot, on ``device`` (between steps); ``density`` [kg/m³]."""
    wp.launch(activate_slots, slot_in.shape[0],
              inputs=[float(density), slot_in, position_in, velocity_in, radius_in, slots_out], device=device)


@wp.struct
class PlacementGrid:
    """Dense cell grids of the worlds with factories, concatenated: world w's grid starts at cell ``world_start[w]``
    (-1: no grid), has ``world_dims[w]`` cells from corner ``world_lo[w]`` [m], cells of edge 1 / ``inv_cell`` [m],
    each listing up to ``cell_capacity`` items."""

    world_lo: wp.array(dtype=wp.vec3)
    world_dims: wp.array(dtype=wp.vec3i)
    world_start: wp.array(dtype=wp.int32)
    inv_cell: float
    cell_capacity: int


@wp.struct
class FactoryQueue:
    """The factories and their queued particles, shapes [queue] (slot_*) and [factory] (factory_*, region_*):
    the particle slot each queued particle fills, its rank in its factory's queue, its factory and world, the
    queue's cumulative mass up to it [kg] (float64) and its radius [m]; each factory's seed, mass rate [kg/s]
    (negative: all due at the start), start time [s], density [kg/m³], initial velocity [m/s] and region (kind
    REGION_BOX: corners a, b; REGION_CYLINDER: base a, unit axis b, radial axes e1, e2, radius and height in
    size); ``gap`` [m], the surface gap kept to every other particle."""

    slot_particle: wp.array(dtype=wp.int32)
    slot_rank: wp.array(dtype=wp.int32)
    slot_factory: wp.array(dtype=wp.int32)
    slot_world: wp.array(dtype=wp.int32)
    slot_cumulative_mass: wp.array(dtype=wp.float64)
    slot_radius: wp.array(dtype=float)
    factory_seed: wp.array(dtype=wp.int32)
    factory_rate: wp.array(dtype=wp.float64)
    factory_start: wp.array(dtype=wp.float64)
    factory_density: wp.array(dtype=float)
    factory_velocity: wp.array(dtype=wp.vec3)
    region_kind: wp.array(dtype=wp.int32)
    region_a: wp.array(dtype=wp.vec3)
    region_b: wp.array(dtype=wp.vec3)
    region_e1: wp.array(dtype=wp.vec3)
    region_e2: wp.array(dtype=wp.vec3)
    region_size: wp.array(dtype=wp.vec2)
    gap: float


@wp.struct
class GridCells:
    """The items listed in each cell of the placement grids: ``count`` [cells] (beyond ``cell_capacity`` only the
    count grows) and ``item`` [cells · cell_capacity], the k-th item of cell c at c · cell_capacity + k."""

    count: wp.array(dtype=wp.int32)
    item: wp.array(dtype=wp.int32)


@wp.func
def grid_cell(grid: PlacementGrid, w: int, p: wp.vec3) -> wp.vec3i:
    """Cell (ix, iy, iz) of point ``p`` in world ``w``'s grid; (-1, -1, -1) outside."""
    lo = grid.world_lo[w]
    dims = grid.world_dims[w]
    ix = int(wp.floor((p[0] - lo[0]) * grid.inv_cell))
    iy = int(wp.floor((p[1] - lo[1]) * grid.inv_cell))
    iz = int(wp.floor((p[2] - lo[2]) * grid.inv_cell))
    if ix < 0 or iy < 0 or iz < 0 or ix >= dims[0] or iy >= dims[1] or iz >= dims[2]:
        return wp.vec3i(-1, -1, -1)
    return wp.vec3i(ix, iy, iz)


@wp.func
def grid_flat(grid: PlacementGrid, w: int, c: wp.vec3i) -> int:
    dims = grid.world_dims[w]
    return grid.world_start[w] + (c[0] * dims[1] + c[1]) * dims[2] + c[2]


@wp.func
def grid_append(grid: PlacementGrid, cell: int, item: int, cells: GridCells):
    """List ``item`` in ``cell``; beyond the capacity only the count grows (the cell then blocks placement)."""
    k = wp.atomic_add(cells.count, cell, 1)
    if k < grid.cell_capacity:
        cells.item[cell * grid.cell_capacity + k] = item


@wp.kernel
def bin_items(
    # Model:
    grid: PlacementGrid,
    item_world: wp.array(dtype=wp.int32),
    # State in:
    item_q_in: wp.array(dtype=wp.vec3),
    item_flag_in: wp.array(dtype=wp.int32),
    # State out:
    cells_out: GridCells,
):
    """List every flagged item (a particle by its active flag, or a candidate by its accept flag) by its index in
    its world's placement grid (cell counts zeroed by the caller)."""
    i = wp.tid()
    if item_flag_in[i] == 0:
        return
    w = item_world[i]
    if grid.world_start[w] < 0:
        return
    c = grid_cell(grid, w, item_q_in[i])
    if c[0] < 0:
        return
    grid_append(grid, grid_flat(grid, w, c), i, cells_out)


def launch_bin_items(device, *, grid: PlacementGrid, item_world: wp.array, item_q_in: wp.array,
                     item_flag_in: wp.array, cells_out: GridCells, record: bool = False):
    """:func:`bin_items`, one thread per item of ``item_world``, on ``device``; with ``record`` the recorded
    launch, not run (``wp.launch(record_cmd=True)``: replay it with ``.launch()``)."""
    return wp.launch(bin_items, item_world.shape[0], inputs=[grid, item_world, item_q_in, item_flag_in, cells_out],
                     device=device, record_cmd=record)


@wp.func
def grid_blocked(
    grid: PlacementGrid,
    w: int,
    c: wp.vec3i,
    p: wp.vec3,
    r: float,
    gap: float,
    below: int,
    cells: GridCells,
    item_q: wp.array(dtype=wp.vec3),
    item_radius: wp.array(dtype=float),
) -> bool:
    """True when a sphere at ``p`` of radius ``r`` [m] comes within ``gap`` of a listed item of index < ``below``
    in the 27 cells around cell ``c`` of world ``w``, or when one of those cells holds more items than it lists
    (then we cannot tell, and block rather than risk an overlap)."""
    dims = grid.world_dims[w]
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                nc = wp.vec3i(c[0] + dx, c[1] + dy, c[2] + dz)
                if nc[0] < 0 or nc[1] < 0 or nc[2] < 0 or nc[0] >= dims[0] or nc[1] >= dims[1] or nc[2] >= dims[2]:
                    continue
                cell = grid_flat(grid, w, nc)
                count = cells.count[cell]
                if count > grid.cell_capacity:
                    return True
                for s in range(count):
                    j = cells.item[cell * grid.cell_capacity + s]
                    if j < below:
                        reach = r + item_radius[j] + gap
                        d = p - item_q[j]
                        if wp.dot(d, d) < reach * reach:
                            return True
    return False


@wp.func
def region_sample(queue: FactoryQueue, f: int, r: float, u: wp.vec3) -> wp.vec3:
    """Centre in factory ``f``'s region for a sphere of radius ``r`` from three uniforms ``u`` in [0, 1): a box
    [a, b] (a + r + u (b - a - 2 r)), or a cylinder (uniform over the disc of radius R - r and the height
    r .. H - r), as the host regions sample."""
    a = queue.region_a[f]
    b = queue.region_b[f]
    if queue.region_kind[f] == REGION_BOX:
        return wp.vec3(a[0] + r + u[0] * (b[0] - a[0] - 2.0 * r), a[1] + r + u[1] * (b[1] - a[1] - 2.0 * r),
                       a[2] + r + u[2] * (b[2] - a[2] - 2.0 * r))
    size = queue.region_size[f]
    rho = wp.max(size[0] - r, 0.0) * wp.sqrt(u[0])
    phi = 2.0 * wp.pi * u[1]
    h = r + u[2] * wp.max(size[1] - 2.0 * r, 0.0)
    return a + (rho * wp.cos(phi)) * queue.region_e1[f] + (rho * wp.sin(phi)) * queue.region_e2[f] + h * b


@wp.kernel
def propose_candidates(
    # Model:
    queue: FactoryQueue,
    grid: PlacementGrid,
    particle_radius: wp.array(dtype=float),
    particle_count: int,
    due_time: wp.float64,
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_cells_in: GridCells,
    slot_placed_in: wp.array(dtype=wp.int32),
    # State out:
    slot_attempts_out: wp.array(dtype=wp.int32),
    candidate_q_out: wp.array(dtype=wp.vec3),
    candidate_ok_out: wp.array(dtype=wp.int32),
):
    """Queued particle k is due at ``due_time`` [s] once its factory's target mass rate · (due_time - start)
    reaches the queue's cumulative mass up to and including k [kg] (a negative rate: the whole queue is due at
    the start); each due, unplaced one draws one candidate centre (its own random stream: factory seed, rank in
    the queue, attempt, so a world places as it does alone) and keeps it if it overlaps no listed particle."""
    k = wp.tid()
    candidate_ok_out[k] = 0
    if slot_placed_in[k] != 0:
        return
    f = queue.slot_factory[k]
    start = queue.factory_start[f]
    rate = queue.factory_rate[f]
    if due_time < start:
        return
    if rate >= wp.float64(0.0) and queue.slot_cumulative_mass[k] > rate * (due_time - start) * wp.float64(1.0 + 1e-12):
        return
    attempt = slot_attempts_out[k]
    slot_attempts_out[k] = attempt + 1
    rng = wp.rand_init(queue.factory_seed[f] + 7919 * attempt, queue.slot_rank[k])
    r = queue.slot_radius[k]
    p = region_sample(queue, f, r, wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng)))
    candidate_q_out[k] = p
    w = queue.slot_world[k]
    c = grid_cell(grid, w, p)
    if c[0] < 0:
        return
    if grid_blocked(grid, w, c, p, r, queue.gap, particle_count, particle_cells_in, particle_q_in, particle_radius):
        return
    candidate_ok_out[k] = 1


def launch_propose_candidates(device, *, queue: FactoryQueue, grid: PlacementGrid, particle_radius: wp.array,
                              particle_count: int, due_time: float, particle_q_in: wp.array,
                              particle_cells_in: GridCells, slot_placed_in: wp.array, slot_attempts_out: wp.array,
                              candidate_q_out: wp.array, candidate_ok_out: wp.array, record: bool = False):
    """:func:`propose_candidates`, one thread per queued particle, on ``device`` (``due_time`` [s]); with
    ``record`` the recorded launch, not run (:func:`launch_bin_items`)."""
    return wp.launch(propose_candidates, queue.slot_particle.shape[0],
                     inputs=[queue, grid, particle_radius, int(particle_count), wp.float64(due_time), particle_q_in,
                             particle_cells_in, slot_placed_in, slot_attempts_out, candidate_q_out, candidate_ok_out],
                     device=device, record_cmd=record)


@wp.kernel
def commit_candidates(
    # Model:
    queue: FactoryQueue,
    grid: PlacementGrid,
    time: wp.float64,
    # State in:
    candidate_q_in: wp.array(dtype=wp.vec3),
    candidate_ok_in: wp.array(dtype=wp.int32),
    candidate_cells_in: GridCells,
    # State out:
    slot_placed_out: wp.array(dtype=wp.int32),
    slot_time_out: wp.array(dtype=wp.float64),
    factory_placed_out: wp.array(dtype=wp.int32),
    particle_cells_out: GridCells,
    slots_out: SphereSlots,
):
    """Activate each accepted candidate that overlaps no accepted candidate of a lower queue index in its world,
    count it for its factory and list it in the particle grid for the next round."""
    k = wp.tid()
    if candidate_ok_in[k] == 0:
        return
    f = queue.slot_factory[k]
    w = queue.slot_world[k]
    p = candidate_q_in[k]
    r = queue.slot_radius[k]
    c = grid_cell(grid, w, p)
    if grid_blocked(grid, w, c, p, r, queue.gap, k, candidate_cells_in, candidate_q_in, queue.slot_radius):
        return
    i = queue.slot_particle[k]
    write_sphere_slot(slots_out, i, r, queue.factory_density[f], p, queue.factory_velocity[f])
    slot_placed_out[k] = 1
    slot_time_out[k] = time
    wp.atomic_add(factory_placed_out, f, 1)
    grid_append(grid, grid_flat(grid, w, c), i, particle_cells_out)


def launch_commit_candidates(device, *, queue: FactoryQueue, grid: PlacementGrid, time: float,
                             candidate_q_in: wp.array, candidate_ok_in: wp.array, candidate_cells_in: GridCells,
                             slot_placed_out: wp.array, slot_time_out: wp.array, factory_placed_out: wp.array,
                             particle_cells_out: GridCells, slots_out: SphereSlots, record: bool = False):
    """:func:`commit_candidates`, one thread per queued particle, on ``device`` (``time`` [s]); with ``record``
    the recorded launch, not run (:func:`launch_bin_items`)."""
    return wp.launch(commit_candidates, queue.slot_particle.shape[0],
                     inputs=[queue, grid, wp.float64(time), candidate_q_in, candidate_ok_in, candidate_cells_in,
                             slot_placed_out, slot_time_out, factory_placed_out, particle_cells_out, slots_out],
                     device=device, record_cmd=record)
