"""The withheld-effect check: synthetic "real" data made with a hidden effect, diagnosed blind.

For every effect of the preset and for a null case (no effect), at ``magnitudes`` random values inside the
effect's prior, "real" data are simulated with the effect switched on, with other seeds than the diagnosis
uses, with half its time step, and with replicate-like noise (each replicate its own seed plus a Gaussian
measurement error of relative SD ``noise_cv[observable]``). The diagnosis (attribution.run_diagnosis) then
runs without knowing the effect. The simulations of the diagnosis do not depend on the hidden data, so they
are run once and every case re-uses them.

Scores: ``confusion_matrix`` (true label × predicted label; predicted 'null' = no significant gap,
'unexplained' = a gap that no candidate shrinks), ``top1_rate`` (the top-ranked candidate is the hidden
effect, over the non-null cases whose hidden gap is detectable: some ledger row with |z| > 3),
``group_rate`` (the hidden effect is in the reported alias group), ``mean_shrink`` (mean held-out shrink R of
the top candidate over those cases), ``false_alarm_rate`` (null cases in which an effect is named).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

from warpdem.calibration.gap.attribution import sim_matrix as _matrix
from warpdem.calibration.gap.attribution import diagnose_results, measured_rows, simulate
from warpdem.calibration.gap.data import Observation, RealData, condition_key
from warpdem.calibration.gap.effects import EFFECTS
from warpdem.errors import ParameterError


@dataclass
class SelftestConfig:
    scene: str
    preset: str
    conditions: list
    heldout: list
    effects: list
    magnitudes: int = 3
    seeds: int = 5
    replicates: int = 5
    grid_points: int = 4
    dt: float | None = None
    """Time step of the diagnosis [s] (the synthetic data use dt / 2); None: the scene's own."""
    noise_cv: dict = field(default_factory=dict)
    """Relative SD of the measurement error per observable (default 0.03)."""
    observables: tuple | None = None
    bootstrap: int = 60


PRESETS = {
    # a single granule dropped on a plate at three heights, two plate materials: ~a minute on 2 CPU cores
    "tiny": SelftestConfig(
        scene="drop", preset="tiny",
        conditions=[{"drop_height_mm": 20.0, "material": "PA"}, {"drop_height_mm": 50.0, "material": "PA"},
                    {"drop_height_mm": 35.0, "material": "PLA"}],
        heldout=[2], effects=["cohesion", "ground_bounce", "air_drag"], dt=5e-6,
        noise_cv={"restitution": 0.025, "rebound_height_mm": 0.05},
        observables=("restitution", "rebound_height_mm")),
    "small": SelftestConfig(
        scene="drop", preset="small",
        conditions=[{"drop_height_mm": 20.0, "material": "PA"}, {"drop_height_mm": 100.0, "material": "PA"},
                    {"drop_height_mm": 200.0, "material": "PC"}, {"drop_height_mm": 60.0, "material": "PLA"}],
        heldout=[3], effects=["cohesion", "ground_bounce", "air_drag"], magnitudes=4, grid_points=5, dt=3e-6,
        noise_cv={"restitution": 0.02, "rebound_height_mm": 0.04},
        observables=("restitution", "rebound_height_mm"), bootstrap=100),
    "paper": SelftestConfig(
        scene="metering", preset="paper",
        conditions=[{"shaft_speed_rpm": 25.0}, {"shaft_speed_rpm": 45.0}, {"shaft_speed_rpm": 35.0,
                                                                           "flap_angle_deg": 5.0},
                    {"shaft_speed_rpm": 35.0}],
        heldout=[3], effects=["cohesion", "ground_bounce", "air_drag", "shaft_ripple", "housing_vibration",
                              "delivery_tube"], magnitudes=3, grid_points=5,
        noise_cv={"cvfu_pct": 0.08, "cell_masses_g": 0.05, "mean_cell_mass_g": 0.03,
                  "flow_harmonics_g_per_s": 0.1},
        observables=("cell_masses_g", "cvfu_pct", "mean_cell_mass_g", "flow_harmonics_g_per_s"), bootstrap=100),
}


def _noisy_real(scene_name, conditions, results_cs, rng, noise_cv, observables) -> RealData:
    """RealData from [condition][replicate] flat results plus relative Gaussian measurement noise."""
    out = RealData(source="synthetic")
    for cond, reps in zip(conditions, results_cs):
        for name, (_, unit) in reps[0].items():
            if observables is not None and name.split("[")[0] not in observables:
                continue
            vals = np.array([r[name][0] for r in reps])
            cv = noise_cv.get(name.split("[")[0], 0.03)
            vals = vals * (1.0 + cv * rng.standard_normal(len(vals)))
            o = Observation(scene_name, dict(cond), name, unit, vals.tolist())
            out.observations[o.key + " " + name] = o
    return out


