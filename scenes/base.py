"""What every scene shares: presets, parameter resolution, batched worlds, the run loop and its outputs.

A scene is a :class:`Scene` subclass in its own module. It declares its parameters (a ParamSet), its presets
(``tiny`` for tests, ``small`` for minutes on a CPU, ``paper`` for the full study on a GPU) as overrides of the
parameter defaults, and two methods: ``build(worlds, seeds, device)`` returns a :class:`Simulation` holding one
world per entry of ``worlds`` (each a ResolvedParams, so every DOE row may differ), and ``measure(sim)`` returns
one result dict per world. :func:`run_scene` ties them together and writes ``summary.json``, frames and renders.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from warpdem.errors import ParameterError, SimulationError, WarpDEMError
from warpdem.io.provenance import command_line, provenance, versions
from warpdem.scenes.params import ParamSet, ResolvedParams, did_you_mean

PRESETS = ("tiny", "small", "paper")


@dataclass
class Measurement:
    """A headline number of a scene: value and unit (and optionally its spread)."""

    value: Any
    unit: str = ""
    sd: float | None = None

    def as_dict(self) -> dict:
        out = {"value": _jsonable(self.value), "unit": self.unit}
        if self.sd is not None:
            out["sd"] = float(self.sd)
        return out


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


@dataclass
class SceneOutputs:
    """What a built scene publishes for its hooks, its ``measure``, sensors, effects and tools — typed fields
    in place of string keys. A scene with more to record subclasses it in its own module (a dataclass).

    Checkpoints carry it (:mod:`warpdem.engine.checkpoint`), and the particle accounting finds the factories in it."""

    factories: list = field(default_factory=list)
    """The factories (:class:`warpdem.engine.particles.Factory`) filling the worlds, any number per world."""
    feeder: Any = None
    """The :class:`warpdem.engine.insertion.FactoryFeeder` that runs them (a hook of the simulation), or None."""
    mesh_stage: Any = None
    """The scene's :class:`warpdem.engine.bodies.MeshBodiesStage` (its walls, wheels, cylinders), or None."""
    rotating_bodies: tuple[str, ...] = ()
    """Names of the mesh bodies the scene turns about an axis (the same in every world)."""
    outlets: list | None = None
    """Per world, the outlet opening granules leave the device through (``center`` [3] m, ``size``), or None."""
    ground_height: list[float] | None = None
    """Per world, the height z [m] of the ground the granules land on, or None."""
    advice: Any = None
    """The :class:`warpdem.engine.timestep.TimeStepAdvice` the time step was chosen from, or None (the solver's)."""
    effects: list | None = None
    """Per world, the gap effects it was built with (``build_with_effects``), or None."""
    accounting: Any = None
    """The particle ledger of :func:`warpdem.engine.accounting.start_accounting` (None before it starts)."""


@dataclass
class Simulation:
    """A built scene: model, state, solver and whatever the scene needs to drive and measure it."""

    model: Any
    state: Any
    solver: Any
    worlds: list[ResolvedParams]
    seeds: list[int]
    duration: float
    """Simulated time to run [s]."""
    outputs: SceneOutputs = field(default_factory=SceneOutputs)
    """What the scene publishes (factories, sensors, bodies, its records), typed."""
    hooks: list[Callable] = field(default_factory=list)
    """Called as hook(sim) every ``hook_interval`` of simulated time (factories, sensors, kinematics on host)."""
    hook_interval: float = 1e-3
    bodies: Callable | None = None
    """Returns the list of io.BodyMesh of the current pose for frames (None: no bodies)."""
    plane_reach: Any = None
    """Per analytic plane, the farthest in-plane distance [m] of a particle seen over it in the frames so far
    (the frames' plane patches grow with it), or None before the first frame."""


class Granules(NamedTuple):
    """Per world (rows [W]), its moving granules — active free spheres and clumps — from :func:`world_granules`."""

    centre: np.ndarray
    """Mass-weighted centre [W, 3] m (NaN where a world has none)."""
    velocity: np.ndarray
    """Mass-weighted velocity [W, 3] m/s."""
    angular_velocity: np.ndarray
    """Mass-weighted angular velocity [W, 3] rad/s (the members of a clump turn with it)."""
    count: np.ndarray
    """Number of granules [W] (a clump counts once)."""
    mass: np.ndarray
    """Their total mass [W] kg (a clump's once, not once per member)."""


