"""Which candidate explains the gap, and how far it shrinks: coarse-to-fine prior search, re-run at the
recalibrated value, held-out judgement, simplicity and aliases.

Candidates are the unmodelled effects (:mod:`warpdem.calibration.gap.effects`) and the model's own calibrated
parameters (:mod:`warpdem.calibration.gap.parameters`); both are swept over a prior the same way.

1. :class:`Runner` simulates a scene for every (variant, condition, seed) and caches the results: a variant
   is None (the model as it is) or {candidate: {parameter: value}}. All the worlds of one call are one
   batched build per value of the scene's batch-wide parameters (:func:`batch_keys`), across conditions and
   candidates; every variant uses the **same seeds** (common random numbers), so differences between
   candidates are not seed noise. The simulations do not depend on the measured data: noise redraws of a
   synthetic case re-use them and only the statistics are recomputed.
2. **Coarse**: each candidate's prior grid is simulated once; per row a quadratic surrogate in the coded
   parameters (x ∈ [−1, 1]) is fitted to the seed means and its minimum of Σ t² over the **training** rows
   (t with the unmodified model's standard errors as fixed weights) gives a first θ.
3. **Fine**: θ is snapped to a lattice of step :data:`LATTICE` (coded; a quarter of it each later round),
   simulated with the same seeds, the surrogate refitted with that run and searched again
   (:data:`FINE_ROUNDS` rounds; none when no judged row
   differs beyond noise, since the verdict cannot change); of all the runs made for the candidate, coarse and
   fine, the one with the least Σ t² on the training rows — t from the runs themselves, with **their own seed
   spread** — is the recalibrated value θ*. Nothing is ever judged with a spread pooled over the prior.
4. **Judged rows**: the held-out conditions' rows (the training rows themselves when none is held out:
   in-sample, the report says so). At θ* the ledger is tested again (Welch t, Holm; :mod:`.ledger`).
5. **Shrink** R = 1 − rms z_with / rms z_without over the judged rows. R and its 90 % interval come from one
   bootstrap (:data:`BOOTSTRAP` resamples of the seeds — the same columns for every run — and of the measured
   replicates; each redoes the recalibration on the surrogate and corrects the θ* run to the new θ): R is the
   median, the interval the 5th–95th percentile, so R lies inside its interval by construction. Rows whose z
   is not finite (not testable) are left out of every rms.
6. **Accepted** (:func:`accepted`): some judged row differed beyond noise before, no judged row does at θ*,
   R ≥ :data:`MIN_SHRINK` and the interval's lower end > 0. Nothing differs beyond noise: nothing is
   explained. Among accepted candidates the simplest (:func:`warpdem.calibration.gap.parameters.complexity`)
   whose R reaches the best one's interval wins: a re-fit before new physics, fewer parameters before more.
7. **Aliases**: accepted candidates whose predicted changes (θ* run − unmodified, over every row, in
   standard errors) correlate above :data:`ALIAS_CORRELATION` or differ by < 1 SE rms, or whose R each lie in
   the other's interval, are one alias group; the report names the measurement that would separate them
   (:func:`separation`). An effect in the group of a calibration hypothesis (a re-fit, a shared factor, a
   set-up value) is reported as that hypothesis' alias, not as the cause.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import warnings
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path

import numpy as np

from warpdem.calibration.gap.data import RealData, condition_key
from warpdem.calibration.gap.effects import EFFECTS, build_with_effects
from warpdem.calibration.gap.ledger import ALPHA, flatten_results, holm, measurement_sd, welch_tests
from warpdem.calibration.gap.parameters import coded, complexity, decoded, is_parameter
from warpdem.errors import ParameterError

ALIAS_CORRELATION = 0.95
"""Signatures correlating above this make two candidates aliases."""
MIN_SHRINK = 0.3
"""An accepted candidate shrinks the judged rows' rms z by at least this share (see :func:`accepted`)."""
BOOTSTRAP = 100
"""Bootstrap resamples of R and its interval."""
LATTICE = 0.1
"""Step (coded units, prior = [−1, 1]) of the lattice the fine stage runs θ on: redraws landing on the same
point re-use its run."""
FINE_ROUNDS = 3
"""Rounds of the fine stage (run θ, refit the surrogate with that run, search again); round k snaps θ to a
lattice of step LATTICE / 4^k, so the first rounds are shared between redraws and the last is precise."""
VERDICTS = {
    "no significant gap": "No compared quantity differs from its measurement beyond noise (Holm over the "
                          "ledger), and none would at any measurement CV: the simulation's own seed spread "
                          "covers the gap; nothing to explain.",
    "not testable": "No compared quantity could be tested (no measured spread, no stated CV, and an exact "
                    "simulation): this is no agreement. The candidates are ranked by how far they close the "
                    "relative gap, untested.",
    "not testable unless the measurement CV is below <x> %": "The measured values come without a spread of their "
                                                             "own; at the stated CV no row differs beyond noise, "
                                                             "but one would at a CV below x %. This is no "
                                                             "agreement: measure the spread (replicates) to "
                                                             "decide.",
    "no gap on the held-out conditions": "The training conditions differ beyond noise but the held-out ones do "
                                         "not, so no candidate can be judged blind: hold out a condition that "
                                         "differs.",
    "re-fit <parameter>": "A calibrated parameter of the model (or one factor on a class of them, "
                          "``shared.…``), re-fitted, explains the gap as well as any candidate, and it is the "
                          "simplest explanation: re-calibrate it before adding physics. Effects named as its "
                          "alias predict the same on the measured rows.",
    "set-up <parameter>": "A set-up value of the test, mis-set or mis-read (``setup.…``: the same factor, offset "
                          "or reading at every condition), explains the gap as well as any candidate and is the "
                          "simplest explanation: check that value on the rig (the report says how).",
    "explained by <effect>": "One unmodelled effect passes the acceptance rule, no simpler candidate explains "
                             "as well, and no other accepted candidate is an alias of it.",
    "explained by one of <candidates>": "The best candidate passes the rule, but the observables cannot tell it "
                                        "from the others named (an alias group; the report names the "
                                        "measurement that would).",
    "unexplained": "There is a gap beyond noise and no candidate passes the rule: its cause is not in the "
                   "candidates tried (or lies in the run settings).",
}
"""The verdicts of :func:`diagnose`, each with its meaning."""


