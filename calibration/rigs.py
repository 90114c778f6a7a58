"""The study's three calibration rigs at the study's parameters, each against the study's measurement and its
EDEM result where one is printed: ``warpdem calibrate rigs [--preset P] [--device D] [--out DIR] [--seeds N]``
writes ``DIR/rigs.md``, ``DIR/rigs.json`` and one plot per rig.

- **drop** (paper eq. 7, Fig. 8): e = √(l₂ / l₁) of a granule dropped on a plate of PA, PC, PLA and of
  fertilizer, against the restitution the simulation was given (Table 13; target: within 1 %).
- **incline** (Fig. 9, Tables 2–5): the rolling distance at Table 5's μr and Table 13's μs against Table 2, under
  every reading of "released from a position 100 mm above the horizontal plate"
  (:data:`warpdem.scenes.incline.RELEASE_READINGS`), and the study's own inversion (μr swept over 0.10–0.20 as in
  Table 3, a straight line fitted, Table 2 substituted) against Table 5 (targets: within 5 %). Beside the
  simulation, :func:`incline_readings` gives the closed form (which the simulation matches to ~0.3 %) at
  Table 13's μs and at a μs at which the granule rolls, and the release height that would reproduce Table 2.
- **repose** (Fig. 10 and the text after Fig. 11): the angle at Table 13's parameters and at the study's
  verification point (Table 12's 0.402 / 0.276 / 0.177 with the Plackett–Burman centre values for the rest: G
  5.5 MPa, e 0.4 / 0.4, fertilizer–PA μr 0.3) against the measured 22.57° and the EDEM verification runs
  22.10, 22.34, 22.77° (target: within 1.5°).

Every number is a mean over ``seeds`` (one world per seed in one batch of worlds) with its sample SD (the
"seed spread"); the relative error is (simulation − study) / study. A single sphere on planes is deterministic,
so the drop and incline spreads are 0 by construction. :func:`repose_factors` measures what moves the angle
(stiffness, rolling law, lift speed, cylinder size and fill, the parameter set) over ≥ 3 seeds, batch by batch,
and is the GPU command for stiffness_scale 1 (``warpdem calibrate rigs --variants all --device cuda:0``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import warp as wp

from warpdem.calibration.gap.effects import build_with_effects
from warpdem.calibration.pipeline import PAPER, REPOSE_TARGET_DEG
from warpdem.calibration.plots import _pyplot, _save
from warpdem.errors import ParameterError
from warpdem.io.provenance import provenance
from warpdem.scenes import drop, incline, repose
from warpdem.scenes.incline import (PAPER_TABLE5, RELEASE_READINGS, SWEEP_MU_R, centre_descent, invert_distances,
                                    measured_rolling_distances, rolling_distance_closed_form)
from warpdem.scenes.materials import FERTILIZER, MACHINE_MATERIALS, MATERIALS, pair_defaults
from warpdem.scenes.measure import cone_reading_deg
from warpdem.scenes.params import did_you_mean
from warpdem.scenes.progress import Progress
from warpdem.scenes.run import advance

DOE_SHEAR_MODULUS = 5.5e6
"""Fertilizer shear modulus of the study's repose DOE and verification runs [Pa] (Table 6 centre, text)."""
DOE_POISSON_RATIO = 0.3
"""Fertilizer Poisson ratio of the study's repose DOE and verification runs [-] (Table 6 centre, text)."""
STUDY_CYLINDER = {"cylinder_diameter_mm": 100.0, "cylinder_height_mm": 200.0, "cylinder_segments": 64,
                  "fill_mass_g": 1000.0, "fill_rate_g_per_s": 2000.0}
"""The study's cylinder-lift rig (its Fig. 10 text): 100 mm bore, 200 mm tall, ~60 % full with 1000 g poured in
at 2000 g/s."""
VERIFICATION_POINT = {
    **PAPER["repose_point"],
    # the Plackett-Burman centre values the study kept for the non-significant factors (text after Fig. 11)
    "pair.fertilizer.fertilizer.restitution": 0.4,
    "pair.fertilizer.PA.restitution": 0.4,
    "pair.fertilizer.PA.rolling_friction": 0.3,
}
"""Parameters of the study's three EDEM verification runs of the angle of repose (22.10, 22.34, 22.77°)."""
REPOSE_TOLERANCE_DEG = 1.5
INCLINE_TOLERANCE = 0.05
DROP_TOLERANCE = 0.01


