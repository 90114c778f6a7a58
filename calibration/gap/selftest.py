"""The withheld-cause check: synthetic "real" data made with a hidden cause, diagnosed blind, per scene.

For one scene (its declared case, :func:`cases`, at the preset asked for) the "real" data of every case are simulated with the
hidden cause switched on, with **other seeds** than the diagnosis uses, with **half its time step**, and with
replicate-like noise: :attr:`SelftestConfig.replicates` replicates per condition (3), each its own seed plus a
Gaussian measurement error of relative SD :attr:`SelftestConfig.noise_cv` (5 %). The cases:

- **null**: no hidden cause, :attr:`SelftestConfig.null_redraws` (60; cheap: a null dataset needs no fine-stage
  runs) noise redraws;
- **effect**: every candidate effect of the case at :attr:`SelftestConfig.magnitudes` random values of its
  prior, each redrawn :attr:`SelftestConfig.redraws` times;
- **parameter**: a calibrated parameter off by a random factor in [0.75, 0.88] ∪ [1.12, 1.25] (the tests tune
  on 0.8 and 1.2 exactly, so no case equals theirs), redrawn likewise;
- **set-up**: a set-up value of the test mis-set (:attr:`SelftestConfig.hidden_setup`; the data made with it,
  the diagnosis told the nominal one): a factor in the same ranges as a parameter error (within the
  candidate's prior), an offset of 50–100 % of its prior's end, or another reading, redrawn likewise;
- **two effects** at once (:attr:`SelftestConfig.pairs`).

The magnitudes come from ``numpy.random.default_rng(seed)`` with ``seed`` = 2026 by default, the hidden seeds
from 1000 on: disjoint from the seeds (0–4) and values the tests use. The diagnosis' own simulations (coarse
grids and fine lattice points, a :class:`~warpdem.calibration.gap.attribution.Runner`) do not depend on the
hidden data, so every case and every redraw re-uses them; a hidden case is simulated once and only its noise
is redrawn.

Scores (:func:`score`): a **confusion matrix** with rows 'null', 'parameter', each effect and 'two effects'
(the truth) and columns 'null', 'parameter', each effect and 'unexplained' (the verdict: 'null' = no
significant gap; 'unexplained' = a gap no candidate passes, or none on the held-out conditions); the
**ledger false-alarm rate** (null redraws whose ledger shows any gap) and the **attribution false-alarm rate**
(null redraws in which a candidate is named); **top-1** (the hidden effect chosen, over the effect cases whose
hidden gap is detectable: a held-out row of the hidden effect against the null data beyond noise), **group
rate** (it is chosen or in the chosen alias group); the **parameter rate** (the hidden parameter chosen or in
the chosen alias group); the **set-up rate** (likewise for a hidden set-up error); the **mean held-out shrink** of the chosen candidate over detectable cases. Targets
(:data:`TARGETS`) are checked and reported, not assumed.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np

from warpdem.calibration.gap.attribution import (Runner, check_measured, diagnosis_steps, drive, measured_rows,
                                                 prior_grids, sim_matrix)
from warpdem.calibration.gap.data import Observation, RealData
from warpdem.calibration.gap.ledger import holm
from warpdem.calibration.gap.observables import declaration, declared_scenes
from warpdem.calibration.gap.parameters import catalogue
from warpdem.errors import ParameterError
from warpdem.scenes.diagnosis import SelftestCase
from warpdem.scenes.params import did_you_mean

TARGETS = {"ledger_false_alarm_rate": ("<=", 0.10), "attribution_false_alarm_rate": ("<=", 0.10),
           "top1_rate": (">=", 0.90), "mean_shrink": (">=", 0.70), "parameter_rate": (">=", 0.90),
           "setup_rate": (">=", 0.90)}
"""The issue's targets for the measured rates."""
PARAMETER_FACTORS = ((0.75, 0.88), (1.12, 1.25))
"""Ranges of the factor a hidden parameter error multiplies the model's value by."""


