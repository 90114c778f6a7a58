"""Blow-up watchdog: a solver stage that scans the state once per check interval and stops a run that became
unphysical — or, in a batch, only the world that did.

Checks (one kernel launch per interval, :func:`warpdem.kernels.watchdog.watchdog_scan`; the host reads back a
few numbers per world, never per step):
- a NaN or Inf in a particle's position, velocity or spin;
- a speed above a physical bound (default: twice the free-fall speed over the domain height plus the fastest
  boundary or initial speed, at least 10 m/s);
- an overlap deeper than ``overlap_fraction`` (default 0.5) of the smaller radius, with a contact partner or a
  plane: far outside Hertz theory, a sign of tunnelling or a collapse (a Table 13 contact at 5 m/s overlaps by
  a few per cent, but a softened preset reaches ~0.3 where the fluted wheel jams a particle on the housing);
- a jump of a world's kinetic energy: E > ``energy_jump`` · E_prev + M (|g| v_e Δt + ½ v_e²), i.e. more than
  ``energy_jump`` times the previous check's plus what gravity adds in Δt to mass falling at v_e plus the
  energy of the world's mass M moving at v_e (``energy_speed``, default a quarter of the speed bound).
The speed and non-finite checks also run every step in a small kernel after integration (no host read), so a
particle blown out of the domain between two scans is still caught at the next scan.

A failed world gets one message naming the world, the particle, the time, what was seen and the likely cause
(time step against the Rayleigh and Hertz times, the stiffness of that world's pairs, or particles inserted
overlapping). A single world — or the last healthy one of a batch — raises :class:`SimulationError`. Otherwise
the world is marked failed, its particles are deactivated (counted per world in ``world_failed_count`` for the
particle accounting) and the other worlds run on unchanged (contacts never cross worlds).

Install with :func:`install_watchdog` after the solver is made; it then runs right before the solver's own
checks (``Stage.advance_clock``, and ``Stage.check`` from ``Solver.check``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdem.errors import ParameterError, SimulationError, check_range
from warpdem.kernels.integrate import find_invalid_particles
from warpdem.kernels.watchdog import (WatchdogFindings, WatchdogLimits, launch_deactivate_failed_clumps,
                                      launch_deactivate_failed_worlds, launch_watchdog_scan, launch_watchdog_track)
from warpdem.engine.checkpoint_state import HostArray, ListOf, Record, WarpArray, warp_arrays
from warpdem.engine.solver import Stage, warp_struct
from warpdem.engine.timestep import MAX_HERTZ_FRACTION, MAX_RAYLEIGH_FRACTION


@dataclass
class WorldFailure:
    """One failed world: where, when, what was seen and why it probably happened."""

    world: int
    particle: int
    time: float
    """Simulated time of the check that caught it [s]."""
    kind: str
    """'non-finite', 'speed', 'overlap' or 'energy'."""
    message: str


class Watchdog(Stage):
    """The watchdog stage of one model (see the module docstring).

    ``check_every``: steps between scans (default: the solver's ``check_every``). ``isolate_worlds``: in a
    batch, fail only the unstable world (True) or stop the whole run at the first failure (False).
    Outputs: ``failures`` (list of :class:`WorldFailure`), ``world_failed`` [world_count] int32 (1 = failed),
    ``world_failed_count`` [world_count] int32 (particles and clumps deactivated by the watchdog).
    """

    def __init__(self, model, state, solver, speed_limit: float | None = None, overlap_fraction: float = 0.5,
                 energy_jump: float = 10.0, energy_speed: float | None = None, check_every: int | None = None,
                 isolate_worlds: bool = True, log=None):
        self.model = model
        self.overlap_fraction = check_range("overlap_fraction", overlap_fraction, 0.0, None, lo_open=True)
        self.energy_jump = check_range("energy_jump", energy_jump, 1.0, None, lo_open=True)
        self.speed_limit = (self.default_speed_limit(model, state) if speed_limit is None
                            else check_range("speed_limit", speed_limit, 0.0, None, lo_open=True))
        self.energy_speed = (0.25 * self.speed_limit if energy_speed is None
                             else check_range("energy_speed", energy_speed, 0.0, None, lo_open=True))
        every = solver.check_every if check_every is None else check_every
        if not isinstance(every, (int, np.integer)) or every < 1:
            raise ParameterError("check_every", every, "an integer ≥ 1 (steps)")
        self.check_every = int(every)
        self.isolate_worlds = bool(isolate_worlds)
        self.log = log
        W, n = model.world_count, model.particle_count
        device = model.device
        self.world_failed = wp.zeros(W, dtype=wp.int32, device=device)
        self.world_failed_count = wp.zeros(W, dtype=wp.int32, device=device)
        self._first = [wp.full(W, n, dtype=wp.int32, device=device) for _ in range(3)]
        self._max_speed = wp.zeros(W, dtype=float, device=device)
        self.particle_was_active = wp.clone(state.particle_active)
        self._energy = wp.zeros(W, dtype=wp.float64, device=device)
        self._mass = wp.zeros(W, dtype=wp.float64, device=device)
        self.failures: list[WorldFailure] = []
        self.failed_worlds: list[int] = []
        self.scan_count = 0
        self._since = 0
        self._last_scan_step = -1
        self._prev_energy = self._kinetic_energy(model, state)
        self._prev_time = float(state.time)
        self._n = n
        # what the kernels read and write, as their structs (the arrays above, the model's and the state's)
        self._findings = warp_struct(WatchdogFindings, first_nonfinite=self._first[0], first_fast=self._first[1],
                                     first_overlap=self._first[2], max_speed=self._max_speed,
                                     kinetic_energy=self._energy, mass=self._mass)
        self._planes = model.planes()
        self._contact_slots = model.contact_slots(state)

    def _limits(self) -> WatchdogLimits:
        """The thresholds as the scan reads them (from ``speed_limit`` and ``overlap_fraction`` as they are now)."""
        return warp_struct(WatchdogLimits, speed_limit=float(self.speed_limit),
                           overlap_fraction=float(self.overlap_fraction))

    @staticmethod
    def _kinetic_energy(model, state) -> np.ndarray:
        """½ m v² + ½ I ω² of the active particles per world [J], shape [world_count] (host)."""
        on = state.particle_active.numpy() != 0
        m = model.particle_mass.numpy().astype(np.float64)
        inertia = 1.0 / model.particle_inv_inertia.numpy().astype(np.float64)
        v = state.particle_qd.numpy().astype(np.float64)
        om = state.particle_omega.numpy().astype(np.float64)
        e = 0.5 * m * (v * v).sum(1) + 0.5 * inertia * (om * om).sum(1)
        return np.bincount(model.particle_world.numpy()[on], weights=e[on], minlength=model.world_count)

    # -- bounds ---------------------------------------------------------------------------------------------------
    @staticmethod
    def default_speed_limit(model, state) -> float:
        """2 (√(2 |g| H) + v_b), at least 10 m/s: H is the domain's extent along gravity (at most 100 m), v_b the
        fastest initial particle, plane surface or mesh-body point [m/s]."""
        g = np.asarray(model.gravity, float)
        gn = float(np.linalg.norm(g))
        extent = np.asarray(model.domain_upper, float) - np.asarray(model.domain_lower, float)
        height = min(float(np.abs(extent) @ np.abs(g) / gn), 100.0) if gn > 0 else 0.0
        active = state.particle_active.numpy().astype(bool)
        v_b = float(np.linalg.norm(state.particle_qd.numpy()[active], axis=1).max()) if active.any() else 0.0
        if model.plane_count:
            v_b = max(v_b, float(np.linalg.norm(model.plane_velocity.numpy(), axis=1).max()))
        for ext in model.extensions:  # kinematic mesh bodies: translation plus rotation at the far edge
            if hasattr(ext, "body_angular_speed") and getattr(ext, "body_count", 0):
                omega = np.abs(ext.body_angular_speed.numpy())
                arm = (np.linalg.norm(ext.body_bound_center.numpy() - ext.body_axis_point.numpy(), axis=1)
                       + ext.body_bound_radius.numpy())
                v = np.linalg.norm(ext.body_velocity.numpy(), axis=1) + omega * arm
                v_b = max(v_b, float(v.max()))
        return max(10.0, 2.0 * (math.sqrt(2.0 * gn * height) + v_b))

    # -- stage protocol -------------------------------------------------------------------------------------------
    def after_integrate(self, solver) -> None:
        launch_watchdog_track(self.model.device, particle_world=self.model.particle_world,
                              speed_limit=self.speed_limit, particle_state_in=solver.particle_state,
                              world_failed_in=self.world_failed, particle_was_active_out=self.particle_was_active,
                              findings_out=self._findings)

    def advance_clock(self, solver, steps: int) -> None:
        # Called before the solver moves its clock and runs its own check: the state is that of step
        # state.step_count + steps.
        self._since += steps
        if self._since >= self.check_every:
            self.scan(solver, solver.state.step_count + steps)

    def check(self, solver) -> None:
        step = solver.state.step_count
        if step != self._last_scan_step and self.scan(solver, step):
            # worlds were deactivated after the solver looked for non-finite particles: look again
            n = self.model.particle_count
            solver.first_invalid.fill_(n)
            s = solver.state
            wp.launch(find_invalid_particles, n, inputs=[s.particle_q, s.particle_qd, s.particle_omega,
                                                         s.particle_active], outputs=[solver.first_invalid],
                      device=self.model.device)

    # -- the scan -------------------------------------------------------------------------------------------------
    def scan(self, solver, step: int) -> bool:
        """Scan the state of step ``step``; returns True if a world failed (and was deactivated)."""
        m, s = self.model, solver.state
        n, W = m.particle_count, m.world_count
        self._since = 0
        self._last_scan_step = step
        if self.failed_worlds:  # keep failed worlds empty (a factory may still activate slots there)
            self._deactivate(solver, [], reset_overflow=False)
        self._energy.zero_()
        self._mass.zero_()
        launch_watchdog_scan(m.device, particles=solver.particle_model, particle_mass=m.particle_mass,
                             planes=self._planes, limits=self._limits(), particle_state_in=solver.particle_state,
                             contact_slots_in=self._contact_slots, world_failed_in=self.world_failed,
                             findings_out=self._findings)
        nonfinite, fast, overlap = (a.numpy().copy() for a in self._first)
        energy, mass = self._energy.numpy().copy(), self._mass.numpy().copy()
        top_speed = self._max_speed.numpy().copy()
        for a in self._first:  # the per-step flags start afresh for the next interval
            a.fill_(n)
        self._max_speed.zero_()
        t = step * solver.dt
        span = t - self._prev_time
        first_scan = self.scan_count == 0
        self.scan_count += 1
        new: list[WorldFailure] = []
        for w in range(W):
            if w in self.failed_worlds:
                continue
            found = None
            if nonfinite[w] < n:
                found = (int(nonfinite[w]), "non-finite", "has a non-finite position, velocity or spin")
            elif fast[w] < n:
                i = int(fast[w])
                v = max(float(top_speed[w]), float(np.linalg.norm(s.particle_qd.numpy()[i])))
                gone = " (and left the domain)" if s.particle_active.numpy()[i] == 0 else ""
                found = (i, "speed", f"moved at {v:.3g} m/s{gone}, above the physical bound "
                         f"{self.speed_limit:.3g} m/s")
            elif overlap[w] < n:
                i = int(overlap[w])
                found = (i, "overlap", self._overlap_text(s, i))
            elif np.isfinite(self._prev_energy[w]):
                v_e = self.energy_speed
                floor = mass[w] * (float(np.linalg.norm(m.gravity)) * v_e * max(span, 0.0) + 0.5 * v_e**2)
                if energy[w] > self.energy_jump * self._prev_energy[w] + floor:
                    i = self._fastest(s, w)
                    found = (i, "energy", f"is the fastest of world {w}, whose kinetic energy jumped from "
                             f"{self._prev_energy[w]:.3g} J to {energy[w]:.3g} J in {span:.3g} s")
            if found is None:
                continue
            i, kind, seen = found
            cause = self._likely_cause(solver, w, i, kind, first_scan)
            msg = (f"world {w} failed at t = {t:.6g} s (step {step}): particle {i} {seen}; likely cause: {cause}")
            new.append(WorldFailure(w, i, t, kind, msg))
        self._prev_energy = np.where(np.isin(np.arange(W), [f.world for f in new]), np.nan, energy)
        self._prev_time = t
        if not new:
            return False
        self.failures += new
        self.failed_worlds += [f.world for f in new]
        healthy = W - len(self.failed_worlds)
        if not self.isolate_worlds or healthy == 0:
            text = "\n".join(f.message for f in new)
            if W > 1:
                text += ("\n(no healthy world is left)" if healthy == 0 else "\n(isolate_worlds is off)")
            raise SimulationError(text)
        self._deactivate(solver, [f.world for f in new])
        for f in new:
            self._say(f"warpdem watchdog: {f.message}; its particles are deactivated, the other "
                      f"{healthy} world(s) go on")
        return True

    def _deactivate(self, solver, worlds, reset_overflow: bool = True) -> None:
        m, s = self.model, solver.state
        if worlds:
            flags = self.world_failed.numpy().copy()
            flags[worlds] = 1
            self.world_failed.assign(flags)
        launch_deactivate_failed_worlds(m.device, particle_world=m.particle_world, particle_body=m.particle_body,
                                        world_failed_in=self.world_failed, particle_active_out=s.particle_active,
                                        world_failed_count_out=self.world_failed_count)
        for ext in m.extensions:
            if hasattr(ext, "clump_active") and getattr(ext, "clump_count", 0):
                launch_deactivate_failed_clumps(m.device, clump_world=ext.clump_world,
                                                world_failed_in=self.world_failed, clump_active_out=ext.clump_active,
                                                world_failed_count_out=self.world_failed_count)
        if not reset_overflow:
            return
        # A blown-up world also overflows contact slots; its overflow must not stop the healthy worlds
        # (a healthy world that overflows does so again at the next check and is reported then).
        solver.overflow.zero_()
        for ext in m.extensions:
            if ext is not self and hasattr(ext, "overflow"):
                ext.overflow.zero_()

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the per-world flags and scan arrays,
        the failures so far, the scan clock and the last scan's energies [J] and time [s]."""
        W = self.model.world_count
        return {**warp_arrays(self, "world_failed", "world_failed_count", "_max_speed", "particle_was_active",
                              "_energy", "_mass"),
                "_first": ListOf(WarpArray(wp.int32, (W,)), length=len(self._first)),
                "failures": ListOf(Record(WorldFailure, world=int, particle=int, time=float, kind=str, message=str)),
                "failed_worlds": ListOf(int), "scan_count": int, "_since": int, "_last_scan_step": int,
                "_prev_energy": HostArray(np.float64, (W,)), "_prev_time": float}

    def _say(self, text: str) -> None:
        if self.log is not None:
            self.log(text)
        else:
            print(text, file=sys.stderr)

    # -- message parts --------------------------------------------------------------------------------------------
    def _fastest(self, s, w: int) -> int:
        sel = np.flatnonzero((s.particle_active.numpy() != 0) & (self.model.particle_world.numpy() == w))
        speed = np.linalg.norm(s.particle_qd.numpy()[sel], axis=1)
        return int(sel[np.argmax(speed)]) if sel.size else -1

    def _overlap_text(self, s, i: int) -> str:
        m = self.model
        q = s.particle_q.numpy()
        r = m.particle_radius.numpy()
        best, other = -math.inf, ""
        slots = m.contact_slot_table(s.contact_partner.numpy())[i]
        for j in slots[slots >= 0]:
            ratio = (r[i] + r[j] - np.linalg.norm(q[i] - q[j])) / min(r[i], r[j])
            if ratio > best:
                best, other = ratio, f"particle {int(j)}"
        w = int(m.particle_world.numpy()[i])
        start = m.world_plane_start.numpy()
        points, normals = m.plane_point.numpy(), m.plane_normal.numpy()
        for p in range(start[w], start[w + 1]):
            ratio = (r[i] - (q[i] - points[p]) @ normals[p]) / r[i]
            if ratio > best:
                best, other = ratio, f"plane {p}"
        return (f"overlaps {other} by {best:.2f} of the radius, above the limit {self.overlap_fraction:g} "
                f"(R = {r[i]:.3g} m)")

    def _world_hertz_time(self, solver, w: int, i: int) -> tuple[float, float]:
        """Shortest Hertz time [s] of particle i against its own material and its world's planes, and the E* [Pa]."""
        m = self.model
        M = m.material_count
        youngs = m.pair_youngs.numpy().reshape(m.world_count, M, M)
        a = int(m.particle_material.numpy()[i])
        r, mass = float(m.particle_radius.numpy()[i]), float(m.particle_mass.numpy()[i])
        v = solver.advice.impact_speed
        contact_time = m.contact.contact_time
        best = (contact_time(r / 2, mass / 2, float(youngs[w, a, a]), v), float(youngs[w, a, a]))
        start = m.world_plane_start.numpy()
        mats = m.plane_material.numpy()
        for p in range(start[w], start[w + 1]):
            e = float(youngs[w, a, mats[p]])
            best = min(best, (contact_time(r, mass, e, v), e))
        return best

    def _likely_cause(self, solver, w: int, i: int, kind: str, first_scan: bool) -> str:
        dt, adv = solver.dt, solver.advice
        limit = min(MAX_RAYLEIGH_FRACTION * adv.rayleigh_time, MAX_HERTZ_FRACTION * adv.hertz_time)
        if dt > limit:
            return (f"time step: dt = {dt:.3g} s is {dt / adv.rayleigh_time:.3g} × the Rayleigh time "
                    f"T_R = {adv.rayleigh_time:.3g} s (stable up to {limit:.3g} s = min(0.4 T_R, t_Hertz/10)); "
                    f"reduce dt (was --force-dt / force_dt used?)")
        t_h, e_star = self._world_hertz_time(solver, w, i)
        if dt > MAX_HERTZ_FRACTION * t_h:
            return (f"stiffness: the contacts of world {w} (E* = {e_star:.3g} Pa) last {t_h:.3g} s at "
                    f"{adv.impact_speed:g} m/s, so dt = {dt:.3g} s is more than a tenth of that; lower that "
                    f"world's Young's modulus or dt")
        if kind == "overlap" and first_scan:
            return ("inserted overlap: particles overlapped deeply at the first check after the start; check the "
                    "initial positions or the factory's gap")
        return ("inserted overlap or a contact stiffness too low for the loads (particles pushed through each "
                "other or through a wall); check the insertion and the Young's modulus")


def install_watchdog(sim_or_solver, **kwargs) -> Watchdog:
    """Add a :class:`Watchdog` to the solver's model (``sim_or_solver``: a Simulation or a Solver); returns it.
    Keyword arguments are those of :class:`Watchdog`."""
    solver = getattr(sim_or_solver, "solver", sim_or_solver)
    for ext in solver.model.extensions:
        if isinstance(ext, Watchdog):
            raise ParameterError("watchdog", "a second watchdog", "one watchdog per model")
    dog = Watchdog(solver.model, solver.state, solver, **kwargs)
    solver.model.extensions.append(dog)
    return dog


def find_watchdog(model) -> Watchdog | None:
    """The model's watchdog stage, if one is installed."""
    return next((ext for ext in model.extensions if isinstance(ext, Watchdog)), None)


__all__ = ["Watchdog", "WorldFailure", "find_watchdog", "install_watchdog"]