def doe_stiffness_scale() -> float:
    """stiffness_scale of the repose scene that gives the study's DOE fertilizer stiffness: E = 2 G (1 + ν) with
    G 5.5 MPa and ν 0.3 (14.3 MPa), over Table 13's 98 MPa (0.146; our ν stays Table 13's 0.314, which the
    Plackett–Burman design found insignificant)."""
    return 2.0 * DOE_SHEAR_MODULUS * (1.0 + DOE_POISSON_RATIO) / MATERIALS[FERTILIZER].E


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    return {"mean": float(v.mean()) if v.size else math.nan,
            "sd": float(v.std(ddof=1)) if v.size > 1 else math.nan, "n": int(v.size), "values": v.tolist()}


def _angle_stats(angles, cones) -> dict:
    """A repose row's seed statistics of both readings and the flank fit's error and target check."""
    angle = _stats(angles)
    return {"angle_deg": angle, "cone_angle_deg": _stats(cones), "error_deg": angle["mean"] - REPOSE_TARGET_DEG,
            "within_target": bool(abs(angle["mean"] - REPOSE_TARGET_DEG) <= REPOSE_TOLERANCE_DEG)}


def _check_seeds(seeds) -> list[int]:
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ParameterError("seeds", seeds, "at least one seed")
    return seeds


# --- drop ------------------------------------------------------------------------------------------------------

DROP_MATERIALS = ("fertilizer", "PA", "PC", "PLA")


def _advance(sim, label: str, log) -> None:
    """Run a rig's batch, with a progress bar on stderr (compiling kernels, then the time left) when it logs."""
    bar = Progress(label, enabled=log is not None)
    try:
        advance(sim, progress=bar)
        bar(1.0)
    finally:
        bar.close()


def drop_rig(preset: str = "small", device=None, seeds=(0, 1, 2), log=None) -> dict:
    """Restitution from the rebound height on each plate material, one batch of worlds (material × seed);
    ``log``: a function for progress lines (None: silent)."""
    seeds = _check_seeds(seeds)
    worlds = [drop.SCENE.resolve({"material": m}, (), preset) for m in DROP_MATERIALS for _ in seeds]
    if log:
        log(f"drop rig: {len(DROP_MATERIALS)} plates x {len(seeds)} seeds, one batch of {len(worlds)} worlds")
    sim = drop.SCENE.build(worlds, seeds * len(DROP_MATERIALS), device)
    _advance(sim, "drop rig", log)
    results = drop.SCENE.measure(sim)
    rows = []
    for i, m in enumerate(DROP_MATERIALS):
        mine = results[i * len(seeds):(i + 1) * len(seeds)]
        study = pair_defaults(FERTILIZER, m)["restitution"]
        s = _stats([r["restitution"].value for r in mine])
        rows.append(dict(material=m, study=study, sim=s, relative_error=(s["mean"] - study) / study,
                         within_target=abs(s["mean"] - study) <= DROP_TOLERANCE * study))
    return {"rig": drop.NAME, "preset": preset, "drop_height_mm": worlds[0]["drop_height_mm"], "seeds": seeds,
            "tolerance": DROP_TOLERANCE, "rows": rows}


# --- incline ---------------------------------------------------------------------------------------------------


def _release_height_for(measured_mm: float, mu_r: float, mu_s: float, radius: float, incline_deg: float,
                        descent_of) -> float:
    """Release height [mm] (as read by ``descent_of(h_mm)`` -> centre descent [m]) whose closed-form distance
    equals ``measured_mm``, by bisection on 5–1000 mm (distance grows with the height); NaN if none."""
    def excess(h_mm):
        d = rolling_distance_closed_form(descent_of(h_mm), radius, mu_r, mu_s, incline_deg)["distance"]
        return 1e3 * d - measured_mm

    lo, hi = 5.0, 1000.0
    if not (excess(lo) < 0.0 < excess(hi)):
        return math.nan
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) < 0.0 else (lo, mid)
    return 0.5 * (lo + hi)


ROLLING_MU_S = 1.0
"""A fertilizer–plate μs at which the granule rolls without slip everywhere on the rig (the study ran its
rolling-test simulations before it calibrated μs; Table 13's μs came later, from the repose tests)."""


