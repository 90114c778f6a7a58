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

from warpdem.errors import CapacityError, ParameterError, check_range
from warpdem.kernels.insertion import FactoryQueue, PlacementGrid, SphereSlots, write_sphere_slot

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _activate_slots(
    # Model:
    density: float,
    # State in:
    slot_in: wp.array(dtype=wp.int32),
    position_in: wp.array(dtype=wp.vec3),
    velocity_in: wp.array(dtype=wp.vec3),
    radius_in: wp.array(dtype=float),
    # State out (and the slots' size and mass in the Model):
    slots_out: SphereSlots,
):
    k = wp.tid()
    write_sphere_slot(slots_out, slot_in[k], radius_in[k], density, position_in[k], velocity_in[k])


def sphere_slots(model, state) -> SphereSlots:
    """The :class:`SphereSlots` of a Model and State (host side)."""
    out = SphereSlots()
    for name in ("particle_radius", "particle_mass", "particle_inv_mass", "particle_inv_inertia"):
        setattr(out, name, getattr(model, name))
    for name in ("particle_q", "particle_qd", "particle_omega", "particle_active", "contact_partner", "wall_key"):
        setattr(out, name, getattr(state, name))
    out.contact_slot_count = model.contact_slot_count
    out.contact_particle_stride, out.contact_slot_stride = model.contact_strides
    out.wall_slot_count = model.wall_slot_count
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
    wp.launch(
        _activate_slots, k,
        inputs=[float(density), wp.array(idx.astype(np.int32), dtype=wp.int32, device=device),
                wp.array(pos.astype(np.float32), dtype=wp.vec3, device=device),
                wp.array(np.ascontiguousarray(vel, dtype=np.float32), dtype=wp.vec3, device=device),
                wp.array(rad.astype(np.float32), dtype=float, device=device)],
        outputs=[sphere_slots(model, state)],
        device=device,
    )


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
        from warpdem.engine.particles import BoxRegion, CylinderRegion

        if len(factories) != len(slots):
            raise ParameterError("slots", len(slots), f"one slot array per factory ({len(factories)})")
        self.factories = list(factories)
        self.slots = [np.asarray(s, dtype=np.int64).reshape(-1) for s in slots]
        self.interval = check_range("interval", interval, 0.0, None, lo_open=True)
        self.rounds = int(check_range("rounds", rounds, 1))
        self.device = model.device
        self.particle_count = model.particle_count
        self.done_placing = False
        world = model.particle_world.numpy()
        W = model.world_count
        slot_particle, slot_factory, slot_cum, slot_radius = [], [], [], []
        self._queue_mass = []  # [factory] host copy of each queue's cumulative mass [kg], to know what is due
        kinds, a, b, e1, e2, size, bounds = [], [], [], [], [], [], {}
        for f, (factory, s) in enumerate(zip(self.factories, self.slots)):
            region = factory.region
            if isinstance(region, BoxRegion):
                kinds.append(0)
                a.append(region.lo), b.append(region.hi), e1.append(np.zeros(3)), e2.append(np.zeros(3))
                size.append((0.0, 0.0))
            elif isinstance(region, CylinderRegion):
                kinds.append(1)
                a.append(region.base), b.append(region.axis), e1.append(region._e1), e2.append(region._e2)
                size.append((region.radius, region.height))
            else:
                raise ParameterError(f"factories[{f}].region", type(region).__name__,
                                     "BoxRegion or CylinderRegion for placement on the device",
                                     "place a mesh region on the host with FactoryFeeder")
            if factory.total_mass is None and factory.total_count is None:
                raise ParameterError(f"factories[{f}].total_mass", None,
                                     "a total_mass or total_count (the device queue is drawn in advance)")
            if s.size and np.any(world[s] != factory.world):
                raise ParameterError(f"slots[{f}]", "slots of another world", f"slots of the factory's world {factory.world}")
            diameters = self._draw_queue(factory)
            if diameters.size > s.size:
                raise CapacityError(
                    f"factory {f} (world {factory.world}) will deliver {diameters.size} particles but only "
                    f"{s.size} slots are reserved for it; reserve more (warpdem.engine.insertion.slot_capacity)")
            cum = np.cumsum(factory.particle_mass(0.5 * diameters))
            self._queue_mass.append(cum)
            k = diameters.size
            slot_particle.append(s[:k]), slot_factory.append(np.full(k, f)), slot_cum.append(cum)
            slot_radius.append(0.5 * diameters)
            lo, hi = (np.asarray(x, float) for x in region.bounds)
            if factory.world in bounds:
                lo, hi = np.minimum(lo, bounds[factory.world][0]), np.maximum(hi, bounds[factory.world][1])
            bounds[factory.world] = (lo, hi)
        r_model = float(model.particle_radius.numpy().max()) if model.particle_count else 0.0
        reach = [max(f.size_distribution.diameter_max, 0.5 * f.size_distribution.diameter_max + r_model) + f.gap
                 for f in self.factories]
        self.cell_size = max(reach) * (1.0 + 1e-6) if reach else 1.0
        """Edge of the placement grid's cells [m]."""
        self.gap = max((float(f.gap) for f in self.factories), default=0.0)
        """Surface gap kept between a placed sphere and any other [m]: the largest any factory asks for."""
        grid_lo = np.zeros((W, 3))
        grid_dims = np.zeros((W, 3), np.int32)
        grid_start = np.full(W, -1, np.int32)
        cells = 0
        for w, (lo, hi) in sorted(bounds.items()):
            grid_lo[w] = lo - self.cell_size
            grid_dims[w] = np.ceil((hi - lo) / self.cell_size).astype(np.int32) + 2
            grid_start[w] = cells
            cells += int(np.prod(grid_dims[w]))
        self.cell_count = cells
        """Cells of every world's placement grid together."""
        cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))
        self._slot_particle_host = cat(slot_particle, np.int64)
        self._slot_factory_host = cat(slot_factory, np.int64)
        F = self._slot_particle_host.size
        self.queue_length = F
        """Particles the factories will deliver, all of them together."""
        dev = self.device

        def arr(x, dtype):
            return wp.array(np.asarray(x), dtype=dtype, device=dev)

        fac = self.factories
        nf = len(fac)
        cap = self.CELL_CAPACITY
        with wp.ScopedDevice(dev):
            # what does not change during the run (rebuilt with the scene, not checkpointed)
            q = self.queue = FactoryQueue()
            q.slot_particle = arr(self._slot_particle_host.astype(np.int32), wp.int32)
            q.slot_rank = arr(np.concatenate([np.arange(c.size) for c in self._queue_mass]).astype(np.int32)
                              if F else np.zeros(0, np.int32), wp.int32)
            q.slot_factory = arr(self._slot_factory_host.astype(np.int32), wp.int32)
            q.slot_world = arr(np.array([fac[f].world for f in self._slot_factory_host], np.int32), wp.int32)
            q.slot_cumulative_mass = arr(cat(slot_cum, np.float64), wp.float64)
            q.slot_radius = arr(cat(slot_radius, np.float32), float)
            # the device streams' seed: the factory generator's next draw (follows its seed, not its place in a batch)
            q.factory_seed = arr(np.array([int(f.rng.integers(0, 2**31 - 1)) for f in fac], np.int32), wp.int32)
            q.factory_rate = arr(np.array([-1.0 if f.rate is None else f.rate for f in fac], np.float64), wp.float64)
            q.factory_start = arr(np.array([f.start_time for f in fac], np.float64), wp.float64)
            q.factory_density = arr(np.array([f.density for f in fac], np.float32), float)
            q.factory_velocity = arr(np.array([f.velocity for f in fac], np.float32).reshape(nf, 3), wp.vec3)
            q.region_kind = arr(np.array(kinds, np.int32), wp.int32)
            q.region_a = arr(np.array(a, np.float32).reshape(nf, 3), wp.vec3)
            q.region_b = arr(np.array(b, np.float32).reshape(nf, 3), wp.vec3)
            q.region_e1 = arr(np.array(e1, np.float32).reshape(nf, 3), wp.vec3)
            q.region_e2 = arr(np.array(e2, np.float32).reshape(nf, 3), wp.vec3)
            q.region_size = arr(np.array(size, np.float32).reshape(nf, 2), wp.vec2)
            q.gap = self.gap
            g = self.grid = PlacementGrid()
            g.world_lo = arr(grid_lo.astype(np.float32), wp.vec3)
            g.world_dims = arr(grid_dims, wp.vec3i)
            g.world_start = arr(grid_start, wp.int32)
            g.inv_cell = 1.0 / self.cell_size
            g.cell_capacity = cap
            # the placement state (checkpointed)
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
        self._launches = None
        self._due = np.zeros(len(self.factories), np.int64)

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
        from warpdem.kernels import insertion as kins

        F = self.queue_length
        q, g = self.queue, self.grid

        def rec(kernel, dim, args):
            return wp.launch(kernel, dim, inputs=args, device=self.device, record_cmd=True)

        bin_particles = rec(kins.bin_items, model.particle_count, [
            g, model.particle_world, state.particle_q, state.particle_active, self.grid_count, self.grid_item])
        propose = rec(kins.propose_candidates, F, [
            q, g, model.particle_radius, model.particle_count, wp.float64(0.0), state.particle_q, self.grid_count,
            self.grid_item, self.slot_placed, self.slot_attempts, self.candidate_q, self.candidate_ok])
        bin_cand = rec(kins.bin_items, F, [g, q.slot_world, self.candidate_q, self.candidate_ok,
                                           self.candidate_count, self.candidate_item])
        commit = rec(kins.commit_candidates, F, [
            q, g, wp.float64(0.0), self.candidate_q, self.candidate_ok, self.candidate_count, self.candidate_item,
            self.slot_placed, self.slot_time, self.factory_placed, self.grid_count, self.grid_item,
            sphere_slots(model, state)])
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
