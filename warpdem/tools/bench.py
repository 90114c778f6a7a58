"""Benchmarks writing JSON (``warpdem bench …``). Speed is measured here, never in timed tests.

``settle``: N monodisperse spheres (R 2.145 mm, fertilizer of the study's Table 13: E 9.8e7 Pa, ν 0.314,
1580 kg/m³; e 0.421, μ_s 0.413, μ_r 0.181, EPSD rolling) on a simple-cubic lattice of spacing 2.2 R, about 14
layers high, in a square box of planes of the same material, dt 1e-5 s; settled under gravity for 0.3 s of
simulated time (untimed), then timed over S steps in the settled bed. The same scene exists for LIGGGHTS and Yade
in warpdem/tools/peers/, for side-by-side ratios.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from warpdem.engine.builder import ModelBuilder, resolve_device
from warpdem.engine.solver import Solver
from warpdem.engine.types import CONTACT_SLOTS, WALL_SLOTS, array_bytes
from warpdem.io.provenance import device_name
from warpdem.scenes.materials import FERTILIZER, MATERIALS, PAIRS
from warpdem.tools.peers.scene import settle_scene

SETTLE_DT = 1e-5
SETTLE_TIME = 0.3


def build_settle(n: int, device=None, worlds: int = 1, contact_slots: int = CONTACT_SLOTS, wall_slots: int = WALL_SLOTS,
                 jitter: float = 0.0, seed: int = 0, contact_layout: str | None = None):
    """The settle scene of :mod:`warpdem.tools.peers.scene` (the one definition shared with LIGGGHTS and Yade)."""
    scene = settle_scene(n, 1, jitter=jitter, seed=seed)
    b = ModelBuilder(worlds)
    b.add_material(MATERIALS[FERTILIZER])
    e, mu_s, mu_r = PAIRS[(FERTILIZER, FERTILIZER)]
    b.set_pair(FERTILIZER, FERTILIZER, restitution=e, sliding_friction=mu_s, rolling_friction=mu_r)
    pos = scene.positions()
    for w in range(worlds):
        b.add_particles(pos, scene.radius, FERTILIZER, world=w)
    lo = (0.0, 0.0, 0.0)
    hi = (scene.box_side, scene.box_side, scene.lattice_height + 2 * scene.lattice_spacing)
    b.add_box(lo, hi, FERTILIZER, open_top=True)
    b.set_domain(np.array(lo) - 0.05, np.array(hi) + 0.5)
    return b.finalize(device, rolling_model="epsd", contact_slots=contact_slots, wall_slots=wall_slots,
                      contact_layout=contact_layout)


def bench_settle(n: int, steps: int, device=None, settle_time: float = SETTLE_TIME, jitter: float = 0.0,
                 skin: float | None = None, contact_slots: int = CONTACT_SLOTS, wall_slots: int = WALL_SLOTS,
                 profile_steps: int = 0, contact_layout: str | None = None, threads: int = 1) -> dict:
    """Build, settle (untimed), time ``steps`` steps; with ``profile_steps`` > 0 also time each stage over that
    many un-captured steps (:meth:`Solver.profile_steps`)."""
    device = resolve_device(device)
    t0 = time.perf_counter()
    model, state = build_settle(n, device, jitter=jitter, contact_slots=contact_slots, wall_slots=wall_slots,
                                contact_layout=contact_layout)
    build_wall = time.perf_counter() - t0
    # the bed settles from < 0.1 m: relative speeds stay below 2 m/s, so dt = 1e-5 s passes the Hertz check there
    solver = Solver(model, state, dt=SETTLE_DT, impact_speed=2.0, steps_per_graph=100, skin=skin, threads=threads)
    t0 = time.perf_counter()
    solver.step(int(round(settle_time / SETTLE_DT)))
    wp.synchronize_device(device)
    settle_wall = time.perf_counter() - t0
    if device.is_cuda:
        solver.step(solver.steps_per_graph)  # graph captured and replayed once before timing
    wp.synchronize_device(device)
    t0, cpu0 = time.perf_counter(), time.process_time()
    solver.step(steps)
    wp.synchronize_device(device)
    wall = time.perf_counter() - t0
    cpu = None if device.is_cuda else time.process_time() - cpu0  # a shared host's wall clock counts other jobs
    sphere_contacts = sphere_contacts_per_particle(model, state)
    profile = solver.profile_steps(profile_steps) if profile_steps > 0 else None
    counts = state.particle_contact_count.numpy()
    active = state.particle_active.numpy().astype(bool)
    if device.is_cuda:
        peak = int(wp.get_mempool_used_mem_high(device)) if wp.is_mempool_enabled(device) else None
    else:
        peak = None
    arrays = array_bytes(model, state, solver)
    return {
        "benchmark": "settle",
        "n": n,
        "steps": steps,
        "jitter": jitter,
        "skin": solver.skin,
        "device": str(device),
        "device_name": device_name(device),
        "wall_s": wall,
        "sphere_steps_per_s": n * steps / wall,
        "contacts_per_particle": float(counts[active].mean()),
        "sphere_contacts_per_particle": sphere_contacts,
        "cpu_s": cpu,
        "sphere_steps_per_cpu_s": n * steps / cpu if cpu else None,
        "peak_device_memory_bytes": peak,
        "array_bytes": arrays,
        "array_bytes_per_particle": arrays / n,
        "settle_wall_s": settle_wall,
        "build_wall_s": build_wall,
        "contact_slots": contact_slots,
        "wall_slots": wall_slots,
        "contact_layout": "slot-major" if model.contact_slot_major else "particle-major",
        "profile": profile,
        "dt": SETTLE_DT,
        "warp_version": wp.__version__,
        "cpu_threads": threads if not device.is_cuda else None,
    }


def sphere_contacts_per_particle(model, state) -> float:
    """Sphere–sphere contacts per active sphere, each counted at both spheres (as LIGGGHTS' ``contact/atom``;
    ``contacts_per_particle`` counts the walls too): the partners in a sphere's slots that overlap it."""
    q = state.particle_q.numpy()
    r = model.particle_radius.numpy()
    partner = model.contact_slot_table(state.contact_partner.numpy())
    j = np.maximum(partner, 0)
    touching = (partner >= 0) & (np.linalg.norm(q[j] - q[:, None, :], axis=-1) < r[:, None] + r[j])
    active = state.particle_active.numpy() != 0
    return float(touching.sum(axis=1)[active].mean()) if active.any() else 0.0