def incline_readings(preset: str = "small") -> list[dict]:
    """Closed form of every (release reading, μs choice, material) at Table 5's μr: distance against Table 2 and
    the release height that would reproduce Table 2 (the simulation matches the closed form to ~0.3 %,
    tests/test_scene_incline.py)."""
    measured = measured_rolling_distances()
    rows = []
    for reading in RELEASE_READINGS:
        for mu_s_label in ("table13", "rolls"):
            for m in MACHINE_MATERIALS:
                p = incline.SCENE.resolve({"material": m, "release_reading": reading}, (), preset)
                r = 0.5e-3 * p["particle_diameter_mm"]
                mu_s = pair_defaults(FERTILIZER, m)["sliding_friction"] if mu_s_label == "table13" else ROLLING_MU_S
                cf = rolling_distance_closed_form(centre_descent(p), r, PAPER_TABLE5[m], mu_s, p["incline_deg"])

                def descent_of(h_mm, m=m, reading=reading):
                    return centre_descent(incline.SCENE.resolve({"material": m, "release_reading": reading,
                                                         "release_height_mm": h_mm}, (), preset))

                rows.append(dict(reading=reading, mu_s_choice=mu_s_label, mu_s=mu_s, material=m,
                                 release_height_mm=p["release_height_mm"], distance_mm=1e3 * cf["distance"],
                                 study_mm=measured[m], relative_error=1e3 * cf["distance"] / measured[m] - 1.0,
                                 slides_on_incline=bool(cf["slides"]),
                                 height_for_table2_mm=_release_height_for(measured[m], PAPER_TABLE5[m], mu_s, r,
                                                                          p["incline_deg"], descent_of)))
    return rows


def incline_rig(preset: str = "small", device=None, seeds=(0, 1, 2), readings=None, log=None) -> dict:
    """One batch: every reading × material × seed at Table 5's μr (Table 13 defaults), and the study's μr sweep
    (Table 3's 0.10–0.20) of every reading × material, inverted as the study did (Tables 4–5); ``log``: a
    function for progress lines (None: silent)."""
    seeds = _check_seeds(seeds)
    readings = list(RELEASE_READINGS if readings is None else readings)
    measured = measured_rolling_distances()
    keys, worlds, world_seeds = [], [], []
    for reading in readings:
        for m in MACHINE_MATERIALS:
            for seed in seeds:
                keys.append(("study", reading, m, PAPER_TABLE5[m]))
                worlds.append(incline.SCENE.resolve({"material": m, "release_reading": reading}, (), preset))
                world_seeds.append(seed)
            for mu in SWEEP_MU_R:
                keys.append(("sweep", reading, m, mu))
                worlds.append(incline.SCENE.resolve({"material": m, "release_reading": reading, "rolling_friction": mu},
                                            (), preset))
                world_seeds.append(seeds[0])
    if log:
        log(f"incline rig: {len(readings)} readings x {len(MACHINE_MATERIALS)} plates (seeds and the μr sweep), one "
            f"batch of {len(worlds)} worlds")
    sim = incline.SCENE.build(worlds, world_seeds, device)
    _advance(sim, "incline rig", log)
    results = incline.SCENE.measure(sim)
    distance = [r["rolling_distance_mm"].value for r in results]
    rows = []
    for reading in readings:
        for m in MACHINE_MATERIALS:
            at = [d for k, d in zip(keys, distance) if k[:3] == ("study", reading, m)]
            sweep = [(k[3], d) for k, d in zip(keys, distance) if k[:3] == ("sweep", reading, m)]
            s = _stats(at)
            inv = invert_distances([x for x, _ in sweep], [d for _, d in sweep], measured[m])
            rows.append(dict(reading=reading, material=m, mu_r=PAPER_TABLE5[m], study_mm=measured[m], sim_mm=s,
                             relative_error=s["mean"] / measured[m] - 1.0,
                             inverted_mu_r=inv["mu_r_linear"], study_mu_r=PAPER_TABLE5[m],
                             mu_r_relative_error=inv["mu_r_linear"] / PAPER_TABLE5[m] - 1.0,
                             sweep=[dict(mu_r=x, distance_mm=d) for x, d in sweep], inversion=inv))
    for row in rows:
        row["within_target"] = bool(abs(row["relative_error"]) <= INCLINE_TOLERANCE
                                    and abs(row["mu_r_relative_error"]) <= INCLINE_TOLERANCE and row["inversion"]["monotonic"])
    return {"rig": incline.NAME, "preset": preset, "seeds": seeds, "tolerance": INCLINE_TOLERANCE, "rows": rows,
            "closed_form": incline_readings(preset)}


# --- repose ----------------------------------------------------------------------------------------------------

