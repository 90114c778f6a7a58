"""DOE campaigns: a design table run as batches of worlds, every finished batch stored at once.

A campaign file (TOML) names a scene, its factors (scene parameter names, pair keys included), a design, the
responses (result keys of the scene's ``measure``), seeds per row, preset, device and fixed parameters::

    name = "drop-bbd"                  # optional: default the file's stem
    scene = "drop"
    preset = "tiny"
    device = "cpu"                     # optional: default CUDA if present, else CPU
    responses = ["restitution"]
    seeds_per_row = 1
    seed = 0                           # first particle seed; (row r, replicate k) runs seed + r·seeds_per_row + k
    batch_size = 17                    # optional: default as many rows as fit on the device

    [design]
    kind = "bbd"                       # pb | bbd | ccd | full_factorial | steepest_ascent | table (rows = [[...]])
    center_points = 5

    [[factors]]
    name = "restitution"
    low = 0.3
    high = 0.6

    [[factors]]
    name = "pair.fertilizer.PA.sliding_friction"
    levels = [0.1, 0.5, 0.9]           # low, centre, high (or low, high)

    [fixed]
    dt = 2e-5

Each batch is ONE :class:`~warpdem.scenes.scene.Simulation` holding one world per (row, seed), built with
``scene.build(worlds, seeds)``, so a 17-row Box–Behnken design costs about one run. The device and
the batch size are not part of the campaign's identity (a batch equals its rows run separately, tested), so a
campaign may be resumed on another device or with other batches; each row's provenance records where it ran.

Before anything is written, the file is checked whole against its scene (:func:`check_campaign`): factor names,
responses (scalar results of the scene) and the parameters at every design point, each error naming the typed
value with a did-you-mean. A scene with a ``dt`` parameter runs the whole campaign at ONE time step, the smallest
over its design rows (:func:`campaign_dt`), recorded in the store, so no result depends on how rows are grouped
into batches. Rows are numbered from 0 on the screen, in the store and in the exported CSV.

A wall-time ``deadline`` (``warpdem doe --wall-limit SECONDS``) checkpoints the batches still running beside the
store (:func:`checkpoint_root`) and raises :class:`CampaignInterrupted` once the finished batches are stored; the
same command resumes, the stopped batches first (as the same groups of rows, from their checkpoints, bitwise).
"""

from __future__ import annotations

import math
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warpdem.calibration import doe
from warpdem.calibration.executors import BatchInterrupted, LocalExecutor, Task, batch_folder
from warpdem.calibration.executors import run_batch  # noqa: F401  (also reached as campaign.run_batch)
from warpdem.calibration.gap.observables import declaration, declared_scenes
from warpdem.calibration.rsm import fit_surface
from warpdem.calibration.store import DONE, PENDING, CampaignStore
from warpdem.engine.builder import resolve_device
from warpdem.engine.types import array_bytes
from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.params import did_you_mean, flatten_table
from warpdem.scenes.progress import Progress
from warpdem.scenes.scene import batch_key, batch_wide_parameters, get_scene

DESIGN_KINDS = ("pb", "bbd", "ccd", "full_factorial", "steepest_ascent", "table")

CPU_BATCH_CAP = 64
"""Most worlds per batch on a CPU: a CPU gains little from wider batches, and a 17-row design stays one batch."""

GPU_MEMORY_FRACTION = 0.5
"""Share of the device's free memory a batch may take (the rest: contact overflow margins, graph, sensors)."""

_TOP_KEYS = ("name", "scene", "preset", "device", "responses", "seeds_per_row", "seed", "batch_size", "design",
             "factors", "fixed")
_DESIGN_KEYS = {
    "pb": ("kind", "center_points", "run_count"),
    "bbd": ("kind", "center_points"),
    "ccd": ("kind", "center_points", "alpha"),
    "full_factorial": ("kind", "levels"),
    "steepest_ascent": ("kind", "coefficients", "step_count", "step", "origin", "descent", "start", "path_step"),
    "table": ("kind", "rows"),
}


