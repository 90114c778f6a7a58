"""Running a scene: the loop that advances a :class:`~warpdem.scenes.scene.Simulation` (hooks, frames,
checkpoints, a wall-time limit, Ctrl-C), and :func:`run_scene`, which builds, runs and measures a scene and
writes its run folder.

:func:`run_scene` is a sequence of stages: check the inputs and the output folder (nothing is written before
the build has succeeded), build, open the run folder and its ``run.log``, install the robustness hooks
(watchdog, particle accounting, checkpoints), run the loop, measure, write ``summary.json`` and the scene's
outputs (:mod:`warpdem.scenes.summary`), and check the mass balance. How it runs and what it writes is one
:class:`RunOptions`.
"""

from __future__ import annotations

import json
import shlex
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from warpdem.engine.accounting import mass_balance, start_accounting
from warpdem.engine.checkpoint import CHECKPOINT_DIR, Checkpointer, latest_checkpoint
from warpdem.engine.watchdog import install_watchdog
from warpdem.errors import ParameterError, SimulationError, check_range
from warpdem.io.frames import FrameWriter
from warpdem.io.provenance import command_line, device_name, versions
from warpdem.io.run_folder import RUN_LOG, RunLog, check_output_dir, clear_previous_run, write_text_safely
from warpdem.scenes.frames import write_frame
from warpdem.scenes.params import ResolvedParams
from warpdem.scenes.progress import Progress
from warpdem.scenes.scene import Measurement, Scene, Simulation, jsonable
from warpdem.scenes.summary import run_summary, write_run_outputs

DEFAULT_FRAME_COUNT = 50
"""Frames of a run whose preset names no frame interval (``frame_interval="auto"``): one every duration / 50."""


# --------------------------------------------------------------------------------------------------------------
# Stopping and resuming: a wall-time limit, Ctrl-C
# --------------------------------------------------------------------------------------------------------------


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
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nwarpdem: stopping at the end of this interval to keep the run (Ctrl-C again: stop at once, "
              "keeping only the last checkpoint)", file=sys.stderr)

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def wall_deadline(limit_s: float | None, field: str = "--wall-limit", start: float | None = None) -> float | None:
    """The epoch time [s] (``time.time()``, comparable across processes and hosts of one cluster) at which a
    ``limit_s`` wall-time limit counted from ``start`` (default now) passes; None without a limit."""
    if limit_s is None:
        return None
    return (time.time() if start is None else start) + check_range(field, limit_s, 0.0, None, lo_open=True)


def resume_message(stop: Exception, argv: list[str], option: str | None = None, value: str | None = None) -> str:
    """What a command stopped by its wall-time limit prints: the reason, then the one-line shell command that
    resumes it — ``warpdem`` with ``argv`` (the arguments as typed), ``option value`` set in place of any
    earlier value (``--opt v`` and ``--opt=v`` forms)."""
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


# --------------------------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------------------
# run_scene and its stages
# --------------------------------------------------------------------------------------------------------------


@dataclass
class RunOptions:
    """How :func:`run_scene` runs a scene and what it writes; every field may be left at its default (a run
    that writes nothing)."""

    out: str | Path | None = None
    """The run folder: ``summary.json``, ``run.log``, ``frames/``, ``paraview_state.py``, the scene's tables and
    plots, ``checkpoints/`` (None: nothing is written)."""
    preset: str = ""
    """The preset's name, for the summary and the log."""
    frame_interval: float | str | None = None
    """Simulated time between frames [s]; ``"auto"``: :data:`DEFAULT_FRAME_COUNT` over the run; None: none."""
    renders: bool = False
    """Render a picture of the last frame (:func:`warpdem.io.render.render_frame`)."""
    progress: bool = False
    """Draw a progress line on stderr."""
    checkpoint_every: float | None = None
    """Simulated time between checkpoints in ``out/checkpoints/`` [s] (None: none)."""
    resume: str | Path | None = None
    """A checkpoint file or a run folder to continue from (its newest valid checkpoint)."""
    watchdog: dict | bool = True
    """Stop a blown-up run, or fail only that world of a batch: True, False or Watchdog keyword arguments."""
    deadline: float | None = None
    """Epoch seconds (:func:`wall_deadline`) after which the run is checkpointed into ``out/checkpoints/`` and
    :class:`WallLimitReached` raised; needs ``out``."""
    command: str | None = None
    """The command line recorded in the summary and the log (default: this process's)."""


