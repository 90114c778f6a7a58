"""The gap report's section on the metering device's path: stage flows, physical bounds, counting noise.

For every metering condition of a diagnosis (:func:`path_section`, JSON; :func:`path_markdown`, its text):

- the **stage ledger**: the unmodified model's mass and flow at each stage of the path
  (:data:`warpdem.scenes.metering.STAGES`: the grooves' discharge at the wheel, the outlet, a tube's exit, the
  cells), per turn and as ψ against eq. 1, beside what the data measured at that stage (a stage's flow
  observable, or the cells' flow from the measured cell mass · V / ℓ of the test); the change of the simulated
  flow from the wheel to the cells says whether mass goes missing along the simulated path, the measured /
  simulated ratio at each measured stage where the measurement parts from it;
- the **bounds** of :mod:`warpdem.calibration.gap.bounds` and the measured flow against them (a flow beyond
  what any fluted wheel of the device's envelope delivers is a set-up or data question, with the values that
  would reconcile it);
- the **CVFU beside the counting CV** of the simulated and measured cell masses, and the CVFU gap split into a
  flow-level and a uniformity part.

The test's cell length and forward speed are the data's (condition columns), else the scene's defaults (the
study's set-up: 200 mm, 1 m/s), not the preset's: the preset's cells are the simulation's own.
"""

from __future__ import annotations

import math

import numpy as np

STAGE_TITLES = {"wheel": "groove discharge at the wheel", "outlet": "outlet", "tube_exit": "tube exit",
                "cells": "ground cells"}


def _stats(values) -> dict | None:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else None, "n": int(v.size)}


def _sim(seeds: list[dict], name: str) -> dict | None:
    """Mean, SD and count over the seeds of one flat result (name → (value, unit)), None if no seed has it."""
    return _stats([r[name][0] for r in seeds if name in r])


def _real(observations: dict, name: str) -> dict | None:
    o = observations.get(name)
    if o is None:
        return None
    mean, sd, n = o.stats()
    return {"mean": float(mean), "sd": None if sd is None else float(sd), "n": int(n)}


def _real_cell_mass(observations: dict) -> dict | None:
    """The measured mean cell mass [g]: its own row, else the mean of the cell rows' means."""
    own = _real(observations, "mean_cell_mass_g")
    if own is not None:
        return own
    cells = [o.stats()[0] for name, o in observations.items() if name.startswith("cell_masses_g[")]
    return {"mean": float(np.mean(cells)), "sd": None, "n": len(cells)} if cells else None