def batch_keys(scene) -> tuple[str, ...]:
    """Parameters a scene needs equal in every world of one build (its module's ``SHARED``, the rolling model
    and the time step): worlds differing in them are built separately."""
    shared = getattr(sys.modules.get(type(scene).__module__), "SHARED", ())
    return tuple(dict.fromkeys((*shared, "rolling_model", "dt")))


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
    from warpdem.scenes.base import advance

    from warpdem.calibration.gap.parameters import scene_values

    jobs = []
    for vi, variant in enumerate(variants):
        effects, hypotheses = split_variant(variant)
        for c, cond in enumerate(conditions):
            base = {**cond, **(overrides or {})}
            params = scene.resolve({**base, **scene_values(scene, preset, base, hypotheses)}, preset=preset)
            jobs += [(vi, c, si, int(s), params, effects or None) for si, s in enumerate(seeds)]
    keys = batch_keys(scene)
    groups: dict[tuple, list] = {}
    for job in jobs:
        groups.setdefault(tuple(str(job[4].values.get(k)) for k in keys), []).append(job)
    out = [[[None] * len(seeds) for _ in conditions] for _ in variants]
    done = 0
    for group in groups.values():
        sim = build_with_effects(scene, [j[4] for j in group], [j[3] for j in group], device, [j[5] for j in group])
        advance(sim, progress=None if progress is None else lambda f, d=done, n=len(group): progress(d + f * n))
        done += len(group)
        for (vi, c, si, _, params, _), r in zip(group, scene.measure(sim)):
            out[vi][c][si] = selected(scene.name, flatten_results({**r, **derived(scene.name, params, r)}))
    return out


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
    from warpdem.scenes.base import get_scene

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


@dataclass
class Rows:
    """The measured rows the diagnosis works on: one per (condition, observable) present in sim and real."""

    keys: list  # (condition index, observable)
    real_mean: np.ndarray
    real_sd: np.ndarray  # nan where unknown
    real_n: np.ndarray
    real_values: list  # replicate arrays (or None for a summary row)
    train: np.ndarray  # bool
    units: list
    real_dof: np.ndarray | None = None
    """Degrees of freedom of a pooled or stated ``real_sd`` (nan: its own replicates' r − 1; inf: a stated CV
    taken as known; None: none pooled)."""
    sd_source: np.ndarray | None = None
    """Where each row's ``real_sd`` comes from (:data:`warpdem.calibration.gap.ledger.SD_SOURCES`)."""
    assumed: np.ndarray | None = None
    """True where ``real_sd`` is a stated CV, not these data's spread (the rows :func:`cv_sensitivity` scales)."""
    scene: str | None = None
    """The scene the rows are of (the observables an alias group's separating measurement may name)."""

    def with_cv_factor(self, factor: float) -> "Rows":
        """These rows with every assumed measurement SD × ``factor`` (the rest unchanged)."""
        if self.assumed is None or not self.assumed.any():
            return self
        sd = np.where(self.assumed, self.real_sd * factor, self.real_sd)
        return Rows(self.keys, self.real_mean, sd, self.real_n, self.real_values, self.train, self.units,
                    self.real_dof, self.sd_source, self.assumed, self.scene)


def measured_rows(scene_name: str, conditions: list[dict], real: RealData, heldout: list[int],
                  observables: set[str] | None = None, pool: bool = True, cv=None) -> Rows:
    """The rows of ``real`` at ``conditions``, each with its measured SD (:func:`warpdem.calibration.gap.ledger.
    measurement_sd`): ``pool`` the relative replicate SD pooled per observable; ``cv`` the measurement CV of
    rows without spread (a fraction; None: the file's replicates of the observable, else the stated CV;
    "none": no SD, such a row is not testable against an exact simulation)."""
    keys, mean, sd, n, vals, train, units = [], [], [], [], [], [], []
    for c, cond in enumerate(conditions):
        for o in real.for_condition(condition_key(scene_name, cond)):
            if observables is not None and o.observable not in observables:
                continue
            m, s, k = o.stats()
            keys.append((c, o.observable))
            mean.append(m)
            sd.append(np.nan if s is None else s)
            n.append(k)
            vals.append(None if o.summary is not None else np.asarray(o.values, float))
            train.append(c not in heldout)
            units.append(o.unit)
    if not keys:
        raise ParameterError("real data", "no (condition, observable) that the simulation reports",
                             "measured observables of the scene's conditions")
    sd, dof, source, assumed = measurement_sd([o for _, o in keys], mean, sd, n, cv, pool)
    return Rows(keys, np.array(mean), sd, np.array(n), vals, np.array(train), units, dof, source, assumed, scene_name)


def sim_matrix(results_cs: list[list[dict]], rows: Rows) -> np.ndarray:
    """[row, seed] simulated values."""
    out = np.full((len(rows.keys), len(results_cs[0])), np.nan)
    for r, (c, obs) in enumerate(rows.keys):
        for s, flat in enumerate(results_cs[c]):
            if obs in flat:
                out[r, s] = flat[obs][0]
    return out