REPOSE_VARIANTS = {
    # name: (what it is, scene values; stiffness_scale and rolling_model split batches)
    "table13": ("Table 13 parameters, the preset's rig", {}),
    "verification": ("the study's verification point (Table 12 PA row + Table 6 centre values)", VERIFICATION_POINT),
    "table13_doe_stiffness": ("Table 13, fertilizer E at the DOE's G 5.5 MPa", {"stiffness_scale": "doe"}),
    "verification_doe_stiffness": ("verification point at the DOE's G 5.5 MPa, EPSD rolling law",
                                   {**VERIFICATION_POINT, "stiffness_scale": "doe"}),
    "verification_edem": ("verification point at the DOE's G 5.5 MPa with EDEM's standard rolling law",
                          {**VERIFICATION_POINT, "stiffness_scale": "doe", "rolling_model": "standard"}),
    "table13_stiffness_1": ("Table 13 at Table 13's stiffness (98 MPa)", {"stiffness_scale": 1.0}),
    "standard_rolling": ("Table 13, EDEM's standard rolling law instead of EPSD", {"rolling_model": "standard"}),
    "lift_8mm_per_s": ("Table 13, lift at 500 mm/min (half the study's)", {"lift_speed_mm_per_s": 500.0 / 60.0}),
    "lift_50mm_per_s": ("Table 13, lift at 3000 mm/min (3x the study's)", {"lift_speed_mm_per_s": 50.0}),
    "half_fill": ("Table 13, half the preset's fill mass", {"fill_mass_fraction": 0.5}),
    "paper_cylinder": ("Table 13 in the study's cylinder: 100 x 200 mm, 1000 g at 2000 g/s", STUDY_CYLINDER),
    "verification_paper_cylinder": ("the study's verification point in its cylinder: 100 x 200 mm, 1000 g",
                                    {**VERIFICATION_POINT, **STUDY_CYLINDER}),
    # the study's granules: sphericity 0.97 (its section 2.1); a two-sphere clump of aspect ratio 1.36 has it
    "clumps_sphericity": ("Table 13, two-sphere clumps of the study's sphericity 0.97 (aspect ratio 1.36)",
                          {"effects": {"particle_shape": {"aspect_ratio": 1.36}}}),
    "clumps_1_6": ("Table 13, two-sphere clumps of aspect ratio 1.6 (sphericity 0.92, the prior's top)",
                   {"effects": {"particle_shape": {"aspect_ratio": 1.6}}}),
}
"""The repose variants that :func:`repose_factors` can measure; ``fill_mass_fraction`` scales the preset's
fill mass, ``stiffness_scale`` "doe" is :func:`doe_stiffness_scale`; ``effects`` switches a gap effect on
(:func:`warpdem.calibration.gap.effects.build_with_effects`), the granule shape here."""
RIG_VARIANTS = ("table13", "verification", "verification_doe_stiffness", "verification_edem")
"""The repose variants of the rig report (``warpdem calibrate rigs``)."""


def _variant_values(name: str, preset: str) -> dict:
    if name not in REPOSE_VARIANTS:
        raise ParameterError("variant", name, ", ".join(REPOSE_VARIANTS), did_you_mean(name, REPOSE_VARIANTS))
    values = dict(REPOSE_VARIANTS[name][1])
    values.pop("effects", None)
    if values.get("stiffness_scale") == "doe":
        values["stiffness_scale"] = doe_stiffness_scale()
    if "fill_mass_fraction" in values:
        values["fill_mass_g"] = values.pop("fill_mass_fraction") * repose.SCENE.resolve({}, (), preset)["fill_mass_g"]
    return values


def plan_repose_batches(variants, preset: str = "small") -> tuple[dict, list[tuple[tuple, list[str]]]]:
    """The resolved scene parameters of every variant and the batches they run in: neighbours in ``variants``
    that share (stiffness_scale, rolling_model) form one batch (those must be equal within a batch)."""
    variants = list(variants)
    if not variants or len(set(variants)) != len(variants):
        raise ParameterError("variants", variants, "one or more distinct names of " + ", ".join(REPOSE_VARIANTS))
    worlds_of = {name: repose.SCENE.resolve(_variant_values(name, preset), (), preset) for name in variants}
    batches: list[tuple[tuple, list[str]]] = []
    for name, p in worlds_of.items():
        key = (p["stiffness_scale"], p["rolling_model"])
        if batches and batches[-1][0] == key:
            batches[-1][1].append(name)
        else:
            batches.append((key, [name]))
    return worlds_of, batches