def condition_path(scene, params, condition: dict, seeds: list[dict], observations: dict) -> dict:
    """The section's content for one condition: ``params`` the simulation's resolved parameters, ``seeds`` its
    unmodified flat results, ``observations`` the measured ones by observable name."""
    from warpdem.calibration.gap.bounds import assess, cell_flow, counting_cv, cv_split, device_bounds, per_turn
    from warpdem.scenes.metering import GATE_PATH_STAGE, STAGES

    defaults = scene.params.defaults()
    setup = {k: condition.get(k, defaults[k]) for k in ("cell_length_mm", "forward_speed_m_per_s")}
    setup["from"] = {k: "data" if k in condition else "scene default: the study's set-up"
                     for k in ("cell_length_mm", "forward_speed_m_per_s")}
    b = device_bounds(params)
    n = float(params["shaft_speed_rpm"])
    real_cell = _real_cell_mass(observations)
    stages = []
    for name, mass_key, flow_key, what in STAGES:
        sim_flow = _sim(seeds, flow_key)
        real_flow, source = _real(observations, flow_key), flow_key
        if real_flow is None and name == "cells" and real_cell is not None:
            real_flow = {"mean": cell_flow(real_cell["mean"], 1e-3 * setup["cell_length_mm"],
                                           setup["forward_speed_m_per_s"]), "sd": None, "n": real_cell["n"]}
            source = "mean cell mass · V / ℓ"
        if sim_flow is None and real_flow is None:
            continue
        row = {"stage": name, "title": STAGE_TITLES[name], "path_stage": GATE_PATH_STAGE[name], "what": what,
               "sim_mass_g": _sim(seeds, mass_key), "sim_flow_g_per_s": sim_flow,
               "real_flow_g_per_s": real_flow, "real_source": source if real_flow else None}
        if sim_flow is not None:
            row["sim_g_per_turn"] = per_turn(sim_flow["mean"], n)
            row["sim_psi"] = row["sim_g_per_turn"] / b.eq1_g_per_turn
        if sim_flow is not None and real_flow is not None and sim_flow["mean"] > 0:
            row["real_over_sim"] = real_flow["mean"] / sim_flow["mean"]
        stages.append(row)
    by = {r["stage"]: r for r in stages}
    out = {"parameters": {k: params[k] for k in ("inscribed_diameter_mm", "grooves", "lead_angle_deg",
                                                 "working_length_mm", "shaft_speed_rpm", "flap_angle_deg",
                                                 "cell_length_mm", "forward_speed_m_per_s")},
           "test_setup": setup, "bounds": b.as_dict(), "stages": stages, "measured": None, "cv": None}
    wheel, cells = (by.get(k, {}).get("sim_flow_g_per_s") for k in ("wheel", "cells"))
    if wheel and cells and wheel["mean"] > 0:
        out["sim_wheel_to_cells_pct"] = 100.0 * (cells["mean"] / wheel["mean"] - 1.0)
    measured = next((r for r in reversed(stages) if r["real_flow_g_per_s"] is not None), None)
    if measured is not None:
        ref = (measured["sim_flow_g_per_s"] or {}).get("mean")
        out["measured"] = {"stage": measured["stage"], **assess(
            measured["real_flow_g_per_s"]["mean"], b, ref, setup["cell_length_mm"], setup["forward_speed_m_per_s"])}
    sim_cv, sim_cell = _sim(seeds, "cvfu_pct"), _sim(seeds, "mean_cell_mass_g")
    real_cv = _real(observations, "cvfu_pct")
    cv = {"sim_cvfu_pct": sim_cv, "sim_cell_mass_g": sim_cell, "real_cvfu_pct": real_cv,
          "real_cell_mass_g": real_cell}
    if sim_cell and sim_cell["mean"] > 0:
        cv["sim_counting_pct"] = 100.0 * counting_cv(sim_cell["mean"])
    if real_cell and real_cell["mean"] > 0:
        cv["real_counting_pct"] = 100.0 * counting_cv(real_cell["mean"])
    if sim_cv and real_cv and sim_cell and real_cell and sim_cell["mean"] > 0 and real_cell["mean"] > 0:
        cv["split"] = cv_split(sim_cv["mean"], real_cv["mean"], sim_cell["mean"], real_cell["mean"]).as_dict()
    out["cv"] = cv
    return out


def path_section(scene_name: str, preset: str, conditions: list[dict], baseline, real,
                 overrides: dict | None = None) -> dict | None:
    """JSON of the section for a diagnosis of the metering scene, None for another scene; its conditions are
    numbered from 1 in the order of ``conditions`` (the data file's, as the ledger numbers them). ``baseline``: the
    unmodified model's flat results [condition][seed] (:meth:`warpdem.calibration.gap.attribution.Runner.
    results`), ``real``: the measured :class:`~warpdem.calibration.gap.data.RealData`, ``overrides``: the
    parameters set for every run."""
    from warpdem.calibration.gap.data import condition_key
    from warpdem.scenes import metering
    from warpdem.scenes.scene import get_scene

    if scene_name != metering.NAME:  # the section is the metering device's path
        return None

    scene = get_scene(scene_name)
    out = []
    for number, (cond, seeds) in enumerate(zip(conditions, baseline), 1):
        params = scene.resolve({**cond, **(overrides or {})}, preset=preset)
        obs = {o.observable: o for o in real.for_condition(condition_key(scene_name, cond))}
        out.append({"condition": number, **condition_path(scene, params, cond, seeds, obs)})
    return {"preset": preset, "conditions": out}