SelftestConfig = SelftestCase
"""A scene's selftest case (:class:`warpdem.scenes.diagnosis.SelftestCase`, declared on the scene)."""
_FILLED: dict = {}


def case_of(scene_name: str) -> SelftestConfig | None:
    """The selftest case ``scene_name`` declares (:attr:`warpdem.scenes.diagnosis.Diagnosis.selftest`), its
    ``scene`` filled in (the same object on every call), or None."""
    case = declaration(scene_name).selftest
    if case is None:
        return None
    key = (scene_name, id(case))
    if key not in _FILLED:
        _FILLED[key] = case if case.scene == scene_name else replace(case, scene=scene_name)
    return _FILLED[key]


def cases() -> dict[str, SelftestConfig]:
    """The selftest case of every scene that declares one, by scene name (``--preset`` sets the scene preset; CI
    runs the drop and incline cases at ``tiny``, tests/test_gap_selftest.py; the others run on demand)."""
    return {name: case for name in declared_scenes() if (case := case_of(name)) is not None}


def __getattr__(name):
    if name == "CASES":  # the mapping older code read, built from the scenes' declarations
        return cases()
    raise AttributeError(name)


def check_informative(cfg: SelftestConfig, preset: str, results_cs) -> None:
    """Refuse a case whose unmodified runs leave a condition silent (:func:`~warpdem.calibration.gap.attribution.
    check_measured`): no hidden cause could be detectable there."""
    check_measured(cfg.scene, preset, cfg.conditions, results_cs, cfg.observables,
                   "choose another preset or give the case conditions for it (SelftestConfig.preset_conditions)")


def noisy_real(scene_name, conditions, results_cs, rng, noise_cv: float, observables) -> RealData:
    """RealData from [condition][replicate] flat results plus relative Gaussian measurement noise."""
    out = RealData(source="synthetic")
    for cond, reps in zip(conditions, results_cs):
        for name, (_, unit) in reps[0].items():
            if observables is not None and name.split("[")[0] not in observables:
                continue
            vals = np.array([r[name][0] for r in reps])
            vals = vals * (1.0 + noise_cv * rng.standard_normal(len(vals)))
            o = Observation(scene_name, dict(cond), name, unit, vals.tolist())
            out.observations[o.key + " " + name] = o
    return out


def hidden_cases(cfg: SelftestConfig, cat: dict, rng) -> list[tuple[str, str, dict | None]]:
    """(label, truth, hidden variant) of every case: nulls, effects, parameter errors, pairs."""
    def draw(name):
        return {p.name: float(rng.uniform(p.lo, p.hi)) for p in cat[name].params}

    cases = [("null", "null", None)]
    cases += [(name, name, {name: draw(name)}) for name in cfg.effects for _ in range(cfg.magnitudes)]
    for key in cfg.hidden_parameters:
        value = cat[key].value
        for _ in range(cfg.magnitudes):
            lo, hi = PARAMETER_FACTORS[int(rng.integers(0, 2))]
            cases.append(("parameter", key, {key: {key: float(value * rng.uniform(lo, hi))}}))
    for key in cfg.hidden_setup:
        cand = cat[key]
        for _ in range(cfg.magnitudes):
            cases.append(("set-up", key, {key: hidden_setup_value(cand, rng)}))
    for a, b in cfg.pairs:
        cases.append(("two effects", f"{a}+{b}", {a: draw(a), b: draw(b)}))
    return cases


def hidden_setup_value(cand, rng) -> dict:
    """A hidden set-up error of the candidate ``cand``: a factor in PARAMETER_FACTORS (within its prior), an
    offset of 50–100 % of one end of its prior, or another reading."""
    mode = cand.setup.mode
    if mode == "choice":
        return {cand.key: cand.choices[int(rng.integers(0, len(cand.choices)))]}
    if mode == "offset":
        end = cand.lo if rng.integers(0, 2) == 0 else cand.hi
        return {cand.key: float(end * rng.uniform(0.5, 1.0))}
    first = int(rng.integers(0, 2))
    for lo, hi in (PARAMETER_FACTORS[first], PARAMETER_FACTORS[1 - first]):  # the other side where the prior
        lo, hi = max(lo, cand.lo), min(hi, cand.hi)                          # does not reach this one
        if lo < hi:
            return {cand.key: float(rng.uniform(lo, hi))}
    raise ParameterError(cand.name, (cand.lo, cand.hi), "a prior reaching a factor in " + str(PARAMETER_FACTORS))