def run_scene(scene: Scene, worlds: list[ResolvedParams], seeds: list[int] | None = None, device=None,
              options: RunOptions | None = None) -> list[dict[str, Measurement]]:
    """Build, run and measure a scene with one world per entry of ``worlds`` (seeds default 0, 1, ...); with
    ``options.out`` (:class:`RunOptions`), write ``summary.json`` (every world's resolved parameters and results,
    provenance: command line, versions, device, dt), ``run.log``, ``frames/`` with ``paraview_state.py``, the
    scene's own tables and plots (:meth:`Scene.write_outputs`) and, with ``renders``, a picture of the last
    frame. ``out`` is checked before the build and made once it has succeeded, so a folder that cannot be
    written fails at once; a summary that still cannot be written goes to a fallback file.

    Robustness (warpdem.engine.checkpoint / watchdog / accounting): checkpoints, resuming, the watchdog and a
    wall-time ``deadline`` as :class:`RunOptions` says; ``resume=out`` continues bitwise. The summary's
    ``mass_balance`` must close (else AccountingError)."""
    options = RunOptions() if options is None else options
    seeds, out, checkpoint = _check_run(worlds, seeds, options)
    t0 = time.perf_counter()
    sim = scene.build(worlds, seeds, device)  # a refused value (an unstable dt) fails here: nothing written yet
    build_s = time.perf_counter() - t0
    log = _open_run_folder(out, scene, sim, seeds, options, build_s) if out is not None else None
    frame_interval = options.frame_interval
    if frame_interval == "auto":
        frame_interval = sim.duration / DEFAULT_FRAME_COUNT if sim.duration > 0 else None
    frames = FrameWriter(out) if out is not None and frame_interval else None
    bar = Progress(f"{scene.name}", enabled=options.progress)
    control, dog = _robustness(sim, scene, worlds, seeds, out, options, checkpoint)
    _run_loop(sim, bar, frames, frame_interval, control, options.deadline, log, out)
    results = scene.measure(sim)
    balance = mass_balance(sim, check=False)
    failed = {f.world: f.message for f in dog.failures} if dog is not None else {}
    for w, message in failed.items():
        results[w] = {"failed": Measurement(message)}
    wall = time.perf_counter() - t0
    if out is not None:
        written = write_run_outputs(scene, worlds, seeds, results, out, frames, options.renders, log)
        summary = run_summary(scene, sim, worlds, seeds, results, options.preset, wall, options.command)
        _write_summary(out, summary, written, bar, balance, failed, log)
        _log_results(log, scene, seeds, results)
    if not balance["closed"]:
        mass_balance(sim)  # raises, naming the world and the numbers
    return results


def _check_run(worlds, seeds, options: RunOptions):
    """(seeds, out, checkpoint to resume from) of a run, checked before the build: one seed per world, a
    ``deadline`` only with an output folder, the folder writable (not made yet), a ``resume`` that names a
    checkpoint."""
    seeds = list(range(len(worlds))) if seeds is None else list(seeds)
    if len(seeds) != len(worlds):
        raise ParameterError("seeds", len(seeds), f"one seed per world ({len(worlds)})")
    if options.deadline is not None and options.out is None:
        raise ParameterError("deadline", options.deadline, "a value only together with an output folder (out) that "
                             "holds its checkpoint")
    out = None
    if options.out is not None:
        out = check_output_dir(options.out, "--out", create=False)  # checked now, made once the build has succeeded
    return seeds, out, _resume_checkpoint(options.resume)  # a folder without checkpoints fails before the build