@dataclass
class Campaign:
    """A checked campaign spec (see the module docstring for the TOML form)."""

    name: str
    scene: str
    factors: tuple[doe.Factor, ...]
    design_spec: dict
    """Design kind and its options, e.g. {"kind": "bbd", "center_points": 5}."""
    responses: tuple[str, ...]
    preset: str = "tiny"
    seeds_per_row: int = 1
    seed: int = 0
    fixed: dict = field(default_factory=dict)
    """Scene parameters held for every row (flat: names and pair.<a>.<b>.<property> keys)."""
    device: str | None = None
    batch_size: int | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", self.name, "a non-empty campaign name")
        if not isinstance(self.scene, str) or not self.scene:
            raise ParameterError("scene", self.scene, "a scene name (drop, incline, repose, metering)")
        self.factors = doe._as_factors(self.factors)
        self.responses = tuple(self.responses)
        if not self.responses or not all(isinstance(r, str) and r for r in self.responses):
            raise ParameterError("responses", list(self.responses), "a non-empty list of result names")
        self.seeds_per_row = doe._count("seeds_per_row", self.seeds_per_row, 1, 1000)
        self.seed = doe._count("seed", self.seed, 0, 2**31 - 1)
        if self.batch_size is not None:
            self.batch_size = doe._count("batch_size", self.batch_size, 1)
        kind = self.design_spec.get("kind")
        if kind not in DESIGN_KINDS:
            raise ParameterError("design.kind", kind, " | ".join(DESIGN_KINDS), did_you_mean(str(kind), DESIGN_KINDS))
        for key in self.design_spec:
            if key not in _DESIGN_KEYS[kind]:
                raise ParameterError(f"design.{key}", self.design_spec[key], f"an option of a {kind} design: "
                                     + ", ".join(_DESIGN_KEYS[kind][1:]), did_you_mean(key, _DESIGN_KEYS[kind][1:]))
        clash = [f.name for f in self.factors if f.name in self.fixed]
        if clash:
            raise ParameterError("fixed", clash, "parameters that are not also factors")
        self.design()  # a bad option is an error now, not at the first batch

    # --- identity --------------------------------------------------------------------------------------------

    def spec(self) -> dict:
        """Everything that determines the rows and their results (not device, not batch size)."""
        return {
            "scene": self.scene, "preset": self.preset, "responses": list(self.responses),
            "seeds_per_row": self.seeds_per_row, "seed": self.seed, "design": dict(self.design_spec),
            "factors": [{"name": f.name, "low": f.low, "high": f.high, "unit": f.unit, "integer": f.integer}
                        for f in self.factors],
            "fixed": dict(self.fixed),
        }

    # --- rows ------------------------------------------------------------------------------------------------

    def design(self) -> doe.Design:
        """The design table (coded and natural), seeds ``seed + row``."""
        d = dict(self.design_spec)
        kind = d.pop("kind")
        f, s = self.factors, self.seed
        if kind == "pb":
            return doe.plackett_burman(f, d.get("center_points", 0), d.get("run_count"), seed=s)
        if kind == "bbd":
            return doe.box_behnken(f, d.get("center_points", 3), seed=s)
        if kind == "ccd":
            return doe.central_composite(f, d.get("center_points", 6), d.get("alpha", "rotatable"), seed=s)
        if kind == "full_factorial":
            return doe.full_factorial(f, d.get("levels", 2), seed=s)
        if kind == "table":
            if not isinstance(d.get("rows"), list) or not d["rows"]:
                raise ParameterError("design.rows", d.get("rows"), "a list of rows of natural values, one per factor")
            return doe.design_from_natural(f, d["rows"], "table", seed=s)
        if "start" in d or "path_step" in d:
            if "start" not in d or "path_step" not in d:
                raise ParameterError("design.start/path_step", (d.get("start"), d.get("path_step")),
                                     "both start and path_step (natural units, one value per factor)")
            return doe.path(f, d["start"], d["path_step"], d.get("step_count", 5), seed=s)
        if "coefficients" not in d:
            raise ParameterError("design.coefficients", None, "coded first-order coefficients, one per factor "
                                 "(or start and path_step in natural units)")
        return doe.steepest_ascent(f, d["coefficients"], d.get("step_count", 5), d.get("step", 1.0), d.get("origin"),
                                   bool(d.get("descent", False)), seed=s)

    def tasks(self, dt: float | None = None) -> list[Task]:
        """One task per (design row, replicate): seed = seed + row·seeds_per_row + replicate; ``dt`` [s] (the
        campaign's one time step, :func:`campaign_dt`) is set in every task's parameters when given."""
        out = []
        for i, row in enumerate(self.design().rows()):
            params = dict(self.fixed)
            if dt is not None:
                params["dt"] = dt
            # 12 significant digits: 0.5 - 0.3 is stored and shown as 0.2, not 0.19999999999999996
            params.update({f.name: row[f.name] if f.integer else float(f"{row[f.name]:.12g}") for f in self.factors})
            for k in range(self.seeds_per_row):
                out.append(Task(i, self.seed + i * self.seeds_per_row + k, k, params))
        return out