def with_effects(cfg: SelftestConfig, effects) -> SelftestConfig:
    """The case with another set of candidate (and hidden) effects: a list of names, or "all" for every effect
    the scene offers; the case's pairs are kept where both effects stay."""
    from warpdem.calibration.gap.effects import effects_for_scene

    offered = effects_for_scene(cfg.scene)
    names = list(offered) if effects == "all" else list(effects)
    for name in names:
        if name not in offered:
            raise ParameterError("--effects", name, ", ".join(offered) + " | all", did_you_mean(name, offered))
    if not names:
        raise ParameterError("--effects", "(empty)", "at least one of " + ", ".join(offered) + " | all")
    return replace(cfg, effects=names, pairs=[p for p in cfg.pairs if set(p) <= set(names)],
                   excluded={k: v for k, v in cfg.excluded.items() if k not in names})


def run_selftest(scene: str, preset: str = "tiny", device=None, seed: int = 2026, progress=None,
                 config: SelftestConfig | None = None, store=None, chunk_worlds: int | None = None,
                 workers: int = 1) -> dict:
    """Run the withheld-cause check of one scene; returns the JSON-ready result (module docstring).
    ``config``: another case (e.g. :func:`with_effects` of the scene's own) instead of the one the scene
    declares. ``store`` / ``chunk_worlds``: the runs' store and batch size (:class:`Runner`), so a stopped
    selftest resumes where it stopped; ``workers``: processes simulating at once (:class:`Runner`)."""
    cfg, sc = _case_and_scene(scene, preset, config)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    say = progress or (lambda msg: None)
    overrides = {"dt": cfg.dt} if cfg.dt else None
    cat = _case_catalogue(cfg, sc, preset, overrides)
    grids = prior_grids(cat, cfg.grid_points)
    # the with blocks stop the worker processes when a stage ends, and on an error
    with Runner(sc, preset, cfg.conditions, list(range(cfg.seeds)), device, overrides, store, chunk_worlds, say,
                workers) as runner:
        _coarse_stage(cfg, preset, runner, grids, say)
        t_coarse = time.perf_counter() - t0
        loaded = f", {runner.loaded} read from the store" if runner.loaded else ""
        say(f"  coarse stage done: {runner.runs} worlds simulated{loaded} in {t_coarse:.0f} s")
        cases = hidden_cases(cfg, cat, rng)
        fine = {"dt": cfg.dt / 2.0} if cfg.dt else None
        with Runner(sc, preset, cfg.conditions, list(range(1000, 1000 + cfg.replicates)), device, fine, store,
                    chunk_worlds, say, workers) as hidden:
            say(f"hidden data: {len(cases)} cases x {len(cfg.conditions)} conditions x {cfg.replicates} replicates")
            hidden_results = hidden.results([v for _, _, v in cases])
        say(f"  hidden data done: {hidden.runs} worlds, {time.perf_counter() - t0:.0f} s since the start")
        draws = _redraws(cfg, sc.name, cases, hidden_results, rng)
        diagnoses = _diagnose_in_lockstep(cfg, draws, cat, grids, runner, rng, say, t0)
    records = [_record(label, truth, variant, d, rows, res, hidden_results[0], cat)
               for (label, truth, variant, res, rows), d in zip(draws, diagnoses)]
    out = score(records, [c for c in cfg.effects])
    out.update({
        "scene": cfg.scene, "preset": preset, "device": str(device or "default"),
        "wall_time_s": time.perf_counter() - t0, "coarse_stage_s": t_coarse,
        "diagnosis_worlds_simulated": runner.runs, "hidden_worlds_simulated": hidden.runs,
        "worlds_read_from_store": runner.loaded + hidden.loaded,
        "cases": records, "config": _config_record(cfg, cat, seed),
    })
    return out


