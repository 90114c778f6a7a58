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

from warpdem.errors import ParameterError, SimulationError
from warpdem.params import ParamSet, ResolvedParams, did_you_mean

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

    Checkpoints carry it (:mod:`warpdem.checkpoint`), and the particle accounting finds the factories in it."""

    factories: list = field(default_factory=list)
    """The factories (:class:`warpdem.particles.Factory`) filling the worlds, any number per world."""
    feeder: Any = None
    """The :class:`warpdem.insertion.FactoryFeeder` that runs them (a hook of the simulation), or None."""
    mesh_stage: Any = None
    """The scene's :class:`warpdem.bodies.MeshBodiesStage` (its walls, wheels, cylinders), or None."""
    rotating_bodies: tuple[str, ...] = ()
    """Names of the mesh bodies the scene turns about an axis (the same in every world)."""
    outlets: list | None = None
    """Per world, the outlet opening granules leave the device through (``center`` [3] m, ``size``), or None."""
    ground_height: list[float] | None = None
    """Per world, the height z [m] of the ground the granules land on, or None."""
    advice: Any = None
    """The :class:`warpdem.timestep.TimeStepAdvice` the time step was chosen from, or None (the solver's)."""
    effects: list | None = None
    """Per world, the gap effects it was built with (``build_with_effects``), or None."""
    accounting: Any = None
    """The particle ledger of :func:`warpdem.accounting.start_accounting` (None before it starts)."""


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
    from warpdem.clump_stage import ClumpStage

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
            control=None, deadline: float | None = None) -> None:
    """Run ``sim`` for ``duration`` (default: the scene's) calling its hooks every ``hook_interval`` and writing
    frames every ``frame_interval`` [s]. ``progress(done_fraction)`` is called after every hook interval.

    ``control`` (robustness hook, :class:`warpdem.checkpoint.Checkpointer`): ``control.resume(sim)`` may restore
    a checkpoint and return the loop position to continue from; ``control.after_interval(sim, loop)`` runs at
    the end of every interval (checkpoints). ``deadline`` (epoch seconds, :func:`wall_deadline`): once it has
    passed, the end of the current interval is checkpointed through ``control.save`` and
    :class:`WallLimitReached` is raised; every call advances at least one interval, so repeated resumes end."""
    solver = sim.solver
    total = sim.duration if duration is None else duration
    if deadline is not None and control is None:
        raise ParameterError("deadline", deadline, "a wall-time limit together with a checkpointer (control)")
    loop = control.resume(sim) if control is not None else None
    if loop:  # restarted: the hooks of the interval that ended at the checkpoint have run already
        start, next_frame = loop["start"], loop["next_frame"]
        if frames is not None and "frames" in loop:
            frames.particle_entries, frames.body_entries = (list(x) for x in loop["frames"])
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
    solver.check()


def write_frame(sim: Simulation, frames) -> None:
    s, m = sim.state, sim.model
    active = s.particle_active.numpy().astype(bool)
    idx = np.flatnonzero(active)
    frames.write(
        s.time,
        s.particle_q.numpy()[idx],
        s.particle_qd.numpy()[idx],
        m.particle_radius.numpy()[idx],
        material_id=m.particle_material.numpy()[idx],
        world_id=m.particle_world.numpy()[idx],
        particle_id=idx,
        bodies=sim.bodies() if sim.bodies is not None else None,
    )


class Progress:
    """A one-line text progress bar on stderr (no dependency); silent when ``enabled`` is False."""

    def __init__(self, label: str, enabled: bool = True):
        import sys

        self.label, self.enabled, self.stream = label, enabled, sys.stderr
        self.t0 = time.perf_counter()
        self._last = -1
        # redraw in place on a terminal; in a log file, one line every 10 %
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.step = 1 if self.tty else 10

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * fraction) // self.step * self.step
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / fraction - elapsed if fraction > 0 else math.nan
        line = f"{self.label} [{bar}] {pct:3d}%  {elapsed:6.1f} s elapsed, ~{eta:5.0f} s left"
        self.stream.write(("\r" + line + " ") if self.tty else (line + "\n"))
        if self.tty and pct >= 100:
            self.stream.write("\n")
        self.stream.flush()