def bench_scaling(n_values, steps: int, device=None, settle_time: float = 0.05, jitter: float = 0.0,
                  skin: float | None = None) -> dict:
    """``settle`` at several N: cost per sphere-step and its spread (flat within 1.5x is the target)."""
    runs = [bench_settle(int(n), steps, device, settle_time, jitter, skin) for n in n_values]
    cost = [1.0 / r["sphere_steps_per_s"] for r in runs]
    return {
        "benchmark": "scaling",
        "device": runs[0]["device"],
        "device_name": runs[0]["device_name"],
        "settle_time_s": settle_time,
        "runs": runs,
        "n": [r["n"] for r in runs],
        "sphere_steps_per_s": [r["sphere_steps_per_s"] for r in runs],
        "cost_ratio_max_over_min": max(cost) / min(cost),
    }


def compare(baseline: dict, current: dict, threshold: float = 0.2) -> tuple[bool, str]:
    """Whether ``current`` is more than ``threshold`` slower than ``baseline`` (sphere-steps/s), and a line."""
    b, c = baseline["sphere_steps_per_s"], current["sphere_steps_per_s"]
    ratio = c / b
    slow = ratio < 1.0 - threshold
    return slow, (f"{current.get('benchmark')} n={current.get('n')}: {c:.3e} vs {b:.3e} sphere-steps/s "
                  f"({ratio:.2f}x){'  SLOWDOWN' if slow else ''}")