def repose_factors(variants=tuple(REPOSE_VARIANTS), preset: str = "small", device=None, seeds=(0, 1, 2),
                   json_path=None, log=print, command: str | None = None) -> dict:
    """Angle of repose of every variant over ``seeds``; neighbours in ``variants`` that share stiffness and
    rolling law run as one batch of worlds (variant × seed), batches in the order of ``variants``. With ``json_path`` the result is rewritten after every batch, so a run cut
    short keeps the batches it finished. Each row: ``angle_deg`` (flank fit, :func:`repose_angle`) and
    ``cone_angle_deg`` (atan of pile height over base radius, a silhouette-like reading) as seed statistics,
    the error against 22.57°, the batch's dt and wall time."""
    seeds = _check_seeds(seeds)
    worlds_of, batches = plan_repose_batches(variants, preset)
    out = {"rig": repose.NAME, "preset": preset, "seeds": seeds, "target_deg": REPOSE_TARGET_DEG,
           "edem_verification_deg": list(PAPER["verification_deg"]), "tolerance_deg": REPOSE_TOLERANCE_DEG,
           "device": None, "wall_time_s": 0.0, "rows": []}
    if command:
        out.update(provenance(command))
    for (scale, law), names in batches:
        t0 = time.perf_counter()
        worlds = [worlds_of[n] for n in names for _ in seeds]
        shapes = [REPOSE_VARIANTS[n][1].get("effects") for n in names for _ in seeds]
        if log:
            log(f"repose batch stiffness_scale {scale:.4g}, {law}: {', '.join(names)} x {len(seeds)} seeds, "
                f"{len(worlds)} worlds")
        sim = build_with_effects(repose.SCENE, worlds, seeds * len(names), device, shapes)
        _advance(sim, "repose rig", log)
        results = repose.SCENE.measure(sim)
        wall = time.perf_counter() - t0
        out["device"] = str(sim.model.device)
        out["wall_time_s"] += wall
        for i, name in enumerate(names):
            mine = results[i * len(seeds):(i + 1) * len(seeds)]
            stats = _angle_stats([r["repose_angle_deg"].value for r in mine],
                                 [cone_reading_deg(r["pile_height_mm"].value, r["pile_radius_mm"].value) for r in mine])
            out["rows"].append(dict(
                variant=name, description=REPOSE_VARIANTS[name][0], stiffness_scale=scale, rolling_model=law,
                lift_speed_mm_per_s=worlds_of[name]["lift_speed_mm_per_s"],
                cylinder_mm=[worlds_of[name]["cylinder_diameter_mm"], worlds_of[name]["cylinder_height_mm"]],
                fill_mass_g=worlds_of[name]["fill_mass_g"], effects=REPOSE_VARIANTS[name][1].get("effects"),
                **stats,
                failed_seeds=_failures(seeds, mine),
                settled=all(bool(r["settled"].value) for r in mine),
                particles_in_cylinder=max(int(r["particles_in_cylinder"].value) for r in mine),
                dt_s=sim.solver.dt, batch_wall_s=wall))
        if log:
            log(f"repose batch done in {wall:.0f} s")
            for row in out["rows"][-len(names):]:
                for f in row["failed_seeds"]:
                    log(f"  {row['variant']}, seed {f['seed']}: {f['reason']}")
                if row["failed_seeds"]:
                    log(f"  {row['variant']}: {len(row['failed_seeds'])} of {len(seeds)} seeds gave no angle; its "
                        f"statistics pool the {len(seeds) - len(row['failed_seeds'])} measured")
        if json_path:
            Path(json_path).write_text(json.dumps(out, indent=2))
    return out


def _failures(seeds, results) -> list[dict]:
    """The seeds of a repose row whose angle could not be measured, each with the scene's reason."""
    out = []
    for seed, r in zip(seeds, results):
        angle = r["repose_angle_deg"].value
        if angle is None or not math.isfinite(angle):
            reason = r["measurement_failure"].value if "measurement_failure" in r else None
            out.append({"seed": int(seed), "reason": reason or "no angle of repose (reason not recorded)"})
    return out


def merge_repose_factors(parts: list[dict]) -> dict:
    """One repose factor study from runs of the same variants over disjoint seeds (``--first-seed``, one run a
    process or machine): each variant's angles pooled over every part's seeds and its statistics recomputed.
    The parts must share the preset and, variant by variant, every setting (stiffness, rolling law, time step)."""
    if len(parts) < 2:
        raise ParameterError("--merge", len(parts), "two or more repose_factors.json files of one study")
    first, seeds = parts[0], []
    names = [r["variant"] for r in first.get("rows", [])]
    for k, part in enumerate(parts):
        if part.get("rig") != repose.NAME or not part.get("rows"):
            raise ParameterError("--merge", f"file {k + 1}", "a repose_factors.json of warpdem calibrate rigs "
                                 "--variants")
        if part["preset"] != first["preset"] or [r["variant"] for r in part["rows"]] != names:
            raise ParameterError("--merge", f"file {k + 1}", f"the preset ({first['preset']}) and the variants "
                                 f"({', '.join(names)}) of file 1")
        overlap = sorted(set(part["seeds"]) & set(seeds))
        if overlap:
            raise ParameterError("--merge", f"file {k + 1}", f"seeds no other file ran (seed {overlap[0]} twice)")
        seeds += part["seeds"]
    devices = sorted({str(p["device"]) for p in parts})
    out = {**first, "seeds": seeds, "device": "+".join(devices), "wall_time_s": sum(p["wall_time_s"] for p in parts),
           "merged_from": [p.get("command") for p in parts], "rows": []}
    same = ("stiffness_scale", "rolling_model", "lift_speed_mm_per_s", "cylinder_mm", "fill_mass_g", "effects", "dt_s")
    for i, name in enumerate(names):
        rows = [p["rows"][i] for p in parts]
        for key in same:
            if any(r[key] != rows[0][key] for r in rows):
                raise ParameterError("--merge", f"{name}.{key}", f"the same in every file ({rows[0][key]} in file 1)")
        stats = _angle_stats([v for r in rows for v in r["angle_deg"]["values"]],
                             [v for r in rows for v in r["cone_angle_deg"]["values"]])
        out["rows"].append({**rows[0], **stats, "failed_seeds": [f for r in rows for f in r.get("failed_seeds", [])],
                            "settled": all(r["settled"] for r in rows),
                            "particles_in_cylinder": max(r["particles_in_cylinder"] for r in rows),
                            "batch_wall_s": sum(r["batch_wall_s"] for r in rows)})
    return out