def run_scene(
    scene: Scene,
    worlds: list[ResolvedParams],
    seeds: list[int] | None = None,
    device=None,
    out: str | Path | None = None,
    preset: str = "",
    frame_interval: float | None = None,
    renders: bool = False,
    progress: bool = False,
    checkpoint_every: float | None = None,
    resume: str | Path | None = None,
    watchdog: dict | bool = True,
    deadline: float | None = None,
) -> list[dict[str, Measurement]]:
    """Build, run and measure a scene with one world per entry of ``worlds``; with ``out``, write
    ``summary.json`` (params and results of every world, provenance), ``frames/`` and ``renders/``.

    Robustness (warpdem.checkpoint / watchdog / accounting): ``checkpoint_every`` [s] writes checkpoints to
    ``out/checkpoints/``; ``resume`` (a checkpoint file or a run folder) continues from the newest valid one;
    ``watchdog`` (True, False or Watchdog keyword arguments) stops a blown-up run, or fails only that world of a
    batch; the summary's ``mass_balance`` must close (else AccountingError). ``deadline`` (epoch seconds, see
    :func:`wall_deadline`) checkpoints into ``out/checkpoints/`` and raises :class:`WallLimitReached` once it has
    passed; ``resume=out`` continues bitwise."""
    import warpdem

    seeds = list(range(len(worlds))) if seeds is None else list(seeds)
    if len(seeds) != len(worlds):
        raise ParameterError("seeds", len(seeds), f"one seed per world ({len(worlds)})")
    if deadline is not None and out is None:
        raise ParameterError("deadline", deadline, "a value only together with an output folder (out) that holds "
                             "its checkpoint")
    t0 = time.perf_counter()
    sim = scene.build(worlds, seeds, device)
    frames = None
    if out is not None:
        from warpdem.io import FrameWriter

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        frames = FrameWriter(out) if frame_interval else None
    bar = Progress(f"{scene.name}", enabled=progress)
    control, dog = _robustness(sim, scene, worlds, seeds, out, checkpoint_every, resume, watchdog)
    try:
        advance(sim, progress=bar, frames=frames, frame_interval=frame_interval, control=control, deadline=deadline)
    except SimulationError as err:
        raise SimulationError(f"{err}\n{control.describe_last()}") from None
    results = scene.measure(sim)
    from warpdem.accounting import mass_balance

    balance = mass_balance(sim, check=False)
    failed = {f.world: f.message for f in dog.failures} if dog is not None else {}
    for w, message in failed.items():
        results[w] = {"failed": Measurement(message)}
    wall = time.perf_counter() - t0
    if out is not None:
        summary = {
            "scene": scene.name,
            "preset": preset,
            "warpdem_version": warpdem.__version__,
            "device": str(sim.model.device),
            "dt": sim.solver.dt,
            "simulated_time_s": sim.state.time,
            "wall_time_s": wall,
            "particle_capacity": sim.model.particle_count,
            "worlds": [
                {"seed": seed, "params": _jsonable(w.as_dict()), "results": {k: m.as_dict() for k, m in r.items()}}
                for seed, w, r in zip(seeds, worlds, results)
            ],
        }
        summary["mass_balance"] = balance
        for w, message in failed.items():
            summary["worlds"][w]["status"] = "failed"
            summary["worlds"][w]["failure"] = message
        if len(worlds) == 1:
            summary["params"] = summary["worlds"][0]["params"]
            summary["results"] = summary["worlds"][0]["results"]
        with open(out / "summary.json", "w") as f:
            json.dump(summary, f, indent=2)
        if renders and frames is not None and frames.frame_count:
            from warpdem.render import render_frame

            render_frame(out)
    if not balance["closed"]:
        mass_balance(sim)  # raises, naming the world and the numbers
    return results


def _robustness(sim, scene, worlds, seeds, out, checkpoint_every, resume, watchdog):
    """Watchdog, particle accounting and checkpointing of a run (the robustness hooks of :func:`run_scene`)."""
    import sys

    from warpdem.accounting import start_accounting
    from warpdem.checkpoint import CHECKPOINT_DIR, Checkpointer, latest_checkpoint
    from warpdem.watchdog import install_watchdog

    dog = None
    if watchdog:
        dog = install_watchdog(sim, **(watchdog if isinstance(watchdog, dict) else {}))
    start_accounting(sim)
    run = {"scene": scene.name, "params": [_jsonable(w.as_dict()) for w in worlds], "seeds": list(seeds)}
    ck = latest_checkpoint(resume, warn=lambda m: print(f"warpdem: {m}", file=sys.stderr)) if resume else None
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
