"""Shared rigs of the robustness tests (no tests here): a small box of spheres on planes, built with
ModelBuilder directly, with a factory that activates reserved slots from a host hook."""

from dataclasses import dataclass, field

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint_state import ListOf
from warpdem.engine.particles import BoxRegion, Factory, SizeClass, SizeDistribution
from warpdem.scenes.scene import SceneOutputs, Simulation
from warpdem.engine.solver import Solver

RADIUS = 2.0e-3
DENSITY = 1580.0
RESERVED = 12


@dataclass
class BoxOutputs(SceneOutputs):
    """The box's factories fill these slots, in order (the test's own insertion hook)."""

    free_slots: list = field(default_factory=list)

    def checkpoint_state(self) -> dict:
        return {**super().checkpoint_state(), "free_slots": ListOf(ListOf(int))}


def box_sim(seed=0, materials=("f",), dt=8e-6, duration=0.02, factory=True, launch_one=False, force_dt=False,
            world_ids=None):
    """One world per entry of ``materials`` (the particles' material: 'f' soft fertilizer, 'stiff' 1e13 Pa);
    world k draws its particles as world ``world_ids[k]`` (default k) would, so a world can be rerun alone:
    18 jittered spheres in a 20 mm box (5 planes, open top), 12 reserved slots filled by a factory at 0.5 g/s.
    ``launch_one`` shoots one sphere up out of the domain (it must be counted as having left)."""
    world_ids = list(range(len(materials))) if world_ids is None else list(world_ids)
    b = ModelBuilder(len(materials))
    b.add_material("f", poisson_ratio=0.314, density=DENSITY, youngs_modulus=9.8e7)
    b.add_material("stiff", poisson_ratio=0.3, density=DENSITY, youngs_modulus=1e13)
    for a, c in (("f", "f"), ("f", "stiff"), ("stiff", "stiff")):
        b.set_pair(a, c, restitution=0.421, sliding_friction=0.413, rolling_friction=0.181)
    b.add_box((0.0, 0.0, 0.0), (0.02, 0.02, 0.08), "f")
    b.set_domain((-0.01, -0.01, -0.01), (0.03, 0.03, 0.06))
    grid = np.stack(np.meshgrid(np.arange(3), np.arange(3), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    reserved = []
    for w, mat in enumerate(materials):
        rng = np.random.default_rng((seed, world_ids[w]))
        q = (grid + 0.5) * np.array([6.4e-3, 6.4e-3, 4.1e-3]) + rng.uniform(-1e-4, 1e-4, grid.shape)
        v = rng.normal(0.0, 0.05, grid.shape)
        if launch_one:
            q[-1] = (0.01, 0.01, 0.03)
            v[-1] = (0.0, 0.0, 3.0)
        b.add_particles(q, RADIUS, mat, velocities=v, world=w)
        reserved.append(b.reserve(RESERVED, RADIUS, "f", world=w))
    model, state = b.finalize("cpu", contact_slots=12, wall_slots=6)
    solver = Solver(model, state, dt=dt, force_dt=force_dt)
    sim = Simulation(model, state, solver, [], [], duration=duration, hook_interval=1e-3)
    if factory:
        sizes = SizeDistribution([SizeClass.uniform("u", 1.0, 3.0e-3, 4.0e-3)])
        sim.outputs = BoxOutputs(free_slots=[list(r) for r in reserved])
        sim.outputs.factories = [
            Factory(BoxRegion((0.003, 0.003, 0.03), (0.017, 0.017, 0.045)), sizes, DENSITY, rate=0.5e-3 / 0.01,
                    total_count=8, seed=seed + 100 * world_ids[w], world=w) for w in range(len(materials))]
        sim.hooks.append(_insert)
    return sim


def _insert(sim):
    """Activate what each factory places: position, velocity, radius, mass and inertia of reserved slots."""
    m, s = sim.model, sim.state
    for f, slots in zip(sim.outputs.factories, sim.outputs.free_slots):
        k = f.due(s.time, sim.hook_interval)
        if k == 0:
            continue
        active = s.particle_active.numpy().astype(bool) & (m.particle_world.numpy() == f.world)
        pos, rad = f.place(min(k, len(slots)), s.particle_q.numpy()[active], m.particle_radius.numpy()[active])
        idx = np.array([slots.pop(0) for _ in range(len(rad))], dtype=int)
        if idx.size == 0:
            continue
        arrays = {name: getattr(m, name).numpy().copy() for name in
                  ("particle_radius", "particle_mass", "particle_inv_mass", "particle_inv_inertia")}
        mass = f.particle_mass(rad)
        arrays["particle_radius"][idx] = rad
        arrays["particle_mass"][idx] = mass
        arrays["particle_inv_mass"][idx] = 1.0 / mass
        arrays["particle_inv_inertia"][idx] = 1.0 / (0.4 * mass * rad**2)
        for name, a in arrays.items():
            getattr(m, name).assign(a)
        for name, value in (("particle_q", pos), ("particle_qd", f.initial_velocities(idx.size))):
            a = getattr(s, name).numpy().copy()
            a[idx] = value
            getattr(s, name).assign(a)
        act = s.particle_active.numpy().copy()
        act[idx] = 1
        s.particle_active.assign(act)


def state_of(sim) -> dict:
    """Host copies of every State and Model array, time and step (for bitwise comparisons)."""
    out = {f"state.{k}": v for k, v in sim.state.numpy().items()}
    for k, v in vars(sim.model).items():
        if hasattr(v, "numpy") and hasattr(v, "dtype") and str(v.dtype) != "<class 'warp.types.uint64'>":
            out[f"model.{k}"] = np.array(v.numpy(), copy=True)
    return out


def assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
