"""Activating reserved particle slots between solver launches: what turns a :class:`warpdem.particles.Factory`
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

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _activate_slots(
    # Model in:
    density: float,
    contact_slot_count: int,
    contact_particle_stride: int,
    contact_slot_stride: int,
    wall_slot_count: int,
    # Data in:
    slot_in: wp.array(dtype=wp.int32),
    position_in: wp.array(dtype=wp.vec3),
    velocity_in: wp.array(dtype=wp.vec3),
    radius_in: wp.array(dtype=float),
    # Model out:
    particle_radius_out: wp.array(dtype=float),
    particle_mass_out: wp.array(dtype=float),
    particle_inv_mass_out: wp.array(dtype=float),
    particle_inv_inertia_out: wp.array(dtype=float),
    # State out:
    particle_q_out: wp.array(dtype=wp.vec3),
    particle_qd_out: wp.array(dtype=wp.vec3),
    particle_omega_out: wp.array(dtype=wp.vec3),
    particle_active_out: wp.array(dtype=wp.int32),
    contact_partner_out: wp.array(dtype=wp.int32),
    wall_key_out: wp.array(dtype=wp.int32),
):
    k = wp.tid()
    i = slot_in[k]
    r = radius_in[k]
    # solid sphere: m = ρ 4/3 π r³, I = 2/5 m r²
    m = density * (4.0 / 3.0) * wp.pi * r * r * r
    particle_radius_out[i] = r
    particle_mass_out[i] = m
    particle_inv_mass_out[i] = 1.0 / m
    particle_inv_inertia_out[i] = 1.0 / (0.4 * m * r * r)
    particle_q_out[i] = position_in[k]
    particle_qd_out[i] = velocity_in[k]
    particle_omega_out[i] = wp.vec3(0.0, 0.0, 0.0)
    # a new particle carries no contact history
    for s in range(contact_slot_count):
        contact_partner_out[i * contact_particle_stride + s * contact_slot_stride] = -1
    for s in range(wall_slot_count):
        wall_key_out[i * wall_slot_count + s] = -1
    particle_active_out[i] = 1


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
        inputs=[float(density), model.contact_slot_count, *model.contact_strides, model.wall_slot_count,
                wp.array(idx.astype(np.int32), dtype=wp.int32, device=device),
                wp.array(pos.astype(np.float32), dtype=wp.vec3, device=device),
                wp.array(np.ascontiguousarray(vel, dtype=np.float32), dtype=wp.vec3, device=device),
                wp.array(rad.astype(np.float32), dtype=float, device=device)],
        outputs=[model.particle_radius, model.particle_mass, model.particle_inv_mass, model.particle_inv_inertia,
                 state.particle_q, state.particle_qd, state.particle_omega, state.particle_active,
                 state.contact_partner, state.wall_key],
        device=device,
    )


class FactoryFeeder:
    """Runs factories in reserved slots: each call inserts what every factory has due.

    ``factories``: list of :class:`warpdem.particles.Factory`; ``slots``: for each factory the slot indices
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


__all__ = ["FactoryFeeder", "activate_particles", "slot_capacity"]
