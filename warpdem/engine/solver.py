"""Solver: the host launch sequence of one step, repeated (captured in a CUDA graph on GPU)."""

from __future__ import annotations

import math
import time

import numpy as np
import warp as wp

from warpdem.errors import CapacityError, ParameterError, SimulationError, check_range
from warpdem.kernels.broadphase import CellGrid, launch_compute_cell_keys, launch_find_cell_starts
from warpdem.kernels.integrate import Integrator, launch_find_invalid_particles, launch_integrate_spheres
from warpdem.kernels.particle_contacts import (launch_flag_neighbor_search, launch_particle_particle_forces,
                                               launch_update_contact_slots)
from warpdem.kernels.contact_law import ParticleModel, ParticleState
from warpdem.kernels.contact_slots import ContactSlots
from warpdem.kernels.plane_contacts import Planes, launch_particle_plane_contacts
from warpdem.engine.timestep import DEFAULT_IMPACT_SPEED, TimeStepAdvice
from warpdem.engine.types import Model, State


def advise_time_step(model: Model, state: State, impact_speed: float = DEFAULT_IMPACT_SPEED) -> TimeStepAdvice:
    """The model's time-step advice (:meth:`warpdem.engine.contact_model.ContactModel.advise`): Rayleigh time of the
    smallest particle of each material and the shortest contact time of any contact kind at ``impact_speed``."""
    return model.contact.advise(model, impact_speed)


def warp_struct(struct_type, **fields):
    """An instance of the Warp struct ``struct_type`` with ``fields`` set."""
    value = struct_type()
    for name, field_value in fields.items():
        setattr(value, name, field_value)
    return value


def kernel_arguments(kernel, arguments: dict, leave_out: int = 0) -> list:
    """The values of ``arguments`` — every parameter of ``kernel`` by name, but its last ``leave_out`` — in the
    kernel's order, for ``wp.launch``: a launch then reads as a table of the kernel's own names, checked against
    its signature. A missing or unknown name raises a TypeError naming it."""
    names = [arg.label for arg in kernel.adj.args]
    names = names[: len(names) - leave_out]
    missing = [name for name in names if name not in arguments]
    unknown = [name for name in arguments if name not in names]
    if missing or unknown:
        raise TypeError(f"launch of {kernel.key}: " + "; ".join(
            ([f"missing {', '.join(missing)}"] if missing else []) + ([f"no parameter {', '.join(unknown)}"]
                                                                       if unknown else [])))
    return [arguments[name] for name in names]


class Stage:
    """An extra stage of the step (mesh bodies, clumps, effects). The solver calls, every step, in order:
    ``before_contacts`` (e.g. move kinematic bodies), after the particle and plane contacts ``contacts`` (add
    forces to ``state.particle_force`` / ``particle_torque``), after integration ``after_integrate`` (e.g. move
    clump members); and on the host ``advance_clock(solver, steps)`` after every launch of ``steps`` steps.
    ``wall_materials(model)`` may return the (world, material) of the walls the stage adds, for the time-step
    advice. Every method is
    optional; all launches must be CUDA-graph capturable (no host reads inside the step)."""

    def before_contacts(self, solver: "Solver") -> None:
        pass

    def contacts(self, solver: "Solver") -> None:
        pass

    def after_integrate(self, solver: "Solver") -> None:
        pass

    def advance_clock(self, solver: "Solver", steps: int) -> None:
        pass

    def check(self, solver: "Solver") -> None:
        """Host-side checks (overflow, invalid state) run with the solver's own checks."""

    def wall_materials(self, model: Model) -> set[tuple[int, int]]:
        return set()


