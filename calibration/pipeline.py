"""The study's calibration and optimisation pipeline, end to end, with our own simulations.

Stages (each a set of campaigns in one SQLite store, so a killed pipeline resumes where it stopped):

1. ``rolling`` — incline scene (Table 2 inversion): a μr sweep per wall material (PA, PC, PLA), the rolling
   distance fitted against μr and inverted at the measured distance (the study's Tables 2–5).
2. ``repose`` — cylinder-lift repose scene on PA: Plackett–Burman on the 8 factors of Table 6 (+1 centre), a
   linear fit picks the 3 most significant factors; a 5-run steepest-ascent path over their Table 6 range in
   the direction of their effects (Table 9); a Box–Behnken design centred on the path run nearest the target,
   spanning its neighbours (Table 10); the quadratic surface solved for 22.57° (eq. 8); verification runs at
   the calibrated point and their one-sample t-test against 22.57° (the study: t = −1.442, t₀.₀₂₅,₄ = 2.776).
3. ``metering`` — the metering device with the calibrated contacts: structural BBD on D, Z, θ (Table 14), CVFU
   minimised (eq. 13); operating BBD on L, n, α (Table 15) with the structural optimum, CVFU minimised (eq. 15);
   then the Table 20 configuration (D 37 mm, Z 7, 63°; L 30 mm, 35 rpm, 0°) run with as many seeds as the soil
   bin had replicates and compared with the soil-bin cell masses and CVFU.

A stage whose scene is not installed is reported as skipped (with the reason) and later stages use Table 13's
contact parameters in its place. :func:`run_pipeline` writes ``report.md``, ``pipeline.json`` and plots.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import warpdem
from warpdem.calibration.audit import load_table
from warpdem.calibration.campaign import Campaign, run_campaign
from warpdem.calibration.doe import Factor
from warpdem.calibration.optimize import optimize_surface, t_test_one_sample
from warpdem.calibration.plots import campaign_plots
from warpdem.calibration.store import CampaignStore
from warpdem.engine.builder import resolve_device
from warpdem.errors import ParameterError
from warpdem.scenes import incline, metering, repose
from warpdem.scenes.incline import invert_distances, measured_rolling_distances
from warpdem.scenes.scene import get_scene

REPOSE_TARGET_DEG = 22.57
"""Measured angle of repose on PA [deg] (mean of 5 cylinder-lift tests)."""

STAGES = ("rolling", "repose", "metering")

# Table 6: the 8 Plackett-Burman factors as scene parameters (first name the scene declares is used).
TABLE6_FACTORS = (
    ("X1", ("fertilizer_poisson_ratio", "poisson_ratio"), 0.1, 0.5),
    ("X2", ("fertilizer_shear_modulus_Pa", "fertilizer_shear_modulus", "shear_modulus_Pa"), 1e6, 1e7),
    ("X3", ("pair.fertilizer.fertilizer.restitution",), 0.1, 0.7),
    ("X4", ("pair.fertilizer.fertilizer.sliding_friction",), 0.1, 0.9),
    ("X5", ("pair.fertilizer.fertilizer.rolling_friction",), 0.05, 0.55),
    ("X6", ("pair.fertilizer.PA.restitution",), 0.1, 0.7),
    ("X7", ("pair.fertilizer.PA.sliding_friction",), 0.1, 0.9),
    ("X8", ("pair.fertilizer.PA.rolling_friction",), 0.05, 0.55),
)
PAPER_SIGNIFICANT = ("X4", "X5", "X7")
"""Table 8: the study's significant factors (ff static friction, ff rolling friction, fertilizer-PA static)."""

# Tables 14 and 15 (scene parameter, low, high, integer)
STRUCTURAL = (("inscribed_diameter_mm", 34.0, 42.0, False), ("grooves", 5, 7, True), ("lead_angle_deg", 60.0, 70.0, False))
OPERATING = (("working_length_mm", 20.0, 40.0, False), ("shaft_speed_rpm", 25.0, 45.0, False), ("flap_angle_deg", -5.0, 5.0, False))
TABLE20_CONFIG = {"inscribed_diameter_mm": 37.0, "grooves": 7, "lead_angle_deg": 63.0,
                  "working_length_mm": 30.0, "shaft_speed_rpm": 35.0, "flap_angle_deg": 0.0}