def run_selftest(config: SelftestConfig | str = "tiny", device=None, seed: int = 0, progress=None) -> dict:
    """Run the withheld-effect check; returns the JSON-ready result (see the module docstring)."""
    from warpdem.scenes.base import get_scene

    cfg = PRESETS[config] if isinstance(config, str) else config
    if isinstance(config, str) and config not in PRESETS:
        raise ParameterError("preset", config, " | ".join(PRESETS))
    t0 = time.perf_counter()
    scene = get_scene(cfg.scene)
    rng = np.random.default_rng(seed)
    say = progress or (lambda msg: None)
    overrides = {"dt": cfg.dt} if cfg.dt else None

    # the diagnosis side: unmodified model and every candidate's prior grid (independent of the hidden data)
    variants, grids = [None], {}
    for name in cfg.effects:
        effect = EFFECTS[name]
        grid = effect.prior_grid(cfg.grid_points if len(effect.params) == 1 else max(cfg.grid_points, 7))
        grids[name] = (len(variants), grid)
        variants += [{name: g} for g in grid]
    seeds = list(range(cfg.seeds))
    say(f"diagnosis runs: {len(variants)} variants x {len(cfg.conditions)} conditions x {cfg.seeds} seeds")
    sweep = simulate(scene, cfg.preset, cfg.conditions, seeds, variants, device, overrides)

    # the hidden side: each case at a random magnitude, other seeds, half the step, replicate noise
    cases = []
    for name in cfg.effects + ["null"]:
        for _ in range(cfg.magnitudes):
            if name == "null":
                cases.append(("null", None))
                continue
            effect = EFFECTS[name]
            cases.append((name, {p.name: float(rng.uniform(p.lo, p.hi)) for p in effect.params}))
    hidden_variants = [None if v is None else {n: v} for n, v in cases]
    fine = {"dt": cfg.dt / 2.0} if cfg.dt else None
    rep_seeds = list(range(1000, 1000 + cfg.replicates))
    say(f"hidden runs: {len(cases)} cases x {len(cfg.conditions)} conditions x {cfg.replicates} replicates")
    hidden = simulate(scene, cfg.preset, cfg.conditions, rep_seeds, hidden_variants, device, fine)

    null_index = next(i for i, (n, _) in enumerate(cases) if n == "null")
    labels = cfg.effects + ["null"]
    predicted_labels = labels + ["unexplained"]
    confusion = {t: {p: 0 for p in predicted_labels} for t in labels}
    records = []
    obs = None if cfg.observables is None else set()
    for k, (truth, values) in enumerate(cases):
        real = _noisy_real(scene.name, cfg.conditions, hidden[k], rng, cfg.noise_cv, cfg.observables)
        if obs is not None:
            obs = {o.observable for o in real.observations.values()}
        rows = measured_rows(scene.name, cfg.conditions, real, cfg.heldout, obs)
        d = diagnose_results(rows, sweep, grids, cfg.bootstrap)
        # the hidden effect's own gap: the case against the null at the same (fine) step, in standard errors
        own = _matrix(hidden[k], rows) - _matrix(hidden[null_index], rows)
        effect_z = float(np.max(np.abs(own.mean(axis=1)) / d.se))
        pred = "null" if d.verdict == "no significant gap" else (d.best or "unexplained")
        group = next((g for g in d.alias_groups if d.best in g), [d.best]) if d.best else []
        confusion[truth][pred] += 1
        top = d.candidates[0] if d.candidates else None
        true_c = next((c for c in d.candidates if c.effect == truth), None)
        records.append({
            "truth": truth, "magnitude": values, "predicted": pred, "alias_group": group,
            "verdict": d.verdict, "detectable": effect_z > 3.0, "hidden_effect_max_z": effect_z,
            "max_abs_z": float(np.max(np.abs(d.z))),
            "top_shrink": None if top is None else _f(top.shrink),
            "top_interval": None if top is None else [_f(x) for x in top.interval],
            "true_effect_shrink": None if true_c is None else _f(true_c.shrink),
            "true_effect_recalibrated": None if true_c is None else true_c.best,
            "ranking": [{"effect": c.effect, "shrink": _f(c.shrink), "interval": [_f(x) for x in c.interval]}
                        for c in d.candidates],
        })
    scored = [r for r in records if r["truth"] != "null" and r["detectable"]]
    nulls = [r for r in records if r["truth"] == "null"]
    top1 = float(np.mean([r["predicted"] == r["truth"] for r in scored])) if scored else math.nan
    group_rate = float(np.mean([r["truth"] in r["alias_group"] or r["predicted"] == r["truth"] for r in scored])) \
        if scored else math.nan
    shrinks = [r["top_shrink"] for r in scored if r["top_shrink"] is not None and r["predicted"] != "null"]
    return {
        "preset": cfg.scene + "/" + cfg.preset,
        "confusion_matrix": confusion,
        "top1_rate": _f(top1),
        "group_rate": _f(group_rate),
        "mean_shrink": _f(float(np.mean(shrinks)) if shrinks else math.nan),
        "false_alarm_rate": _f(float(np.mean([r["predicted"] not in ("null", "unexplained") for r in nulls]))
                               if nulls else math.nan),
        "detectable_cases": len(scored),
        "wall_time_s": time.perf_counter() - t0,
        "cases": records,
        "config": {"scene": cfg.scene, "preset": cfg.preset, "conditions": cfg.conditions, "heldout": cfg.heldout,
                   "effects": cfg.effects, "seeds": cfg.seeds, "replicates": cfg.replicates, "dt": cfg.dt,
                   "noise_cv": cfg.noise_cv},
    }


def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)


def write_json(result: dict, path) -> None:
    with open(path, "w") as f:
        json.dump(result, f, indent=2)
