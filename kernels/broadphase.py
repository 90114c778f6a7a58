"""Broad phase: a spatial hash of cells keyed by (cell, world), sorted once per step.

Particles are binned into cubic cells of edge ``cell_size`` (≥ the largest contact distance, 2 R_max). The key
of a particle is a hash of its integer cell coordinates and its world id, masked to the table size; inactive
particles get the key ``table_size`` and sort to the end. After a stable radix sort of (key, particle index),
``cell_start[key]`` holds the first sorted position of each key seen this step. Stale entries from earlier steps
are recognised because ``sorted_keys[cell_start[key]] != key``, so the table never needs clearing.
Different cells (or worlds) can share a key; a query therefore checks each candidate's true cell and world,
which also makes every neighbour appear exactly once.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class CellGrid:
    """The broad phase of one search: cells of edge 1 / ``inv_cell_size`` hashed with their world into
    ``table_size`` keys, and the particles sorted by key (what :func:`compute_cell_keys`, the sort and
    :func:`find_cell_starts` write; what the neighbour search reads)."""

    inv_cell_size: float
    """1 / cell edge [1/m]."""
    table_size: int
    """Keys of the hash table, a power of two; an inactive particle gets the key ``table_size``."""
    particle_count: int
    sorted_key: wp.array(dtype=wp.int32)
    """Key of each sorted position, shape [2 · particle_count] (the second half is the sort's scratch)."""
    sorted_particle: wp.array(dtype=wp.int32)
    """Particle at each sorted position, same shape."""
    cell_start: wp.array(dtype=wp.int32)
    """First sorted position of each key, shape [table_size] (stale where ``sorted_key`` there differs)."""


@wp.func
def cell_coord(x: wp.vec3, inv_cell_size: float):
    return wp.vec3i(
        int(wp.floor(x[0] * inv_cell_size)),
        int(wp.floor(x[1] * inv_cell_size)),
        int(wp.floor(x[2] * inv_cell_size)),
    )


@wp.func
def cell_hash(c: wp.vec3i, world: int, table_mask: int):
    h = (
        (wp.uint32(c[0]) * wp.uint32(73856093))
        ^ (wp.uint32(c[1]) * wp.uint32(19349663))
        ^ (wp.uint32(c[2]) * wp.uint32(83492791))
        ^ (wp.uint32(world) * wp.uint32(2654435761))
    )
    return int(h & wp.uint32(table_mask))


@wp.kernel
def compute_cell_keys(
    # Model:
    particle_world: wp.array(dtype=wp.int32),
    # State in:
    grid_in: CellGrid,
    particle_q_in: wp.array(dtype=wp.vec3),
    particle_active_in: wp.array(dtype=wp.int32),
    # State out:
    cell_key_out: wp.array(dtype=wp.int32),
    cell_particle_out: wp.array(dtype=wp.int32),
):
    """Key and index of each particle, which the sort then orders in place (the grid's ``sorted_key`` and
    ``sorted_particle``)."""
    i = wp.tid()
    if particle_active_in[i] == 0:
        cell_key_out[i] = grid_in.table_size
    else:
        cell = cell_coord(particle_q_in[i], grid_in.inv_cell_size)
        cell_key_out[i] = cell_hash(cell, particle_world[i], grid_in.table_size - 1)
    cell_particle_out[i] = i


@wp.kernel
def find_cell_starts(
    # State in:
    grid_in: CellGrid,
    # State out:
    cell_start_out: wp.array(dtype=wp.int32),
):
    """``cell_start_out[key]`` ← the first sorted position of each key present (the grid's ``cell_start``)."""
    k = wp.tid()
    key = grid_in.sorted_key[k]
    if key < grid_in.table_size:
        if k == 0:
            cell_start_out[key] = k
        elif grid_in.sorted_key[k - 1] != key:
            cell_start_out[key] = k


# -- launches ----------------------------------------------------------------------------------------------------
def launch_compute_cell_keys(solver, key: str, *, particle_world: wp.array, grid_in: CellGrid,
                             particle_q_in: wp.array, particle_active_in: wp.array, cell_key_out: wp.array,
                             cell_particle_out: wp.array) -> None:
    """:func:`compute_cell_keys`, one thread per particle, as the step's stage ``key`` (``solver.launch``)."""
    solver.launch(key, compute_cell_keys, grid_in.particle_count, inputs=dict(
        particle_world=particle_world, grid_in=grid_in, particle_q_in=particle_q_in,
        particle_active_in=particle_active_in, cell_key_out=cell_key_out, cell_particle_out=cell_particle_out))


def launch_find_cell_starts(solver, key: str, *, grid_in: CellGrid, cell_start_out: wp.array) -> None:
    """:func:`find_cell_starts`, one thread per sorted particle, as the step's stage ``key``."""
    solver.launch(key, find_cell_starts, grid_in.particle_count,
                  inputs=dict(grid_in=grid_in, cell_start_out=cell_start_out))