class Solver:
    """Advances a :class:`State` of a :class:`Model`.

    ``dt`` defaults to 0.2 T_R (Rayleigh time of the smallest particle) or a tenth of the contact time if shorter;
    a larger dt than 0.4 T_R or t_contact/10 is refused unless ``force_dt``. On CUDA, ``steps_per_graph`` steps
    are captured once in a CUDA graph and replayed. Overflow of contact slots and invalid (NaN/Inf) states are
    checked every ``check_every`` steps and raise a clear error.

    Launches are recorded (and on CUDA captured) with the arrays they were first given: update State and Model
    arrays in place (``array.assign(...)``, ``wp.copy``), never replace them, or build a new Solver.
    What the contact kernels read is public, for stages that add contacts (:mod:`warpdem.engine.bodies`):
    :attr:`contact_tables` (the laws and per-world pair tables), :attr:`particle_model` and
    :attr:`particle_state` (Warp structs of the particle arrays).

    ``skin`` [m] keeps contact candidates closer than R_i + R_j + skin in the slots and searches the grid again
    only once a particle has moved more than skin / 2 (a Verlet list). Default: 0.1 × the smallest radius. The
    decision to search is taken on the device (``wp.capture_if``: a conditional node inside a captured CUDA graph,
    so no host synchronisation; a host read of the flag outside a graph). Results do not depend on the skin
    beyond float rounding of the summation order.
    ``newton3`` computes each particle pair once and adds the reaction to the partner (default on the CPU, where
    Warp runs one thread, so the adds are deterministic); on CUDA each particle gathers its own contacts.
    ``threads`` (CPU only) splits the particle-contact, slot-search and plane stages into that many index ranges
    run at once on as many cores (pairs across two ranges are computed by each side, so results differ from one
    thread by float rounding only, and do not depend on timing); checkpoints restore into the same ``threads``.
    """

    def __init__(
        self,
        model: Model,
        state: State,
        dt: float | None = None,
        force_dt: bool = False,
        impact_speed: float = DEFAULT_IMPACT_SPEED,
        steps_per_graph: int = 50,
        check_every: int | None = None,
        use_graph: bool | None = None,
        skin: float | None = None,
        newton3: bool | None = None,
        threads: int = 1,
    ):
        self.model = model
        self.state = state
        self.device = model.device
        self.advice = advise_time_step(model, state, impact_speed)
        self.dt = self.advice.default_dt if dt is None else self.advice.check(dt, force_dt)
        if not isinstance(steps_per_graph, int) or steps_per_graph < 1:
            raise ParameterError("steps_per_graph", steps_per_graph, "an integer ≥ 1")
        self.steps_per_graph = steps_per_graph
        self.check_every = steps_per_graph if check_every is None else max(1, int(check_every))
        self.use_graph = self.device.is_cuda if use_graph is None else (use_graph and self.device.is_cuda)
        if skin is None:
            skin = 0.1 * float(model.particle_radius.numpy().min()) if model.particle_count else 0.0
        check_range("skin", skin, 0.0, None)
        self.skin = float(skin)
        # one thread on the CPU: compute each pair once and add the reaction (no contention); on CUDA gather
        self.newton3 = (not self.device.is_cuda) if newton3 is None else bool(newton3)
        self.search_cell_size = model.cell_size + self.skin
        if not isinstance(threads, int) or threads < 1 or (threads > 1 and self.device.is_cuda):
            raise ParameterError("threads", threads, "an integer ≥ 1 on the CPU, 1 on CUDA")
        self.threads = threads
        n_all = model.particle_count
        cuts = [n_all * k // threads for k in range(threads + 1)]
        self._ranges = [(cuts[k], cuts[k + 1]) for k in range(threads) if cuts[k + 1] > cuts[k]] or [(0, n_all)]
        self._pool = None
        if len(self._ranges) > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=len(self._ranges) - 1, thread_name_prefix="warpdem-cpu")
        n = model.particle_count
        self.table_size = 1 << max(10, int(math.ceil(math.log2(2 * n))))
        self._sort_bits = int(math.log2(self.table_size)) + 1  # keys in [0, table_size]
        with wp.ScopedDevice(self.device):
            self.keys = wp.zeros(2 * n, dtype=wp.int32)  # the radix sort's pairs: 2 n, half of it scratch
            self.values = wp.zeros(2 * n, dtype=wp.int32)
            self.cell_start = wp.full(self.table_size, -1, dtype=wp.int32)
            self.overflow = wp.zeros(1, dtype=wp.int32)
            self.first_invalid = wp.full(1, n, dtype=wp.int32)
            self.search_flag = wp.ones(1, dtype=wp.int32)  # any world to search: the branch taken on the device
            self.world_search_flag = wp.ones(max(model.world_count, 1), dtype=wp.int32)  # which worlds
        self._kernel_structs(model, state)
        self._graphs = {}
        self._profile = None
        self._profile_inner: list[float] = []  # time of the stages timed inside each open one [s]
        self._commands = {}
        self._warm = False
        self._since_check = 0

    def _kernel_structs(self, model: Model, state: State) -> None:
        """The Warp structs the step's kernels read, built once (launches are recorded with them)."""
        self.contact_tables = model.contact.tables(model, self.dt)
        """The contact laws, the time step and the model's pair tables (:class:`ContactTables`)."""
        self.particle_model = warp_struct(ParticleModel, radius=model.particle_radius, inv_mass=model.particle_inv_mass,
                                          inv_inertia=model.particle_inv_inertia, material=model.particle_material,
                                          world=model.particle_world)
        """The static particle arrays of the contact kernels (:class:`ParticleModel`)."""
        self.particle_state = warp_struct(ParticleState, q=state.particle_q, qd=state.particle_qd,
                                          omega=state.particle_omega, active=state.particle_active)
        """The dynamic particle arrays the contact kernels read (:class:`ParticleState`)."""
        self._contact_slots = warp_struct(ContactSlots, count=model.contact_slot_count,
                                          particle_stride=model.contact_strides[0],
                                          slot_stride=model.contact_strides[1], key=state.contact_partner,
                                          tangential_spring=state.contact_tangential_spring,
                                          rolling_spring=state.contact_rolling_spring)
        self._wall_slots = warp_struct(ContactSlots, count=model.wall_slot_count,
                                       particle_stride=model.wall_slot_count, slot_stride=1, key=state.wall_key,
                                       tangential_spring=state.wall_tangential_spring,
                                       rolling_spring=state.wall_rolling_spring)
        self._planes = warp_struct(Planes, world_plane_start=model.world_plane_start, point=model.plane_point,
                                   normal=model.plane_normal, velocity=model.plane_velocity,
                                   material=model.plane_material)
        self._grid = warp_struct(CellGrid, inv_cell_size=1.0 / self.search_cell_size, table_size=self.table_size,
                                 particle_count=model.particle_count, sorted_key=self.keys,
                                 sorted_particle=self.values, cell_start=self.cell_start)
        self._integrator = warp_struct(Integrator, dt=self.dt, gravity=wp.vec3(*model.gravity),
                                       domain_lower=wp.vec3(*model.domain_lower),
                                       domain_upper=wp.vec3(*model.domain_upper))

    # -- one step, as a sequence of stages ------------------------------------------------------------------------
    def launch(self, key: str, kernel, dim, inputs, outputs=(), split: bool = False):
        """Launch a kernel of the step under the name ``key`` (unique per solver; extra stages launch through
        this too). ``inputs``: the kernel's arguments by name (a dict, :func:`kernel_arguments`), or in order
        with ``outputs`` after them. Its arguments never change between steps (arrays are fixed, dt is fixed),
        so the launch is recorded once and replayed: this removes Python's per-launch cost, which dominates small
        CPU runs (tests, single-particle rigs). ``split``: a per-particle kernel whose last two parameters are its
        particle range [first, last); with ``threads`` > 1 each CPU thread runs one range (Warp releases the
        GIL while a CPU kernel runs). While :meth:`profile_steps` runs, each key is timed as a stage."""
        cmds = self._commands.get(key)
        if cmds is None:
            if isinstance(inputs, dict):
                args = kernel_arguments(kernel, inputs, leave_out=2 if split else 0)
            else:
                args = list(inputs) + list(outputs)
            ranges = self._ranges if split else [None]
            cmds = [wp.launch(kernel, dim if r is None else r[1] - r[0], inputs=args + ([] if r is None else list(r)),
                              device=self.device, record_cmd=True) for r in ranges]
            self._commands[key] = cmds
        if len(cmds) == 1:
            self._run(key, cmds[0].launch)
        else:
            self._run(key, lambda: self._parallel(cmds))

    def _parallel(self, cmds) -> None:
        """Run recorded CPU launches at once, one per thread (this thread takes the first)."""
        futures = [self._pool.submit(cmd.launch) for cmd in cmds[1:]]
        cmds[0].launch()
        for f in futures:
            f.result()

    def _run(self, key: str, fn) -> None:
        """Run one stage; while :meth:`profile_steps` runs, time it (device synchronised before and after). A
        stage timed inside another (a stage's launches inside its phase) is charged to itself only: every
        entry is exclusive, so the entries add up to the step."""
        if self._profile is None:
            fn()
            return
        wp.synchronize_device(self.device)
        self._profile_inner.append(0.0)
        t0 = time.perf_counter()
        try:
            fn()
            wp.synchronize_device(self.device)
        finally:
            elapsed = time.perf_counter() - t0
            inner = self._profile_inner.pop()
            if self._profile_inner:
                self._profile_inner[-1] += elapsed
        acc = self._profile.setdefault(key, [0.0, 0, []])
        acc[0] += elapsed - inner
        acc[1] += 1
        acc[2].append(elapsed - inner)

    def _broad_phase(self):
        m, s = self.model, self.state
        n = m.particle_count
        launch_compute_cell_keys(
            self, "cell_keys", particle_world=m.particle_world,
            grid_in=self._grid, particle_q_in=s.particle_q, particle_active_in=s.particle_active,
            cell_key_out=self._grid.sorted_key, cell_particle_out=self._grid.sorted_particle)
        self._run("sort", lambda: wp.utils.radix_sort_pairs(self.keys, self.values, n, 0, self._sort_bits))
        launch_find_cell_starts(self, "cell_starts", grid_in=self._grid, cell_start_out=self._grid.cell_start)

    def _flag_neighbor_search(self):
        """With a skin: flag each world in which a particle moved more than skin / 2 since its last search, and
        set ``search_flag`` when any world is flagged. Without a skin the flags stay 1 (a search every step)."""
        if self.skin <= 0.0:
            return
        m, s = self.model, self.state
        self.search_flag.zero_()
        self.world_search_flag.zero_()
        launch_flag_neighbor_search(
            self, "neighbor_flag", half_skin=0.5 * self.skin, particle_world=m.particle_world,
            particle_q_in=s.particle_q, particle_active_in=s.particle_active,
            neighbor_reference_q_in=s.neighbor_reference_q,
            search_flag_out=self.search_flag, world_search_flag_out=self.world_search_flag)

    def _search(self):
        self._broad_phase()
        self._contact_search()

    def _contact_search(self):
        m, s = self.model, self.state
        launch_update_contact_slots(
            self, "contact_slots", particles=self.particle_model, particle_body=m.particle_body, skin=self.skin,
            grid_in=self._grid, world_search_flag_in=self.world_search_flag, particle_state_in=self.particle_state,
            slots=self._contact_slots,
            neighbor_reference_q_out=s.neighbor_reference_q, overflow_out=self.overflow)

    def _particle_forces(self):
        s = self.state
        if self.newton3:  # partners add into each other's results
            s.particle_force.zero_()
            s.particle_torque.zero_()
            s.particle_contact_count.zero_()
        launch_particle_particle_forces(
            self, "particle_forces", particles=self.particle_model, contact=self.contact_tables,
            newton3=int(self.newton3), particle_state_in=self.particle_state, slots=self._contact_slots,
            particle_force_out=s.particle_force, particle_torque_out=s.particle_torque,
            particle_contact_count_out=s.particle_contact_count)

    def _plane_contacts(self):
        m, s = self.model, self.state
        if m.plane_count == 0:
            return
        launch_particle_plane_contacts(
            self, "plane_contacts", particles=self.particle_model, contact=self.contact_tables, planes=self._planes,
            particle_state_in=self.particle_state, slots=self._wall_slots,
            particle_force_out=s.particle_force, particle_torque_out=s.particle_torque,
            particle_contact_count_out=s.particle_contact_count, overflow_out=self.overflow)

    def _integrate(self):
        m, s = self.model, self.state
        launch_integrate_spheres(
            self, "integrate", particles=self.particle_model, particle_body=m.particle_body,
            integrator=self._integrator, particle_force_in=s.particle_force, particle_torque_in=s.particle_torque,
            particle_q_out=s.particle_q, particle_qd_out=s.particle_qd, particle_omega_out=s.particle_omega,
            particle_active_out=s.particle_active, world_left_domain_out=s.world_left_domain)

    def _extensions(self, phase: str) -> None:
        """Run ``phase`` (before_contacts, contacts, after_integrate) of every extra stage; while
        :meth:`profile_steps` runs, each is timed as a stage of its own ("MeshBodiesStage.contacts")."""
        for ext in self.model.extensions:
            if self._profile is None:
                getattr(ext, phase)(self)
            elif getattr(type(ext), phase, None) is not getattr(Stage, phase):  # Stage's own are no-ops
                self._run(f"{type(ext).__name__}.{phase}", lambda: getattr(ext, phase)(self))

    def _launch_step(self):
        self._extensions("before_contacts")
        self._flag_neighbor_search()
        # the branch is decided on the device: inside a captured CUDA graph it is a conditional node, so the
        # Verlet list costs no host synchronisation; outside a graph (CPU, eager CUDA steps) it reads the flag
        wp.capture_if(self.search_flag, on_true=self._search)
        self._particle_forces()
        self._plane_contacts()
        self._extensions("contacts")
        self._integrate()
        self._extensions("after_integrate")

    # -- public ---------------------------------------------------------------------------------------------------
    def step(self, steps: int = 1) -> None:
        """Advance ``steps`` time steps (graph-replayed on CUDA when ``steps`` is a multiple of the graph)."""
        remaining = int(steps)
        while remaining > 0:
            if self.use_graph and self._warm and remaining > 1:
                # one graph per chunk length (steps_per_graph, and the remainder a run loop keeps asking for,
                # e.g. the steps of a hook interval), so no step runs eagerly after the first
                done = min(remaining, self.steps_per_graph)
                graph = self._graphs.get(done)
                if graph is None:
                    graph = self._graphs[done] = self._capture(done)
                wp.capture_launch(graph)
            else:
                self._launch_step()
                self._warm = True
                done = 1
            self._advance_clock(done)
            remaining -= done

    def profile_steps(self, steps: int) -> dict:
        """Advance ``steps`` steps one by one (no graph) and time every stage with the device synchronised around
        it (``warpdem bench … --profile``). Returns {stage: {"ms_per_step", "launches", "share",
        "median_ms_per_launch"}} (share: of the profiled time; the median resists a shared CPU's preemptions,
        which land in one stage's mean), stages in launch order, each exclusive of the stages timed inside it
        (a stage's phase, e.g. "MeshBodiesStage.contacts", keeps only its host time beside the launches it makes
        through :meth:`launch`, e.g. "mesh_contacts"); "search" counts the steps whose neighbour search ran. The
        synchronisation adds each launch's latency, so the sum exceeds the graph-replayed step time; the shares
        show where the time goes."""
        self._profile = {}
        searches = 0
        try:
            for _ in range(int(steps)):
                before = self._profile.get("contact_slots", [0.0, 0])[1]
                self._launch_step()
                self._warm = True
                self._advance_clock(1)
                searches += self._profile.get("contact_slots", [0.0, 0])[1] > before
        finally:
            profile, self._profile = self._profile, None
        total = sum(t for t, _, _ in profile.values())
        out = {key: {"ms_per_step": 1e3 * t / steps, "launches": count, "share": t / total if total > 0 else 0.0,
                     "median_ms_per_launch": 1e3 * float(np.median(times))}
               for key, (t, count, times) in profile.items()}
        out["search"] = {"steps_with_search": searches, "steps": int(steps)}
        return out

    def _advance_clock(self, steps: int) -> None:
        for ext in self.model.extensions:
            ext.advance_clock(self, steps)
        self.state.step_count += steps
        self.state.time = self.state.step_count * self.dt
        self._since_check += steps
        if self._since_check >= self.check_every:
            self.check()

    def _capture(self, steps: int):
        # Capture records the launches without running them. At least one plain step ran before (self._warm),
        # so the modules are loaded and the sort's scratch memory is allocated outside the capture.
        with wp.ScopedCapture(device=self.device) as capture:
            for _ in range(steps):
                self._launch_step()
        return capture.graph

    def run(self, duration: float, callback=None, callback_interval: float | None = None) -> None:
        """Advance by ``duration`` [s] (rounded to whole steps); call ``callback(solver)`` every
        ``callback_interval`` seconds of simulated time."""
        if duration < 0:
            raise ParameterError("duration", duration, "a time ≥ 0 [s]")
        total = int(round(duration / self.dt))
        if callback is None or not callback_interval:
            self.step(total)
            return
        chunk = max(1, int(round(callback_interval / self.dt)))
        done = 0
        while done < total:
            k = min(chunk, total - done)
            self.step(k)
            done += k
            callback(self)

    def check(self) -> None:
        """Raise if any contact slot overflowed or any active particle is not finite."""
        self._since_check = 0
        overflow = int(self.overflow.numpy()[0])
        if overflow:
            raise CapacityError(
                f"contact slots overflowed {overflow} times by t = {self.state.time:.6g} s: a particle had more "
                f"contacts than contact_slots = {self.model.contact_slot_count} (or wall_slots = "
                f"{self.model.wall_slot_count}; the slots also hold neighbours within skin = {self.skin:.3g} m); "
                f"raise them in finalize() or lower the skin, or check for a collapsing, overlapping pack (time "
                f"step too large, stiffness too low)"
            )
        n = self.model.particle_count
        self.first_invalid.fill_(n)
        s = self.state
        launch_find_invalid_particles(
            self.device, particle_q_in=s.particle_q, particle_qd_in=s.particle_qd, particle_omega_in=s.particle_omega,
            particle_active_in=s.particle_active, first_invalid_out=self.first_invalid)
        for ext in self.model.extensions:
            ext.check(self)
        bad = int(self.first_invalid.numpy()[0])
        if bad < n:
            w = int(self.model.particle_world.numpy()[bad])
            raise SimulationError(
                f"particle {bad} of world {w} has a non-finite position or velocity at t = {s.time:.6g} s "
                f"(dt = {self.dt:.3g} s, Rayleigh time {self.advice.rayleigh_time:.3g} s): the time step is "
                f"probably too large for the stiffness, or particles were inserted overlapping"
            )