# The study's numbers that the report sets beside ours (paper text, Tables 5, 12 and the optima).
PAPER = {
    "mu_r": {"PA": 0.156, "PC": 0.154, "PLA": 0.157},
    "repose_point": {"pair.fertilizer.fertilizer.sliding_friction": 0.402, "pair.fertilizer.PA.sliding_friction": 0.276,
                     "pair.fertilizer.fertilizer.rolling_friction": 0.177},
    "verification_deg": (22.10, 22.34, 22.77), "t_value": -1.442,
    "structural": {"inscribed_diameter_mm": 37, "grooves": 7, "lead_angle_deg": 63, "cvfu_pct": 7.95},
    "operating": {"working_length_mm": 31, "shaft_speed_rpm": 28, "flap_angle_deg": -1, "cvfu_pct": 10.33},
}


@dataclass(frozen=True)
class Plan:
    """How much simulation each stage spends at one preset (the scenes run at the same preset name)."""

    preset: str
    mu_r_values: tuple = tuple(round(0.10 + 0.01 * k, 2) for k in range(11))
    """Rolling friction sweep of the incline stage (the study's Table 3: 0.10 … 0.20)."""
    repose_seeds_per_row: int = 1
    repose_center_points: int = 5
    verification_runs: int = 3
    metering_seeds_per_row: int = 1
    metering_center_points: int = 5
    table20_runs: int = 5
    metering_fixed: dict = field(default_factory=dict)
    """Metering parameters set for every metering stage."""
    study_speed_fixed: dict = field(default_factory=dict)
    """Set as well for the designs whose shaft turns at the study's 25–45 rpm (operating BBD, Table 20 runs)."""


PLANS = {
    # the tiny device at 25 rpm fills its grooves and flap only after about 1.3 s (its preset turns at 90 rpm): the
    # operating and Table 20 runs start their strip at 1.4 s with 45 g, so every cell of every row receives mass
    # (measured: 0.06-0.27 g per cell at L 20 mm / 25 rpm, 0.9-1.7 g at L 40 mm / 45 rpm)
    "tiny": Plan("tiny", mu_r_values=(0.1, 0.15, 0.2), repose_center_points=1, verification_runs=2,
                 metering_center_points=1, table20_runs=2,
                 study_speed_fixed={"fertilizer_mass_g": 45.0, "sampling_start_s": 1.4}),
    "small": Plan("small", repose_center_points=3, metering_center_points=3, table20_runs=3),
    "paper": Plan("paper"),
}


def _scene(name: str):
    try:
        return get_scene(name), None
    except ParameterError as err:
        return None, f"scene {name!r} is not available ({err})"


class NoFit(Exception):
    """A design whose response is undefined for some runs: the stage is reported as skipped, with the reason."""


