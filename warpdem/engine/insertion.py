"""Activating reserved particle slots between solver launches: what turns a :class:`warpdem.engine.particles.Factory`
into particles of a running simulation.

A scene reserves inactive slots with ``ModelBuilder.reserve(count, radius, material, world)`` (``radius`` the
largest the factory can draw, so that the broad-phase cell holds every contact), then, in a host hook between
launches, :func:`activate_particles` writes position, velocity and size into some of those slots and marks them
active. :class:`FactoryFeeder` does the whole loop for one or more factories (one per world, say).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from warpdem.engine.checkpoint_state import HostArray, host_arrays, warp_arrays
from warpdem.engine.particles import BoxRegion, CylinderRegion
from warpdem.errors import CapacityError, ParameterError, check_range
from warpdem.kernels.insertion import (REGION_BOX, REGION_CYLINDER, FactoryQueue, GridCells, PlacementGrid,
                                       SphereSlots, launch_activate_slots, launch_bin_items, launch_commit_candidates,
                                       launch_propose_candidates)
from warpdem.engine.solver import warp_struct


def sphere_slots(model, state) -> SphereSlots:
    """The :class:`SphereSlots` of a Model and State (host side): the slot arrays of the same names and the
    particle–particle and wall contact slots (:meth:`warpdem.engine.types.Model.contact_slots`, ``wall_slots``)."""
    out = SphereSlots()
    for name in ("particle_radius", "particle_mass", "particle_inv_mass", "particle_inv_inertia"):
        setattr(out, name, getattr(model, name))
    for name in ("particle_q", "particle_qd", "particle_omega", "particle_active"):
        setattr(out, name, getattr(state, name))
    out.contacts = model.contact_slots(state)
    out.walls = model.wall_slots(state)
    return out


def activate_particles(model, state, idx, position, velocity, radius, density: float) -> None:
    """Turn the inactive slots ``idx`` [k] into spheres: centre ``position`` [k, 3] m, ``velocity`` [k, 3] m/s
    (or one 3-vector), ``radius`` [k] m (or a scalar), solid of ``density`` [kg/m³]; zero spin, no contact history.

    Sets the slot's radius, mass, inverse mass and inverse inertia in the Model, so a slot reserved for a
    distribution holds any of its sizes; a radius above half the broad-phase cell (``model.cell_size``, fixed
    at finalize from the largest reserved radius) is refused, as is an active slot. Slots keep their material
    and world. Host call between solver launches (not inside a captured graph).
    """
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    k = idx.size
    if k == 0:
        return
    n = model.particle_count
    if idx.min() < 0 or idx.max() >= n:
        raise ParameterError("idx", int(idx.max() if idx.max() >= n else idx.min()), f"slot indices in [0, {n - 1}]")
    if np.unique(idx).size != k:
        raise ParameterError("idx", "repeated slot", "distinct slot indices")
    pos = np.asarray(position, dtype=np.float64).reshape(-1, 3)
    if pos.shape[0] != k or not np.all(np.isfinite(pos)):
        raise ParameterError("position", f"shape {pos.shape}", f"finite positions [m] of shape ({k}, 3)")
    vel = np.broadcast_to(np.asarray(velocity, dtype=np.float64), (k, 3)) if np.size(velocity) == 3 else \
        np.asarray(velocity, dtype=np.float64).reshape(-1, 3)
    if vel.shape[0] != k or not np.all(np.isfinite(vel)):
        raise ParameterError("velocity", f"shape {vel.shape}", f"finite velocities [m/s] of shape ({k}, 3)")
    rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), (k,)) if np.ndim(radius) == 0 else \
        np.asarray(radius, dtype=np.float64).reshape(-1)
    if rad.shape[0] != k or not np.all(np.isfinite(rad)) or rad.min() <= 0.0:
        raise ParameterError("radius", rad.tolist()[:4], f"{k} radii > 0 [m]")
    if rad.max() > 0.5 * model.cell_size * (1.0 + 1e-6):
        raise ParameterError("radius", float(rad.max()), f"at most half the broad-phase cell, {0.5 * model.cell_size:g} m",
                             "reserve the slots with the largest radius the factory can draw")
    check_range("density", density, 0.0, None, lo_open=True)
    active = state.particle_active.numpy()[idx]
    if np.any(active):
        raise ParameterError("idx", int(idx[np.flatnonzero(active)[0]]), "inactive (reserved) slots")
    device = model.device
    launch_activate_slots(device, density=density,
                          slot_in=wp.array(idx.astype(np.int32), dtype=wp.int32, device=device),
                          position_in=wp.array(pos.astype(np.float32), dtype=wp.vec3, device=device),
                          velocity_in=wp.array(np.ascontiguousarray(vel, dtype=np.float32), dtype=wp.vec3,
                                               device=device),
                          radius_in=wp.array(rad.astype(np.float32), dtype=float, device=device),
                          slots_out=sphere_slots(model, state))


class FactoryFeeder:
    """Runs factories in reserved slots: each call inserts what every factory has due.

    ``factories``: list of :class:`warpdem.engine.particles.Factory`; ``slots``: for each factory the slot indices
    [k] reserved for it (all in the factory's world, used in order, never reused). ``interval`` [s]: the time
    between calls (the factory inserts, at time t, what is due by t + interval). Call ``feeder(sim)`` as a
    scene hook (``sim.model``, ``sim.state``) or :meth:`feed` directly.

    ``activation_time`` [particle_count] s: when each slot was activated (NaN: never);
    ``generated_mass`` [factory count] kg: delivered by each factory so far.
    """

    def __init__(self, model, factories, slots, interval: float):
        if len(factories) != len(slots):
            raise ParameterError("slots", len(slots), f"one slot array per factory ({len(factories)})")
        self.factories = list(factories)
        self.slots = [np.asarray(s, dtype=np.int64).reshape(-1) for s in slots]
        self.interval = check_range("interval", interval, 0.0, None, lo_open=True)
        self.used = np.zeros(len(self.factories), dtype=np.int64)
        self.activation_time = np.full(model.particle_count, math.nan)
        world = model.particle_world.numpy()
        for k, (f, s) in enumerate(zip(self.factories, self.slots)):
            if s.size and np.any(world[s] != f.world):
                raise ParameterError(f"slots[{k}]", "slots of another world", f"slots of the factory's world {f.world}")

    @property
    def generated_mass(self) -> np.ndarray:
        return np.array([f.delivered_mass for f in self.factories])

    @property
    def done(self) -> bool:
        """True when every factory has delivered its total."""
        return all(f.done for f in self.factories)

    def __call__(self, sim) -> None:
        self.feed(sim.model, sim.state, sim.state.time)

    def feed(self, model, state, time: float) -> int:
        """Insert what is due by ``time + interval`` [s]; returns the number of particles activated."""
        due = [f.due(time, self.interval) if not f.done else 0 for f in self.factories]
        if not any(due):
            return 0
        q = state.particle_q.numpy()
        active = state.particle_active.numpy().astype(bool)
        radius = model.particle_radius.numpy()
        world = model.particle_world.numpy()
        total = 0
        for k, (factory, n) in enumerate(zip(self.factories, due)):
            if n == 0:
                continue
            mine = active & (world == factory.world)
            pos, rad = factory.place(n, q[mine], radius[mine])
            free = self.slots[k].size - self.used[k]
            if pos.shape[0] > free:
                raise CapacityError(
                    f"factory {k} (world {factory.world}) needs {pos.shape[0]} slots at t = {time:.4g} s but only "
                    f"{free} of its {self.slots[k].size} reserved slots are left; reserve more")
            idx = self.slots[k][self.used[k]:self.used[k] + pos.shape[0]]
            activate_particles(model, state, idx, pos, factory.initial_velocities(pos.shape[0]), rad,
                               factory.density)
            self.activation_time[idx] = time
            self.used[k] += pos.shape[0]
            total += pos.shape[0]
        return total

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the slots used per factory and when
        each slot was activated [s] (the factories are saved with the scene's outputs)."""
        return host_arrays(self, "used", "activation_time")


class DeviceFeeder:
    """Runs factories in reserved slots with the placement on the device: every call places what every factory of
    every world has due with one fixed set of launches (:mod:`warpdem.kernels.insertion`), no host read of the
    particle state and no Python per world. The same code runs on the CPU and on CUDA.

    ``factories``, ``slots``, ``interval`` [s] as :class:`FactoryFeeder` (call ``feeder(sim)`` as a scene hook).
    Each factory's whole queue of diameters is drawn here from its own generator and size distribution, up to its
    total (a factory here needs ``total_mass`` or ``total_count``; a queue longer than the reserved slots is a
    CapacityError now, not mid-run), so a factory delivers the sizes, count and mass the host factory delivers:
    particle k of the queue is due once rate · (t + interval - start) reaches the queue's mass up to k, and is
    placed (possibly after later ones, when its region is too full) where it overlaps nothing. Placement is
    ``rounds`` rounds per call of: draw a centre for every due, unplaced particle (a counter-based stream per
    slot and attempt, so results do not depend on thread order); keep it if it overlaps no particle of its world
    (a dense cell grid per world over its factories' regions, cell edge the largest sum of radii plus the gap; the
    gap is the largest of the factories');
    of two kept candidates that overlap, the lower slot wins. Regions: :class:`~warpdem.engine.particles.BoxRegion` and
    :class:`~warpdem.engine.particles.CylinderRegion` (a mesh region places on the host, :class:`FactoryFeeder`).

    The factories' counters (``delivered_mass``, ``delivered_count``, ``deferred_count``) are brought up to date
    from the device by :meth:`sync` (read once, when the results are measured); ``generated_mass`` and
    ``activation_time`` sync first.
    """

    CELL_CAPACITY = 32
    """Particles listed per grid cell (a cell of edge 2 r_max holds at most about 12 non-overlapping centres of
    the smallest spheres; a fuller cell blocks placement around it rather than risk an overlap)."""

    def __init__(self, model, factories, slots, interval: float, rounds: int = 10):
        if len(factories) != len(slots):
            raise ParameterError("slots", len(slots), f"one slot array per factory ({len(factories)})")
        self.factories = list(factories)
        self.slots = [np.asarray(s, dtype=np.int64).reshape(-1) for s in slots]
        self.interval = check_range("interval", interval, 0.0, None, lo_open=True)
        self.rounds = int(check_range("rounds", rounds, 1))
        self.device = model.device
        self.particle_count = model.particle_count
        self.done_placing = False
        queues, regions, bounds = self._draw_queues(model.particle_world.numpy())
        r_model = float(model.particle_radius.numpy().max()) if model.particle_count else 0.0
        reach = [max(f.size_distribution.diameter_max, 0.5 * f.size_distribution.diameter_max + r_model) + f.gap
                 for f in self.factories]
        self.cell_size = max(reach) * (1.0 + 1e-6) if reach else 1.0
        """Edge of the placement grid's cells [m]."""
        self.gap = max((float(f.gap) for f in self.factories), default=0.0)
        """Surface gap kept between a placed sphere and any other [m]: the largest any factory asks for."""
        grid_lo, grid_dims, grid_start, cells = self._grid_layout(bounds, model.world_count)
        self.cell_count = cells
        """Cells of every world's placement grid together."""
        self._slot_particle_host = _concatenate(queues["particle"], np.int64)
        self._slot_factory_host = _concatenate(queues["factory"], np.int64)
        self.queue_length = self._slot_particle_host.size
        """Particles the factories will deliver, all of them together."""
        with wp.ScopedDevice(self.device):
            self.queue = self._device_queue(queues, regions)  # does not change during the run (not checkpointed)
            self.grid = PlacementGrid()
            self.grid.world_lo = wp.array(grid_lo.astype(np.float32), dtype=wp.vec3)
            self.grid.world_dims = wp.array(grid_dims, dtype=wp.vec3i)
            self.grid.world_start = wp.array(grid_start, dtype=wp.int32)
            self.grid.inv_cell = 1.0 / self.cell_size
            self.grid.cell_capacity = self.CELL_CAPACITY
            self._allocate_placement_state()
        self._launches = None
        self._due = np.zeros(len(self.factories), np.int64)

    def _draw_queues(self, particle_world: np.ndarray):
        """Check every factory (a box or cylinder region, a total, slots of its world, enough of them) and draw
        its queue (:meth:`_draw_queue`). Returns the queues' slot, factory, cumulative mass [kg] and radius [m]
        per factory, each factory's region row (kind, a, b, e1, e2, (radius, height)) and per world the bounds
        (lo, hi) [m] of its factories' regions; keeps each queue's cumulative mass for :meth:`due_counts`."""
        queues = {"particle": [], "factory": [], "cumulative_mass": [], "radius": []}
        regions, bounds = [], {}
        self._queue_mass = []  # [factory] host copy of each queue's cumulative mass [kg], to know what is due
        for f, (factory, s) in enumerate(zip(self.factories, self.slots)):
            regions.append(_region_row(f, factory.region))
            if factory.total_mass is None and factory.total_count is None:
                raise ParameterError(f"factories[{f}].total_mass", None,
                                     "a total_mass or total_count (the device queue is drawn in advance)")
            if s.size and np.any(particle_world[s] != factory.world):
                raise ParameterError(f"slots[{f}]", "slots of another world", f"slots of the factory's world {factory.world}")
            diameters = self._draw_queue(factory)
            if diameters.size > s.size:
                raise CapacityError(
                    f"factory {f} (world {factory.world}) will deliver {diameters.size} particles but only "
                    f"{s.size} slots are reserved for it; reserve more (warpdem.engine.insertion.slot_capacity)")
            cum = np.cumsum(factory.particle_mass(0.5 * diameters))
            self._queue_mass.append(cum)
            k = diameters.size
            queues["particle"].append(s[:k])
            queues["factory"].append(np.full(k, f))
            queues["cumulative_mass"].append(cum)
            queues["radius"].append(0.5 * diameters)
            lo, hi = (np.asarray(x, float) for x in factory.region.bounds)
            if factory.world in bounds:
                lo, hi = np.minimum(lo, bounds[factory.world][0]), np.maximum(hi, bounds[factory.world][1])
            bounds[factory.world] = (lo, hi)
        return queues, regions, bounds

    def _grid_layout(self, bounds: dict, world_count: int):
        """The placement grids over each world's region ``bounds`` (lo, hi) [m], one margin cell on every side:
        corners [W, 3] m, cell counts [W, 3], first cells [W] (-1: no grid) and the total cell count."""
        grid_lo = np.zeros((world_count, 3))
        grid_dims = np.zeros((world_count, 3), np.int32)
        grid_start = np.full(world_count, -1, np.int32)
        cells = 0
        for w, (lo, hi) in sorted(bounds.items()):
            grid_lo[w] = lo - self.cell_size
            grid_dims[w] = np.ceil((hi - lo) / self.cell_size).astype(np.int32) + 2
            grid_start[w] = cells
            cells += int(np.prod(grid_dims[w]))
        return grid_lo, grid_dims, grid_start, cells

    def _device_queue(self, queues: dict, regions: list) -> FactoryQueue:
        """The :class:`FactoryQueue` on the device: the queued particles [queue] and the factories [factory]."""
        fac, nf, F = self.factories, len(self.factories), self.queue_length
        kinds, a, b, e1, e2, size = zip(*regions) if regions else ((),) * 6
        q = FactoryQueue()
        q.slot_particle = wp.array(self._slot_particle_host.astype(np.int32), dtype=wp.int32)
        q.slot_rank = wp.array(np.concatenate([np.arange(c.size) for c in self._queue_mass]).astype(np.int32)
                               if F else np.zeros(0, np.int32), dtype=wp.int32)
        q.slot_factory = wp.array(self._slot_factory_host.astype(np.int32), dtype=wp.int32)
        q.slot_world = wp.array(np.array([fac[f].world for f in self._slot_factory_host], np.int32), dtype=wp.int32)
        q.slot_cumulative_mass = wp.array(_concatenate(queues["cumulative_mass"], np.float64), dtype=wp.float64)
        q.slot_radius = wp.array(_concatenate(queues["radius"], np.float32), dtype=float)
        # the device streams' seed: the factory generator's next draw (follows its seed, not its place in a batch)
        q.factory_seed = wp.array(np.array([int(f.rng.integers(0, 2**31 - 1)) for f in fac], np.int32), dtype=wp.int32)
        q.factory_rate = wp.array(np.array([-1.0 if f.rate is None else f.rate for f in fac], np.float64),
                                  dtype=wp.float64)
        q.factory_start = wp.array(np.array([f.start_time for f in fac], np.float64), dtype=wp.float64)
        q.factory_density = wp.array(np.array([f.density for f in fac], np.float32), dtype=float)
        q.factory_velocity = wp.array(np.array([f.velocity for f in fac], np.float32).reshape(nf, 3), dtype=wp.vec3)
        q.region_kind = wp.array(np.array(kinds, np.int32), dtype=wp.int32)
        for name, rows in (("region_a", a), ("region_b", b), ("region_e1", e1), ("region_e2", e2)):
            setattr(q, name, wp.array(np.array(rows, np.float32).reshape(nf, 3), dtype=wp.vec3))
        q.region_size = wp.array(np.array(size, np.float32).reshape(nf, 2), dtype=wp.vec2)
        q.gap = self.gap
        return q

    def _allocate_placement_state(self) -> None:
        """The placement state (checkpointed): per queued particle [queue] whether it is placed, its attempts, when
        it was placed [s], its candidate centre [m] and whether that was accepted; per factory the count placed;
        the particle and candidate grids' counts [cells] and items [cells · capacity]."""
        F, nf, cells, cap = self.queue_length, len(self.factories), self.cell_count, self.CELL_CAPACITY
        self.slot_placed = wp.zeros(F, dtype=wp.int32)
        self.slot_attempts = wp.zeros(F, dtype=wp.int32)
        self.slot_time = wp.full(F, math.nan, dtype=wp.float64)
        self.factory_placed = wp.zeros(max(nf, 1), dtype=wp.int32)
        self.candidate_q = wp.zeros(F, dtype=wp.vec3)
        self.candidate_ok = wp.zeros(F, dtype=wp.int32)
        self.grid_count = wp.zeros(max(cells, 1), dtype=wp.int32)
        self.grid_item = wp.zeros(max(cells, 1) * cap, dtype=wp.int32)
        self.candidate_count = wp.zeros(max(cells, 1), dtype=wp.int32)
        self.candidate_item = wp.zeros(max(cells, 1) * cap, dtype=wp.int32)

    @staticmethod
    def _draw_queue(factory) -> np.ndarray:
        """The factory's diameters [m] in draw order, up to its total mass (the last one not exceeding it) and
        count, drawn from its generator in its own batches (as the host factory draws its queue)."""
        drawn = np.zeros(0)
        while True:
            d, _ = factory.size_distribution.sample(4096, factory.rng)
            drawn = np.concatenate([drawn, d])
            cum = np.cumsum(factory.particle_mass(0.5 * drawn))
            k = drawn.size
            if factory.total_mass is not None:
                k = int(np.searchsorted(cum, factory.total_mass * (1 + 1e-12), side="right"))
            if factory.total_count is not None:
                k = min(k, factory.total_count)
            if k < drawn.size:
                return drawn[:k]

    def _record(self, model, state):
        """The launches of one call, recorded once (only the times change between calls)."""
        q, g, device = self.queue, self.grid, self.device
        particle_cells = warp_struct(GridCells, count=self.grid_count, item=self.grid_item)
        candidate_cells = warp_struct(GridCells, count=self.candidate_count, item=self.candidate_item)
        bin_particles = launch_bin_items(device, grid=g, item_world=model.particle_world, item_q_in=state.particle_q,
                                         item_flag_in=state.particle_active, cells_out=particle_cells, record=True)
        propose = launch_propose_candidates(device, queue=q, grid=g, particle_radius=model.particle_radius,
                                            particle_count=model.particle_count, due_time=0.0,
                                            particle_q_in=state.particle_q, particle_cells_in=particle_cells,
                                            slot_placed_in=self.slot_placed, slot_attempts_out=self.slot_attempts,
                                            candidate_q_out=self.candidate_q, candidate_ok_out=self.candidate_ok,
                                            record=True)
        bin_cand = launch_bin_items(device, grid=g, item_world=q.slot_world, item_q_in=self.candidate_q,
                                    item_flag_in=self.candidate_ok, cells_out=candidate_cells, record=True)
        commit = launch_commit_candidates(device, queue=q, grid=g, time=0.0, candidate_q_in=self.candidate_q,
                                          candidate_ok_in=self.candidate_ok, candidate_cells_in=candidate_cells,
                                          slot_placed_out=self.slot_placed, slot_time_out=self.slot_time,
                                          factory_placed_out=self.factory_placed, particle_cells_out=particle_cells,
                                          slots_out=sphere_slots(model, state), record=True)
        self._launches = (bin_particles, propose, bin_cand, commit)

    @property
    def done(self) -> bool:
        """True when every factory has delivered its whole queue (one read of the factories' placed counts)."""
        if not self.done_placing and self.queue_length:
            self.done_placing = int(self.factory_placed.numpy().sum()) == self.queue_length
        return self.done_placing or not self.queue_length

    def due_counts(self, time: float) -> np.ndarray:
        """Particles due by ``time`` + interval [s] for each factory (host arithmetic on the queues) [factory count]."""
        t = float(time) + self.interval
        out = np.zeros(len(self.factories), np.int64)
        for f, (factory, cum) in enumerate(zip(self.factories, self._queue_mass)):
            if t < factory.start_time:
                continue
            target = math.inf if factory.rate is None else factory.rate * (t - factory.start_time)
            out[f] = int(np.searchsorted(cum, target * (1 + 1e-12), side="right"))
        return out

    def __call__(self, sim) -> None:
        self.feed(sim.model, sim.state, sim.state.time)

    def feed(self, model, state, time: float) -> None:
        """Place, on the device, what is due by ``time + interval`` [s] (nothing is read back, except once all
        is due: then whether all is placed)."""
        if self.done_placing or not self.queue_length:
            return
        due = self._due = self.due_counts(time)
        if not due.any():
            return
        if self._launches is None or self._launches[0] is None:  # a checkpoint restores no recorded launches
            self._record(model, state)
        bin_particles, propose, bin_cand, commit = self._launches
        propose.set_param_by_name("due_time", wp.float64(float(time) + self.interval))
        commit.set_param_by_name("time", wp.float64(float(time)))
        self.grid_count.zero_()
        bin_particles.launch()
        for _ in range(self.rounds):
            propose.launch()
            self.candidate_count.zero_()
            bin_cand.launch()
            commit.launch()
        if int(due.sum()) == self.queue_length:
            self.done  # everything is due: from now on, stop once it is all placed

    def sync(self) -> None:
        """Bring each factory's ``delivered_count``, ``delivered_mass`` [kg] and ``deferred_count`` up to date
        from the device (one read)."""
        placed = self.slot_placed.numpy().astype(bool)
        for f, (factory, cum) in enumerate(zip(self.factories, self._queue_mass)):
            mine = placed[self._slot_factory_host == f]
            factory.delivered_count = int(np.count_nonzero(mine))
            factory.delivered_mass = float(np.diff(cum, prepend=0.0)[mine].sum())
            factory.deferred_count = max(0, int(self._due[f]) - factory.delivered_count)

    @property
    def generated_mass(self) -> np.ndarray:
        """Mass delivered by each factory so far [factory count] kg (syncs)."""
        self.sync()
        return np.array([f.delivered_mass for f in self.factories])

    @property
    def activation_time(self) -> np.ndarray:
        """When each particle slot was activated by a factory [particle_count] s (NaN: never)."""
        out = np.full(self.particle_count, math.nan)
        out[self._slot_particle_host] = self.slot_time.numpy()
        return out

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the placement state on the device
        (:meth:`_allocate_placement_state`), the counts last due per factory and whether all is placed; the queue
        and the grids' layout are the build's."""
        return {**warp_arrays(self, "slot_placed", "slot_attempts", "slot_time", "factory_placed", "candidate_q",
                              "candidate_ok", "grid_count", "grid_item", "candidate_count", "candidate_item"),
                "_due": HostArray(np.int64, (len(self.factories),)), "done_placing": bool}


def _concatenate(parts: list, dtype) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def _region_row(f: int, region) -> tuple:
    """Factory ``f``'s region as the device queue holds it: (kind, a, b, e1, e2, (radius, height)); a box by its
    corners, a cylinder by its base, unit axis, radial axes, radius and height."""
    if isinstance(region, BoxRegion):
        return (int(REGION_BOX), region.lo, region.hi, np.zeros(3), np.zeros(3), (0.0, 0.0))
    if isinstance(region, CylinderRegion):
        return (int(REGION_CYLINDER), region.base, region.axis, region._e1, region._e2, (region.radius, region.height))
    raise ParameterError(f"factories[{f}].region", type(region).__name__,
                         "BoxRegion or CylinderRegion for placement on the device",
                         "place a mesh region on the host with FactoryFeeder")


def slot_capacity(size_distribution, total_mass: float, density: float, margin: float = 0.05) -> int:
    """Slots to reserve for ``total_mass`` [kg] of spheres of ``density`` [kg/m³] drawn from ``size_distribution``:
    the expected count (mass / mean particle mass) plus ``margin`` of it and a 4-standard-deviation allowance
    for the sampling spread of the count, plus one."""
    mean_mass = density * size_distribution.mean_particle_volume()
    expected = total_mass / mean_mass
    # count N of i.i.d. masses summing to M: Var N ≈ M Var m / E[m]³
    var_volume = (math.pi / 6.0) ** 2 * size_distribution.moment(6) - size_distribution.mean_particle_volume() ** 2
    sd = math.sqrt(max(total_mass * density**2 * var_volume / mean_mass**3, 0.0))
    return int(math.ceil(expected * (1.0 + margin) + 4.0 * sd)) + 1


__all__ = ["DeviceFeeder", "FactoryFeeder", "activate_particles", "slot_capacity"]