def _basis(x: np.ndarray) -> np.ndarray:
    """Quadratic basis in coded x [points, d]: 1, x_i, x_i x_j (i ≤ j)."""
    x = np.atleast_2d(x)
    cols = [np.ones(len(x))] + [x[:, i] for i in range(x.shape[1])]
    cols += [x[:, i] * x[:, j] for i, j in itertools.combinations_with_replacement(range(x.shape[1]), 2)]
    return np.stack(cols, axis=1)


def _search_points(dim: int) -> np.ndarray:
    if dim == 1:
        return np.linspace(-1, 1, 2001)[:, None]
    g = np.linspace(-1, 1, 81)
    return np.array(list(itertools.product(g, repeat=dim)))


def _snap(x: np.ndarray, step: float = LATTICE) -> np.ndarray:
    """Coded point on the fine lattice (``step``, inside [−1, 1])."""
    return np.clip(np.round(np.asarray(x, float) / step) * step, -1.0, 1.0)


@dataclass
class Tests:
    """The ledger's tests of one simulated variant against the measurement, per row."""

    mean: np.ndarray
    sd: np.ndarray
    se: np.ndarray
    z: np.ndarray
    dof: np.ndarray
    p: np.ndarray
    p_holm: np.ndarray
    significant: np.ndarray
    note: np.ndarray


def _sd(sim: np.ndarray) -> np.ndarray:
    if sim.shape[1] < 2:
        return np.zeros(len(sim))
    with warnings.catch_warnings():  # a row no seed measured (NaN throughout) stays NaN: not testable
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanstd(sim, axis=1, ddof=1)


def _mean(a: np.ndarray) -> np.ndarray:
    """Row means over the finite seeds (NaN, silently, where none is finite: the row is not testable)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=1)


def row_tests(sim: np.ndarray, rows: Rows, real_mean=None, alpha: float = ALPHA, mean=None) -> Tests:
    """Welch tests of a [row, seed] simulation against the rows (Holm over all rows). ``mean`` replaces the
    simulated mean (a surrogate-corrected prediction), ``real_mean`` the measured one (a bootstrap draw)."""
    m = _mean(sim) if mean is None else mean
    sd = _sd(sim)
    n = np.sum(np.isfinite(sim), axis=1)
    rm = rows.real_mean if real_mean is None else real_mean
    se, z, dof, p, note = welch_tests(m, sd, n, rm, rows.real_sd, rows.real_n, rows.real_dof)
    rejected, adjusted = holm(p, alpha)
    return Tests(m, sd, se, z, dof, p, adjusted, rejected, note)


def _rms(z: np.ndarray) -> float:
    z = z[np.isfinite(z)]
    return float(np.sqrt(np.mean(z**2))) if z.size else math.nan


def _shrink(z_with: np.ndarray, z_without: np.ndarray, judged: np.ndarray) -> float:
    ok = judged & np.isfinite(z_with) & np.isfinite(z_without)
    before = _rms(z_without[ok])
    return 1.0 - _rms(z_with[ok]) / before if before > 0 else math.nan


class Surrogate:
    """Quadratic response surface per row in a candidate's coded parameters, fitted to seed means."""

    def __init__(self, x: np.ndarray, means: np.ndarray):
        self.coef, *_ = np.linalg.lstsq(_basis(x), means, rcond=None)  # [terms, rows]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return _basis(np.atleast_2d(x)) @ self.coef

    def minimum(self, real_mean: np.ndarray, weight_se: np.ndarray, train: np.ndarray) -> np.ndarray:
        """Coded point minimising Σ ((S(x) − real) / se)² over the training rows (dense search of the box)."""
        pts = _search_points(_dim(self.coef.shape[0]))
        pred = self(pts)
        cost = np.nansum(((pred[:, train] - real_mean[train]) / weight_se[train]) ** 2, axis=1)
        return pts[int(np.argmin(cost))]


def _dim(terms: int) -> int:
    """Dimension of a quadratic basis with ``terms`` terms (1 + d + d(d + 1)/2)."""
    return {3: 1, 6: 2}[terms]


@dataclass
class Candidate:
    name: str
    """Effect name or parameter key."""
    kind: str
    """'effect' or 'parameter'."""
    title: str
    complexity: int
    best: dict
    """Recalibrated values θ* (a run of the fine lattice)."""
    shrink: float
    """R over the judged rows: the median of its bootstrap."""
    interval: tuple = (math.nan, math.nan)
    """90 % bootstrap interval of R (5th–95th percentile of the same resamples)."""
    shrink_full: float = math.nan
    """R of the full data (not resampled), for reference."""
    train_rms_z: float = math.nan
    heldout_rms_z: float = math.nan
    """rms z of the judged rows at θ*."""
    judged_significant_after: int = 0
    """Judged rows still beyond noise at θ* (Holm over the ledger at θ*)."""
    accepted: bool = False
    predicted: np.ndarray = field(default=None, repr=False)
    """Simulated mean of every row at θ* (its own run)."""
    predicted_sd: np.ndarray = field(default=None, repr=False)
    signature: np.ndarray = field(default=None, repr=False)
    """(θ* mean − unmodified mean) / SE of every row."""
    runs: int = 0
    """Fine-stage points simulated for it."""
    tested: bool = True
    """False where no judged row could be tested (no measured spread and no stated CV): R is then over the
    relative gaps (sim − real) / real, a ranking, not a test, and the candidate is never accepted."""
    alias_of: str | None = None
    """The chosen hypothesis this candidate is an alias of (its predictions match it on the measured rows)."""
    setting: str = ""
    """The recalibrated value in words (a set-up value's factor and the values it gives, …)."""

    # the report's older name for the candidate
    @property
    def effect(self) -> str:
        return self.name