class Pipeline:
    """One run of the pipeline: plan, store, executor, device; each stage fills ``self.results[stage]``."""

    def __init__(self, plan: Plan, store: CampaignStore, executor=None, device=None, progress: bool = False,
                 plots_dir: Path | None = None, deadline: float | None = None):
        self.plan, self.store, self.executor, self.device = plan, store, executor, device
        self.deadline = deadline
        self.progress, self.plots_dir = progress, plots_dir
        self.results: dict = {}
        self.fits: dict = {}
        self.plots: list[str] = []

    def campaign(self, name, scene, factors, design, responses, fixed=None, seeds_per_row=1, seed=0):
        c = Campaign(name=name, scene=scene, factors=tuple(factors), design_spec=design, responses=tuple(responses),
                     preset=self.plan.preset, seeds_per_row=seeds_per_row, seed=seed, fixed=dict(fixed or {}))
        return run_campaign(c, self.store, self.executor, self.device, self.progress, deadline=self.deadline)

    def _fit(self, key, result, response, model):
        y = result.response(response)
        if not np.all(np.isfinite(y)):
            raise NoFit(f"campaign {result.campaign.name!r}: {int((~np.isfinite(y)).sum())} of {y.size} runs gave no "
                        f"finite {response} (the scene could not measure it at preset {self.plan.preset!r}), so no "
                        "surface is fitted")
        fit = result.fit(response, model)
        self.fits[key] = fit
        if self.plots_dir is not None:
            self.plots += [str(p) for p in campaign_plots(fit, self.plots_dir, prefix=key)]
        return fit

    # --- 1. rolling friction -----------------------------------------------------------------------------------

    def rolling(self) -> dict:
        scene, why = _scene(incline.NAME)
        if scene is None:
            return {"skipped": why}
        measured = measured_rolling_distances()
        mus = sorted(self.plan.mu_r_values)
        out = {}
        for m in ("PA", "PC", "PLA"):
            r = self.campaign(f"rolling-{m}", incline.NAME, [Factor("rolling_friction", mus[0], mus[-1])],
                              {"kind": "table", "rows": [[mu] for mu in mus]}, ["rolling_distance_mm"], {"material": m})
            d = r.row_means("rolling_distance_mm")
            inv = invert_distances(mus, d, measured[m])
            # the study's linear inversion, used downstream only inside the swept range (else Table 13 stays)
            used = inv["mu_r_linear"] if not inv["extrapolated"] and inv["mu_r_linear"] > 0 else None
            out[m] = {"measured_mm": measured[m], "distances_mm": d.tolist(), "mu_r": inv["mu_r_linear"], "used": used,
                      "mu_r_reciprocal_fit": inv["mu_r_reciprocal"], "r_squared": inv["r_squared"],
                      "extrapolated": inv["extrapolated"], "paper_mu_r": PAPER["mu_r"][m]}
        return {"mu_r_values": mus, "materials": out}

    def contact_params(self) -> dict:
        """Pair keys calibrated so far: μr per wall material from ``rolling``, the repose point on PA."""
        out = {}
        roll = self.results.get("rolling", {})
        for m, r in roll.get("materials", {}).items():
            if r["used"] is not None:
                out[f"pair.fertilizer.{m}.rolling_friction"] = float(r["used"])
        out.update(self.results.get("repose", {}).get("calibrated", {}))
        return out

    # --- 2. repose -------------------------------------------------------------------------------------------------

    def repose(self) -> dict:
        scene, why = _scene(repose.NAME)
        if scene is None:
            return {"skipped": why}
        # the study read its 22.57° (and its EDEM piles) with an angle tool on a side image: the chord from the
        # pile's edge to its apex, the scene's cone reading (in the study's cylinder at its verification point it
        # gives EDEM's three runs within 0.1°; the flank fit reads 4.5° more)
        response = "cone_angle_deg"
        factors, labels, left_out = [], {}, []
        for label, names, lo, hi in TABLE6_FACTORS:
            name = next((n for n in names if n.startswith("pair.") or n in scene.params), None)
            if name is None:
                left_out.append(f"{label} ({' / '.join(names)}: not a parameter of the repose scene)")
                continue
            factors.append(Factor(name, lo, hi))
            labels[name] = label
        base = {k: v for k, v in self.contact_params().items() if k not in labels}
        seeds = self.plan.repose_seeds_per_row
        pb = self.campaign("repose-pb", repose.NAME, factors, {"kind": "pb", "center_points": 1}, [response], base, seeds)
        fit = self._fit("repose_pb", pb, response, "linear")
        rows = {r.source.split("-")[0]: r for r in fit.anova()}
        stats = []
        for j, f in enumerate(factors):
            term = fit.term_names[j]
            stats.append({"factor": labels[f.name], "name": f.name, "effect": 2 * fit.coefficient(term),
                          "p": rows[term].p})
        ranked = sorted(stats, key=lambda s: (s["p"] if s["p"] is not None else 1.0, -abs(s["effect"])))
        chosen = ranked[:3]
        # steepest ascent over the chosen factors' Table 6 range, in the direction of their effects
        path_f = [next(f for f in factors if f.name == s["name"]) for s in chosen]
        start = [f.low if s["effect"] >= 0 else f.high for f, s in zip(path_f, chosen)]
        step = [(f.high - f.low) / 4 * (1 if s["effect"] >= 0 else -1) for f, s in zip(path_f, chosen)]
        centre = {f.name: f.center for f in factors if f.name not in {p.name for p in path_f}}
        sa = self.campaign("repose-path", repose.NAME, path_f, {"kind": "steepest_ascent", "start": start,
                           "path_step": step, "step_count": 5}, [response], {**base, **centre}, seeds)
        angles = sa.row_means(response)
        nat = sa.campaign.design().natural
        best = int(np.argmin(np.abs(angles - REPOSE_TARGET_DEG)))
        i = min(max(best, 1), len(angles) - 2)
        bbd_f = [Factor(f.name, float(min(nat[i - 1, j], nat[i + 1, j])), float(max(nat[i - 1, j], nat[i + 1, j])))
                 for j, f in enumerate(path_f)]
        bbd = self.campaign("repose-bbd", repose.NAME, bbd_f, {"kind": "bbd", "center_points": self.plan.repose_center_points},
                            [response], {**base, **centre}, seeds)
        sfit = self._fit("repose_bbd", bbd, response, "quadratic")
        opt = optimize_surface(sfit, bbd_f, "target", REPOSE_TARGET_DEG)
        calibrated = {f.name: float(v) for f, v in zip(bbd_f, opt.natural)}
        ver = self.campaign("repose-verification", repose.NAME, bbd_f, {"kind": "table", "rows": [list(opt.natural)]},
                            [response], {**base, **centre}, self.plan.verification_runs, seed=1000)
        runs = ver.response(response)
        try:
            tt = t_test_one_sample(runs, REPOSE_TARGET_DEG)
            ttest = {"t": tt.t, "df": tt.df, "p": tt.p, "t_critical": tt.t_critical, "significant": tt.significant}
        except ParameterError as err:  # e.g. identical runs of a deterministic scene
            ttest = {"error": str(err)}
        return {"response": response, "factors_left_out": left_out, "pb": stats, "chosen": [s["factor"] for s in chosen],
                "path": {"natural": nat.tolist(), "angle_deg": angles.tolist(), "best_run": best + 1},
                "bbd_factors": [{"name": f.name, "low": f.low, "high": f.high} for f in bbd_f],
                "bbd_r2": sfit.r2, "predicted_deg": opt.value, "calibrated": {**calibrated, **centre},
                "verification_deg": runs.tolist(), "t_test": ttest, "paper_significant": list(PAPER_SIGNIFICANT)}

    # --- 3. metering -------------------------------------------------------------------------------------------

    def metering(self) -> dict:
        scene, why = _scene(metering.NAME)
        if scene is None:
            return {"skipped": why}
        response = "cvfu_pct"
        base = {**self.plan.metering_fixed, **self.contact_params()}
        seeds, cp = self.plan.metering_seeds_per_row, self.plan.metering_center_points
        out = {}
        optimum: dict = {}
        for key, spec, study_speed in (("structural", STRUCTURAL, False), ("operating", OPERATING, True)):
            factors = [Factor(n, lo, hi, integer=integer) for n, lo, hi, integer in spec]
            # the operating design keeps the structural optimum (``optimum`` is empty before it)
            fixed = {**base, **optimum, **(self.plan.study_speed_fixed if study_speed else {})}
            r = self.campaign(f"metering-{key}", metering.NAME, factors, {"kind": "bbd", "center_points": cp}, [response],
                              fixed, seeds)
            try:
                fit = self._fit(f"metering_{key}", r, response, "quadratic")
            except NoFit as err:  # e.g. at `tiny` some rows land no fertilizer in a cell: CVFU undefined
                out[key] = {"skipped": f"{err}; the next design keeps the centre levels",
                            "cvfu_pct": r.response(response).tolist(), "paper": PAPER[key]}
                continue
            opt = optimize_surface(fit, factors, "minimize")
            # the study reports its optima in whole mm, rpm, degrees and grooves
            point = {f.name: int(round(v)) if f.integer else float(round(v)) for f, v in zip(factors, opt.natural)}
            out[key] = {"optimum": point, "predicted_cvfu_pct": opt.value, "r2": fit.r2, "paper": PAPER[key],
                        "cvfu_range_pct": [float(r.response(response).min()), float(r.response(response).max())]}
            optimum.update(point)
        out["table20"] = self.table20({**base, **self.plan.study_speed_fixed})
        return out

    def table20(self, base) -> dict:
        names = list(TABLE20_CONFIG)
        factors = [Factor(n, v - 1.0, v + 1.0, integer=(n == "grooves")) for n, v in TABLE20_CONFIG.items()]
        r = self.campaign("metering-table20", metering.NAME, factors, {"kind": "table", "rows": [[TABLE20_CONFIG[n] for n in names]]},
                          ["cvfu_pct", "mean_cell_mass_g"], base, self.plan.table20_runs, seed=2000)
        soil = load_table("table20_soilbin.csv")
        cv_real = np.array([float(s["cvfu_pct"]) for s in soil])
        cells_real = np.array([[float(s[f"grid{i}_g"]) for i in range(1, 6)] for s in soil])
        cv_sim, mass_sim = r.response("cvfu_pct"), r.response("mean_cell_mass_g")
        return {"sim_cvfu_pct": cv_sim.tolist(), "sim_mean_cell_mass_g": mass_sim.tolist(),
                "soilbin_cvfu_pct": cv_real.tolist(), "soilbin_mean_cell_mass_g": float(cells_real.mean()),
                "sim_cvfu_mean_sd": [float(cv_sim.mean()), float(cv_sim.std(ddof=1)) if cv_sim.size > 1 else math.nan],
                "soilbin_cvfu_mean_sd": [float(cv_real.mean()), float(cv_real.std(ddof=1))]}