# --- TOML ------------------------------------------------------------------------------------------------------


def _factor_from(entry: dict, where: str) -> doe.Factor:
    known = ("name", "low", "high", "levels", "unit", "integer")
    for key in entry:
        if key not in known:
            raise ParameterError(f"{where}.{key}", entry[key], "one of the factor keys " + ", ".join(known),
                                 did_you_mean(key, known))
    name = entry.get("name")
    if "levels" in entry:
        lv = entry["levels"]
        if not isinstance(lv, list) or len(lv) not in (2, 3) or "low" in entry or "high" in entry:
            raise ParameterError(f"{where}.levels", lv, "[low, high] or [low, centre, high] (and no low/high keys)")
        low, high = float(lv[0]), float(lv[-1])
        if len(lv) == 3 and not math.isclose(float(lv[1]), 0.5 * (low + high), rel_tol=1e-9, abs_tol=1e-12):
            raise ParameterError(f"{where}.levels", lv, f"a centre level midway between low and high ({0.5 * (low + high):g})")
    elif "low" in entry and "high" in entry:
        low, high = entry["low"], entry["high"]
    else:
        raise ParameterError(f"{where}", entry, "low and high, or levels = [low, centre, high]")
    integer = entry.get("integer", False)
    if not isinstance(integer, bool):
        raise ParameterError(f"{where}.integer", integer, "true or false")
    return doe.Factor(name, low, high, str(entry.get("unit", "")), integer)


def campaign_from_dict(data: dict, default_name: str = "campaign") -> Campaign:
    """A :class:`Campaign` from the parsed TOML table (see the module docstring)."""
    for key in data:
        if key not in _TOP_KEYS:
            raise ParameterError("campaign key", key, ", ".join(_TOP_KEYS), did_you_mean(key, _TOP_KEYS))
    for key in ("scene", "design", "factors", "responses"):
        if key not in data:
            raise ParameterError(key, None, "a value (the campaign file must set scene, design, factors, responses)")
    raw = data["factors"]
    if isinstance(raw, dict):  # [factors.NAME] tables, in file order
        raw = [{"name": k, **v} for k, v in raw.items()]
    if not isinstance(raw, list) or not all(isinstance(e, dict) for e in raw):
        raise ParameterError("factors", raw, "[[factors]] tables with name, low/high or levels")
    factors = tuple(_factor_from(e, f"factors[{i}]") for i, e in enumerate(raw))
    design = data["design"]
    if isinstance(design, str):
        design = {"kind": design}
    if not isinstance(design, dict):
        raise ParameterError("design", design, "a [design] table with kind = pb | bbd | ccd | full_factorial | steepest_ascent")
    responses = data["responses"]
    if isinstance(responses, str):
        responses = [responses]
    fixed = flatten_table("", data.get("fixed", {}), {})
    preset = data.get("preset", "tiny")
    presets = get_scene(data["scene"]).presets  # the scene's own (the metering scene adds paper-soft-*)
    if preset not in presets:
        raise ParameterError("preset", preset, " | ".join(presets), did_you_mean(str(preset), presets))
    return Campaign(name=data.get("name", default_name), scene=data["scene"], factors=factors, design_spec=dict(design),
                    responses=tuple(responses), preset=preset, seeds_per_row=data.get("seeds_per_row", 1),
                    seed=data.get("seed", 0), fixed=fixed, device=data.get("device"), batch_size=data.get("batch_size"))