@dataclass
class Diagnosis:
    rows: Rows
    before: Tests
    """The ledger of the unmodified model (its ``significant``: rows beyond noise, Holm-adjusted p < alpha)."""
    judged: np.ndarray
    """Rows R and acceptance are judged on (held-out, or all when in-sample)."""
    candidates: list
    """Accepted candidates first (the chosen one first), then the others by R."""
    alias_groups: list
    """Groups of two or more accepted candidates the observables cannot tell apart."""
    separations: list
    """Per alias group, the measurements that would separate its members."""
    verdict: str
    best: str | None
    """Name of the chosen candidate (None when there is no gap or none explains it)."""
    in_sample: bool = False
    alpha: float = ALPHA
    min_shrink: float = MIN_SHRINK
    bootstrap: int = BOOTSTRAP
    producers: list = field(default_factory=list)
    """Groups (alias-linked) of the candidates that can produce most of the gap — R ≥ min_shrink, interval
    above 0 — accepted or not: which set-up values, re-fits and effects could be its cause."""
    producer_separations: list = field(default_factory=list)
    """Per producer group, the measurements that would tell its members apart."""
    runs_made: dict = field(default_factory=dict)
    """Per candidate, the values of every run made for it (coarse and fine): what :func:`cv_sensitivity`
    re-diagnoses from, without new runs."""
    critical_cv_factor: float | None = None
    """The largest factor on the stated (assumed) measurement CVs at which some row still differs beyond noise
    (None: no row has an assumed CV, or none differs at any factor)."""
    sensitivity: dict | None = None
    """The verdict against the assumed measurement CV (:func:`cv_sensitivity`), where it was computed."""
    predicted_separations: list = field(default_factory=list)
    """Per alias or producer group, the unmeasured results its members' runs predict differently
    (:func:`predicted_separation`)."""

    # the unmodified model's ledger, by the names the report and the selftest read
    baseline = property(lambda self: self.before.mean)
    baseline_sd = property(lambda self: self.before.sd)
    se = property(lambda self: self.before.se)
    z = property(lambda self: self.before.z)
    dof = property(lambda self: self.before.dof)
    p = property(lambda self: self.before.p)
    p_holm = property(lambda self: self.before.p_holm)
    significant = property(lambda self: self.before.significant)
    notes = property(lambda self: self.before.note)


def accepted(c: Candidate, gap_on_judged: bool, min_shrink: float = MIN_SHRINK) -> bool:
    """The acceptance rule (module docstring, 6)."""
    return bool(gap_on_judged and c.judged_significant_after == 0 and np.isfinite(c.shrink)
                and c.shrink >= min_shrink and np.isfinite(c.interval[0]) and c.interval[0] > 0.0)


def _coded(candidate, values: dict) -> np.ndarray:
    return np.array([coded(p, values[p.name]) for p in candidate.params])


def _decode(candidate, x: np.ndarray) -> dict:
    return {p.name: decoded(p, xi) for p, xi in zip(candidate.params, x)}


def _resampled_real(rows: Rows, rng) -> np.ndarray:
    rm = rows.real_mean.copy()
    for r, v in enumerate(rows.real_values):
        if v is not None and len(v) > 1:
            rm[r] = rng.choice(v, len(v)).mean()
        elif np.isfinite(rows.real_sd[r]):
            rm[r] = rows.real_mean[r] + rng.normal() * rows.real_sd[r] / math.sqrt(rows.real_n[r])
    return rm


def diagnose(rows: Rows, evaluate, catalogue: dict, grids: dict, bootstrap: int = BOOTSTRAP, rng_seed: int = 0,
             alpha: float = ALPHA, min_shrink: float = MIN_SHRINK, fine_rounds: int = FINE_ROUNDS) -> Diagnosis:
    """Rank the candidates of ``grids`` ({name: [grid values]}) against ``rows``.

    ``evaluate(variants)`` returns a [row, seed] array per variant (None = the unmodified model), the same
    seeds for all (a :class:`Runner`'s ``matrices``, or a closed form in tests); ``catalogue`` maps a name to
    its effect or parameter candidate (priors, kind)."""
    return drive([diagnosis_steps(rows, catalogue, grids, bootstrap, rng_seed, alpha, min_shrink,
                                  fine_rounds=fine_rounds)], lambda variants: evaluate(variants))[0]


def drive(steps: list, evaluate) -> list:
    """Run several :func:`diagnosis_steps` in lockstep: each round, the variants all of them ask for are
    evaluated in one call (one batch of simulations for every case of a selftest). Returns their results."""
    results = [None] * len(steps)
    pending = {}
    for i, g in enumerate(steps):
        pending[i] = next(g)
    while pending:
        union = list({variant_key(v): v for req in pending.values() for v in req}.values())
        arrays = dict(zip((variant_key(v) for v in union), evaluate(union))) if union else {}
        nxt = {}
        for i, req in pending.items():
            try:
                nxt[i] = steps[i].send([arrays[variant_key(v)] for v in req])
            except StopIteration as done:
                results[i] = done.value
        pending = nxt
    return results