def world_granules(model, state) -> Granules:
    """The granules of every world, whatever an effect replaced a scene's spheres with (:class:`Granules`)."""
    from warpdem.engine.clump_stage import ClumpStage

    W = model.world_count
    free = (state.particle_active.numpy() != 0) & (model.particle_body.numpy() < 0)
    omega = state.particle_omega.numpy().astype(np.float64)
    parts = [(model.particle_world.numpy()[free], model.particle_mass.numpy()[free].astype(np.float64),
              state.particle_q.numpy()[free], state.particle_qd.numpy()[free], omega[free])]
    for clumps in (e for e in model.extensions if isinstance(e, ClumpStage)):
        on = clumps.clump_active.numpy() != 0
        first = clumps.clump_member_first.numpy()[on]
        parts.append((clumps.clump_world.numpy()[on], clumps.clump_mass[on], clumps.clump_position.numpy()[on],
                      clumps.clump_velocity.numpy()[on], omega[first]))
    world, mass, q, v, om = (np.concatenate([p[k] for p in parts]) for k in range(5))
    total = np.bincount(world, weights=mass, minlength=W)

    def mean(x):
        x = np.asarray(x, np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.stack([np.bincount(world, weights=mass * x[:, k], minlength=W) for k in range(3)], 1) / total[:, None]

    return Granules(mean(q), mean(v), mean(om), np.bincount(world, minlength=W), total)


def world_lowest_point(model, state) -> np.ndarray:
    """Per world, the lowest point z [W] m of its active particles (clump members included; NaN if none)."""
    active = state.particle_active.numpy() != 0
    z = (state.particle_q.numpy()[:, 2] - model.particle_radius.numpy()).astype(np.float64)
    out = np.full(model.world_count, np.inf)
    np.minimum.at(out, model.particle_world.numpy()[active], z[active])
    out[~np.isfinite(out)] = np.nan
    return out


def check_shared(worlds, keys) -> None:
    """Every world of a batch has one value of each parameter in ``keys`` (one material table, one time step,
    one rolling law): else a ParameterError naming the parameter and the values met."""
    for key in keys:
        values = {w[key] for w in worlds}
        if len(values) > 1:
            raise ParameterError(key, sorted(values, key=str), "one value for every world of a batch")


def softened_fertilizer(stiffness_scale: float):
    """The study's fertilizer (Table 13) with its Young's modulus times ``stiffness_scale`` (the shear modulus
    follows from E and ν): the scenes' one way of running a softer, faster material."""
    from dataclasses import replace

    from warpdem.scenes.materials import FERTILIZER, MATERIALS

    base = MATERIALS[FERTILIZER]
    return replace(base, youngs_modulus=base.E * stiffness_scale, shear_modulus=None)


class Scene:
    name: str = ""
    description: str = ""
    params: ParamSet
    presets: dict[str, dict[str, Any]] = {}
    headline: tuple[str, ...] = ()
    """Result names printed by ``warpdem run``."""
    force_dt: bool = False
    """Accept a user dt above the stability limit (``warpdem run --force-dt``)."""
    conventions: dict[str, str] = {}
    """Result name -> its sign convention or definition, copied into ``summary.json`` (e.g. a torque's sign)."""

    def auto_values(self, sim: "Simulation", params: ResolvedParams, world: int) -> dict[str, Any]:
        """Values the scene chose for parameters left ``auto`` (None) in ``params`` of ``world``, beyond those every scene
        resolves the same way (``dt``, ``duration_s``, the main pair's contact properties): see
        :func:`effective_params`. Default: none."""
        return {}

    def write_outputs(self, out: Path, results: list[dict[str, "Measurement"]], worlds: list[ResolvedParams],
                      seeds: list[int]) -> dict[str, Path]:
        """Scene-specific files written into the run folder ``out`` after a run (tables, plots); returns
        name -> path. Default: none."""
        return {}

    def resolve(self, values: dict | None = None, sets=(), preset: str = "small") -> ResolvedParams:
        """Defaults, then the preset's overrides, then ``values``, then ``--set`` strings."""
        if preset not in self.presets:
            raise ParameterError("preset", preset, " | ".join(self.presets), did_you_mean(preset, self.presets))
        merged = dict(self.presets[preset])
        merged.update(values or {})
        return self.params.resolve(merged, sets)

    def build(self, worlds: list[ResolvedParams], seeds: list[int], device=None) -> Simulation:
        raise NotImplementedError

    def measure(self, sim: Simulation) -> list[dict[str, Measurement]]:
        raise NotImplementedError


class WallLimitReached(Exception):
    """The wall-time limit passed before the run ended: the run was checkpointed at simulated time ``time`` [s]
    (of ``duration``) into ``checkpoint``, and resumes from there. Not an error: the command exits 0."""

    def __init__(self, checkpoint: Path, time: float, duration: float):
        self.checkpoint, self.time, self.duration = Path(checkpoint), float(time), float(duration)
        super().__init__(f"wall-time limit reached at t = {self.time:.6g} s of {self.duration:.6g} s; "
                         f"checkpoint {self.checkpoint}")


class Interrupted(WallLimitReached):
    """The user stopped the run (Ctrl-C): like :class:`WallLimitReached`, the end of the current interval was
    checkpointed and the run resumes from there; the command exits 130."""

    reason = "interrupted (Ctrl-C)"

    def __init__(self, checkpoint: Path, time: float, duration: float):
        super().__init__(checkpoint, time, duration)
        self.args = (f"interrupted (Ctrl-C) at t = {self.time:.6g} s of {self.duration:.6g} s; checkpoint "
                     f"{self.checkpoint}",)


class StopRequest:
    """Ctrl-C as a request to stop at the end of the current interval (checkpointed there, see :func:`advance`)
    instead of in the middle of a step: the first SIGINT sets :attr:`requested` and says so on stderr; a second
    one interrupts at once. A context manager; it installs its handler only in the main thread."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame):
        import sys

        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nwarpdem: stopping at the end of this interval to keep the run (Ctrl-C again: stop at once, "
              "keeping only the last checkpoint)", file=sys.stderr)

    def __enter__(self) -> "StopRequest":
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def wall_deadline(limit_s: float | None, field: str = "--wall-limit", start: float | None = None) -> float | None:
    """The epoch time [s] (``time.time()``, comparable across processes and hosts of one cluster) at which a
    ``limit_s`` wall-time limit counted from ``start`` (default now) passes; None without a limit."""
    if limit_s is None:
        return None
    from warpdem.errors import check_range

    return (time.time() if start is None else start) + check_range(field, limit_s, 0.0, None, lo_open=True)


def resume_message(stop: Exception, argv: list[str], option: str | None = None, value: str | None = None) -> str:
    """What a command stopped by its wall-time limit prints: the reason, then the one-line shell command that
    resumes it — ``warpdem`` with ``argv`` (the arguments as typed), ``option value`` set in place of any
    earlier value (``--opt v`` and ``--opt=v`` forms)."""
    import shlex

    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif option is not None and arg == option:
            skip = True
        elif option is None or not arg.startswith(option + "="):
            out.append(arg)
    tail = [option, value] if option is not None else []
    return f"{stop}; resume with:\n" + shlex.join(["warpdem", *out, *tail])


def advance(sim: Simulation, duration: float | None = None, progress=None, frames=None, frame_interval=None,
            control=None, deadline: float | None = None, stop: StopRequest | None = None) -> None:
    """Run ``sim`` for ``duration`` (default: the scene's) calling its hooks every ``hook_interval`` and writing
    frames every ``frame_interval`` [s]. ``progress(done_fraction)`` is called after every hook interval.

    ``control`` (robustness hook, :class:`warpdem.engine.checkpoint.Checkpointer`): ``control.resume(sim)`` may restore
    a checkpoint and return the loop position to continue from; ``control.after_interval(sim, loop)`` runs at
    the end of every interval (checkpoints). ``deadline`` (epoch seconds, :func:`wall_deadline`): once it has
    passed, the end of the current interval is checkpointed through ``control.save`` and
    :class:`WallLimitReached` is raised; every call advances at least one interval, so repeated resumes end.
    ``stop`` (a :class:`StopRequest`): once ``stop.requested`` (Ctrl-C), the end of the current interval is
    checkpointed the same way and :class:`Interrupted` is raised (KeyboardInterrupt without a checkpoint folder)."""
    solver = sim.solver
    total = sim.duration if duration is None else duration
    if deadline is not None and control is None:
        raise ParameterError("deadline", deadline, "a wall-time limit together with a checkpointer (control)")
    loop = control.resume(sim) if control is not None else None
    if loop:  # restarted: the hooks of the interval that ended at the checkpoint have run already
        start, next_frame = loop["start"], loop["next_frame"]
        if frames is not None and "frames" in loop:
            frames.restore(*loop["frames"])
    else:
        start = sim.state.time
        next_frame = start
        for hook in sim.hooks:
            hook(sim)
    interval = max(sim.hook_interval, solver.dt)
    while sim.state.time - start < total - 0.5 * solver.dt:
        chunk = min(interval, total - (sim.state.time - start))
        solver.step(max(1, int(round(chunk / solver.dt))))
        for hook in sim.hooks:
            hook(sim)
        if frames is not None and frame_interval and sim.state.time >= next_frame - 0.5 * solver.dt:
            write_frame(sim, frames)
            next_frame += frame_interval
        if progress is not None:
            progress(min(1.0, (sim.state.time - start) / total) if total > 0 else 1.0)
        if control is not None:
            written = (frames.particle_entries, frames.body_entries) if frames is not None else ([], [])
            position = {"start": start, "next_frame": next_frame, "frames": written}
            control.after_interval(sim, position)
            more = sim.state.time - start < total - 0.5 * solver.dt
            if deadline is not None and more and time.time() >= deadline:
                solver.check()  # a blown-up state is an error now, never a checkpoint to resume
                raise WallLimitReached(control.save(sim, position), sim.state.time - start, total)
            if stop is not None and stop.requested and more:
                if control.directory is None:
                    raise KeyboardInterrupt
                solver.check()
                raise Interrupted(control.save(sim, position), sim.state.time - start, total)
        elif stop is not None and stop.requested:
            raise KeyboardInterrupt
    solver.check()


def write_frame(sim: Simulation, frames) -> None:
    """One frame of the particles and of the geometry: the scene's mesh bodies and its analytic planes (plates,
    the ground) as :func:`plane_bodies` patches, all in the bodies series."""
    s, m = sim.state, sim.model
    active = s.particle_active.numpy().astype(bool)
    idx = np.flatnonzero(active)
    position = s.particle_q.numpy()[idx]
    world = m.particle_world.numpy()[idx]
    bodies = (list(sim.bodies()) if sim.bodies is not None else []) + plane_bodies(sim, position, world)
    frames.write(
        s.time,
        position,
        s.particle_qd.numpy()[idx],
        m.particle_radius.numpy()[idx],
        material_id=m.particle_material.numpy()[idx],
        world_id=world,
        particle_id=idx,
        bodies=bodies or None,
    )


PLANE_MARGIN_RADII = 10.0
"""A drawn plane patch reaches this many particle radii beyond the farthest particle seen over it."""


def _clip_polygon(polygon: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The part of a convex polygon (k, 3) on the side (x - point) . normal >= 0 (Sutherland-Hodgman)."""
    d = (polygon - point) @ normal
    out = []
    for k in range(len(polygon)):
        a, b, da, db = polygon[k], polygon[(k + 1) % len(polygon)], d[k], d[(k + 1) % len(polygon)]
        if da >= 0.0:
            out.append(a)
        if (da >= 0.0) != (db >= 0.0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.array(out).reshape(-1, 3)


def plane_bodies(sim: Simulation, position: np.ndarray, world_id: np.ndarray) -> list:
    """The analytic planes of every world as io.BodyMesh patches for the frames (``plane_<k>``, k counted per
    world): a square about the plane's point, reaching :data:`PLANE_MARGIN_RADII` radii beyond the farthest
    particle seen over it so far (it grows, never shrinks), cut where the world's other planes close the
    particles' space (an incline meeting the floor, the walls of a box). ``position`` [m] (n, 3) and
    ``world_id`` (n,) are the frame's active particles."""
    from warpdem.io.frames import BodyMesh

    m = sim.model
    start = m.world_plane_start.numpy()
    if start[-1] == 0:
        return []
    point = m.plane_point.numpy().astype(np.float64)
    normal = m.plane_normal.numpy().astype(np.float64)
    radius = m.particle_radius.numpy()
    margin = PLANE_MARGIN_RADII * (float(radius.max()) if radius.size else 1e-3)
    if sim.plane_reach is None or len(sim.plane_reach) != len(point):
        sim.plane_reach = np.zeros(len(point))
    reach = sim.plane_reach
    out = []
    for w in range(len(start) - 1):
        planes = range(int(start[w]), int(start[w + 1]))
        q = position[world_id == w].astype(np.float64)
        for i in planes:
            n = normal[i]
            u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            if q.size:
                d = q - point[i]
                reach[i] = max(reach[i], float(np.abs(d @ u).max()), float(np.abs(d @ v).max()))
            half = reach[i] + margin
            polygon = point[i] + half * np.array([u + v, -u + v, -u - v, u - v])
            for j in planes:
                if j != i and len(polygon):
                    polygon = _clip_polygon(polygon, point[j], normal[j])
            if len(polygon) < 3:
                continue
            fan = np.array([[0, k, k + 1] for k in range(1, len(polygon) - 1)])
            out.append(BodyMesh(f"plane_{i - planes.start}", polygon, fan, world_id=w))
    return out


BAR_FORMAT = "{desc} {percentage:3.0f}%|{bar:25}| {elapsed} elapsed, {remaining} left{postfix}"
"""The progress line: label, percentage, bar, time so far and left, then "kernels ready after N s"."""


class Progress:
    """Progress of a long command on stderr, drawn by tqdm; silent when ``enabled`` is False.

    Warp compiles a kernel module at its first launch (seconds to minutes, cached on disk afterwards), so the
    first interval of a run is mostly compiling: until the first call the line reads "compiling kernels", and
    the bar that follows starts its clock then, so its rate and time left count only simulation.
    ``progress(fraction)`` with fraction in [0, 1]; :meth:`close` ends the line (also done at 1)."""

    def __init__(self, label: str, enabled: bool = True):
        import sys

        self.label, self.enabled, self.stream = label, enabled, sys.stderr
        self.t0 = time.perf_counter()
        self.compile_s: float | None = None
        """Wall time until the first call [s]: kernel compilation and the first interval."""
        self.bar = None
        self._logged = -1
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if enabled:
            self.stream.write(f"{label}: compiling kernels (first use of each; cached afterwards) ...\n")
            self.stream.flush()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        pct = int(100 * min(max(fraction, 0.0), 1.0))
        first = self.compile_s is None
        if first:
            self.compile_s = time.perf_counter() - self.t0
            self.start_pct, self.t1 = pct, time.perf_counter()
        postfix = f"kernels ready after {self.compile_s:.1f} s"
        if not self.tty:  # a log file: one plain line every 10 %, formatted as tqdm formats its bar
            if first or pct // 10 > self._logged // 10:
                self._logged = pct
                self.stream.write(tqdm.format_meter(pct, 100, time.perf_counter() - self.t1, ncols=100,
                                                    prefix=self.label, initial=self.start_pct, postfix=postfix,
                                                    bar_format=BAR_FORMAT) + "\n")
                self.stream.flush()
            return
        if self.bar is None:
            self.bar = tqdm(total=100, initial=pct, desc=self.label, file=self.stream, dynamic_ncols=True,
                            mininterval=0.2, bar_format=BAR_FORMAT)
            self.bar.set_postfix_str(postfix)
        elif pct > self.bar.n:
            self.bar.update(pct - self.bar.n)
        if pct >= 100:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


DEFAULT_FRAME_COUNT = 50
"""Frames of a run whose preset names no frame interval (``frame_interval="auto"``): one every duration / 50."""


def run_scene(
    scene: Scene,
    worlds: list[ResolvedParams],
    seeds: list[int] | None = None,
    device=None,
    out: str | Path | None = None,
    preset: str = "",
    frame_interval: float | str | None = None,
    renders: bool = False,
    progress: bool = False,
    checkpoint_every: float | None = None,
    resume: str | Path | None = None,
    watchdog: dict | bool = True,
    deadline: float | None = None,
    command: str | None = None,
) -> list[dict[str, Measurement]]:
    """Build, run and measure a scene with one world per entry of ``worlds``; with ``out``, write
    ``summary.json`` (every world's resolved parameters and results, provenance: command line, versions, device,
    dt), ``run.log``, ``frames/`` (every ``frame_interval`` [s]; ``"auto"``: :data:`DEFAULT_FRAME_COUNT` over the
    run) with ``paraview_state.py``, the scene's own tables and plots (:meth:`Scene.write_outputs`) and, with
    ``renders``, a picture of the last frame. ``out`` is created and checked before the build, so a folder that
    cannot be written fails at once; a summary that still cannot be written goes to a fallback file.

    Robustness (warpdem.engine.checkpoint / watchdog / accounting): ``checkpoint_every`` [s] writes checkpoints to
    ``out/checkpoints/``; ``resume`` (a checkpoint file or a run folder) continues from the newest valid one;
    ``watchdog`` (True, False or Watchdog keyword arguments) stops a blown-up run, or fails only that world of a
    batch; the summary's ``mass_balance`` must close (else AccountingError). ``deadline`` (epoch seconds, see
    :func:`wall_deadline`) checkpoints into ``out/checkpoints/`` and raises :class:`WallLimitReached` once it has
    passed; ``resume=out`` continues bitwise."""
    from warpdem.io import frames as io

    seeds = list(range(len(worlds))) if seeds is None else list(seeds)
    if len(seeds) != len(worlds):
        raise ParameterError("seeds", len(seeds), f"one seed per world ({len(worlds)})")
    if deadline is not None and out is None:
        raise ParameterError("deadline", deadline, "a value only together with an output folder (out) that holds "
                             "its checkpoint")
    if out is not None:
        out = io.check_output_dir(out, "--out", create=False)  # checked now, made once the build has succeeded
    checkpoint = _resume_checkpoint(resume)  # a folder without checkpoints fails before the build
    t0 = time.perf_counter()
    sim = scene.build(worlds, seeds, device)  # a refused value (an unstable dt) fails here: nothing written yet
    build_s = time.perf_counter() - t0
    log = None
    if out is not None:
        io.check_output_dir(out, "--out")
        if resume is None or not Path(resume).resolve().is_relative_to(Path(out).resolve()):
            cleared = io.clear_previous_run(out)  # (a run resumed from this folder keeps its series)
            if cleared:
                import sys

                print(f"warpdem: {out} held an earlier run: removed its {', '.join(cleared)} (run.log keeps its "
                      "lines)", file=sys.stderr)
        log = io.RunLog(out / RUN_LOG)
        log.line(f"command: {command or command_line()}")
        log.line("versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()))
        log.line(f"scene {scene.name}, preset {preset or '-'}, {len(worlds)} world(s), seeds {seeds}")
    if frame_interval == "auto":
        frame_interval = sim.duration / DEFAULT_FRAME_COUNT if sim.duration > 0 else None
    frames = io.FrameWriter(out) if out is not None and frame_interval else None
    if log is not None:
        log.line(f"device {sim.model.device} ({device_name(sim.model.device)}), dt {sim.solver.dt:.6g} s, "
                 f"simulated time {sim.duration:.6g} s, particle capacity {sim.model.particle_count}, "
                 f"built in {build_s:.1f} s")
    bar = Progress(f"{scene.name}", enabled=progress)
    control, dog = _robustness(sim, scene, worlds, seeds, out, checkpoint_every, checkpoint, watchdog)
    try:
        with StopRequest() as stop:
            advance(sim, progress=bar, frames=frames, frame_interval=frame_interval, control=control,
                    deadline=deadline, stop=stop)
        bar(1.0)
    except SimulationError as err:
        if log is not None:
            log.line(f"FAILED: {err}")
        raise SimulationError(f"{err}\n{control.describe_last()}") from None
    except WallLimitReached as halt:
        if log is not None:
            log.line(f"stopped: {halt}; resume with the same command and --resume {out}")
        raise
    except KeyboardInterrupt:
        if log is not None:
            log.line(f"interrupted (Ctrl-C) at t = {sim.state.time:.6g} s of {sim.duration:.6g} s, no checkpoint; "
                     "the frames so far are kept")
        raise
    finally:
        bar.close()
    results = scene.measure(sim)
    from warpdem.engine.accounting import mass_balance

    balance = mass_balance(sim, check=False)
    failed = {f.world: f.message for f in dog.failures} if dog is not None else {}
    for w, message in failed.items():
        results[w] = {"failed": Measurement(message)}
    wall = time.perf_counter() - t0
    if out is not None:
        written = _write_run_outputs(scene, sim, worlds, seeds, results, out, frames, renders, log)
        summary = run_summary(scene, sim, worlds, seeds, results, preset, wall, command)
        summary["compile_and_first_interval_s"] = bar.compile_s
        summary["mass_balance"] = balance
        summary["outputs"] = {name: str(path) for name, path in written.items()}
        for w, message in failed.items():
            summary["worlds"][w]["status"] = "failed"
            summary["worlds"][w]["failure"] = message
        path = io.write_text_safely(out / "summary.json", json.dumps(summary, indent=2))
        log.line(f"wall time {wall:.1f} s (kernels ready after {bar.compile_s or 0.0:.1f} s); mass balance "
                 f"{'closed' if balance['closed'] else 'NOT closed'}; summary {path}")
        for w, r in enumerate(results):
            log.line(f"world {w} (seed {seeds[w]}): " + ", ".join(
                f"{k} = {m.value}" for k, m in r.items() if not scene.headline or k in scene.headline or k == "failed"))
    if not balance["closed"]:
        mass_balance(sim)  # raises, naming the world and the numbers
    return results


RUN_LOG = "run.log"


def _write_run_outputs(scene, sim, worlds, seeds, results, out, frames, renders, log) -> dict[str, Path]:
    """The scene's tables and plots, the ParaView state script and the last-frame render of a run folder;
    a failure of one (a missing OpenGL library for the render) is logged and printed, never fatal."""
    import sys

    from warpdem.io import frames as io

    written = {}
    try:
        written.update(scene.write_outputs(out, results, worlds, seeds))
    except (OSError, WarpDEMError) as err:
        print(f"warpdem: the {scene.name} tables were not written: {err}", file=sys.stderr)
    if frames is not None and frames.frame_count:
        written["frames"] = frames.frames_dir / f"{io.PARTICLES_PREFIX}.pvd"
        written["paraview"] = io.write_paraview_script(out)
        if renders:
            try:
                from warpdem.io.render import render_frame

                written["render"] = render_frame(out)
            except (OSError, WarpDEMError) as err:
                print(f"warpdem: no render of the last frame: {err}", file=sys.stderr)
    for name, path in written.items():
        log.line(f"wrote {name}: {path}")
    return written


def device_name(device) -> str:
    """The card's name for a CUDA device (e.g. ``NVIDIA H100 80GB HBM3``), the processor's model for the CPU."""
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return d.name
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or d.name


def effective_params(scene: Scene, sim: Simulation, params: ResolvedParams, world: int
                     ) -> tuple[dict[str, Any], list[str]]:
    """The parameters ``params`` of ``world`` as it ran, every ``auto`` (None) replaced by the value used, and the names that
    were auto. Resolved here for every scene: ``dt`` (the solver's), ``duration_s`` (the simulated time), the
    main pair's ``restitution`` / ``sliding_friction`` / ``rolling_friction`` / ``cohesion_energy_density`` (the
    particle material against ``material``, read back from the model's pair table); then
    :meth:`Scene.auto_values`. A value still unknown is reported as the string ``"auto"``."""
    from warpdem.engine.materials import PAIR_PROPERTIES
    from warpdem.scenes.materials import FERTILIZER

    values = params.as_dict()
    auto = sorted(k for k, v in values.items() if v is None)
    chosen: dict[str, Any] = {"dt": sim.solver.dt, "duration_s": sim.duration}
    table = sim.model.materials
    names = [m.name for m in table.materials]
    main = values.get("material")
    if main in names and FERTILIZER in names:
        pair = table.pair(names.index(FERTILIZER), names.index(main), world)
        chosen.update({k: float(getattr(pair, k)) for k in PAIR_PROPERTIES})
    chosen.update(scene.auto_values(sim, params, world))
    resolved = {k: (_jsonable(chosen.get(k, "auto")) if v is None else _jsonable(v)) for k, v in values.items()}
    return resolved, auto


def run_summary(scene: Scene, sim: Simulation, worlds, seeds, results, preset: str, wall: float,
                command: str | None = None) -> dict:
    """The ``summary.json`` of a run: scene, preset, command line, versions, device and its name, dt, times, and
    per world its seed, resolved parameters (:func:`effective_params`), the names that were auto, and results;
    a one-world run repeats its params and results at the top level."""
    per_world = []
    for w, (seed, r) in enumerate(zip(seeds, results)):
        params, auto = effective_params(scene, sim, worlds[w], w)
        per_world.append({"seed": seed, "params": params, "auto_params": auto,
                          "results": {k: m.as_dict() for k, m in r.items()}})
    summary = {
        "scene": scene.name,
        "preset": preset,
        **provenance(command),
        "warpdem_version": versions()["warpdem"],
        "device": str(sim.model.device),
        "device_name": device_name(sim.model.device),
        "dt": sim.solver.dt,
        "simulated_time_s": sim.state.time,
        "wall_time_s": wall,
        "particle_capacity": sim.model.particle_count,
        "conventions": dict(scene.conventions),
        "worlds": per_world,
    }
    if len(worlds) == 1:
        summary["params"] = per_world[0]["params"]
        summary["auto_params"] = per_world[0]["auto_params"]
        summary["results"] = per_world[0]["results"]
    return summary


def _resume_checkpoint(resume):
    """The checkpoint ``resume`` (a file or a run folder) names, or None; invalid newer files are skipped with a
    warning on stderr, a folder without any fails (a ParameterError)."""
    import sys

    from warpdem.engine.checkpoint import latest_checkpoint

    if not resume:
        return None
    return latest_checkpoint(resume, warn=lambda m: print(f"warpdem: {m}", file=sys.stderr))


def _robustness(sim, scene, worlds, seeds, out, checkpoint_every, checkpoint, watchdog):
    """Watchdog, particle accounting and checkpointing of a run (the robustness hooks of :func:`run_scene`;
    ``checkpoint``: the one to resume from, or None)."""
    from warpdem.engine.accounting import start_accounting
    from warpdem.engine.checkpoint import CHECKPOINT_DIR, Checkpointer
    from warpdem.engine.watchdog import install_watchdog

    dog = None
    if watchdog:
        dog = install_watchdog(sim, **(watchdog if isinstance(watchdog, dict) else {}))
    start_accounting(sim)
    run = {"scene": scene.name, "params": [_jsonable(w.as_dict()) for w in worlds], "seeds": list(seeds)}
    ck = checkpoint
    directory = Path(out) / CHECKPOINT_DIR if out is not None else None
    control = Checkpointer(directory, checkpoint_every, run, resume_from=ck)
    return control, dog


SCENES = {
    "drop": "warpdem.scenes.drop",
    "incline": "warpdem.scenes.incline",
    "repose": "warpdem.scenes.repose",
    "metering": "warpdem.scenes.metering",
}


def get_scene(name: str) -> Scene:
    """The scene object of ``name`` (its module's ``SCENE``)."""
    import importlib

    if name not in SCENES:
        raise ParameterError("scene", name, " | ".join(SCENES), did_you_mean(name, SCENES))
    try:
        module = importlib.import_module(SCENES[name])
    except ModuleNotFoundError as err:
        raise ParameterError("scene", name, "an installed scene (this one is not built yet)") from err
    return module.SCENE