def _resume_checkpoint(resume):
    """The checkpoint ``resume`` (a file or a run folder) names, or None; invalid newer files are skipped with a
    warning on stderr, a folder without any fails (a ParameterError)."""
    if not resume:
        return None
    return latest_checkpoint(resume, warn=lambda m: print(f"warpdem: {m}", file=sys.stderr))


def _open_run_folder(out: Path, scene: Scene, sim: Simulation, seeds, options: RunOptions, build_s: float) -> RunLog:
    """Make the run folder, clear an earlier run's series from it (not when resuming from it), and start its
    ``run.log`` with the command, the versions, the scene and the built model."""
    check_output_dir(out, "--out")
    resume = options.resume
    if resume is None or not Path(resume).resolve().is_relative_to(Path(out).resolve()):
        cleared = clear_previous_run(out)  # (a run resumed from this folder keeps its series)
        if cleared:
            print(f"warpdem: {out} held an earlier run: removed its {', '.join(cleared)} (run.log keeps its "
                  "lines)", file=sys.stderr)
    log = RunLog(out / RUN_LOG)
    log.line(f"command: {options.command or command_line()}")
    log.line("versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()))
    log.line(f"scene {scene.name}, preset {options.preset or '-'}, {len(seeds)} world(s), seeds {seeds}")
    log.line(f"device {sim.model.device} ({device_name(sim.model.device)}), dt {sim.solver.dt:.6g} s, "
             f"simulated time {sim.duration:.6g} s, particle capacity {sim.model.particle_count}, "
             f"built in {build_s:.1f} s")
    return log


def _robustness(sim, scene, worlds, seeds, out, options: RunOptions, checkpoint):
    """Watchdog, particle accounting and checkpointing of a run (the robustness hooks of :func:`run_scene`;
    ``checkpoint``: the one to resume from, or None). Returns (checkpointer, watchdog or None)."""
    dog = None
    if options.watchdog:
        dog = install_watchdog(sim, **(options.watchdog if isinstance(options.watchdog, dict) else {}))
    start_accounting(sim)
    run = {"scene": scene.name, "params": [jsonable(w.as_dict()) for w in worlds], "seeds": list(seeds)}
    directory = Path(out) / CHECKPOINT_DIR if out is not None else None
    control = Checkpointer(directory, options.checkpoint_every, run, resume_from=checkpoint)
    return control, dog


def _run_loop(sim, bar: Progress, frames, frame_interval, control, deadline, log: RunLog | None, out) -> None:
    """:func:`advance` over the whole run with Ctrl-C as a :class:`StopRequest`; how it ended goes to the log."""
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


def _write_summary(out: Path, summary: dict, written: dict, bar: Progress, balance: dict, failed: dict,
                   log: RunLog) -> None:
    """Write ``summary.json``: the run's summary with the compile time, the mass balance, the files written and
    the failed worlds; log the wall time."""
    summary["compile_and_first_interval_s"] = bar.compile_s
    summary["mass_balance"] = balance
    summary["outputs"] = {name: str(path) for name, path in written.items()}
    for w, message in failed.items():
        summary["worlds"][w]["status"] = "failed"
        summary["worlds"][w]["failure"] = message
    path = write_text_safely(out / "summary.json", json.dumps(summary, indent=2))
    log.line(f"wall time {summary['wall_time_s']:.1f} s (kernels ready after {bar.compile_s or 0.0:.1f} s); mass "
             f"balance {'closed' if balance['closed'] else 'NOT closed'}; summary {path}")


def _log_results(log: RunLog, scene: Scene, seeds, results) -> None:
    """One line per world: its seed and headline results (all of them for a scene without a headline)."""
    for w, r in enumerate(results):
        log.line(f"world {w} (seed {seeds[w]}): " + ", ".join(
            f"{k} = {m.value}" for k, m in r.items() if not scene.headline or k in scene.headline or k == "failed"))