# --- report ----------------------------------------------------------------------------------------------------


def run_rigs(preset: str = "small", device=None, seeds=(0, 1, 2), out="rigs_report", rigs=None, log=print,
             command: str | None = None) -> dict:
    """Every rig of ``rigs`` (names of :data:`RIGS`; None: all) at ``preset``; writes ``out/rigs.json``,
    ``out/rigs.md`` and ``out/<rig>.png`` (``command``: how the report was made, for its header)."""
    out = Path(out)
    rigs = tuple(RIGS) if rigs is None else tuple(rigs)
    for r in rigs:
        if r not in RIGS:
            raise ParameterError("rigs", r, ", ".join(RIGS), did_you_mean(r, RIGS))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = {"preset": preset, "seeds": list(seeds), "rigs": {}, **provenance(command)}
    for name, rig in RIGS.items():
        if name in rigs:
            result["rigs"][name] = rig.run(preset, device, seeds, log)
    result["device"] = str(wp.get_device(device))
    result["wall_time_s"] = time.perf_counter() - t0
    (out / "rigs.json").write_text(json.dumps(result, indent=2))
    plots = rig_plots(result, out)
    (out / "rigs.md").write_text(report_markdown(result, plots))
    return result


def _pct(x: float) -> str:
    return f"{100.0 * x:+.1f} %" if math.isfinite(x) else "—"


def _pm(s: dict, digits: int = 2) -> str:
    sd = f" ± {s['sd']:.{digits}f}" if math.isfinite(s["sd"]) else ""
    return f"{s['mean']:.{digits}f}{sd}"


def report_markdown(result: dict, plots: dict | None = None) -> str:
    """The rig report: one section per rig, the study's number, ours (mean ± seed SD), relative error, target."""
    plots = plots or {}
    rigs = result["rigs"]
    n = len(result["seeds"])
    merged = rigs.get(repose.NAME, {}).get("merged_from")
    how = (f"pooled from {len(merged)} runs over disjoint seeds: " + "; ".join(f"`{c}`" for c in merged)
           if merged else "one world per seed in one batch")
    L = [f"# Calibration rigs at the study's parameters ({result['preset']} preset, {result['device']})", "",
         f"Each number of ours is the mean ± sample SD over {n} seed{'s' if n != 1 else ''} ({how}); relative "
         "error = (simulation − study) / study. Made by `"
         + result.get("command", f"warpdem calibrate rigs --preset {result['preset']}")
         + f"` in {result['wall_time_s']:.0f} s" + (" of the runs' wall time together" if merged else "") + ".", ""]
    for name, rig in RIGS.items():
        if name in rigs:
            L += rig.markdown(rigs[name])
            L += [""] + ([f"![{name}]({plots[name]})", ""] if name in plots else [])
    return "\n".join(L) + "\n"


def _drop_markdown(d: dict) -> list[str]:
    L = ["## Drop test (eq. 7): restitution against the input (Table 13)", "",
         f"Drop height {d['drop_height_mm']:g} mm; target within {100 * d['tolerance']:g} %.", "",
         "| plate | study e | simulated e | relative error | within target |", "| --- | --- | --- | --- | --- |"]
    return L + [f"| {r['material']} | {r['study']:.3f} | {_pm(r['sim'], 4)} | {_pct(r['relative_error'])} | "
                f"{'yes' if r['within_target'] else 'no'} |" for r in d["rows"]]