def diagnosis_steps(rows: Rows, catalogue: dict, grids: dict, bootstrap: int = BOOTSTRAP, rng_seed: int = 0,
                    alpha: float = ALPHA, min_shrink: float = MIN_SHRINK, lattice: float = LATTICE,
                    fine_rounds: int = FINE_ROUNDS):
    """:func:`diagnose` as a generator: it yields the variants it needs and is sent their [row, seed] arrays;
    it returns the Diagnosis (so :func:`drive` can batch the requests of many diagnoses).

    A discrete candidate (a set-up reading) is run at each of its values; its θ* is the best run, in the
    bootstrap too (no surrogate between readings). ``fine_rounds`` 0: no fine stage (a re-diagnosis from runs
    already made)."""
    base = (yield [None])[0]
    t0 = row_tests(base, rows, alpha=alpha)
    judged = ~rows.train if (~rows.train).any() else np.ones(len(rows.keys), bool)
    gap_on_judged = bool((t0.significant & judged).any())
    untested = not np.isfinite(t0.z[judged]).any()
    scale = np.maximum(np.abs(rows.real_mean), 1e-30)
    weight = np.where(t0.se > 0, t0.se, 1e-9 * scale) if not untested else scale
    weight = np.maximum(weight, 1e-9 * scale)

    def zs(t, rm=None):
        """Standardised gaps; every judged row untestable: the relative gaps (a ranking, not a test)."""
        return t.z if not untested else (t.mean - (rows.real_mean if rm is None else rm)) / scale

    names = list(grids)
    coarse = yield [{n: g} for n in names for g in grids[n]]
    data = {}  # name -> (coded points, arrays, values) of every run made for it
    k = 0
    for n in names:
        cand = catalogue[n]
        data[n] = ([_coded(cand, g) for g in grids[n]], coarse[k:k + len(grids[n])], [dict(g) for g in grids[n]])
        k += len(grids[n])

    def cost_of_run(arr):
        t = row_tests(arr, rows, alpha=alpha)
        z = zs(t)[rows.train]
        return float(np.nansum(np.where(np.isfinite(z), z, 0.0) ** 2))

    fine = {n: [] for n in names}  # indices into data[n] of the fine-stage runs
    continuous = [n for n in names if not getattr(catalogue[n], "discrete", False)]
    # nothing to explain on the judged rows: the verdict cannot change, so no fine-stage runs are spent
    for k in range(fine_rounds if (gap_on_judged or untested) else 0):
        wanted = {}
        for n in continuous:
            xs, arrs, _ = data[n]
            sg = Surrogate(np.array(xs), np.array([_mean(a) for a in arrs]))
            x = _snap(sg.minimum(rows.real_mean, weight, rows.train), lattice / 4**k)
            if not any(np.allclose(x, xs[i]) for i in fine[n]):
                wanted[n] = x
        if not wanted:
            break
        runs = yield [{n: _decode(catalogue[n], x)} for n, x in wanted.items()]
        for (n, x), arr in zip(wanted.items(), runs):
            data[n][0].append(x)
            data[n][1].append(arr)
            data[n][2].append(_decode(catalogue[n], x))
            fine[n].append(len(data[n][0]) - 1)

    rng = np.random.default_rng(rng_seed)
    n_seeds = base.shape[1]
    draws = [(rng.integers(0, n_seeds, n_seeds), _resampled_real(rows, rng)) for _ in range(bootstrap)]
    candidates = []
    for n in names:
        cand = catalogue[n]
        xs, arrs, vals = data[n]
        star = min(range(len(arrs)), key=lambda i: cost_of_run(arrs[i]))  # the best run, coarse or fine
        x_star, a_star = xs[star], arrs[star]
        t1 = row_tests(a_star, rows, alpha=alpha)
        shrink_full = _shrink(zs(t1), zs(t0), judged)
        discrete = getattr(cand, "discrete", False)
        boot = []
        for cols, rm in draws:
            z0 = zs(row_tests(base[:, cols], rows, rm, alpha), rm)
            if discrete:  # the best reading of this resample
                means = [_mean(a[:, cols]) for a in arrs]
                pick = min(range(len(arrs)), key=lambda i: float(np.nansum(
                    (((means[i] - rm) / weight)[rows.train]) ** 2)))
                zb = zs(row_tests(arrs[pick][:, cols], rows, rm, alpha), rm)
            else:
                sg = Surrogate(np.array(xs), np.array([_mean(a[:, cols]) for a in arrs]))
                xb = sg.minimum(rm, weight, rows.train)
                pred = _mean(a_star[:, cols]) + (sg(xb) - sg(x_star))[0]
                zb = zs(row_tests(a_star[:, cols], rows, rm, alpha, mean=pred), rm)
            boot.append(_shrink(zb, z0, judged))
        b = np.array([v for v in boot if np.isfinite(v)])
        shrink = float(np.median(b)) if b.size else shrink_full
        interval = (float(np.percentile(b, 5)), float(np.percentile(b, 95))) if b.size else (math.nan, math.nan)
        best = dict(vals[star])
        c = Candidate(n, getattr(cand, "kind", "effect"), cand.title, complexity(cand), best, shrink, interval,
                      shrink_full, _rms(zs(t1)[rows.train]), _rms(zs(t1)[judged]),
                      int((t1.significant & judged).sum()), predicted=t1.mean, predicted_sd=t1.sd,
                      signature=(t1.mean - t0.mean) / weight, runs=len(fine[n]), tested=not untested,
                      setting=cand.setting_text(best) if hasattr(cand, "setting_text") else "")
        c.accepted = c.tested and accepted(c, gap_on_judged, min_shrink)
        candidates.append(c)
    candidates.sort(key=lambda c: (not c.accepted, -np.nan_to_num(c.shrink, nan=-np.inf)))
    ok = [c for c in candidates if c.accepted]
    if ok:  # the simplest accepted candidate whose R reaches the best one's interval
        top = ok[0]
        tied = [c for c in ok if c.shrink >= top.interval[0]]
        chosen = min(tied, key=lambda c: (c.complexity, -c.shrink))
        candidates.remove(chosen)
        candidates.insert(0, chosen)
    groups = alias_groups(ok)
    measured = {o for _, o in rows.keys}
    separations = [separation(g, catalogue, measured, rows.scene) for g in groups]
    producing = [c for c in candidates if np.isfinite(c.shrink) and c.shrink >= min_shrink
                 and np.isfinite(c.interval[0]) and c.interval[0] > 0]
    linked = alias_groups(producing)
    producers = linked + [[c.name] for c in producing if not any(c.name in g for g in linked)]
    producer_separations = [separation(g, catalogue, measured, rows.scene) if len(g) > 1 else [] for g in producers]
    critical = critical_cv_factor(base, rows, alpha)

    if untested or (not t0.significant.any() and not np.isfinite(t0.z).all()):
        verdict, best = "not testable", None
    elif not t0.significant.any():
        verdict, best = ("no significant gap", None) if critical is None else (not_testable_unless(rows, critical),
                                                                                None)
    elif not gap_on_judged:
        verdict, best = "no gap on the held-out conditions", None
    elif not ok:
        verdict, best = "unexplained", None
    else:
        best = candidates[0].name
        group = next((g for g in groups if best in g), [best])
        hypotheses = [g for g in group if is_parameter(catalogue[g])]
        effects = [g for g in group if not is_parameter(catalogue[g])]
        if len(group) > 1 and (len(hypotheses) != 1 or not is_parameter(catalogue[best])):
            verdict = "explained by one of " + ", ".join([best] + [g for g in group if g != best])
        elif is_parameter(catalogue[best]):
            verdict = _hypothesis_verdict(candidates[0])
            if effects:  # an effect that mimics the hypothesis on the measured rows is its alias, not the cause
                verdict += " (alias: " + ", ".join(effects) + ")"
        else:
            verdict = f"explained by {best}"
        for c in candidates[1:]:
            if c.name in group:
                c.alias_of = best
    return Diagnosis(rows, t0, judged, candidates, groups, separations, verdict, best,
                     in_sample=not bool((~rows.train).any()), alpha=alpha, min_shrink=min_shrink,
                     bootstrap=bootstrap, producers=producers, producer_separations=producer_separations,
                     runs_made={n: [dict(v) for v in data[n][2]] for n in names}, critical_cv_factor=critical)