# --- checks before anything is written -------------------------------------------------------------------------


def _within(where: str, err: ParameterError) -> ParameterError:
    """``err`` with ``where`` in front of its field (and of its message, hint included)."""
    out = ParameterError(f"{where}{err.field}", err.value, err.accepted)
    out.args = (f"{where}{err}",)
    return out


def response_names(scene: str) -> tuple[str, ...]:
    """The scalar results of ``scene`` a campaign may name as responses: the observables the scene declares
    (:attr:`warpdem.scenes.diagnosis.Diagnosis.observables`, what the gap ledger compares), its vector results
    left out; none for a scene without a declaration."""
    if scene not in declared_scenes():
        return ()
    return tuple(o.name for o in declaration(scene).observables if o.count is None)


def check_campaign(campaign: Campaign) -> list:
    """Check the campaign whole against its scene before anything runs or is stored: every factor is a parameter
    of the scene, every response a scalar result of it, and every design point (row) resolves within the
    parameters' accepted ranges. Errors name the factor, response or row, the value as typed and a did-you-mean.
    Returns the resolved parameters of the first task of each design row."""
    scene = get_scene(campaign.scene)
    for i, f in enumerate(campaign.factors):
        try:
            scene.resolve({f.name: f.low}, preset=campaign.preset)
        except ParameterError as err:
            if err.field != f.name or err.value != f.low:  # not a parameter of the scene (a value out of range
                # is named by its design row below)
                raise _within(f"factors[{i}] ", err) from None
    accepted = response_names(campaign.scene)
    if accepted:
        for k, name in enumerate(campaign.responses):
            if name not in accepted:
                raise ParameterError(f"responses[{k}]", name, f"a scalar result of scene {campaign.scene!r}: "
                                     + ", ".join(accepted), did_you_mean(name, accepted))
    rows = {}
    for t in campaign.tasks():
        if t.row in rows:
            continue
        try:
            rows[t.row] = scene.resolve(t.params, preset=campaign.preset)
        except ParameterError as err:
            raise _within(f"design row {t.row}: ", err) from None
    return [rows[r] for r in sorted(rows)]


def campaign_dt(campaign: Campaign, worlds=None) -> float | None:
    """The one time step [s] of the whole campaign: the smallest over its design rows of the dt each row gets
    alone (one-world probe builds on the CPU, nothing stepped), so that no result depends on how rows are
    grouped into batches. None when the scene has no ``dt`` parameter or the campaign varies it as a factor; a
    ``dt`` in ``fixed`` is that value."""
    scene = get_scene(campaign.scene)
    if "dt" not in scene.params.specs or any(f.name == "dt" for f in campaign.factors):
        return None
    if campaign.fixed.get("dt") is not None:
        return float(campaign.fixed["dt"])
    worlds = check_campaign(campaign) if worlds is None else worlds
    return float(min(scene.build([w], [campaign.seed], "cpu").solver.dt for w in worlds))


# --- batch size ------------------------------------------------------------------------------------------------