def _case_and_scene(scene: str, preset: str, config: SelftestConfig | None):
    """The case to run (``config``, else the scene's own) at ``preset``, and its scene object; errors name the
    option."""
    from warpdem.scenes.scene import get_scene

    known = cases()
    if config is None and scene not in known:
        raise ParameterError("--scene", scene, " | ".join(known), did_you_mean(scene, known))
    cfg = (config or known[scene]).at_preset(preset)
    sc = get_scene(cfg.scene)
    if preset not in sc.presets:
        raise ParameterError("--preset", preset, " | ".join(sc.presets), did_you_mean(preset, sc.presets))
    return cfg, sc


def _case_catalogue(cfg: SelftestConfig, sc, preset: str, overrides) -> dict:
    """The case's candidates; a hidden cause's candidate joins them (else it could never be found)."""
    cat = catalogue(sc, preset, cfg.conditions, cfg.effects, cfg.parameters, overrides)
    for key in cfg.hidden_parameters + cfg.hidden_setup:
        if key not in cat:
            cat.update(catalogue(sc, preset, cfg.conditions, [], [key], overrides))
    return cat


def _coarse_stage(cfg: SelftestConfig, preset: str, runner, grids: dict, say) -> None:
    """The unmodified model (refused where it measures nothing), then every candidate's prior grid: one batch."""
    say(f"{cfg.scene}/{preset}: coarse stage, {1 + sum(map(len, grids.values()))} variants x "
        f"{len(cfg.conditions)} conditions x {cfg.seeds} seeds")
    check_informative(cfg, preset, runner.results([None])[0])
    runner.results([None] + [{n: g} for n, grid in grids.items() for g in grid])


def _redraws(cfg: SelftestConfig, scene_name: str, cases: list, hidden_results: list, rng) -> list:
    """(label, truth, variant, hidden results, measured rows) of every noise redraw of every case; every redraw
    has the same rows (else the lockstep diagnosis could not share its runs)."""
    draws = []
    for (label, truth, variant), res in zip(cases, hidden_results):
        for _ in range(cfg.null_redraws if label == "null" else cfg.redraws):
            real = noisy_real(scene_name, cfg.conditions, res, rng, cfg.noise_cv, cfg.observables)
            rows = measured_rows(scene_name, cfg.conditions, real, cfg.heldout,
                                 {o.observable for o in real.observations.values()})
            draws.append((label, truth, variant, res, rows))
    if len({tuple(d[4].keys) for d in draws}) != 1:
        raise ParameterError("selftest observables", "differ between cases", "the same rows in every case")
    return draws


def _diagnose_in_lockstep(cfg: SelftestConfig, draws: list, cat: dict, grids: dict, runner, rng, say, t0: float):
    """Every redraw diagnosed in lockstep: the fine-stage runs they ask for are one batch a round."""
    template = draws[0][4]
    steps = [diagnosis_steps(rows, cat, grids, cfg.bootstrap, int(rng.integers(0, 2**31)), lattice=cfg.lattice)
             for *_, rows in draws]
    say(f"diagnosing {len(steps)} synthetic datasets in lockstep")

    def fine_stage(variants):
        arrays = runner.matrices(variants, template)
        say(f"  {len(variants)} variants evaluated; {runner.runs} worlds simulated, "
            f"{time.perf_counter() - t0:.0f} s since the start")
        return arrays

    return drive(steps, fine_stage)