def _hypothesis_verdict(c: Candidate) -> str:
    """The verdict naming one calibration hypothesis: ``re-fit KEY`` (a re-fit or a shared factor) or
    ``set-up KEY``."""
    return f"set-up {c.name}" if c.kind == "setup" else f"re-fit {c.name}"


def critical_cv_factor(base: np.ndarray, rows: Rows, alpha: float = ALPHA, lo: float = 1e-3, hi: float = 1e3
                       ) -> float | None:
    """The largest factor f on the rows' assumed measurement SDs at which some row still differs beyond noise
    (Holm at ``alpha``), by bisection in log f to 0.1 %; None where no row's SD is assumed, or no row differs
    even at f = ``lo`` (the simulation's own seed noise covers the gap). ``hi`` where rows differ even there."""
    if rows.assumed is None or not rows.assumed.any():
        return None

    def gap_at(f):
        return bool(row_tests(base, rows.with_cv_factor(f), alpha=alpha).significant.any())

    if not gap_at(lo):
        return None
    if gap_at(hi):
        return hi
    a, b = math.log(lo), math.log(hi)
    while b - a > 1e-3:
        m = 0.5 * (a + b)
        a, b = (m, b) if gap_at(math.exp(m)) else (a, m)
    return math.exp(a)


def assumed_cvs(rows: Rows) -> dict[str, float]:
    """The assumed measurement CV of each observable (base name) that has one (a fraction)."""
    out = {}
    if rows.assumed is None:
        return out
    for r in np.flatnonzero(rows.assumed):
        name = rows.keys[r][1].split("[")[0]
        if rows.real_mean[r] != 0:
            out.setdefault(name, float(rows.real_sd[r] / abs(rows.real_mean[r])))
    return out


def not_testable_unless(rows: Rows, factor: float) -> str:
    """The verdict "not testable unless the measurement CV is below x %" (per observable with an assumed CV)."""
    cvs = assumed_cvs(rows)
    parts = [f"{100 * factor * cv:.2g} %" + (f" ({name})" if len(cvs) > 1 else "") for name, cv in cvs.items()]
    return "not testable unless the measurement CV is below " + ", ".join(parts)


SENSITIVITY_FACTORS = tuple(float(f) for f in np.geomspace(0.1, 10.0, 21))
"""Factors on the assumed measurement CVs at which :func:`cv_sensitivity` re-diagnoses (0.1–10 ×, 21 steps)."""


def verdict_kind(verdict: str) -> str:
    """The verdict without its number ("not testable unless the measurement CV is below …" is one verdict)."""
    return "not testable unless the measurement CV is below x %" if verdict.startswith("not testable unless") \
        else verdict