def world_bytes(campaign: Campaign, device=None) -> tuple[int, int]:
    """(particle capacity of one world, device bytes per particle) from a one-world probe build of the first row:
    the bytes of every array of its model, state and solver (contact slots included) over its capacity."""
    scene = get_scene(campaign.scene)
    task = campaign.tasks()[0]
    sim = scene.build([scene.resolve(task.params, preset=campaign.preset)], [task.seed], resolve_device(device))
    n = max(1, int(sim.model.particle_count))
    total = array_bytes(*(x for x in (sim.model, sim.state, sim.solver) if x is not None))
    for v in vars(sim.solver).values():  # solver-held buffers (contacts) are objects of arrays
        if hasattr(v, "__dict__") and not isinstance(v, type):
            total += array_bytes(v)
    return n, max(1, total // n)


def auto_batch_size(campaign: Campaign, task_count: int, device=None) -> int:
    """Worlds per batch: the campaign's ``batch_size``, else on CUDA as many worlds as fit in
    ``GPU_MEMORY_FRACTION`` of the free device memory (capacity × bytes per particle of a probe world), else (CPU)
    ``CPU_BATCH_CAP``; never more than ``task_count``."""
    if campaign.batch_size is not None:
        return max(1, min(campaign.batch_size, task_count))
    dev = resolve_device(device)
    if not dev.is_cuda:
        return max(1, min(CPU_BATCH_CAP, task_count))
    capacity, per_particle = world_bytes(campaign, dev)
    fit = int(GPU_MEMORY_FRACTION * dev.free_memory // (capacity * per_particle))
    return max(1, min(fit, task_count))


def batches(tasks: list[Task], size: int, shared: tuple[str, ...] = ()) -> list[list[Task]]:
    """Groups of at most ``size`` consecutive tasks among those that agree in the parameters ``shared`` (a
    scene's batch-wide parameters, :func:`warpdem.scenes.scene.batch_wide_parameters`: a factor such as the
    stiffness scale gives one build per level)."""
    alike: dict[tuple, list[Task]] = {}
    for t in tasks:
        alike.setdefault(batch_key(t.params, shared), []).append(t)
    return [group[i: i + size] for group in alike.values() for i in range(0, len(group), size)]


# --- the campaign loop -----------------------------------------------------------------------------------------


@dataclass
class CampaignResult:
    """The stored lines of a campaign with its design; one line per (row, seed)."""

    campaign: Campaign
    rows: list
    """store.StoredRow objects ordered by (row, seed)."""

    @property
    def complete(self) -> bool:
        return all(r.status == DONE for r in self.rows)

    def coded(self) -> np.ndarray:
        """Coded settings of every line, shape [lines, factors] (replicates repeat their row)."""
        d = self.campaign.design()
        return d.coded[[r.row for r in self.rows]]

    def response(self, name: str) -> np.ndarray:
        """Response ``name`` of every line, shape [lines] (NaN for lines not yet done)."""
        if name not in self.campaign.responses:
            raise ParameterError("response", name, "one of " + ", ".join(self.campaign.responses))
        return np.array([r.responses[name] if r.responses else np.nan for r in self.rows], dtype=float)

    def row_means(self, name: str) -> np.ndarray:
        """Mean over seeds of each design row, shape [design rows]."""
        y = self.response(name)
        idx = np.array([r.row for r in self.rows])
        return np.array([y[idx == i].mean() for i in range(self.campaign.design().run_count)])

    def fit(self, name: str, model: str = "quadratic", terms=None):
        """Response surface of ``name`` over every line (replicates as separate runs: they give pure error)."""
        if not self.complete:
            raise WarpDEMError(f"campaign {self.campaign.name!r} is not complete: fit after every row is done")
        return fit_surface(self.coded(), self.response(name), model, terms, self.campaign.factors, name)

    def table_text(self) -> str:
        """The design rows (numbered from 0, as in the store and the exported CSV) with their natural settings and
        each response's mean over seeds."""
        c = self.campaign
        nat = c.design().natural
        names = [f.name for f in c.factors]
        head = ["row"] + names + list(c.responses)
        lines = [head]
        means = {r: self.row_means(r) for r in c.responses}
        for i in range(len(nat)):
            lines.append([str(i)] + [f"{v:.6g}" for v in nat[i]] + [f"{means[r][i]:.6g}" for r in c.responses])
        widths = [max(len(x[j]) for x in lines) for j in range(len(head))]
        return "\n".join("  ".join(x[j].rjust(widths[j]) for j in range(len(head))) for x in lines)

    def wall_time_s(self) -> float:
        """Sum over batches of their wall time [s] (each batch counted once)."""
        seen = {}
        for r in self.rows:
            if r.provenance:
                seen[(r.provenance.get("host"), r.provenance.get("wall_time_s"))] = r.provenance.get("wall_time_s", 0.0)
        return float(sum(seen.values()))


def default_model(campaign: Campaign) -> str | None:
    """The response-surface model a design supports: linear for Plackett–Burman and two-level factorials,
    quadratic for Box–Behnken, central composite and 3+-level factorials, None for a steepest-ascent path or a
    table of points."""
    kind = campaign.design_spec["kind"]
    if kind == "pb":
        return "linear"
    if kind in ("bbd", "ccd"):
        return "quadratic"
    if kind == "full_factorial":
        lv = campaign.design_spec.get("levels", 2)
        return "quadratic" if min(np.atleast_1d(lv)) >= 3 else "2fi"
    return None


def note_progress(store: CampaignStore, name: str, results) -> dict:
    """Add a finished batch to its worker's progress in the store (``progress.<worker>``: device, batches and
    worlds done, sphere-steps, wall time, sphere-steps/s) and return that entry."""
    prov = results[0][3]
    key = f"progress.{prov.get('worker', 'local')}"
    p = store.value(name, key) or {"worker": prov.get("worker", "local"), "device": prov["device"],
                                   "host": prov.get("host"), "batches_done": 0, "worlds_done": 0,
                                   "sphere_steps": 0, "wall_time_s": 0.0}
    p["batches_done"] += 1
    p["worlds_done"] += len(results)
    p["sphere_steps"] += int(prov.get("batch_sphere_steps", 0))
    p["wall_time_s"] += float(prov["wall_time_s"])
    p["sphere_steps_per_s"] = p["sphere_steps"] / p["wall_time_s"] if p["wall_time_s"] > 0 else 0.0
    store.set_value(name, key, p)
    return p


class CampaignInterrupted(Exception):
    """The wall-time limit passed before every row was done: ``done`` of ``total`` (row, seed) runs are in the
    store, ``checkpointed`` batches were stopped mid-way with a checkpoint. Running the campaign again resumes
    it. Not an error: the command exits 0."""

    def __init__(self, name: str, done: int, total: int, checkpointed: int):
        self.name, self.done, self.total, self.checkpointed = name, done, total, checkpointed
        super().__init__(f"wall-time limit reached in campaign {name!r}: {done}/{total} (row, seed) runs stored, "
                         f"{checkpointed} batch(es) checkpointed mid-way")


def checkpoint_root(store_path: str | Path, name: str) -> Path:
    """Where the batches of campaign ``name`` stopped by a wall-time limit keep their checkpoints: beside the
    store, ``<store stem>.checkpoints/<name>/``."""
    p = Path(store_path).resolve()  # absolute: Dask workers may run in another folder
    return p.with_name(p.stem + ".checkpoints") / name


def run_campaign(campaign: Campaign, store: CampaignStore | str | Path, executor=None, device=None,
                 progress: bool = False, on_batch=None, deadline: float | None = None) -> CampaignResult:
    """Run every pending (row, seed) of ``campaign`` in batches and store each batch as soon as it finishes.

    The campaign is checked whole (:func:`check_campaign`) before the store is touched; its one time step
    (:func:`campaign_dt`) is recorded in the store under ``dt`` and reused by every later call. ``executor``: an
    object with ``map(spec, batches, device, deadline, checkpoints)`` yielding each batch's outcome as it
    completes and ``worker_count()`` (default :class:`~warpdem.calibration.executors.LocalExecutor`); without a
    ``batch_size``, a batch holds at most the rows over the worker count, so every worker (GPU) gets a share.
    ``on_batch(results)`` is called
    after each batch is stored. Rows already done in the store are skipped, so the same call resumes a killed
    campaign. ``deadline`` (epoch seconds): batches still running then are checkpointed (under
    :func:`checkpoint_root`, their groups kept in the store as ``interrupted_batches`` and rerun first, as the
    same groups, on the next call) and :class:`CampaignInterrupted` is raised once the finished ones are stored.
    """
    worlds = check_campaign(campaign)
    own = not isinstance(store, CampaignStore)
    st = CampaignStore(store) if own else store
    try:
        if campaign.name in st.campaigns() and st.value(campaign.name, "dt") is not None:
            dt = st.value(campaign.name, "dt")["dt"]
        else:
            dt = campaign_dt(campaign, worlds)
        tasks = campaign.tasks(dt)
        st.open_campaign(campaign.name, campaign.spec(), [(t.row, t.seed, t.replicate, t.params) for t in tasks])
        if dt is not None and st.value(campaign.name, "dt") is None:
            st.set_value(campaign.name, "dt", {"dt": dt, "rule": "smallest over the design rows"})
        pending_keys = {(r.row, r.seed) for r in st.rows(campaign.name, PENDING)}
        by_key = {(t.row, t.seed): t for t in tasks if (t.row, t.seed) in pending_keys}
        groups = []
        for keys in st.value(campaign.name, "interrupted_batches", []):  # stopped batches first, as they were
            keys = [tuple(k) for k in keys]
            if keys and all(k in by_key for k in keys):
                groups.append([by_key.pop(k) for k in keys])
        rest = list(by_key.values())
        device = device if device is not None else campaign.device
        root = checkpoint_root(st.path, campaign.name)
        executor = executor or LocalExecutor()
        if rest:
            size = auto_batch_size(campaign, len(rest), device)
            workers = executor.worker_count()
            if campaign.batch_size is None and workers > 1:  # every worker (GPU) gets a share of the rows
                size = min(size, -(-len(rest) // workers))
            groups += batches(rest, size, batch_wide_parameters(get_scene(campaign.scene)))
        stopped = []
        if groups:
            count = sum(len(g) for g in groups)
            bar = Progress(f"doe {campaign.name}: {count} worlds in {len(groups)} batch(es)", enabled=progress)
            done = len(tasks) - count
            for outcome in executor.map(campaign.spec(), groups, device, deadline, root):
                if isinstance(outcome, BatchInterrupted):
                    stopped.append(outcome.keys)
                    continue
                st.record(campaign.name, outcome)
                shutil.rmtree(batch_folder(root, [(r, s) for r, s, *_ in outcome]), ignore_errors=True)
                done += len(outcome)
                p = note_progress(st, campaign.name, outcome)
                if progress:
                    print(f"doe {campaign.name}: {p['worker']} ({p['device']}): {p['batches_done']} batch(es), "
                          f"{p['worlds_done']} worlds done, {p['sphere_steps_per_s']:.3g} sphere-steps/s",
                          file=sys.stderr)
                bar(done / len(tasks))
                if on_batch is not None:
                    on_batch(outcome)
            st.set_value(campaign.name, "interrupted_batches", stopped)
        rows = st.rows(campaign.name)
        if any(r.status == PENDING for r in rows):
            if deadline is None:
                raise WarpDEMError(f"campaign {campaign.name!r}: the executor returned without running every batch")
            raise CampaignInterrupted(campaign.name, sum(r.status == DONE for r in rows), len(rows), len(stopped))
        return CampaignResult(campaign, rows)
    finally:
        if own:
            st.close()
