"""The simulations of a gap diagnosis: every (variant, condition, seed) one world, batched, cached, stored.

A variant is None (the model as it is) or {candidate: {parameter: value}}: effects switched on through
:func:`warpdem.calibration.gap.effects.build_with_effects`, parameter hypotheses turned into the scene's own
parameters (:func:`warpdem.calibration.gap.parameters.scene_values`). :func:`simulate` runs a list of variants
as batched builds (:func:`batch_keys`) with the **same seeds** for every variant (common random numbers);
:class:`Runner` caches them by variant, keeps finished batches in a store so a stopped run resumes, runs chunks
in worker processes, and says how far it is.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sys
from importlib.util import find_spec
from pathlib import Path

import numpy as np

from warpdem.calibration.gap.effects import EFFECTS, build_with_effects
from warpdem.calibration.gap.ledger import flatten_results
from warpdem.calibration.gap.statistics import sim_matrix
from warpdem.errors import ParameterError
from warpdem.scenes.scene import batch_key, batch_wide_parameters


batch_keys = batch_wide_parameters
"""Parameters a scene needs equal in every world of one build: worlds differing in them are built separately."""


def world_params(scene, preset: str, condition: dict, overrides: dict | None, hypotheses: dict):
    """The resolved parameters of one world: ``condition`` with ``overrides`` over it and the variant's
    ``hypotheses`` (re-fits, shared factors, set-up values) turned into scene parameters over both."""
    from warpdem.calibration.gap.parameters import scene_values

    base = {**condition, **(overrides or {})}
    return scene.resolve({**base, **scene_values(scene, preset, base, hypotheses)}, preset=preset)


def split_variant(variant) -> tuple[dict, dict]:
    """A variant as (effect settings {effect: values}, hypotheses {name: values}: re-fits, shared factors and
    set-up values, turned into scene parameters per condition by :func:`warpdem.calibration.gap.parameters.
    scene_values`)."""
    effects, hypotheses = {}, {}
    for name, values in (variant or {}).items():
        (effects if name in EFFECTS else hypotheses)[name] = values
    return effects, hypotheses


def simulate(scene, preset: str, conditions: list[dict], seeds: list[int], variants: list, device=None,
             overrides: dict | None = None, progress=None) -> list[list[list[dict]]]:
    """Flattened results [variant][condition][seed] (dicts observable → (value, unit)): the scene's results and
    the derived ones (:mod:`warpdem.calibration.gap.observables`), restricted to the observables the diagnosis
    compares for the scene.

    ``overrides``: scene parameters applied to every world (e.g. a time step); a parameter candidate's value
    goes over them. Every (variant, condition, seed) is one world; worlds that agree in :func:`batch_keys` are
    one batched build. ``progress(worlds)``, if given, is called as the builds advance with the worlds done so far
    (a float: a build's worlds count in proportion to its simulated time)."""
    from warpdem.calibration.gap.observables import derived, selected
    from warpdem.scenes.run import advance

    jobs = []
    for vi, variant in enumerate(variants):
        effects, hypotheses = split_variant(variant)
        for c, cond in enumerate(conditions):
            params = world_params(scene, preset, cond, overrides, hypotheses)
            jobs += [(vi, c, si, int(s), params, effects or None) for si, s in enumerate(seeds)]
    keys = batch_keys(scene)
    groups: dict[tuple, list] = {}
    for job in jobs:
        groups.setdefault(batch_key(job[4].values, keys), []).append(job)
    out = [[[None] * len(seeds) for _ in conditions] for _ in variants]
    done = 0
    for group in groups.values():
        sim = build_with_effects(scene, [j[4] for j in group], [j[3] for j in group], device, [j[5] for j in group])
        advance(sim, progress=None if progress is None else lambda f, d=done, n=len(group): progress(d + f * n))
        done += len(group)
        for (vi, c, si, _, params, _), r in zip(group, scene.measure(sim)):
            out[vi][c][si] = selected(scene.name, flatten_results({**r, **derived(scene.name, params, r)}))
    return out


def prior_extremes(candidate) -> list[dict]:
    """The corners of a candidate's prior (each parameter at its low and high end; every choice of a discrete
    one): where a parameter that sets the time step takes it furthest."""
    if getattr(candidate, "discrete", False):
        return candidate.prior_grid(2)
    params = getattr(candidate, "params", None)
    if params and all(hasattr(q, "lo") and hasattr(q, "hi") for q in params):
        return [dict(zip([q.name for q in params], corner))
                for corner in itertools.product(*[(float(q.lo), float(q.hi)) for q in params])]
    grid = candidate.prior_grid(2)
    return [grid[0], grid[-1]]


def diagnosis_dt(scene, preset: str, conditions: list[dict], catalogue: dict,
                 overrides: dict | None = None) -> float | None:
    """One time step for every run of a diagnosis, so that no world's result depends on the worlds it is built
    with (a batch shares one step, and drop, incline and repose take theirs from the batch's tallest drop and
    stiffest plate; DOE campaigns do the same, :func:`warpdem.calibration.campaign.campaign_dt`): the smallest
    step a one-world probe build (CPU, nothing stepped) gets at any condition, unmodified or at a corner of any
    candidate's prior. None — the scene's own rule stands — where the scene has no ``dt``, ``overrides`` sets it,
    or the probes that one build could hold (equal in :func:`batch_keys`) all get the same step already (the
    metering device: its step follows from the size distribution and the batch-wide stiffness)."""
    if "dt" not in scene.params.specs or (overrides or {}).get("dt") is not None:
        return None
    keys = batch_keys(scene)
    steps: dict[tuple, set] = {}
    variants = [None] + [{name: point} for name, cand in catalogue.items() for point in prior_extremes(cand)]
    for variant in variants:
        effects, hypotheses = split_variant(variant)
        for cond in conditions:
            params = world_params(scene, preset, cond, overrides, hypotheses)
            sim = build_with_effects(scene, [params], [0], "cpu", [effects or None])
            steps.setdefault(batch_key(params.values, keys), set()).add(float(sim.solver.dt))
    if all(len(dts) == 1 for dts in steps.values()):
        return None
    return min(min(dts) for dts in steps.values())


def with_one_time_step(scene, preset: str, conditions: list[dict], catalogue: dict, overrides: dict | None,
                       say=None) -> dict | None:
    """``overrides`` with the diagnosis' one time step (:func:`diagnosis_dt`), said through ``say``; unchanged
    where the scene's own step already depends on nothing a build's worlds differ in."""
    dt = diagnosis_dt(scene, preset, conditions, catalogue, overrides)
    if dt is None:
        return overrides
    if say is not None:
        say(f"gap diagnose: every run at dt = {dt:.4g} s, the smallest step of any condition at any corner of a "
            "candidate's prior (a build's worlds share one step: so no result depends on the worlds beside it)")
    return {**(overrides or {}), "dt": dt}


def worker_processes(device, workers: int) -> dict[str, dict]:
    """The environments of ``workers`` worker processes for ``device`` (:func:`warpdem.calibration.executors.
    worker_plan`: one CPU core each, or one visible GPU each); one worker (this process): empty."""
    from warpdem.calibration.executors import visible_gpus, worker_plan

    try:
        n = int(workers)
    except (TypeError, ValueError):
        n = 0
    if n < 1 or n != workers:
        raise ParameterError("--workers", workers, "an integer >= 1 (processes simulating at once)")
    if n == 1:
        return {}
    if device is not None and str(device).startswith("cuda"):
        gpus = visible_gpus()
        if not gpus:
            raise ParameterError("--workers", workers, f"1 here: {device} has no visible GPU (use --device cpu "
                                 f"--workers {n} for {n} CPU workers)")
        if n > len(gpus):
            raise ParameterError("--workers", workers, f"1 to {len(gpus)} on CUDA (one worker per visible GPU)")
        return worker_plan(gpus[:n])
    if device is None and visible_gpus():
        raise ParameterError("--workers", workers, "1 without --device (name cpu or cuda:0 to run workers)")
    return worker_plan(None, n)


CODE_PACKAGES = ("warpdem", "warpdem.kernels", "warpdem.scenes", "warpdem.calibration")


def code_fingerprint(packages=CODE_PACKAGES) -> str:
    """Hash of the path, size and modification time of every Python source file of the package (``warpdem``
    and the ``kernels``, ``scenes`` and ``calibration`` folders it maps): a spawned worker imports the code on
    disk, so it compares this with its parent's and refuses to mix two versions of the code in one run."""
    h = hashlib.sha1()
    for package in packages:
        for root in find_spec(package).submodule_search_locations:
            for path in sorted(Path(root).rglob("*.py")):
                st = path.stat()
                h.update(f"{package}:{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16]


_LOADED_CODE: str | None = None
"""This process's code: its :func:`code_fingerprint` when its first multi-worker Runner started (in a
worker: its parent's, set by :func:`_start_worker`)."""


def loaded_code() -> str:
    global _LOADED_CODE
    if _LOADED_CODE is None:
        _LOADED_CODE = code_fingerprint()
    return _LOADED_CODE


def _worker_pool(env: dict):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import warp as wp

    # spawn: a fresh interpreter that imports Warp after its environment is set, as quiet as this one
    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker,
                               initargs=(env, not getattr(wp.config, "quiet", True), loaded_code()))


def _start_worker(env: dict, verbose: bool, parent_code: str) -> None:
    global _LOADED_CODE
    from warpdem.engine.warp_logging import configure_warp_logging

    os.environ.update(env)
    configure_warp_logging(verbose)
    _LOADED_CODE = parent_code


def _simulate_in_worker(scene_name, preset, conditions, seeds, part, overrides):
    from warpdem.calibration.executors import DEVICE_ENV
    from warpdem.scenes.scene import get_scene

    if code_fingerprint() != _LOADED_CODE:
        raise RuntimeError("warpdem's source files changed on disk after this run started its worker processes "
                           "(a worker would import the new code, its parent runs the old): finished chunks are "
                           "kept in the store (--store); start the command again once the edit is done")
    return simulate(get_scene(scene_name), preset, conditions, seeds, part, os.environ[DEVICE_ENV], overrides)


def variant_key(variant) -> str:
    """Canonical text of a variant (the cache key)."""
    return json.dumps(variant, sort_keys=True)


class Runner:
    """The simulations of a diagnosis, run on demand and cached by variant (all conditions, the same seeds).

    ``results(variants)`` simulates the variants not yet cached (in one call of :func:`simulate`, so one batch,
    or in calls of at most ``chunk_worlds`` worlds each), then returns [variant][condition][seed] flat results.
    ``runs`` counts the worlds simulated, ``loaded`` the worlds read back from ``store``.

    ``store``: a :class:`warpdem.calibration.store.CampaignStore` (SQLite) that keeps every finished call's
    results under a campaign named by the hash of what they depend on (scene, preset, conditions, seeds,
    overrides, warpdem version); a run that is stopped (a wall-time limit, a killed process) and started again
    with the same store simulates only what it had not finished. ``progress``: called with a line of text as
    the work goes on: what each call of :meth:`results` simulates (its stage: the unmodified model, the prior
    grids of which candidates, the fine runs), then its worlds done of total with the time so far and an
    estimate of the time left, every tenth of the total or :data:`PROGRESS_EVERY_S`, whichever comes first.

    ``workers`` > 1: the chunks run in that many worker processes at once (each one Warp context: on the CPU
    one core each, since a Warp CPU kernel is one thread; on CUDA one visible GPU each, pinned through
    ``CUDA_VISIBLE_DEVICES``); without ``chunk_worlds`` the missing variants are split evenly over them. A world
    depends only on its own parameters and seed, so the results are those of one process, in any order; this
    process alone writes the store. A worker refuses a chunk when the package's source files changed on disk
    since this process started (:func:`code_fingerprint`). Use it as a context manager (``with Runner(...) as
    runner:``) so its worker processes stop when the block ends, an error included."""

    def __init__(self, scene, preset: str, conditions: list[dict], seeds: list[int], device=None,
                 overrides: dict | None = None, store=None, chunk_worlds: int | None = None, progress=None,
                 workers: int = 1):
        self.scene, self.preset, self.conditions, self.seeds = scene, preset, list(conditions), list(seeds)
        self.device, self.overrides = device, overrides
        if chunk_worlds is not None and int(chunk_worlds) < 1:
            raise ParameterError("chunk_worlds", chunk_worlds, "an integer >= 1 (worlds per batched build)")
        self.chunk_worlds, self.progress = chunk_worlds, progress
        self.plan = worker_processes(device, workers)
        if self.plan:
            loaded_code()  # the code this run started with: its workers must import the same
        self._pools: list = []
        self.cache: dict[str, list] = {}
        self.runs = 0
        self.loaded = 0
        self.store, self.campaign = store, None
        if store is not None:
            from warpdem import __version__
            from warpdem.calibration.store import spec_hash

            spec = {"kind": "gap diagnosis runs", "scene": scene.name, "preset": preset, "conditions": self.conditions,
                    "seeds": self.seeds, "overrides": overrides or {}, "warpdem": __version__}
            self.campaign = "gap-" + spec_hash(spec)[:16]
            store.open_campaign(self.campaign, spec, [])
            for key, value in store.values(self.campaign, "variant:").items():
                self.cache[key[len("variant:"):]] = value
                self.loaded += len(self.conditions) * len(self.seeds)

    def results(self, variants: list) -> list:
        missing = list({variant_key(v): v for v in variants if variant_key(v) not in self.cache}.values())
        per_variant = len(self.conditions) * len(self.seeds)
        if self.chunk_worlds:
            step = max(1, self.chunk_worlds // per_variant)
        else:
            step = max(1, -(-len(missing) // max(1, len(self.plan))))
        parts = [missing[i:i + step] for i in range(0, len(missing), step)]
        meter = _WorldMeter(self.progress, len(missing) * per_variant, self.runs, self.loaded)
        if missing:
            meter.start(f"stage {self._stage + 1}, {stage_label(missing)}: {len(missing) * per_variant} worlds "
                        f"({len(missing)} variant{'s' if len(missing) != 1 else ''} x {len(self.conditions)} "
                        f"condition{'s' if len(self.conditions) != 1 else ''} x {len(self.seeds)} seeds)")
            self._stage += 1
        done = 0
        for part, res in (self._parallel(parts) if len(self.plan) > 1 and len(parts) > 1 else
                          ((part, self._simulate(part, lambda w, d=done: meter(d + w))) for part in parts)):
            for v, r in zip(part, res):
                self.cache[variant_key(v)] = r
                if self.store is not None:
                    self.store.set_value(self.campaign, "variant:" + variant_key(v), r)
            self.runs += len(part) * per_variant
            done += len(part) * per_variant
            meter(done, force=len(parts) > 1)
        return [self.cache[variant_key(v)] for v in variants]

    _stage = 0
    """Calls of :meth:`results` that simulated something (the stage numbers of the progress lines)."""

    def _simulate(self, part, progress=None):
        # looked up at call time, so a test may stand in for the simulation (without a progress argument)
        import inspect

        run = sys.modules[__name__].simulate
        if progress is not None and self.progress is not None and "progress" in inspect.signature(run).parameters:
            return run(self.scene, self.preset, self.conditions, self.seeds, part, self.device, self.overrides,
                       progress=progress)
        return run(self.scene, self.preset, self.conditions, self.seeds, part, self.device, self.overrides)

    def _parallel(self, parts):
        """(part, results) of every part as the worker processes finish them, each worker fed the next part."""
        from concurrent.futures import FIRST_COMPLETED, wait

        if not self._pools:
            self._pools = [_worker_pool(env) for env in self.plan.values()]
        queue = list(parts)
        running = {}

        def feed(pool):
            if queue:
                part = queue.pop(0)
                running[pool.submit(_simulate_in_worker, self.scene.name, self.preset, self.conditions, self.seeds,
                                    part, self.overrides)] = (pool, part)

        for pool in self._pools:
            feed(pool)
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                pool, part = running.pop(future)
                res = future.result()
                feed(pool)
                yield part, res

    def close(self) -> None:
        """Stop the worker processes (a later call of :meth:`results` starts new ones)."""
        for pool in self._pools:
            pool.shutdown(cancel_futures=True)
        self._pools = []

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()  # on an error too: no idle worker process outlives the run that started it

    def matrices(self, variants: list, rows) -> list[np.ndarray]:
        """[row, seed] arrays of ``variants`` for ``rows``."""
        return [sim_matrix(r, rows) for r in self.results(variants)]


PROGRESS_EVERY_S = 30.0
"""A progress line of :class:`Runner` at least this often [s] while a stage runs (and at every tenth of it)."""


def stage_label(variants) -> str:
    """What a call of :meth:`Runner.results` simulates, in words: the unmodified model, or the candidates whose
    values it runs (the prior grids and fine runs of a diagnosis)."""
    names = list(dict.fromkeys(n for v in variants if v for n in v))
    parts = (["the unmodified model"] if any(not v for v in variants) else []) + (
        [("candidate " if len(names) == 1 else "candidates ") + ", ".join(names[:4])
         + (f" and {len(names) - 4} more" if len(names) > 4 else "")] if names else [])
    return " and ".join(parts)


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 else \
        f"{seconds // 60}:{seconds % 60:02d}"


class _WorldMeter:
    """The progress lines of one :meth:`Runner.results` call: worlds done of ``total``, time so far and left."""

    def __init__(self, say, total: int, runs: int, loaded: int):
        import time

        self.say, self.total, self.before, self.loaded = say, total, runs, loaded
        self.t0 = self.last_t = time.perf_counter()
        self.last_done = 0.0

    def start(self, text: str) -> None:
        if self.say:
            self.say("  " + text + (f"; {self.before} simulated and {self.loaded} read from the store before"
                                    if self.before or self.loaded else ""))

    def __call__(self, done: float, force: bool = False) -> None:
        import time

        if not self.say or not self.total:
            return
        now = time.perf_counter()
        step = done - self.last_done >= 0.1 * self.total or now - self.last_t >= PROGRESS_EVERY_S
        if not (step or (force and done > self.last_done)) or done <= 0:
            return
        self.last_done, self.last_t = done, now
        elapsed = now - self.t0
        left = elapsed * (self.total - done) / done
        # inside one build its worlds advance together: a share of the stage, whole worlds between builds
        share = f"{int(done)}/{self.total} worlds" if done == int(done) else \
            f"{100.0 * done / self.total:.0f} % of {self.total} worlds"
        self.say(f"    {share}, {_clock(elapsed)} elapsed, ~{_clock(left)} left")