def _config_record(cfg: SelftestConfig, cat: dict, seed: int) -> dict:
    """The case's settings as the result records them."""
    return {"conditions": cfg.conditions, "heldout": [h + 1 for h in cfg.heldout], "effects": cfg.effects,
            "parameters": [n for n in cat if n not in cfg.effects], "seeds": cfg.seeds,
            "replicates": cfg.replicates, "noise_cv": cfg.noise_cv, "dt": cfg.dt,
            "hidden_dt": None if cfg.dt is None else cfg.dt / 2.0, "null_redraws": cfg.null_redraws,
            "redraws": cfg.redraws, "magnitudes": cfg.magnitudes, "seed": seed,
            "bootstrap": cfg.bootstrap, "excluded": cfg.excluded}


def _record(label, truth, variant, d, rows, hidden_res, null_res, cat) -> dict:
    # the hidden cause's own gap (the case against the null data: same seeds, same step) is detectable when the
    # ledger's own test (this dataset's SE and ν, Holm over the rows) would reject it on a judged row
    from scipy.stats import t as student_t

    own = sim_matrix(hidden_res, rows).mean(axis=1) - sim_matrix(null_res, rows).mean(axis=1)
    own_z = np.abs(own) / np.maximum(d.se, 1e-30)
    rejected, _ = holm(2.0 * student_t.sf(own_z, d.dof))
    detectable = bool(np.any(rejected & d.judged)) if label != "null" else False
    if d.verdict == "no significant gap" or d.verdict.startswith("not testable"):
        predicted = "null"
    elif d.best is None:
        predicted = "unexplained"
    else:
        predicted = {"parameter": "parameter", "shared": "parameter", "setup": "set-up"}.get(d.candidates[0].kind,
                                                                                           d.best)
    group = next((g for g in d.alias_groups if d.best in g), [d.best]) if d.best else []
    top = d.candidates[0] if d.candidates else None
    return {
        "label": label, "truth": truth, "hidden": variant, "verdict": d.verdict, "predicted": predicted,
        "chosen": d.best, "alias_group": group, "detectable": detectable,
        "hidden_max_z_judged": float(np.max(own_z[d.judged])) if d.judged.any() else None,
        "ledger_gap": bool(d.significant.any()),
        "chosen_shrink": None if top is None or d.best is None else _f(top.shrink),
        "ranking": [{"name": c.name, "accepted": c.accepted, "shrink": _f(c.shrink),
                     "interval": [_f(x) for x in c.interval], "recalibrated": c.best} for c in d.candidates],
    }


def score(records: list[dict], effects: list[str]) -> dict:
    """Confusion matrix and rates of the selftest records (module docstring)."""
    truths = ["null", "parameter", "set-up"] + list(effects) + ["two effects"]
    columns = ["null", "parameter", "set-up"] + list(effects) + ["unexplained"]
    confusion = {t: {c: 0 for c in columns} for t in truths}
    for r in records:
        confusion[r["label"]][r["predicted"] if r["predicted"] in columns else "unexplained"] += 1
    nulls = [r for r in records if r["label"] == "null"]
    detect = [r for r in records if r["label"] not in ("null", "parameter", "set-up", "two effects")
              and r["detectable"]]
    params = [r for r in records if r["label"] == "parameter" and r["detectable"]]
    setups = [r for r in records if r["label"] == "set-up" and r["detectable"]]
    pairs = [r for r in records if r["label"] == "two effects" and r["detectable"]]

    def rate(items, ok):
        return _f(float(np.mean([ok(r) for r in items]))) if items else None

    out = {
        "confusion_matrix": confusion,
        "ledger_false_alarm_rate": rate(nulls, lambda r: r["ledger_gap"]),
        "attribution_false_alarm_rate": rate(nulls, lambda r: r["chosen"] is not None),
        "top1_rate": rate(detect, lambda r: r["chosen"] == r["truth"]),
        "group_rate": rate(detect, lambda r: r["chosen"] == r["truth"] or r["truth"] in r["alias_group"]),
        "parameter_rate": rate(params, lambda r: r["chosen"] == r["truth"] or r["truth"] in r["alias_group"]),
        "setup_rate": rate(setups, lambda r: r["chosen"] == r["truth"] or r["truth"] in r["alias_group"]),
        "two_effects_one_named_rate": rate(pairs, lambda r: r["chosen"] in r["truth"].split("+")),
        "mean_shrink": _f(float(np.mean([r["chosen_shrink"] for r in detect + params + setups
                                         if r["chosen_shrink"] is not None])))
        if any(r["chosen_shrink"] is not None for r in detect + params + setups) else None,
        "null_redraws": len(nulls), "detectable_effect_cases": len(detect), "detectable_parameter_cases": len(params),
        "detectable_setup_cases": len(setups),
        "detectable_two_effect_cases": len(pairs),
    }
    out["targets"] = {k: {"target": f"{op} {v:g}", "measured": out[k],
                          "met": None if out[k] is None else (out[k] <= v if op == "<=" else out[k] >= v)}
                      for k, (op, v) in TARGETS.items()}
    return out


