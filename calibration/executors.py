"""Where a campaign's batches run: in this process (default) or on Dask workers, and the batch itself.

A batch is a list of :class:`Task` (one world each) run as ONE simulation by :func:`run_batch`, a function of
plain data that Dask can ship to a worker. It returns the (row, seed, responses, provenance) of every task, or,
when a wall-time deadline passed first, a :class:`BatchInterrupted` naming the checkpoint it resumes from (the
batch's own folder under the campaign's checkpoint root, :func:`batch_folder`, so a rerun of the same batch finds
it on any worker that sees that folder).

An executor has one method, ``map(spec, batches, device, deadline=None, checkpoints=None)``, that yields each
batch's outcome as soon as that batch finishes, in any order, and starts no batch after ``deadline`` (epoch
seconds) other than the first. The campaign loop stores the outcomes in the calling process, so the store has one
writer whatever the executor.

:class:`DaskExecutor` needs ``dask.distributed`` (optional dependency, imported lazily). Without a scheduler
address it starts an embedded ``LocalCluster`` — one worker process per GPU if GPUs exist (each worker pinned to
its own ``cuda:N``), else ``workers`` CPU worker processes with one thread each. Each batch is the same pure
function of its spec and tasks, so the results equal the in-process ones.

This module imports nothing of :mod:`warpdem.calibration.campaign` (the campaign imports it).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import warp as wp

import warpdem
from warpdem.engine.builder import resolve_device
from warpdem.engine.checkpoint import Checkpointer, checkpoint_files, latest_checkpoint
from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.run import WallLimitReached, advance
from warpdem.scenes.scene import get_scene, jsonable

EXECUTORS = ("local", "dask")

WORKER_ENV = "WARPDEM_WORKER"
"""Environment variable naming a worker in provenance and progress (``cuda:1``, ``cpu-0``); ``local`` if unset."""
DEVICE_ENV = "WARPDEM_WORKER_DEVICE"
"""Environment variable of a pinned worker: the device it runs every batch on (``cuda:0`` after
``CUDA_VISIBLE_DEVICES`` left it one GPU, or ``cpu``)."""


@dataclass
class Task:
    """One world of a batch: design row, particle seed, replicate number and the scene parameters it runs."""

    row: int
    seed: int
    replicate: int
    params: dict


@dataclass
class BatchInterrupted:
    """A batch the wall-time deadline stopped: its (row, seed) keys, the checkpoint it resumes from, the simulated
    time reached and to reach [s], and the wall time this part took [s]."""

    keys: list
    checkpoint: str
    time: float
    duration: float
    wall_time_s: float


def batch_folder(root, keys) -> Path:
    """The checkpoint folder under ``root`` of the batch of (row, seed) ``keys``: named by a hash of the keys, so
    the same batch finds its checkpoint again whatever executor or worker runs it."""
    text = json.dumps([[int(r), int(s)] for r, s in keys], separators=(",", ":"))
    return Path(root) / ("batch-" + hashlib.sha256(text.encode()).hexdigest()[:16])


def _response_value(name: str, results: dict, scene: str):
    if name not in results:
        raise ParameterError("responses", name, f"a result of scene {scene!r}: " + ", ".join(results))
    v = results[name].value
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ParameterError("responses", name, f"a scalar result of scene {scene!r} (this one is {type(v).__name__})") from None
    return x


def run_batch(spec: dict, tasks: list[Task], device: str | None = None, deadline: float | None = None,
              checkpoints: str | Path | None = None, worker: str | None = None):
    """Run ``tasks`` as ONE simulation (one world per task) and return (row, seed, responses, provenance) per task.

    Responses are floats keyed by the campaign's response names; provenance: warpdem version, device, seed,
    dt [s], simulated time [s], batch wall time [s] (of the command that finished it), the simulated time it
    resumed from [s], worlds in the batch, its sphere-steps, host, and the ``worker`` that ran it (default the
    :data:`WORKER_ENV` of this process, else ``local``). With ``checkpoints`` (a root folder), a batch resumes from the
    newest valid checkpoint in its :func:`batch_folder` — bitwise where an uninterrupted run would be — and a
    passed ``deadline`` (epoch seconds) checkpoints it there and returns a :class:`BatchInterrupted`.
    """
    wp.config.quiet = True
    scene = get_scene(spec["scene"])
    worlds = [scene.resolve(t.params, preset=spec["preset"]) for t in tasks]
    seeds = [t.seed for t in tasks]
    dev = resolve_device(device)
    t0 = time.perf_counter()
    sim = scene.build(worlds, seeds, dev)
    control = None
    if checkpoints is not None:
        folder = batch_folder(checkpoints, [(t.row, t.seed) for t in tasks])
        run = {"scene": spec["scene"], "params": [jsonable(w.as_dict()) for w in worlds], "seeds": seeds}
        control = Checkpointer(folder, None, run, resume_from=latest_checkpoint(folder) if checkpoint_files(folder) else None)
    resumed_at = control.resume_from.time if control is not None and control.resume_from is not None else 0.0
    try:
        advance(sim, control=control, deadline=deadline)
    except WallLimitReached as stop:
        return BatchInterrupted([[t.row, t.seed] for t in tasks], str(stop.checkpoint), stop.time, stop.duration,
                                time.perf_counter() - t0)
    results = scene.measure(sim)
    wall = time.perf_counter() - t0
    # sphere-steps of this command: particle slots (capacity) x steps taken since the build or the resume
    resumed = control is not None and control.resume_from is not None
    steps = int(sim.state.step_count) - (control.resume_from.step_count if resumed else 0)
    sphere_steps = int(sim.model.particle_count) * steps
    out = []
    for t, r in zip(tasks, results):
        responses = {name: _response_value(name, r, spec["scene"]) for name in spec["responses"]}
        prov = {"warpdem_version": warpdem.__version__, "device": str(dev), "seed": t.seed, "dt": float(sim.solver.dt),
                "simulated_time_s": float(sim.state.time), "wall_time_s": wall, "resumed_at_s": resumed_at,
                "batch_worlds": len(tasks), "batch_sphere_steps": sphere_steps, "host": platform.node(),
                "worker": worker or os.environ.get(WORKER_ENV, "local")}
        out.append((t.row, t.seed, responses, prov))
    return out


class LocalExecutor:
    """Runs the batches one after another in this process; after ``deadline`` it starts no further batch."""

    def worker_count(self) -> int:
        return 1

    def map(self, spec, batches, device=None, deadline=None, checkpoints=None):
        for k, tasks in enumerate(batches):
            if k and deadline is not None and time.time() >= deadline:
                return
            yield run_batch(spec, tasks, device, deadline, checkpoints)


def _cuda_count() -> int:
    wp.config.quiet = True
    return wp.get_cuda_device_count() if wp.is_cuda_available() else 0


def visible_gpus(count: int | None = None) -> list[str]:
    """The CUDA devices this process sees, by the ids the driver gives them: the entries of
    ``CUDA_VISIBLE_DEVICES`` where it is set, else ``0 … count-1`` (``count`` default: Warp's device count)."""
    count = _cuda_count() if count is None else count
    listed = [x.strip() for x in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if x.strip()]
    return (listed or [str(k) for k in range(count)])[:count]


def gpu_selection(gpus, visible: list[str]) -> list[str]:
    """``--gpus N|all`` over the ``visible`` GPU ids: the first N of them (all for ``all``)."""
    if not visible:
        raise ParameterError("--gpus", gpus, "a value where CUDA devices are visible (none is here; "
                             "--workers N starts N CPU workers)")
    if str(gpus).strip().lower() == "all":
        return list(visible)
    try:
        n = int(str(gpus))
    except ValueError:
        n = 0
    if not 1 <= n <= len(visible):
        raise ParameterError("--gpus", gpus, f"all or a count from 1 to {len(visible)} (the GPUs visible here)")
    return list(visible[:n])


def worker_plan(gpu_ids: list[str] | None = None, cpu_workers: int = 0) -> dict[str, dict]:
    """The workers of a local cluster, by name: one per GPU id, each pinned to its GPU through
    ``CUDA_VISIBLE_DEVICES`` (the worker process sees that one device as ``cuda:0``), or ``cpu_workers`` CPU
    workers; each worker's environment names its device (:data:`DEVICE_ENV`) and itself (:data:`WORKER_ENV`,
    ``cuda:K`` in this process's numbering, or ``cpu-K``)."""
    plan = {}
    for k, gpu in enumerate(gpu_ids or []):
        name = f"cuda:{k}"
        plan[name] = {"CUDA_VISIBLE_DEVICES": str(gpu), DEVICE_ENV: "cuda:0", WORKER_ENV: name}
    for k in range(0 if gpu_ids else cpu_workers):
        name = f"cpu-{k}"
        plan[name] = {DEVICE_ENV: "cpu", WORKER_ENV: name}
    return plan


def worker_device(device, worker_name, gpu_count: int):
    """The device a worker of another cluster (``--scheduler``) runs on, where its environment pins none: the
    campaign's device when that is the CPU or no GPU is visible; else ``cuda:N`` with N the worker's number
    modulo the GPU count (start such workers one per GPU, each with its own ``CUDA_VISIBLE_DEVICES``, and each
    sees one: ``cuda:0``)."""
    if gpu_count <= 0 or (device is not None and not str(device).startswith("cuda")):
        return device
    try:
        index = int(worker_name)
    except (TypeError, ValueError):
        index = int(hashlib.sha256(str(worker_name).encode()).hexdigest(), 16)
    return f"cuda:{index % gpu_count}"


def batch_device(device, pinned: str | None, worker_name, gpu_count: int):
    """The device a Dask worker runs a batch on: the one its environment pins (``pinned``, a worker of our local
    cluster), else :func:`worker_device`'s choice; a CPU campaign stays on the CPU either way."""
    if pinned and not (str(device) == "cpu" and pinned != "cpu"):
        return pinned
    return worker_device(device, worker_name, gpu_count)


def _run_on_worker(spec, tasks, device, deadline=None, checkpoints=None):
    """Task body on a Dask worker: pick this worker's device, then run the batch."""
    from distributed import get_worker

    name = get_worker().name
    pinned = os.environ.get(DEVICE_ENV)
    dev = batch_device(device, pinned, name, 0 if pinned else _cuda_count())
    # a worker of another cluster is named by Dask's name for it (its address unless it was given one)
    return run_batch(spec, tasks, dev, deadline, checkpoints, os.environ.get(WORKER_ENV) or str(name))


def batch_cost(spec: dict, tasks: list[Task], probes: dict | None = None) -> float:
    """Estimated cost of a batch [sphere-steps]: worlds × particles × simulated time / dt, from one-world probe
    builds on the CPU (nothing stepped) cached in ``probes`` by the world's parameters: the particle capacity
    summed over the batch's worlds times the longest world's steps."""
    scene = get_scene(spec["scene"])
    probes = {} if probes is None else probes
    capacity, steps = 0, 0.0
    for t in tasks:
        key = json.dumps(t.params, sort_keys=True, default=str)
        if key not in probes:
            sim = scene.build([scene.resolve(t.params, preset=spec["preset"])], [t.seed], "cpu")
            probes[key] = (int(sim.model.particle_count), float(sim.duration) / float(sim.solver.dt))
        capacity += probes[key][0]
        steps = max(steps, probes[key][1])
    return float(capacity) * steps


class DaskExecutor:
    """Spreads batches over Dask workers: those of the scheduler at ``scheduler`` (another cluster, on any
    number of hosts), or of a local cluster started here — one worker per GPU of ``gpus`` (``N`` or ``all``),
    each pinned to its own, or else ``workers`` CPU workers (default 2).

    Placement by cost: batches go out most costly first (:func:`batch_cost`), one per worker at a time, so a
    worker that comes free takes the costliest batch left (longest-processing-time-first, within 4/3 of the best
    makespan). A worker that dies (killed, out of host memory, GPU lost) gives its batch back: the scheduler runs
    it on another worker (``distributed.scheduler.allowed-failures`` times, default 3), and the batches already
    finished are stored by then, since the caller stores each as it arrives. No batch starts after ``deadline``.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None, gpus=None):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise WarpDEMError('the Dask executor needs dask.distributed: pip install "dask[distributed]"') from None
        if scheduler and (workers is not None or gpus is not None):
            raise ParameterError("--workers/--gpus", workers if gpus is None else gpus,
                                 "no value with --scheduler (the cluster there has its own workers)")
        if workers is not None and gpus is not None:
            raise ParameterError("--workers", workers, "no value with --gpus (one worker per GPU)")
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise ParameterError("--workers", workers, "an integer >= 1")
        self.scheduler, self.workers = scheduler, workers
        self.plan = None
        if not scheduler:  # default: one worker per visible GPU, else 2 CPU workers
            gpu_ids = gpu_selection(gpus, visible_gpus()) if gpus is not None else (
                visible_gpus() if workers is None else [])
            self.plan = worker_plan(gpu_ids, workers or 2)
        self._cluster = None
        self._client = None

    def _connect(self):
        from distributed import Client, Nanny, Scheduler, SpecCluster

        if self._client is not None:
            return self._client
        if self.scheduler:
            try:
                self._client = Client(self.scheduler, timeout="30s")
            except (OSError, TimeoutError) as err:
                raise WarpDEMError(f"--scheduler {self.scheduler!r}: cannot reach a Dask scheduler there ({err})") from None
        else:
            specs = {name: {"cls": Nanny, "options": {"nthreads": 1, "env": env}} for name, env in self.plan.items()}
            self._cluster = SpecCluster(workers=specs, silence_logs=40,
                                        scheduler={"cls": Scheduler, "options": {"dashboard": False}})
            self._client = Client(self._cluster)
            self._client.wait_for_workers(len(specs), timeout=120)
        return self._client

    def worker_count(self) -> int:
        """Workers of the cluster now (of the local plan before it starts)."""
        if self._client is None and self.plan is not None:
            return len(self.plan)
        return max(1, len(self._connect().scheduler_info()["workers"]))

    def map(self, spec, batches, device=None, deadline=None, checkpoints=None):
        from distributed import KilledWorker, as_completed

        client = self._connect()
        probes: dict = {}
        queue = sorted(range(len(batches)), key=lambda i: -batch_cost(spec, batches[i], probes))
        slots = self.worker_count()
        running = as_completed()
        which = {}
        failed = []

        def submit():
            i = queue.pop(0)
            fut = client.submit(_run_on_worker, spec, batches[i], device, deadline, checkpoints, pure=False)
            which[fut.key] = i
            running.add(fut)

        for _ in range(min(slots, len(queue))):
            submit()
        for fut in running:
            try:
                outcome = fut.result()
            except KilledWorker as err:  # it killed allowed-failures workers in a row: not the workers' fault
                rows = sorted({t.row for t in batches[which[fut.key]]})
                failed.append(f"the batch of rows {rows} killed every worker that ran it ({err})")
                outcome = None
            if outcome is not None:
                yield outcome
            if queue and (deadline is None or time.time() < deadline):
                submit()
        if failed:
            raise WarpDEMError("; ".join(failed) + ". Its worker ran out of memory or lost its GPU: lower "
                               "--batch-size; every other finished batch is stored")

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(name: str, scheduler: str | None = None, workers: int | None = None, gpus=None):
    """``local`` or ``dask`` (with a scheduler address, or a local cluster of ``gpus`` GPU / ``workers`` CPU
    workers)."""
    if name == "local":
        for option, value in (("--scheduler", scheduler), ("--gpus", gpus), ("--workers", workers)):
            if value is not None:
                raise ParameterError(option, value, "only with --executor dask")
        return LocalExecutor()
    if name == "dask":
        return DaskExecutor(scheduler, workers, gpus)
    raise ParameterError("--executor", name, " | ".join(EXECUTORS))