def _incline_markdown(d: dict) -> list[str]:
    L = ["## Inclined-plane rolling test (Fig. 9): Table 2 distances and Table 5 μr", "",
         "Simulated at Table 5's μr and Table 13's μs, for every reading of the release (`release_reading`); "
         "the inversion sweeps μr 0.10–0.20 (Table 3), fits a line (Table 4) and substitutes Table 2, as the "
         f"study did. Target: both within {100 * d['tolerance']:g} %.", "",
         "| reading | material | Table 2 [mm] | simulated [mm] | error | inverted μr | Table 5 μr | error | "
         "within target |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in d["rows"]:
        mono = "" if r["inversion"]["monotonic"] else " (not monotonic: no solution)"
        L.append(f"| {r['reading']} | {r['material']} | {r['study_mm']:.2f} | {_pm(r['sim_mm'], 1)} | "
                 f"{_pct(r['relative_error'])} | {r['inverted_mu_r']:.3f}{mono} | {r['study_mu_r']:.3f} | "
                 f"{_pct(r['mu_r_relative_error'])} | {'yes' if r['within_target'] else 'no'} |")
    L += ["", "Closed form (the simulation matches it to ~0.3 %) at Table 5's μr, with Table 13's μs and with a "
          f"μs of {ROLLING_MU_S:g} at which the granule rolls; last column: the release height (same reading) "
          "that would give Table 2's distance.", "",
          "| reading | μs | material | distance [mm] | error | slides down | height for Table 2 [mm] |",
          "| --- | --- | --- | --- | --- | --- | --- |"]
    return L + [f"| {r['reading']} | {r['mu_s']:.3f} | {r['material']} | {r['distance_mm']:.1f} | "
                f"{_pct(r['relative_error'])} | {'yes' if r['slides_on_incline'] else 'no'} | "
                f"{r['height_for_table2_mm']:.1f} |" for r in d["closed_form"]]


def _repose_markdown(d: dict) -> list[str]:
    edem = _stats(d["edem_verification_deg"])
    L = ["## Angle of repose (Fig. 10): 22.57° measured, EDEM verification runs "
         + ", ".join(f"{v:g}" for v in d["edem_verification_deg"]) + "°", "",
         f"Target: within {d['tolerance_deg']:g}° of {d['target_deg']}°. Flank fit = our automatic reading "
         "(free-surface profile, robust fit per sector); cone = atan(pile height / base radius), the chord from "
         "the pile's edge to its apex, which is what a line drawn on a side image (the study's AutoCAD "
         "reading) gives for a pile whose flank is not straight.", "",
         f"| variant | stiffness scale | rolling law | flank fit [°] | cone [°] | flank − {d['target_deg']}° | "
         f"cone − {d['target_deg']}° | flank vs EDEM {_pm(edem)}° | within target (flank / cone) |",
         "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in d["rows"]:
        cone_error = r["cone_angle_deg"]["mean"] - d["target_deg"]
        cone_ok = "yes" if abs(cone_error) <= d["tolerance_deg"] else "no"
        failed = r.get("failed_seeds") or []
        seeds_note = (f" ({len(failed)} of {r['angle_deg']['n'] + len(failed)} seeds gave no angle)" if failed
                      else "")
        L.append(f"| {r['variant']}: {r['description']}{seeds_note} | {r['stiffness_scale']:.4g} | "
                 f"{r['rolling_model']} | {_pm(r['angle_deg'])} | {_pm(r['cone_angle_deg'])} | {r['error_deg']:+.2f} | "
                 f"{cone_error:+.2f} | {r['angle_deg']['mean'] - edem['mean']:+.2f} | "
                 f"{'yes' if r['within_target'] else 'no'} / {cone_ok} |")
    return L


def rig_plots(result: dict, out: Path) -> dict:
    """One PNG per rig (matplotlib, lazily; skipped without it); returns {rig: file name}."""
    try:
        plt = _pyplot()
    except ImportError:
        return {}
    files = {}
    for name, rig in RIGS.items():
        if name in result["rigs"]:
            files[name] = _save(rig.plot(result["rigs"][name], plt), plt, out / f"{name}.png").name
    return files


def _drop_plot(d: dict, plt):
    rows = d["rows"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["study"] for r in rows], 0.4, label="input (Table 13)")
    ax.bar(x + 0.2, [r["sim"]["mean"] for r in rows], 0.4, label="simulated (eq. 7)")
    ax.set_xticks(x, [r["material"] for r in rows])
    ax.set_ylabel("restitution [-]")
    ax.legend()
    return fig


def _incline_plot(d: dict, plt):
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, r in enumerate(d["rows"]):
        colour = f"C{k % 3}"
        style = {"lowest_point": "-", "centre": ":", "along_incline": "--"}.get(r["reading"], "-")
        ax.plot([s["mu_r"] for s in r["sweep"]], [s["distance_mm"] for s in r["sweep"]], style, color=colour,
                label=f"{r['material']} ({r['reading']})")
        ax.plot([r["study_mu_r"]], [r["study_mm"]], "o", color=colour)
    ax.set_xlabel("rolling friction μr [-] (dots: Table 5 μr, Table 2 distance)")
    ax.set_ylabel("rolling distance [mm]")
    ax.legend(fontsize=6, ncol=2)
    return fig


def _repose_plot(d: dict, plt):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k, r in enumerate(d["rows"]):
        ax.errorbar([k], [r["angle_deg"]["mean"]], yerr=[0.0 if math.isnan(r["angle_deg"]["sd"]) else
                                                        r["angle_deg"]["sd"]], fmt="o", color="C0")
        ax.plot([k] * len(r["angle_deg"]["values"]), r["angle_deg"]["values"], ".", color="C0", alpha=0.4)
    ax.axhline(d["target_deg"], color="k", label="measured 22.57°")
    ax.axhspan(d["target_deg"] - d["tolerance_deg"], d["target_deg"] + d["tolerance_deg"], color="k", alpha=0.1)
    ax.plot([len(d["rows"]) - 0.5] * 3, d["edem_verification_deg"], "s", color="C3", label="EDEM verification")
    ax.set_xticks(range(len(d["rows"])), [r["variant"] for r in d["rows"]], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("angle of repose [°]")
    ax.legend(fontsize=7)
    return fig


@dataclass(frozen=True)
class Rig:
    """One calibration rig of the report: its runs, its section and its plot."""

    run: Callable
    """(preset, device, seeds, log) → the rig's result (JSON-ready)."""
    markdown: Callable
    """result → the lines of its section of rigs.md."""
    plot: Callable
    """(result, pyplot) → its figure."""


RIGS: dict[str, Rig] = {
    drop.NAME: Rig(drop_rig, _drop_markdown, _drop_plot),
    incline.NAME: Rig(lambda preset, device, seeds, log: incline_rig(preset, device, seeds, log=log),
                      _incline_markdown, _incline_plot),
    repose.NAME: Rig(lambda preset, device, seeds, log: repose_factors(RIG_VARIANTS, preset, device, seeds, log=log),
                     _repose_markdown, _repose_plot),
}
"""The rigs of :func:`run_rigs` (``warpdem calibrate rigs --rigs``), each the test its scene reproduces, in the
report's order."""


def _factor_report(result: dict) -> str:
    """The rig report of a repose factor study (:func:`repose_factors` or :func:`merge_repose_factors`)."""
    return report_markdown({key: result[key] for key in ("preset", "device", "seeds", "command", "wall_time_s")}
                           | {"rigs": {repose.NAME: result}})


def run_cli(args) -> int:
    """``warpdem calibrate rigs`` (arguments in :mod:`warpdem.cli.calibrate`): the rig report, or with
    ``--variants`` the repose factor study (``OUT/repose_factors.json``, rewritten after every batch)."""
    if args.seeds < 1:
        raise ParameterError("--seeds", args.seeds, "an integer ≥ 1")
    first = getattr(args, "first_seed", 0)
    if first < 0:
        raise ParameterError("--first-seed", first, "an integer ≥ 0")
    seeds = range(first, first + args.seeds)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr))
    out = Path(args.out)
    command = f"warpdem calibrate rigs --preset {args.preset} --seeds {args.seeds}" + (
        f" --first-seed {first}" if first else "") + (f" --device {args.device}" if args.device else "")
    if args.merge:
        parts = []
        for path in args.merge:
            try:
                parts.append(json.loads(Path(path).read_text()))
            except (OSError, ValueError) as e:
                raise ParameterError("--merge", path, "a readable repose_factors.json", str(e)) from None
        result = merge_repose_factors(parts)
        result["command"] = "warpdem calibrate rigs --merge " + " ".join(map(str, args.merge))
        out.mkdir(parents=True, exist_ok=True)
        (out / "repose_factors.json").write_text(json.dumps(result, indent=2))
        print(_factor_report(result))
        return 0
    if args.variants is not None:
        names = list(REPOSE_VARIANTS) if args.variants == "all" else [v.strip() for v in args.variants.split(",") if v.strip()]
        plan_repose_batches(names, args.preset)  # an unknown name fails before any run
        out.mkdir(parents=True, exist_ok=True)
        command += f" --variants {args.variants}"
        result = repose_factors(names, args.preset, args.device, seeds, out / "repose_factors.json", log, command)
        print(_factor_report(result))
        return 0
    rigs = tuple(r.strip() for r in args.rigs.split(",") if r.strip())
    result = run_rigs(args.preset, args.device, seeds, out, rigs, log, command + f" --rigs {args.rigs}")
    print(f"wall time {result['wall_time_s']:.1f} s on {result['device']}; wrote {out / 'rigs.md'}")
    return 0
