"""Particle accounting: every particle generated in a world is, at any time, in exactly one of four places —
active in the domain, deactivated by leaving the domain, removed on purpose (a sensor, a sink), or deactivated
by the watchdog with its failed world. :func:`mass_balance` checks that

    generated = active + left_domain + removed + failed        (per world, to the particle)

and raises :class:`AccountingError` when it does not close: a particle lost or created silently is a bug.

A "particle" here is a unit that moves on its own: a free sphere, or a clump (its member spheres count once,
as the solver counts a clump that leaves the domain). Generated = active at :func:`start_accounting` plus what
the factories delivered since: every object among the fields of ``sim.outputs`` (the scene's typed outputs,
:class:`warpdem.scenes.scene.SceneOutputs`: directly, or inside a list, tuple or dict) with ``delivered_count``
and ``world`` attributes (:class:`warpdem.engine.particles.Factory`) is a source. Sensors or
sinks that take particles out call :func:`remove_particles`, which deactivates and counts them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpdem.engine.checkpoint_state import HostArray
from warpdem.engine.watchdog import find_watchdog
from warpdem.errors import ParameterError, WarpDEMError


class AccountingError(WarpDEMError):
    """The particle balance of a world does not close."""


@dataclass
class ParticleLedger:
    """Baseline and purposeful removals of the accounting (kept in ``sim.outputs.accounting``, so checkpoints
    carry it). Shapes [world_count], int64."""

    initial_active: np.ndarray
    """Particles (free spheres and clumps) active when accounting started."""
    initial_factory_count: np.ndarray
    """What the factories had delivered by then (so a late start does not count it twice)."""
    removed: np.ndarray
    """Particles removed on purpose by :func:`remove_particles`."""
    initial_mass: np.ndarray
    """Mass of the initially active particles [kg], float64."""

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): all four, [world_count] each."""
        counts = HostArray(np.int64, self.removed.shape)
        return {"initial_active": counts, "initial_factory_count": counts, "removed": counts,
                "initial_mass": HostArray(np.float64, self.removed.shape)}


def _clump_stages(model):
    return [ext for ext in model.extensions if hasattr(ext, "clump_active") and hasattr(ext, "clump_world")]


def active_counts(model, state) -> tuple[np.ndarray, np.ndarray]:
    """(particles [world_count] int64, mass [world_count] kg) active now: free spheres and clumps."""
    W = model.world_count
    active = state.particle_active.numpy() != 0
    free = active & (model.particle_body.numpy() < 0)
    world = model.particle_world.numpy()
    count = np.bincount(world[free], minlength=W).astype(np.int64)
    mass = np.bincount(world[active], weights=model.particle_mass.numpy()[active].astype(np.float64), minlength=W)
    for stage in _clump_stages(model):
        if getattr(stage, "clump_count", 0):
            on = stage.clump_active.numpy() != 0
            count += np.bincount(stage.clump_world.numpy()[on], minlength=W).astype(np.int64)
    return count, mass


def _factories(data) -> list:
    found, stack, seen = [], [data], set()
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple)):
            stack.extend(obj)
        elif hasattr(obj, "delivered_count") and hasattr(obj, "world"):
            found.append(obj)
    return found


def factory_counts(sim) -> np.ndarray:
    """Particles delivered by the factories of ``sim.outputs``, per world [world_count] int64."""
    out = np.zeros(sim.model.world_count, np.int64)
    outputs = getattr(sim, "outputs", None)
    for f in _factories(list(vars(outputs).values()) if hasattr(outputs, "__dict__") else []):
        w = int(f.world)
        if not 0 <= w < out.size:
            raise ParameterError("factory.world", w, f"an integer in [0, {out.size - 1}]")
        out[w] += int(f.delivered_count)
    return out