def cv_sensitivity(diagnosis: Diagnosis, evaluate, catalogue: dict, factors=SENSITIVITY_FACTORS,
                   bootstrap: int = 40, bisections: int = 6) -> dict | None:
    """The verdict against the assumed measurement CV: the diagnosis redone, from the runs it made (no new
    runs: ``evaluate`` is served from the cache), with every assumed CV × f for each f of ``factors`` (and 1),
    then each change of verdict next to f = 1 bisected ``bisections`` times in log f. None where no row's SD is
    assumed.

    Returns {"cv": {observable: assumed CV}, "grid": [{"factor", "verdict"}], "holds": [f_lo, f_hi] (the
    factors around 1 with the verdict the re-diagnosis gives at 1; None: it holds to the end of the grid),
    "below" / "above": the verdicts past them, "verdict_at_1", "critical_factor": the ledger's
    (:func:`critical_cv_factor`)}."""
    rows = diagnosis.rows
    if rows.assumed is None or not rows.assumed.any():
        return None
    grids = diagnosis.runs_made

    def verdicts(fs):
        steps = [diagnosis_steps(rows.with_cv_factor(f), catalogue, grids, bootstrap, 0, diagnosis.alpha,
                                 diagnosis.min_shrink, fine_rounds=0) for f in fs]
        return [d.verdict for d in drive(steps, evaluate)]

    fs = sorted(set(factors) | {1.0})
    grid = dict(zip(fs, verdicts(fs)))
    centre = verdict_kind(grid[1.0])
    i = fs.index(1.0)
    lo_i = i
    while lo_i > 0 and verdict_kind(grid[fs[lo_i - 1]]) == centre:
        lo_i -= 1
    hi_i = i
    while hi_i < len(fs) - 1 and verdict_kind(grid[fs[hi_i + 1]]) == centre:
        hi_i += 1
    edges = {}
    for side, inside, outside in (("below", lo_i, lo_i - 1), ("above", hi_i, hi_i + 1)):
        if 0 <= outside < len(fs):
            edges[side] = [math.log(fs[inside]), math.log(fs[outside]), grid[fs[outside]]]
    for _ in range(bisections if edges else 0):
        mids = {side: 0.5 * (a + b) for side, (a, b, _) in edges.items()}
        got = dict(zip(mids, verdicts([math.exp(m) for m in mids.values()])))
        for side, m in mids.items():
            a, b, v = edges[side]
            edges[side] = [m, b, v] if verdict_kind(got[side]) == centre else [a, m, got[side]]
    holds = [math.exp(edges["below"][0]) if "below" in edges else None,
             math.exp(edges["above"][0]) if "above" in edges else None]
    return {"cv": assumed_cvs(rows), "grid": [{"factor": f, "verdict": v} for f, v in grid.items()],
            "holds": holds, "below": edges.get("below", [None, None, None])[2],
            "above": edges.get("above", [None, None, None])[2], "verdict_at_1": grid[1.0],
            "critical_factor": diagnosis.critical_cv_factor, "bootstrap": bootstrap}


def alias_groups(candidates: list, threshold: float = ALIAS_CORRELATION) -> list[list[str]]:
    """Alias groups: the groups of two or more candidates whose signatures correlate above ``threshold`` or
    differ by < 1 SE (rms), or whose shrinks each lie in the other's 90 % interval (the data cannot rank them:
    two hypotheses that both close the gap within noise, by other routes), linked transitively. A candidate
    like no other is in no group."""
    names = [c.name for c in candidates]
    sig = {c.name: np.nan_to_num(c.signature) for c in candidates}
    by_name = {c.name: c for c in candidates}

    def inside(x, c):
        lo, hi = getattr(c, "interval", (math.nan, math.nan))
        return bool(np.isfinite(x) and np.isfinite(lo) and lo <= x <= hi)

    def tied(a, b):
        ca, cb = by_name[a], by_name[b]
        return inside(getattr(ca, "shrink", math.nan), cb) and inside(getattr(cb, "shrink", math.nan), ca)

    parent = {n: n for n in names}

    def find(n):
        while parent[n] != n:
            n = parent[n]
        return n

    for a, b in itertools.combinations(names, 2):
        sa, sb = sig[a], sig[b]
        close = float(np.sqrt(np.mean((sa - sb) ** 2))) < 1.0
        corr = 0.0
        if np.std(sa) > 0 and np.std(sb) > 0 and len(sa) > 2:
            corr = float(np.corrcoef(sa, sb)[0, 1])
        elif len(sa) <= 2 and np.linalg.norm(sa) > 0 and np.linalg.norm(sb) > 0:
            corr = float(sa @ sb / (np.linalg.norm(sa) * np.linalg.norm(sb)))
        if close or corr > threshold or tied(a, b):
            parent[find(a)] = find(b)
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(find(n), []).append(n)
    return [g for g in groups.values() if len(g) > 1]


def separation(group: list[str], catalogue: dict, measured: set[str], scene: str | None = None) -> list[str]:
    """Measurements that would tell the members of an alias group apart: an observable of ``scene`` (any, when
    None) one member's physics moves and another's does not (not measured yet, or measured at other
    conditions); for a re-fit of a fertilizer–material pair, a condition on another material (an effect acts
    whatever the material); for a set-up value, measuring it on the rig."""
    from warpdem.calibration.gap.observables import OBSERVABLES

    reported = {o.name for o in OBSERVABLES.get(scene, ())} if scene else None
    out = []
    for a, b in itertools.combinations(group, 2):
        ca, cb = catalogue[a], catalogue[b]
        only = [(a, o) for o in ca.observables if o not in cb.observables] + \
               [(b, o) for o in cb.observables if o not in ca.observables]
        for who, o in only:
            if reported is not None and o not in reported:
                continue
            done = any(m.split("[")[0] == o for m in measured)
            out.append(f"`{o}` ({'at other conditions; ' if done else ''}moved by {who}, not by "
                       f"{b if who == a else a})")
        for c, other in ((ca, b), (cb, a)):
            material = getattr(c, "material", None)
            if material and getattr(catalogue[other], "material", None) != material:
                out.append(f"a condition with another `material` than {material} (moves {other}, not {c.name})")
    for name in group:
        check = getattr(getattr(catalogue[name], "setup", None), "check_by", "")
        if check:
            out.append(f"{check} (`{name}`)")
    return list(dict.fromkeys(out))


SILENT_FRACTION = 0.5
"""A condition whose unmodified runs leave more than this fraction of its rows silent (every seed NaN or exactly
0) measures nothing: :func:`check_measured` stops the diagnosis before its runs are spent on it."""