def run_pipeline(preset: str = "tiny", device=None, out: str | Path = "calibration_run", executor=None,
                 stages=STAGES, progress: bool = False, deadline: float | None = None) -> dict:
    """Run the stages (resuming from ``out/pipeline.sqlite``), write ``out/report.md``, ``out/pipeline.json`` and
    plots under ``out/plots``; return the results dict. Past ``deadline`` (epoch seconds) the running campaign
    checkpoints and :class:`~warpdem.calibration.campaign.CampaignInterrupted` is raised (no report yet); the
    same call resumes."""
    if preset not in PLANS:
        raise ParameterError("--preset", preset, " | ".join(PLANS))
    for s in stages:
        if s not in STAGES:
            raise ParameterError("stages", s, " | ".join(STAGES))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with CampaignStore(out / "pipeline.sqlite") as store:
        p = Pipeline(PLANS[preset], store, executor, device, progress, out / "plots", deadline)
        for stage in STAGES:
            if stage in stages:
                try:
                    p.results[stage] = getattr(p, stage)()
                except NoFit as err:
                    p.results[stage] = {"skipped": str(err)}
    results = {"preset": preset, "device": str(resolve_device(device)), "warpdem_version": warpdem.__version__,
               "wall_time_s": time.perf_counter() - t0, "stages": p.results, "plots": p.plots}
    (out / "pipeline.json").write_text(json.dumps(results, indent=2, default=float), encoding="utf-8")
    (out / "report.md").write_text(report_markdown(results, p.fits, out), encoding="utf-8")
    return results