def start_accounting(sim) -> ParticleLedger:
    """Record the baseline (now) in ``sim.outputs.accounting``; returns the ledger."""
    count, mass = active_counts(sim.model, sim.state)
    W = sim.model.world_count
    left = sim.state.world_left_domain.numpy().astype(np.int64)
    if left.any():
        # particles that left before the start were generated too
        count = count + left
    ledger = ParticleLedger(count, factory_counts(sim), np.zeros(W, np.int64), mass)
    sim.outputs.accounting = ledger
    return ledger


def _ledger(sim) -> ParticleLedger:
    ledger = getattr(getattr(sim, "outputs", None), "accounting", None)
    if ledger is None:
        raise AccountingError("no particle accounting for this simulation: call "
                              "warpdem.engine.accounting.start_accounting(sim) before the run")
    return ledger


def remove_particles(sim, indices) -> np.ndarray:
    """Deactivate the free spheres ``indices`` on purpose (a sink, a sensor) and count them per world. Host
    side, between solver launches. Returns how many were removed per world [world_count]."""
    model, state = sim.model, sim.state
    idx = np.unique(np.asarray(indices, dtype=np.int64).reshape(-1))
    n = model.particle_count
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ParameterError("remove_particles.indices", int(idx.min() if idx.min() < 0 else idx.max()),
                             f"particle indices in [0, {n - 1}]")
    if idx.size and np.any(model.particle_body.numpy()[idx] >= 0):
        raise ParameterError("remove_particles.indices", int(idx[model.particle_body.numpy()[idx] >= 0][0]),
                             "free spheres only (a clump member leaves with its clump)")
    active = state.particle_active.numpy().copy()
    hit = idx[active[idx] != 0]
    removed = np.bincount(model.particle_world.numpy()[hit], minlength=model.world_count).astype(np.int64)
    active[hit] = 0
    state.particle_active.assign(active)
    _ledger(sim).removed += removed
    return removed


def mass_balance(sim, check: bool = True) -> dict:
    """The particle balance of every world (a JSON-friendly dict): per world ``generated`` (initial + inserted),
    ``active``, ``left_domain``, ``removed``, ``failed``, ``unaccounted`` (= generated − the four) and the active
    mass [kg]; ``closed`` is True when every world's ``unaccounted`` is 0. With ``check``, an open balance raises
    :class:`AccountingError` naming the world and the numbers."""
    ledger = _ledger(sim)
    model, state = sim.model, sim.state
    active, mass = active_counts(model, state)
    inserted = factory_counts(sim) - ledger.initial_factory_count
    left = state.world_left_domain.numpy().astype(np.int64)
    dog = find_watchdog(model)
    failed = dog.world_failed_count.numpy().astype(np.int64) if dog is not None else np.zeros_like(active)
    generated = ledger.initial_active + inserted
    unaccounted = generated - active - left - ledger.removed - failed
    worlds = [
        {"world": w, "generated": int(generated[w]), "initial": int(ledger.initial_active[w]),
         "inserted": int(inserted[w]), "active": int(active[w]), "left_domain": int(left[w]),
         "removed": int(ledger.removed[w]), "failed": int(failed[w]), "unaccounted": int(unaccounted[w]),
         "active_mass_kg": float(mass[w])}
        for w in range(model.world_count)
    ]
    out = {"closed": bool(np.all(unaccounted == 0)), "worlds": worlds}
    if check and not out["closed"]:
        bad = [r for r in worlds if r["unaccounted"] != 0]
        text = "; ".join(
            f"world {r['world']}: generated {r['generated']} (initial {r['initial']} + inserted {r['inserted']}) "
            f"!= active {r['active']} + left the domain {r['left_domain']} + removed {r['removed']} + failed "
            f"{r['failed']} ({r['unaccounted']:+d} unaccounted)" for r in bad)
        raise AccountingError(f"particle balance does not close at t = {state.time:.6g} s: {text}. Particles "
                              f"were lost or created without being counted (a factory that did not activate "
                              f"what it placed, or a stage that deactivated particles without counting them)")
    return out


__all__ = ["AccountingError", "ParticleLedger", "active_counts", "factory_counts", "mass_balance",
           "remove_particles", "start_accounting"]
