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
import platform
import time
from dataclasses import dataclass
from pathlib import Path

from warpdem.errors import ParameterError, WarpDEMError

EXECUTORS = ("local", "dask")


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
              checkpoints: str | Path | None = None):
    """Run ``tasks`` as ONE simulation (one world per task) and return (row, seed, responses, provenance) per task.

    Responses are floats keyed by the campaign's response names; provenance: warpdem version, device, seed,
    dt [s], simulated time [s], batch wall time [s] (of the command that finished it), the simulated time it
    resumed from [s], worlds in the batch, host. With ``checkpoints`` (a root folder), a batch resumes from the
    newest valid checkpoint in its :func:`batch_folder` — bitwise where an uninterrupted run would be — and a
    passed ``deadline`` (epoch seconds) checkpoints it there and returns a :class:`BatchInterrupted`.
    """
    import warp as wp

    import warpdem
    from warpdem.builder import resolve_device
    from warpdem.scenes.base import WallLimitReached, _jsonable, advance, get_scene

    wp.config.quiet = True
    scene = get_scene(spec["scene"])
    worlds = [scene.resolve(t.params, preset=spec["preset"]) for t in tasks]
    seeds = [t.seed for t in tasks]
    dev = resolve_device(device)
    t0 = time.perf_counter()
    sim = scene.build(worlds, seeds, dev)
    control = None
    if checkpoints is not None:
        from warpdem.checkpoint import Checkpointer, checkpoint_files, latest_checkpoint

        folder = batch_folder(checkpoints, [(t.row, t.seed) for t in tasks])
        run = {"scene": spec["scene"], "params": [_jsonable(w.as_dict()) for w in worlds], "seeds": seeds}
        control = Checkpointer(folder, None, run, resume_from=latest_checkpoint(folder) if checkpoint_files(folder) else None)
    resumed_at = control.resume_from.time if control is not None and control.resume_from is not None else 0.0
    try:
        advance(sim, control=control, deadline=deadline)
    except WallLimitReached as stop:
        return BatchInterrupted([[t.row, t.seed] for t in tasks], str(stop.checkpoint), stop.time, stop.duration,
                                time.perf_counter() - t0)
    results = scene.measure(sim)
    wall = time.perf_counter() - t0
    out = []
    for t, r in zip(tasks, results):
        responses = {name: _response_value(name, r, spec["scene"]) for name in spec["responses"]}
        prov = {"warpdem_version": warpdem.__version__, "device": str(dev), "seed": t.seed, "dt": float(sim.solver.dt),
                "simulated_time_s": float(sim.state.time), "wall_time_s": wall, "resumed_at_s": resumed_at,
                "batch_worlds": len(tasks), "host": platform.node()}
        out.append((t.row, t.seed, responses, prov))
    return out


class LocalExecutor:
    """Runs the batches one after another in this process; after ``deadline`` it starts no further batch."""

    def map(self, spec, batches, device=None, deadline=None, checkpoints=None):
        for k, tasks in enumerate(batches):
            if k and deadline is not None and time.time() >= deadline:
                return
            yield run_batch(spec, tasks, device, deadline, checkpoints)


def _cuda_count() -> int:
    import warp as wp

    wp.config.quiet = True
    return wp.get_cuda_device_count() if wp.is_cuda_available() else 0


def worker_device(device, worker_name, gpu_count: int):
    """The device a Dask worker runs on: ``cuda:N`` with N its worker number modulo the GPU count when the
    campaign asks for CUDA (or names no device) and GPUs exist; otherwise the campaign's device."""
    if gpu_count <= 0 or (device is not None and not str(device).startswith("cuda")):
        return device
    try:
        index = int(worker_name)
    except (TypeError, ValueError):
        index = abs(hash(str(worker_name)))
    return f"cuda:{index % gpu_count}"


def _run_on_worker(spec, tasks, device, deadline=None, checkpoints=None):
    """Task body on a Dask worker: pick this worker's GPU, then run the batch."""
    from distributed import get_worker

    return run_batch(spec, tasks, worker_device(device, get_worker().name, _cuda_count()), deadline, checkpoints)


class DaskExecutor:
    """Spreads batches over the workers of a Dask scheduler (``scheduler`` address) or of an embedded
    LocalCluster (``workers`` processes; default one per GPU, else 2)."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise WarpDEMError('the Dask executor needs dask.distributed: pip install "dask[distributed]"') from None
        self.scheduler, self.workers = scheduler, workers
        self._cluster = None
        self._client = None

    def _connect(self):
        from distributed import Client, LocalCluster

        if self._client is not None:
            return self._client
        if self.scheduler:
            try:
                self._client = Client(self.scheduler, timeout="30s")
            except (OSError, TimeoutError) as err:
                raise WarpDEMError(f"--scheduler {self.scheduler!r}: cannot reach a Dask scheduler there ({err})") from None
        else:
            n = self.workers or _cuda_count() or 2
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            self._client = Client(self._cluster)
        return self._client

    def map(self, spec, batches, device=None, deadline=None, checkpoints=None):
        from distributed import as_completed

        client = self._connect()
        futures = [client.submit(_run_on_worker, spec, tasks, device, deadline, checkpoints, pure=False)
                   for tasks in batches]
        for fut in as_completed(futures):
            yield fut.result()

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


def make_executor(name: str, scheduler: str | None = None, workers: int | None = None):
    """``local`` or ``dask`` (with an optional scheduler address)."""
    if name == "local":
        if scheduler:
            raise ParameterError("--scheduler", scheduler, "only with --executor dask")
        return LocalExecutor()
    if name == "dask":
        return DaskExecutor(scheduler, workers)
    raise ParameterError("--executor", name, " | ".join(EXECUTORS))