def check_measured(scene_name: str, preset: str, conditions: list[dict], results_cs, observables=None,
                   advice: str = "choose another preset (e.g. small) or conditions the preset is set up for") -> None:
    """Raise a ParameterError naming ``--preset`` when the unmodified model's runs (``results_cs`` [condition][seed]
    flat results) leave a condition silent (:data:`SILENT_FRACTION` of its rows among ``observables`` — base
    names or row names; None: all): e.g. a metering preset whose cells are still empty when it samples. Nothing
    could be diagnosed there, and the ledger would report the model's silence as a gap."""
    for cond, seeds in zip(conditions, results_cs):
        names = [n for n in seeds[0] if observables is None or n in observables or n.split("[")[0] in observables]
        silent = [n for n in names if all(not np.isfinite(r[n][0]) or r[n][0] == 0.0 for r in seeds)]
        if names and len(silent) > SILENT_FRACTION * len(names):
            raise ParameterError(
                "--preset", preset, f"a preset whose unmodified {scene_name} runs measure something at condition "
                f"{cond} ({len(silent)} of {len(names)} rows are NaN or 0 in every seed: {', '.join(silent[:4])}"
                f"{' …' if len(silent) > 4 else ''}); {advice}")


def run_diagnosis(scene, preset: str, conditions: list[dict], real: RealData, heldout: list[int],
                  effects: list[str], seeds: list[int], grid_points: int = 4, device=None,
                  overrides: dict | None = None, bootstrap: int = BOOTSTRAP, observables=None,
                  parameters: list[str] | None = None, runner: Runner | None = None, cv=None,
                  sensitivity: bool = True):
    """Simulate the unmodified model and every candidate's prior (coarse grid, then the fine stage), then
    :func:`diagnose`. ``parameters``: parameter hypotheses by key — re-fits, shared factors, set-up values
    (None: all the scene offers; [] none). ``cv``: the measurement CV of rows without spread (see
    :func:`measured_rows`); ``sensitivity``: also the verdict against that CV (:func:`cv_sensitivity`, from the
    runs made) where it is assumed.

    Returns (Diagnosis, raw) with raw = {'runner', 'catalogue', 'grids'} for reports and re-use."""
    from warpdem.calibration.gap.parameters import catalogue as make_catalogue

    cat = make_catalogue(scene, preset, conditions, effects, parameters, overrides)
    grids = prior_grids(cat, grid_points)
    runner = runner or Runner(scene, preset, conditions, seeds, device, overrides)
    rows = measured_rows(scene.name, conditions, real, heldout, observables, cv=cv)
    # the unmodified model first (one batch), so a preset that measures nothing stops before the candidates run
    check_measured(scene.name, preset, conditions, runner.results([None])[0], {o for _, o in rows.keys})
    runner.results([None] + [{n: g} for n, grid in grids.items() for g in grid])  # the coarse stage: one batch
    d = diagnose(rows, lambda variants: runner.matrices(variants, rows), cat, grids, bootstrap)
    if sensitivity:
        d.sensitivity = cv_sensitivity(d, lambda variants: runner.matrices(variants, rows), cat)
    d.predicted_separations = predicted_separation(d, runner)
    return d, {"runner": runner, "catalogue": cat, "grids": grids}


def predicted_separation(d: Diagnosis, runner: Runner, top: int = 3, min_relative: float = 0.02) -> list[dict]:
    """The measurements that would tell each alias group (and each group of candidates that could produce the
    gap) apart, read from the members' own runs at their recalibrated values (cached: no new runs): the
    results the scene reports but the data do not hold, at the data's conditions, whose predicted means differ
    most between the members (relative spread of the means, at least ``min_relative``; the ``top`` observables,
    each at the condition where they differ most). Returns [{"group", "results": [{"condition" (index),
    "observable", "unit", "predictions" {member: mean}, "relative"}]}]."""
    cands = {c.name: c for c in d.candidates}
    measured = set(d.rows.keys)
    groups = [g for g in d.alias_groups] + [g for g in d.producers if len(g) > 1
                                            and set(g) not in [set(a) for a in d.alias_groups]]
    out = []
    for group in groups:
        res = runner.results([{n: cands[n].best} for n in group])
        found = []
        for c in range(len(runner.conditions)):
            names = sorted({k for r in res for k in r[c][0]})
            for obs in names:
                if (c, obs) in measured:
                    continue
                means, unit = {}, ""
                for n, r in zip(group, res):
                    unit = next((f[obs][1] for f in r[c] if obs in f), unit)
                    vals = np.array([f[obs][0] for f in r[c] if obs in f], float)
                    vals = vals[np.isfinite(vals)]
                    if vals.size:
                        means[n] = float(vals.mean())
                if len(means) < 2:
                    continue
                level = float(np.mean(np.abs(list(means.values()))))
                rel = (max(means.values()) - min(means.values())) / level if level > 0 else 0.0
                if rel >= min_relative:
                    found.append({"condition": c, "observable": obs, "unit": unit, "predictions": means,
                                  "relative": rel})
        found.sort(key=lambda f: -f["relative"])
        best = {}  # each observable once, at the condition where the members differ most
        for f in found:
            best.setdefault(f["observable"], f)
        out.append({"group": list(group), "results": list(best.values())[:top]})
    return out


def prior_grids(catalogue: dict, grid_points: int) -> dict[str, list[dict]]:
    """The coarse grid of every candidate: ``grid_points`` along one parameter, at least 7 over two."""
    return {n: c.prior_grid(grid_points if len(c.params) == 1 else max(grid_points, 7)) for n, c in catalogue.items()}