def _num(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}"


def _ms(s: dict | None, digits: int = 3) -> str:
    if not s:
        return "–"
    sd = f" ± {_num(s['sd'], 2)}" if s.get("sd") is not None else ""
    return f"{_num(s['mean'], digits)}{sd} (n={s['n']})"


SETUP_ALIASES = (
    "These set-up values scale every cell mass alike, so the cell masses cannot tell them apart (one alias "
    "group). What separates them: the mass a revolution caught under the outlet in a static test (the device "
    "side — shaft speed or wheels into one strip — against the ground side — forward speed or cell length); the "
    "shaft's speed on a tachometer (shaft speed against wheels); the groove-passing frequency Z·n/60 in the strip "
    "or the outlet flow (it moves with the shaft speed, not with the number of wheels).")
"""The alias group of the set-up values that reconcile a flow no parameter can reach, and what separates them."""


def path_markdown(section: dict | None) -> list[str]:
    """The section's markdown lines ([] without a section: another scene, or a report.json written before)."""
    if not section:
        return []
    lines = ["", "## The device's path: stage flows, bounds and counting noise", "",
             "Where along the granules' path the simulated mass differs from the measured one, what the device "
             "can deliver at all, and how much of the cell-to-cell scatter is counting alone "
             "(`calibration/gap/bounds.py` defines every quantity). Simulated values are the unmodified model's "
             f"at preset `{section['preset']}` (mean ± SD over its seeds).", ""]
    for c in section["conditions"]:
        b, setup = c["bounds"], c["test_setup"]
        p = c["parameters"]
        lines += [f"### Condition {c['condition']}", "",  # numbered as in the ledger (file order)
                  f"Wheel D {p['inscribed_diameter_mm']:g} mm, Z {p['grooves']}, θ {p['lead_angle_deg']:g}°, "
                  f"L {p['working_length_mm']:g} mm at {p['shaft_speed_rpm']:g} r/min; the test's cells "
                  f"{setup['cell_length_mm']:g} mm at {setup['forward_speed_m_per_s']:g} m/s "
                  f"({setup['from']['cell_length_mm']}), the simulation's {p['cell_length_mm']:g} mm at "
                  f"{p['forward_speed_m_per_s']:g} m/s.", "",
                  "**Stage ledger** (mass and flow over the window the cells sample; per turn = flow · 60 / n; "
                  f"ψ = per turn / eq. 1 at ψ = 1, {_num(b['eq1_g_per_turn'])} g a turn):", "",
                  "| stage | path stage | sim mass [g] | sim flow [g/s] | sim per turn [g] | ψ | measured flow "
                  "[g/s] | measured / sim |", "|---|---|---|---|---|---|---|---|"]
        for r in c["stages"]:
            src = f" ({r['real_source']})" if r.get("real_source") and "·" in r["real_source"] else ""
            lines.append(f"| {r['title']} | {r['path_stage']} | {_ms(r['sim_mass_g'])} | "
                         f"{_ms(r['sim_flow_g_per_s'])} | {_num(r.get('sim_g_per_turn'))} | "
                         f"{_num(r.get('sim_psi'), 2)} | {_ms(r['real_flow_g_per_s'])}{src} | "
                         f"{_num(r.get('real_over_sim'))} |")
        if "sim_wheel_to_cells_pct" in c:
            lines += ["", f"From the wheel's discharge to the cells the simulated flow changes by "
                          f"{c['sim_wheel_to_cells_pct']:+.1f} % (a steady path loses nothing; a start-up "
                          "transient fills the flap and the fall between them)."]
        close = b["close_packed_density_kg_m3"] / b["bulk_density_kg_m3"]
        lines += ["", f"**Bounds** (γ = {b['bulk_density_kg_m3']:.0f} kg/m³; limits at close packing, × "
                      f"{close:.3f}): flute area S = {b['flute_area_cm2']:.3g} cm² (measured on the mesh); per turn "
                      f"eq. 1 at ψ = 1 {_num(b['eq1_g_per_turn'])} g ({_num(b['eq1_g_per_s'])} g/s), the whole "
                      f"annulus root–tip {_num(b['annulus_g_per_turn'])} g ({_num(b['annulus_g_per_s'])} g/s), the "
                      f"swept cylinder (tip circle {b['tip_diameter_mm']:.0f} mm × {b['working_length_mm']:.0f} mm) "
                      f"{_num(b['swept_cylinder_g_per_turn'])} g ({_num(b['swept_cylinder_g_per_s'])} g/s); the "
                      f"{b['outlet_mm'][0]:.0f} × {b['outlet_mm'][1]:.0f} mm outlet passes about "
                      f"{_num(b['outlet_capacity_g_per_s'])} g/s (Beverloo)."]
        m = c.get("measured")
        if m:
            lines += ["", f"**The measured flow against them**: {_num(m['flow_g_per_s'])} g/s at the "
                          f"{STAGE_TITLES[m['stage']]} is {_num(m['g_per_turn'])} g a turn: ψ = {_num(m['psi'])}, "
                          f"{_num(m['over_swept_cylinder'])} × the swept cylinder ({_num(m['over_swept_cylinder_close'])}"
                          f" × at close packing), {_num(m['over_outlet_capacity'], 2)} × the outlet's capacity; "
                          f"{m['level']}: {m['meaning']}; {_num(m['ratio_to_reference'])} × the {m['reference']} "
                          f"flow ({_num(m['reference_g_per_s'])} g/s)."]
            if m["setup_question"]:
                rec = m["reconcile"]
                parts = [f"a shaft at {rec['shaft_speed_rpm']:.0f} r/min",
                         f"{rec['wheels_into_one_strip']:.1f} wheels (or rows) discharging into one strip"]
                if "cell_length_mm" in rec:
                    parts.append(f"cells {rec['cell_length_mm']:.0f} mm long")
                if "forward_speed_m_per_s" in rec:
                    parts.append(f"a forward speed of {rec['forward_speed_m_per_s']:.2g} m/s")
                lines += ["", "**A set-up or data question**, not a parameter of the model: the "
                              f"{m['reference']} flow gives the measured cells with " + ", or ".join(parts) + ".",
                          "", SETUP_ALIASES]
        cv = c["cv"]
        lines += ["", "**CVFU beside counting noise** (the CV independent granule arrivals give a cell of that "
                      "mass):", "", "| | CVFU [%] | mean cell mass [g] | counting CV [%] |", "|---|---|---|---|",
                  f"| simulated | {_ms(cv['sim_cvfu_pct'])} | {_ms(cv['sim_cell_mass_g'])} | "
                  f"{_num(cv.get('sim_counting_pct'))} |",
                  f"| measured | {_ms(cv['real_cvfu_pct'])} | {_ms(cv['real_cell_mass_g'])} | "
                  f"{_num(cv.get('real_counting_pct'))} |"]
        s = cv.get("split")
        if s:
            lines += ["", f"CVFU gap {s['gap_pct']:+.2f} points = **flow level {s['flow_level_pct']:+.2f}** (the "
                          f"simulated CVFU carried to the measured cell mass, its unevenness beyond counting "
                          f"{s['sim_uniformity_pct']:.2f} % kept: {s['sim_at_real_mass_pct']:.2f} %) + **uniformity "
                          f"{s['uniformity_pct']:+.2f}** (the measured CVFU beyond counting is "
                          f"{s['real_uniformity_pct']:.2f} %)."]
        lines.append("")
    return lines