# --- report ----------------------------------------------------------------------------------------------------


def _f(x, digits=4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}" if isinstance(x, (float, np.floating)) else str(x)


def report_markdown(results: dict, fits: dict, out: Path) -> str:
    """The report: each stage's numbers beside the study's, ANOVA tables, plots."""
    st = results["stages"]
    L = [f"# warpdem calibrate paper — preset `{results['preset']}`", "",
         f"device {results['device']}, warpdem {results['warpdem_version']}, wall time {results['wall_time_s']:.1f} s. "
         "Every campaign is stored in `pipeline.sqlite` (re-running resumes).", ""]
    if "rolling" in st:
        r = st["rolling"]
        if not _heading(L, "1. Rolling friction (incline, Table 2 → Table 5)", r):
            L += [f"μr swept over {r['mu_r_values']}; linear fit d = a + b μr inverted at the measured distance "
                  "(the study's method); the reciprocal fit d = a + b/μr beside it. An inversion outside the swept "
                  "distances is not used downstream (Table 13's μr stays)"
                  + (" — at `tiny` the incline releases from 10 mm, not the study's 100 mm, so it cannot match Table 2."
                     if results["preset"] == "tiny" else "."), "",
                  "| material | Table 2 [mm] | simulated d [mm] per μr | μr ours (linear) | μr ours (a+b/μr) | R² | μr study (Table 5) |",
                  "|---|---|---|---|---|---|---|"]
            for m, x in r["materials"].items():
                L.append(f"| {m} | {x['measured_mm']} | {', '.join(f'{d:.1f}' for d in x['distances_mm'])} | {_f(x['mu_r'])}"
                         f"{' (extrapolated)' if x['extrapolated'] else ''} | {_f(x['mu_r_reciprocal_fit'])} | {_f(x['r_squared'])} | {x['paper_mu_r']} |")
            L.append("")
    if "repose" in st:
        r = st["repose"]
        if not _heading(L, "2. Angle of repose (PB → steepest ascent → BBD → 22.57° → verification)", r,
                        " Later stages use Table 13's fertilizer contacts."):
            if r.get("response") == "cone_angle_deg":
                L += ["Response: `cone_angle_deg`, the cone reading (atan of the pile's height over its base radius: "
                      "the chord the study's angle tool drew on a side image).", ""]
            if r["factors_left_out"]:
                L += ["Left out of the PB design: " + "; ".join(r["factors_left_out"]), ""]
            L += ["| factor | effect [deg] | p |", "|---|---|---|"]
            L += [f"| {s['factor']} {s['name']} | {_f(s['effect'])} | {_f(s['p'])} |" for s in r["pb"]]
            L += ["", f"Most significant: {', '.join(r['chosen'])} (study, Table 8: {', '.join(r['paper_significant'])}).", "",
                  "Steepest-ascent path (Table 9): " + "; ".join(f"run {k + 1}: {a:.2f}°" for k, a in enumerate(r["path"]["angle_deg"]))
                  + f"; nearest the target: run {r['path']['best_run']}.", ""]
            L += _fit_section(fits.get("repose_bbd"), "Box–Behnken on the angle of repose (Table 11 / eq. 8)")
            L += ["| calibrated parameter | ours | study |", "|---|---|---|"]
            for k, v in r["calibrated"].items():
                L.append(f"| {k} | {_f(v)} | {_f(PAPER['repose_point'].get(k))} |")
            tt = r["t_test"]
            L += ["", f"Predicted angle at the calibrated point {_f(r['predicted_deg'])}°. Verification runs: "
                  f"{', '.join(f'{a:.2f}' for a in r['verification_deg'])}° (study: {', '.join(map(str, PAPER['verification_deg']))}°); "
                  + (f"t = {tt['t']:.3f}, t crit = {tt['t_critical']:.3f} ({'differs' if tt['significant'] else 'no significant difference'} "
                     f"from 22.57°; study t = {PAPER['t_value']})." if "t" in tt else f"t-test: {tt['error']}."), ""]
    if "metering" in st:
        r = st["metering"]
        if not _heading(L, "3. Metering device (structural and operating BBDs, Table 20)", r):
            for key, title in (("structural", "Structural BBD (Tables 16–17, eq. 13)"), ("operating", "Operating BBD (Tables 18–19, eq. 15)")):
                x = r[key]
                if _heading(L, title, x, level=3):
                    continue
                L += _fit_section(fits.get(f"metering_{key}"), "ANOVA")
                L += ["| | " + " | ".join(x["optimum"]) + " | CVFU [%] |", "|---" * (len(x["optimum"]) + 2) + "|",
                      "| ours | " + " | ".join(_f(v) for v in x["optimum"].values()) + f" | {_f(x['predicted_cvfu_pct'])} (predicted) |",
                      "| study | " + " | ".join(_f(x["paper"][k]) for k in x["optimum"]) + f" | {x['paper']['cvfu_pct']} (predicted) |", ""]
            t = r["table20"]
            L += ["Table 20 configuration (D 37 mm, Z 7, 63°; L 30 mm, 35 rpm, 0°):", "",
                  "| | CVFU mean ± SD [%] | runs | mean cell mass [g] |", "|---|---|---|---|",
                  f"| ours (simulated) | {t['sim_cvfu_mean_sd'][0]:.2f} ± {_f(t['sim_cvfu_mean_sd'][1], 3)} | {len(t['sim_cvfu_pct'])} | "
                  f"{np.mean(t['sim_mean_cell_mass_g']):.2f} |",
                  f"| soil bin (Table 20) | {t['soilbin_cvfu_mean_sd'][0]:.2f} ± {t['soilbin_cvfu_mean_sd'][1]:.2f} | "
                  f"{len(t['soilbin_cvfu_pct'])} | {t['soilbin_mean_cell_mass_g']:.2f} |", "",
                  "At presets below `paper` the metering scene uses shorter cells and less fertilizer, so cell masses "
                  "are not comparable with the soil bin's; CVFU is.", ""]
    if results["plots"]:
        L += ["## Plots", ""] + [f"![{Path(p).stem}]({Path(p).relative_to(out).as_posix()})" for p in results["plots"]] + [""]
    return "\n".join(L)


def _heading(lines: list, title: str, stage: dict, note: str = "", level: int = 2) -> bool:
    """Append a stage's heading (and its skip reason); True when the stage was skipped."""
    lines += [f"{'#' * level} {title}", ""]
    if "skipped" in stage:
        lines += [f"Skipped: {stage['skipped']}.{note}", ""]
    return "skipped" in stage


def _fit_section(fit, title) -> list[str]:
    if fit is None:
        return []
    return [f"### {title}", "", "```", fit.report(), "```", ""]