def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)


def write_json(result: dict, path) -> None:
    with open(path, "w") as f:
        json.dump(result, f, indent=2, default=str)


def markdown(results: dict[str, dict]) -> str:
    """A selftest summary per scene: rates against the targets, the confusion matrix, the run's settings."""
    lines = ["# Gap selftest: hidden causes diagnosed blind", "",
             "Synthetic \"real\" data made with a hidden cause (other seeds, half the time step, 3 replicates "
             "with 5 % Gaussian noise), diagnosed without knowing it (`warpdem.calibration.gap.selftest`). "
             "Rates over the cases whose hidden gap the ledger's own test detects on a held-out row.", ""]
    keys = ("ledger_false_alarm_rate", "attribution_false_alarm_rate", "top1_rate", "group_rate", "parameter_rate",
            "setup_rate", "two_effects_one_named_rate", "mean_shrink")
    for scene, r in results.items():
        cfg = r["config"]
        lines += [f"## {scene} (preset `{r['preset']}`, device `{r['device']}`)", "",
                  f"Command: `warpdem gap selftest --scene {scene} --preset {r['preset']} --device {r['device']} "
                  f"--json selftest_{scene}.json`; wall time {r['wall_time_s']:.0f} s "
                  f"({r['diagnosis_worlds_simulated']} diagnosis worlds, {r['hidden_worlds_simulated']} hidden"
                  + (f"; {r['worlds_read_from_store']} more read from a `--store`, run earlier: the wall time is "
                     "this run's part only" if r.get("worlds_read_from_store") else "") + ").", "",
                  f"Conditions {cfg['conditions']}, held out {cfg['heldout']}; candidates: effects "
                  f"{', '.join(cfg['effects'])}; re-fits {', '.join(cfg['parameters']) or 'none'}; "
                  f"{cfg['seeds']} seeds (dt {cfg['dt']}), {cfg['replicates']} replicates (dt {cfg['hidden_dt']}), "
                  f"noise {100 * cfg['noise_cv']:g} %; {r['null_redraws']} null redraws, "
                  f"{r['detectable_effect_cases']} detectable effect cases, {r['detectable_parameter_cases']} "
                  f"detectable parameter cases, {r.get('detectable_setup_cases', 0)} detectable set-up cases.", ""]
        if cfg.get("excluded"):
            lines += ["Left out: " + "; ".join(f"`{k}` ({v})" for k, v in cfg["excluded"].items()) + ".", ""]
        lines += ["| rate | measured | target |", "|---|---|---|"]
        for k in keys:
            target = r["targets"].get(k, {}).get("target", "")
            value = r.get(k)
            lines.append(f"| {k} | {'–' if value is None else f'{value:.2f}'} | {target} |")
        cols = list(next(iter(r["confusion_matrix"].values())))
        lines += ["", "Confusion matrix (rows: hidden truth; columns: verdict):", "",
                  "| truth \\ verdict | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for truth, row in r["confusion_matrix"].items():
            lines.append(f"| {truth} | " + " | ".join(str(row[c]) for c in cols) + " |")
        lines.append("")
    return "\n".join(lines)
