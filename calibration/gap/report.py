"""The gap report: ledger, localisation, ranking, alias groups, prediction — markdown, JSON and a waterfall plot.

The markdown is written for an engineer who has not seen the code: the verdict and what it means come first,
then (when the simulation is on another scale than the data) that fact with its cause, then "How to read
this" defines every term and threshold; every table says what its numbers are.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from warpdem.calibration.gap.attribution import ALIAS_CORRELATION, BOOTSTRAP, MIN_SHRINK, VERDICTS
from warpdem.calibration.gap.data import test_setup
from warpdem.calibration.gap.effects import EFFECTS
from warpdem.calibration.gap.ledger import ALPHA, NOTES
from warpdem.calibration.gap.locate import STAGES, localise
from warpdem.calibration.gap.observables import declaration, declared_scenes, scene_observables, unit_text
from warpdem.calibration.gap.path import path_markdown


def _fmt(x, digits=4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, str):
        return x
    return f"{x:.{digits}g}"


def condition_labels(conditions: list[dict]) -> list[str]:
    """Short text of each condition: the parameters that differ between conditions (all if one)."""
    varying = [k for k in sorted({k for c in conditions for k in c}) if len({str(c.get(k)) for c in conditions}) > 1]
    keys = varying or sorted({k for c in conditions for k in c})
    return [", ".join(f"{k}={c.get(k)}" for k in keys) or "default" for c in conditions]


def summary(diagnosis, conditions: list[dict], prediction: dict | None = None, catalogue: dict | None = None
            ) -> dict:
    """JSON-ready content of the report (``conditions`` in file order: condition k is ``conditions[k - 1]``);
    ``catalogue``: the candidates by name (default: the effect library)."""
    d = diagnosis
    catalogue = catalogue or EFFECTS
    labels = condition_labels(conditions)
    rows = []
    for r, (c, obs) in enumerate(d.rows.keys):
        rows.append({"condition": labels[c], "observable": obs, "unit": d.rows.units[r],
                     "role": "train" if d.rows.train[r] else "heldout",
                     "sim_mean": float(d.baseline[r]), "sim_sd": float(d.baseline_sd[r]),
                     "real_mean": float(d.rows.real_mean[r]),
                     "real_sd": None if not np.isfinite(d.rows.real_sd[r]) else float(d.rows.real_sd[r]),
                     "real_n": int(d.rows.real_n[r]), "gap": float(d.baseline[r] - d.rows.real_mean[r]),
                     "z": float(d.z[r]), "dof": float(d.dof[r]), "p": float(d.p[r]), "p_holm": float(d.p_holm[r]),
                     "significant": bool(d.significant[r]),
                     "note": NOTES[int(d.notes[r])] if d.notes is not None else "",
                     "real_sd_source": str(d.rows.sd_source[r]) if d.rows.sd_source is not None else "",
                     "real_sd_assumed": bool(d.rows.assumed[r]) if d.rows.assumed is not None else False,
                     "real_dof": None if d.rows.real_dof is None or not np.isfinite(d.rows.real_dof[r])
                     else float(d.rows.real_dof[r])})
    finite = np.where(np.isfinite(d.z), d.z, 0.0)  # a row that cannot be tested has no share
    where = localise([labels[c] for c, _ in d.rows.keys], [o for _, o in d.rows.keys], finite, d.rows.scene)
    return {
        "verdict": d.verdict, "best": d.best,
        "ledger": rows, "localisation": where,
        "ranking": [{"effect": c.name, "kind": c.kind, "title": c.title, "complexity": c.complexity,
                     "description": catalogue[c.name].description, "recalibrated": c.best,
                     "recalibrated_units": {p.name: p.unit for p in catalogue[c.name].params},
                     "prior": {p.name: [p.lo, p.hi] for p in catalogue[c.name].params},
                     "param_help": {p.name: p.help for p in catalogue[c.name].params},
                     "heldout_shrink": c.shrink, "interval_90": list(c.interval), "shrink_full_data": c.shrink_full,
                     "train_rms_z": c.train_rms_z, "heldout_rms_z": c.heldout_rms_z, "accepted": c.accepted,
                     "judged_significant_after": c.judged_significant_after, "tested": c.tested,
                     "alias_of": c.alias_of, "setting": c.setting,
                     "check_by": getattr(getattr(catalogue[c.name], "setup", None), "check_by", "")}
                    for c in d.candidates],
        "alias_groups": d.alias_groups,
        "alias_separation": d.separations,
        "producers": d.producers,
        "predicted_separation": d.predicted_separations,
        "producer_separation": d.producer_separations,
        "measurement_error": measurement_error(d),
        "in_sample": bool(d.in_sample),
        "scale_ratio": _scale_ratio(rows),
        "thresholds": {"alpha": d.alpha, "min_shrink": d.min_shrink, "alias_correlation": ALIAS_CORRELATION,
                       "scale_ratio_range": list(SCALE_RANGE)},
        "bootstrap_resamples": d.bootstrap,
        "conditions": len(conditions),
        "condition_parameters": [dict(c) for c in conditions],
        "prediction": prediction,
    }


def measurement_error(d) -> dict:
    """The measurement-error model of the ledger's rows for the report: where each observable's measured SD
    comes from, the assumed CVs with their sources, and the verdict's sensitivity to them."""
    from warpdem.calibration.gap.attribution import assumed_cvs
    from warpdem.calibration.gap.ledger import measurement_cv

    rows = d.rows
    sources = {}
    for r, (_, obs) in enumerate(rows.keys):
        name = obs.split("[")[0]
        src = str(rows.sd_source[r]) if rows.sd_source is not None else ""
        sources.setdefault(name, {}).setdefault(src, 0)
        sources[name][src] += 1
    assumed = assumed_cvs(rows)
    stated = {name: {"cv": cv, "source": measurement_cv(name, rows.scene).source if any(
        s == "stated" for s in sources.get(name, {})) else "--measurement-cv"} for name, cv in assumed.items()}
    return {"sources": sources, "assumed": stated, "critical_factor": d.critical_cv_factor,
            "sensitivity": d.sensitivity}


def _thresholds(content: dict) -> dict:
    """The report's thresholds (those of the code for a report.json written before they were stored)."""
    return {"alpha": ALPHA, "z": 3.0, "min_shrink": MIN_SHRINK, "alias_correlation": ALIAS_CORRELATION,
            "scale_ratio_range": list(SCALE_RANGE), **(content.get("thresholds") or {})}


def judged_rows(content: dict) -> str:
    """Which rows R and its rms z are over: the held-out rows, or the training rows when none is held out."""
    return "training rows" if in_sample(content) else "held-out rows"


def condition_numbers(content: dict) -> dict[str, int]:
    """Condition label → its number (from 1, in file order: the numbers ``--heldout`` takes)."""
    conds = content.get("condition_parameters")
    # a report.json without them: the ledger lists its rows condition by condition, in file order
    labels = condition_labels(conds) if conds else list(dict.fromkeys(r["condition"] for r in content["ledger"]))
    return {label: i for i, label in enumerate(labels, 1)}


WATERFALL_BARS = 8
"""Candidates the waterfall shows (the first of the ranking; the report's table lists them all)."""


def waterfall(content: dict, path) -> None:
    """Bar chart of the rms z of the judged rows: unmodified model, then with each of the first
    :data:`WATERFALL_BARS` candidates of the ranking (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    held = [r for r in content["ledger"] if r["role"] == "heldout"] or content["ledger"]
    untested = not any(r["z"] is not None and math.isfinite(r["z"]) for r in held)
    # an untestable row has no z: the bars are over the testable rows, or the relative gaps where none is
    base = _rms([r["gap"] / abs(r["real_mean"]) if untested and r["real_mean"] else r["z"] for r in held])
    shown = content["ranking"][:WATERFALL_BARS]
    names = ["unmodified"] + [c["effect"] for c in shown]
    values = [base] + [c["heldout_rms_z"] if c["heldout_rms_z"] == c["heldout_rms_z"] else 0.0 for c in shown]
    fig, ax = plt.subplots(figsize=(8, 4))
    colors = ["0.5"] + ["tab:green" if v < base else "tab:red" for v in values[1:]]
    ax.bar(range(len(values)), values, color=colors)
    for i, c in enumerate(shown, start=1):
        ax.text(i, values[i], f"R={_fmt(c['heldout_shrink'], 2)}", ha="center", va="bottom", fontsize=8)
    if not untested:
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.text(len(values) - 0.5, 1.02, "rms z of pure noise ≈ 1", ha="right", va="bottom", fontsize=8)
    ax.set_xticks(range(len(values)), names, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(("rms relative gap (untested)" if untested else "rms z") + f", {judged_rows(content)}")
    ax.set_title("Gap waterfall: how far each recalibrated candidate closes the gap"
                 + (" (not testable: relative gaps)" if untested else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def figure_lines(content: dict) -> list[str]:
    """The waterfall figure and its caption."""
    return ["", "![gap waterfall](waterfall.png)", "",
            f"*Figure (waterfall.png): rms z over the {judged_rows(content)} — grey, the unmodified model; then "
            f"one bar per candidate (the first {WATERFALL_BARS} of the ranking) at its recalibrated value, green where it lowers the rms z, red where "
            "it raises it; above each bar its R. Dashed: rms z = 1, what noise alone gives (decisions use the "
            "rows' p-values, not this line).*", ""]


SCALE_RANGE = (0.5, 2.0)
"""A median sim / real outside this range means the simulation is on another scale than the measurement."""


def _scale_ratio(ledger: list[dict]) -> float:
    """Median of sim / real over the rows where both are finite and non-zero (nan if none).

    A zero on either side says nothing about a scale (an empty cell, a granule that did not bounce): 0 / 0
    has no ratio and x / 0 or 0 / x only says the row differs, which its test already says. Such rows are left
    out, so a simulation that is exactly 0 somewhere does not raise the scale warning by itself."""
    r = [row["sim_mean"] / row["real_mean"] for row in ledger
         if math.isfinite(row["sim_mean"]) and math.isfinite(row["real_mean"]) and row["sim_mean"] != 0.0
         and row["real_mean"] != 0.0]
    return float(np.median(r)) if r else math.nan


def _rms(z) -> float:
    """rms of the finite entries of z (0 for none): an untestable row has no z."""
    z = np.asarray([x for x in z if x is not None and math.isfinite(x)], float)
    return float(np.sqrt(np.mean(z**2))) if z.size else 0.0


def off_scale(content: dict) -> float | None:
    """The median sim / real when it is outside SCALE_RANGE, else None."""
    ratio = content.get("scale_ratio", _scale_ratio(content["ledger"]))
    lo, hi = _thresholds(content)["scale_ratio_range"]
    return ratio if ratio is not None and math.isfinite(ratio) and not lo < ratio < hi else None


def in_sample(content: dict) -> bool:
    """True when no ledger row was held out (R then judged on the fitted rows)."""
    return bool(content.get("in_sample", all(r["role"] == "train" for r in content["ledger"])))


def _from_preset(settings: dict, conditions: list[dict]) -> dict:
    """Preset overrides that reach every run: not replaced by ``--set`` or by every condition."""
    over = settings.get("preset_overrides") or {}
    return {k: v for k, v in over.items()
            if k not in (settings.get("set") or {}) and not (conditions and all(k in c for c in conditions))}


def scale_warning(content: dict, scene: str, preset: str) -> list[str]:
    """The paragraph that comes before the ranking when the simulation is on another scale than the data."""
    ratio = off_scale(content)
    if ratio is None:
        return []
    setup = test_setup(scene)
    kept = _from_preset(content.get("settings") or {}, content.get("condition_parameters") or [])
    causes = [f"`{k}` = {kept[k]['value']} (scene default {kept[k]['default']})" for k in setup if k in kept]
    cause = (f"the preset `{preset}` runs " + " and ".join(causes) + ", which the data do not give, so the "
             "simulated test is not the measured one" if causes else
             f"the preset `{preset}`'s reduced model (section 0) is not the measured test")
    remedies = ([f"rerun with `--preset paper`"] if preset != "paper" else []) + (
        ["give the measured test setup (" + ", ".join(f"`{k}`" for k in setup) + ") as columns of the data"]
        if setup else [])
    return [f"**First, the scale: the simulation gives {_fmt(ratio, 2)} × the measured values** (median of "
            f"sim / real over the ledger). Cause: {cause}. A gap of this size comes from the run setup, not "
            "from an unmodelled effect, so read the ranking below only as a check of the procedure. Remedy: "
            + (" or ".join(remedies) or "check the run settings against the test") + ".", ""]


def headline(content: dict) -> list[str]:
    """The plain-language paragraph under the verdict: best effect, shrink and interval, and its caveats."""
    ranking = content["ranking"]
    t = _thresholds(content)
    if in_sample(content):
        why = ("the data hold a single condition" if content.get("conditions") == 1 else
               "no condition was given to --heldout")
        where = f"on the training rows themselves (in-sample: {why}, so R is not a test of prediction)"
    else:
        where = "on the held-out conditions"
    significant = [r for r in content["ledger"] if r["significant"]]
    out = [f"{len(significant)} of {len(content['ledger'])} compared quantities differ beyond noise "
           f"(Holm, α = {t.get('alpha', ALPHA):g}; rms z {_fmt(_rms([r['z'] for r in content['ledger']]), 3)})."]
    if content["verdict"].startswith("not testable"):
        out.append("*Not testable is no agreement*: the candidates below are ranked by how far they close the "
                   "gap, untested.")
    if ranking and significant:
        top = ranking[0]
        lo, hi = top["interval_90"]
        out.append(f"Of the {len(ranking)} candidates tried, **{top['title']}** ranks first "
                   f"({_values(top)}): R = {_fmt(top['heldout_shrink'], 2)}, 90 % interval [{_fmt(lo, 2)}, "
                   f"{_fmt(hi, 2)}], judged {where}.")
        if not content["best"]:
            out.append(f"That is not enough to name it as the cause (the rule: a judged row beyond noise before, "
                       f"none after, R ≥ {t['min_shrink']:g} with the interval above 0), so the gap stays "
                       "*unexplained* by these candidates at these settings.")
    return out


def _description(ranked: dict) -> str:
    """The candidate's one-line description (an older report.json: the effect library's)."""
    return ranked.get("description") or EFFECTS[ranked["effect"]].description


def _priors(ranked: dict) -> str:
    """``name`` [unit], prior [lo, hi]: help, of each parameter of a ranked candidate."""
    if "prior" not in ranked:
        return "; ".join(f"`{p.name}` [{p.unit}], prior [{p.lo:g}, {p.hi:g}]: {p.help}"
                         for p in EFFECTS[ranked["effect"]].params)
    units, helps = ranked.get("recalibrated_units", {}), ranked.get("param_help", {})
    if not helps and ranked["effect"] in EFFECTS:
        helps = {p.name: p.help for p in EFFECTS[ranked["effect"]].params}
    return "; ".join(f"`{k}` [{units.get(k, '-')}], prior [{lo:g}, {hi:g}]" + (f": {helps[k]}" if helps.get(k) else "")
                     for k, (lo, hi) in ranked["prior"].items())


def _values(ranked: dict) -> str:
    """``name = value unit`` of a ranked candidate's recalibrated parameters (a set-up value or a shared
    factor: its setting in words)."""
    if ranked.get("setting"):
        return ranked["setting"]
    units = ranked.get("recalibrated_units") or {p.name: p.unit for p in EFFECTS[ranked["effect"]].params}
    return ", ".join(f"{k} = {_fmt(v, 3)}" + (f" {units[k]}" if units.get(k, "-") != "-" else "")
                     for k, v in ranked["recalibrated"].items())


def verdict_meaning(verdict: str) -> str:
    """The line of VERDICTS that explains ``verdict``."""
    if verdict in VERDICTS:
        return VERDICTS[verdict]
    for prefix, key in (("explained by one of", "explained by one of <candidates>"),
                        ("re-fit", "re-fit <parameter>"), ("explained by", "explained by <effect>")):
        if verdict.startswith(prefix):
            return VERDICTS[key]
    return ""


def definitions(content: dict) -> list[str]:
    """The "How to read this" section: every term and threshold of the report."""
    t = _thresholds(content)
    judged = judged_rows(content)
    stages = " → ".join(STAGES)
    lines = ["## How to read this", "",
             "- **sim**: mean ± SD over the seeds (the same model run with other random particle seeds); "
             "**real**: mean over the test's replicates (n of them) ± the measurement SD: the replicates' "
             "relative SD pooled over the rows of the same observable (one measurement procedure, one relative "
             "error; its degrees of freedom Σ (n − 1) over those rows), or the row's own SD where it is the only "
             "one; a value without a spread of its own (a mean without SD, a single replicate) has the "
             "measurement CV stated for its observable (section *Measurement error*: the data's own replicates "
             "of the observable where they have them, else the study's, else an assumption, with the verdict's "
             "sensitivity to it); **gap** = sim − real.",
             "- **z** = (sim − real) / SE with SE = sqrt(sd_sim² / n_sim + sd_real² / n_real) (n_sim seeds, "
             "n_real replicates). z < 0: the simulation is too low; z > 0: too high. z is for reading and plots; "
             "the decisions use p.",
             "- **p**: two-sided p-value of Welch's t = z with Welch–Satterthwaite degrees of freedom **ν** "
             "(with 3 replicates ν is about 2–6, so |z| = 3 is not rare). A side without spread (a deterministic "
             "simulation) is exact and the test is the other side's one-sample t; a side with one sample (one "
             "replicate, a mean without sd) borrows the other side's SD; a row with no spread on either side "
             "and a single sample on one is *not testable* (p and z –). The row's note says which.",
             f"- **counts** (✔): the Holm-adjusted p (**p_Holm**, over every row of this ledger) is below "
             f"α = {t.get('alpha', ALPHA):g}: the chance that a ledger of rows that agree shows any ✔ is at most α.",
             "- **rms z** = sqrt(mean of z²) over a set of rows (pure noise gives about 1).",
             f"- **stage**: where along the granules' path an observable is measured: {stages} (as its scene "
             "declares it; 'other': none).",
             "- **candidate**: an **effect** (physics the simulation leaves out), a **re-fit** of one of the "
             "model's own calibrated parameters (restitution, friction of a pair, stiffness scale), a **shared "
             "factor** on a class of them (`shared.wall.rolling_friction`: every fertilizer–wall rolling "
             "friction × one factor, a systematic calibration error) or a **set-up** value of the test mis-set "
             "or mis-read (`setup.release_height_mm`: one factor, offset or reading at every condition), swept "
             "over a prior range (a coarse grid, then runs at the surrogate's minimum); its **recalibrated value** "
             "is the run that best matches the training rows (least Σ z², each run with its own seed spread).",
             f"- **R** (shrink) = 1 − rms z_with / rms z_without over the {judged}, z_with with the effect at "
             "its recalibrated value, z_without of the unmodified model: 1 closes the gap, 0 no help, < 0 worse."
             + (" No condition was held out, so R is in-sample: it overstates what the effect would do on a "
                "new condition." if in_sample(content) else ""),
             f"- **R** and its **90 % interval**: the median and the 5th–95th percentile of R over "
             f"{content.get('bootstrap_resamples', BOOTSTRAP)} bootstrap resamples, each drawing the seeds and "
             "the measured replicates with replacement (a row given as mean ± SD: a normal draw of its standard "
             "error) and redoing the recalibration: one scheme, so R lies inside its interval.",
             f"- **accepted**: some {judged[:-5]} row counted (✔) before and none does with the candidate, "
             f"R ≥ {t['min_shrink']:g} and the interval's lower end above 0. Of the accepted candidates the "
             "simplest whose R reaches the best one's interval is chosen (a re-fit before an effect, fewer "
             f"parameters before more). **Alias group**: accepted candidates whose predicted changes correlate "
             f"above {t['alias_correlation']:g} or differ by less than one standard error (rms): the observables "
             "cannot tell them apart.",
             "- **verdicts**:"]
    lines += [f"  - *{v}*: {meaning}" for v, meaning in VERDICTS.items()
              if not (in_sample(content) and "held-out" in v)]
    names = list(dict.fromkeys([r["observable"].split("[")[0] for r in content["ledger"]]
                               + [q["name"].split("[")[0] for q in (content.get("prediction") or {})
                                  .get("quantities", [])]))
    known = _declared_observables(content.get("scene", ""))
    explained = [o for o in known if o.name in names]
    if explained:
        lines.append("- **observables**:")
        lines += [f"  - `{o.label()}` [{unit_text(o.unit)}]: {o.description}" for o in explained]
    lines += ["- `warpdem gap selftest` checks this procedure on synthetic data with a known hidden effect.", ""]
    return lines


def _declared_observables(scene_name: str) -> tuple:
    """The observables ``scene_name`` declares (none for a scene the diagnosis does not know)."""
    return tuple(scene_observables(scene_name).values()) if scene_name in declared_scenes() else ()


def _pct(fraction) -> str:
    return "–" if fraction is None else f"{100 * fraction:.3g} %"


SOURCE_TEXT = {"replicates": "its own replicates", "pooled replicates": "its replicates, the relative SD pooled "
               "over the observable's rows", "file": "the file's sd / cv of a single value",
               "file's replicates": "the file's own replicates of the observable (pooled CV)",
               "stated": "the stated measurement CV", "override": "--measurement-cv", "none": "none (not testable "
               "against an exact simulation)"}


def measurement_lines(content: dict) -> list[str]:
    """The measurement-error paragraph: where each observable's measured SD comes from, the assumed CVs with
    their source, and the verdict's sensitivity to them (the CV at which the verdict would change)."""
    me = content.get("measurement_error")
    if not me:
        return []
    lines = ["## Measurement error", ""]
    for name, sources in me["sources"].items():
        parts = [f"{SOURCE_TEXT.get(src, src)} ({n} row{'s' if n > 1 else ''})" for src, n in sources.items()]
        lines.append(f"- `{name}`: measured SD from " + "; ".join(parts) + ".")
    for name, a in me["assumed"].items():
        lines.append(f"- `{name}` has no spread of its own in the data: the ledger uses a measurement CV of "
                     f"**{_pct(a['cv'])}**, taken as known (ν = ∞) — {a['source']}.")
    sens, crit = me.get("sensitivity"), me.get("critical_factor")
    cvs = me["assumed"]

    def at(f):
        return ", ".join(f"{_pct(f * a['cv'])}" + (f" ({n})" if len(cvs) > 1 else "") for n, a in cvs.items())

    if cvs:
        lines.append("")
        if crit is not None:
            lines.append(f"**Sensitivity**: at a measurement CV above {at(crit)} no row would differ beyond noise "
                         "(the ledger's critical CV).")
        else:
            lines.append("**Sensitivity**: no measurement CV would make a row differ beyond noise (the seeds' "
                         "spread covers the gap).")
    if sens:
        lo, hi = sens["holds"]
        tried = sens["grid"][0]["factor"], sens["grid"][-1]["factor"]
        if lo is None and hi is None:
            span = f"at every CV tried ({at(tried[0])} to {at(tried[1])})"
        else:
            span = (f"from {at(lo)}" if lo is not None else f"from {at(tried[0])} or less") + (
                f" up to {at(hi)}" if hi is not None else f" to {at(tried[1])} and more")
        lines.append(f"The verdict *{sens['verdict_at_1']}* (re-diagnosed from the runs made, "
                     f"{sens['bootstrap']} bootstrap resamples) holds {span}"
                     + (f"; below, it would be *{sens['below']}*" if sens.get("below") else "")
                     + (f"; above, *{sens['above']}*" if sens.get("above") else "") + ".")
        lines.append("Verdict at each CV: " + "; ".join(f"{at(g['factor'])}: {g['verdict']}"
                                                         for g in sens["grid"][::4]) + ".")
    return lines + [""]


def predicted_separation_lines(content: dict) -> list[str]:
    """What the members of each group predict differently where the data measure nothing (their own runs)."""
    out = []
    for entry in content.get("predicted_separation") or []:
        if not entry["results"]:
            continue
        parts = [f"`{r['observable']}` at condition {r['condition'] + 1}: "
                 + ", ".join(f"{n} {_fmt(v, 3)}" for n, v in r["predictions"].items()) + f" {r.get('unit', '')}"
                 for r in entry["results"]]
        out += [f"The runs of {', '.join(entry['group'])} at their recalibrated values predict differently (not "
                "measured): " + "; ".join(parts) + ".", ""]
    return out


def producers_lines(content: dict) -> list[str]:
    """Which set-up values, re-fits and effects can produce most of the gap (R ≥ min shrink, interval above 0),
    in alias groups, with the measurement that tells them apart; the set-up quantities not tried."""
    groups = content.get("producers")
    if groups is None:
        return []
    t = _thresholds(content)
    ranked = {c["effect"]: c for c in content["ranking"]}
    lines = ["### What can produce this gap", "",
             f"Candidates that close most of it (R ≥ {t['min_shrink']:g}, interval above 0), accepted or not, "
             "grouped where the measured rows cannot tell them apart:", ""]
    if not groups:
        lines.append("- none of the candidates tried.")
    for g, sep in zip(groups, content.get("producer_separation") or [[]] * len(groups)):
        members = [f"{ranked[n]['title']} (`{n}`: {_values(ranked[n])}, R = {_fmt(ranked[n]['heldout_shrink'], 2)}"
                   + (", accepted" if ranked[n]["accepted"] else "") + ")" for n in g]
        lines.append("- " + " = ".join(members))
        checks = [f"{ranked[n]['check_by']} (`{n}`)" for n in g if ranked[n].get("check_by")]
        if len(g) > 1 and sep:
            lines.append("  - to tell them apart, measure: " + "; ".join(sep) + ".")
        elif checks:
            lines.append("  - to check it: " + "; ".join(checks) + ".")
    scene = content.get("scene", "")
    missing = declaration(scene).setup_missing if scene in declared_scenes() else ()
    if missing:
        lines += ["", "Set-up quantities the scene has no parameter for, so not tried: " + ", ".join(missing) + "."]
    return lines + [""]


def settings_lines(settings: dict | None, conditions: list[dict] | None = None, preset: str = "") -> list[str]:
    """Section 0: what the runs changed from the scene defaults, each parameter once with its effective value."""
    if not settings:
        return []
    conditions = conditions or []
    lines = ["## 0. How the simulation was run", ""]
    sets = settings.get("set") or {}
    over = {k: v for k, v in (settings.get("preset_overrides") or {}).items() if k not in sets}

    def replaced(k):
        numbers = [i for i, c in enumerate(conditions, 1) if k in c]
        if not numbers:
            return ""
        if len(numbers) == len(conditions):
            return " — replaced by each condition's own value"
        return " — replaced in condition " + ", ".join(map(str, numbers))

    if over:
        lines += [f"The preset {f'`{preset}` ' if preset else ''}changes these scene defaults (a condition's "
                  "own parameters replace the preset's, marked):", ""]
        lines += [f"- `{k}` = {v['value']} (default {v['default']}){replaced(k)}" for k, v in over.items()]
        lines.append("")
    if sets:
        preset_values = settings.get("preset_overrides") or {}

        def was(k):
            notes = ([f"instead of the preset's {preset_values[k]['value']}, default {preset_values[k]['default']}"]
                     if k in preset_values else []) + (["also over the conditions' own value"]
                                                       if any(k in c for c in conditions) else [])
            return f" ({'; '.join(notes)})" if notes else ""
        lines.append("Set for every run with `--set` (over the preset and the conditions): "
                     + ", ".join(f"`{k}` = {v}{was(k)}" for k, v in sets.items()) + ".")
        lines.append("")
    held = settings.get("heldout") or []
    params = settings.get("parameters") or []
    if settings.get("device"):
        lines += [f"Device: `{settings['device']}`.", ""]
    lines.append(f"Seeds per condition: {settings.get('seeds')} (the same seeds for every candidate); coarse prior "
                 f"grid points per one-parameter candidate: {settings.get('grid')}; candidate effects: "
                 f"{', '.join(settings.get('effects', [])) or 'none'}; parameter re-fits: "
                 f"{', '.join(params) or 'none'}; "
                 + (f"worlds simulated: {settings['worlds_simulated']} in {settings['wall_time_s']:.0f} s; "
                    if settings.get("worlds_simulated") else "")
                 + (f"held-out conditions: {', '.join(map(str, held))}." if held else
                    "every condition used to recalibrate (in-sample)."))
    lines.append("")
    return lines


def markdown(content: dict, scene: str, preset: str, source: str) -> str:
    """The report's markdown: verdict and its meaning, the scale note, the headline, measurement error, how to
    read it, the run settings, then the ledger (1), where the gap is (2), the ranking (3), the prediction (4)."""
    content = {"scene": scene, **content}
    numbers = condition_numbers(content)
    lines = [f"# Sim-to-real gap report — scene `{scene}`, preset `{preset}`", ""]
    if content.get("command"):
        lines += [f"Made with: `{content['command']}`", ""]
    lines += [f"Measured data: `{source}` ({content.get('conditions', '?')} condition(s) of scene `{scene}`).", "",
              f"**Verdict: {content['verdict']}.** {verdict_meaning(content['verdict'])}", ""]
    lines += scale_warning(content, scene, preset)
    lines += headline(content) + [""]
    lines += measurement_lines(content)
    lines += definitions(content)
    lines += settings_lines(content.get("settings"), content.get("condition_parameters"), preset)
    lines += ledger_lines(content, numbers)
    lines += where_lines(content, numbers)
    lines += path_markdown(content.get("path"))  # the metering device's stage flows, bounds, counting noise
    lines += ranking_lines(content)
    lines += predicted_separation_lines(content)
    lines += producers_lines(content)
    lines += prediction_lines(content)
    return "\n".join(lines)


def ledger_lines(content: dict, numbers: dict) -> list[str]:
    """Section 1: one row per measured quantity and condition."""
    lines = ["## 1. Ledger: simulation against measurement", "",
             "One row per measured quantity and condition; sim, real, gap, z and ✔ as defined above."
             + ("" if in_sample(content) else " Rows marked *heldout* were not used to recalibrate any effect; "
                "they judge the effects."), ""]
    lines += [f"Condition {n}: {label}." for label, n in numbers.items()] + [""]
    lines += ["| condition | observable | role | sim | real | gap | z | ν | p_Holm | counts | note |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in content["ledger"]:
        real_sd = "SD n/a" if r["real_sd"] is None else f"± {_fmt(r['real_sd'], 3)}"
        if r.get("real_sd_assumed"):
            real_sd += f" (CV {_pct(r['real_sd'] / abs(r['real_mean']))} stated)" if r["real_mean"] else ""
        lines.append(f"| {numbers[r['condition']]} | {r['observable']} [{r['unit']}] | {r['role']} | "
                     f"{_fmt(r['sim_mean'])} ± {_fmt(r['sim_sd'], 3)} | {_fmt(r['real_mean'])} {real_sd} (n={r['real_n']}) | "
                     f"{_fmt(r['gap'], 3)} | {_fmt(r['z'], 3)} | {_fmt(r.get('dof'), 2)} | {_fmt(r.get('p_holm'), 2)} | "
                     f"{'✔' if r['significant'] else ''} | {r.get('note', '')} |")
    return lines


def where_lines(content: dict, numbers: dict) -> list[str]:
    """Section 2: the shares of Σ z² by observable, condition, stage and band."""
    lines = ["", "## 2. Where the gap is", "", "Share of the total squared gap (Σ z²) by group, with the group's rms z.",
             ""]
    for grouping, groups in content["localisation"].items():
        if not groups:
            continue
        name = (lambda g: f"condition {numbers[g]}" if g in numbers else g) if grouping == "condition" else str
        lines.append(f"- **by {grouping}**: " + "; ".join(
            f"{name(g['group'])} {100 * g['share']:.0f} % (rms z {_fmt(g['rms_z'], 2)})" for g in groups[:6]))
    return lines


def ranking_lines(content: dict) -> list[str]:
    """Section 3: the candidates ranked by R, what each is, and the alias groups with what would separate them."""
    lines = ["", "## 3. Which effect, and how far the gap shrinks", "",
             ("**In-sample only**: no condition was held out, so R below is measured on the rows the effect was "
              "fitted to and overstates what it would do on a new condition. " if in_sample(content) else "") +
             "Each candidate was simulated over its prior range, "
             + ("recalibrated and judged on the training rows" if in_sample(content) else
                "recalibrated on the training rows and judged on the held-out rows")
             + " (R, interval and acceptance as defined above).", "",
             f"| rank | effect | recalibrated value | R | 90 % interval | rms z ({judged_rows(content)}) |",
             "|---|---|---|---|---|---|"]
    for i, c in enumerate(content["ranking"], 1):
        lo, hi = c["interval_90"]
        mark = (" — *untested*" if c.get("tested") is False else "") + (
            " — accepted" if c.get("accepted") else "") + (f" — alias of `{c['alias_of']}`" if c.get("alias_of")
                                                           else "")
        lines.append(f"| {i} | {c['title']}{mark} | {_values(c)} | {_fmt(c['heldout_shrink'], 2)} | "
                     f"[{_fmt(lo, 2)}, {_fmt(hi, 2)}] | {_fmt(c['heldout_rms_z'], 3)} |")
    lines += ["", "The candidates (`warpdem gap effects` lists the library):", ""]
    for c in content["ranking"]:
        lines.append(f"- **{c['title']}** (`{c['effect']}`): {_description(c)} Parameters: {_priors(c)}.")
    groups = [g for g in content["alias_groups"] if len(g) > 1]  # an older report.json lists single candidates
    lines += ["", "**Alias groups** (candidates the measured observables cannot tell apart; telling them apart "
              "needs another observable or condition): " + ("; ".join(" = ".join(g) for g in groups) if groups
                                                             else "none."), ""]
    for g, sep in zip(groups, content.get("alias_separation") or []):
        if sep:
            lines += [f"To tell {' and '.join(g)} apart, measure: " + "; ".join(sep) + ".", ""]
    return lines


def prediction_lines(content: dict) -> list[str]:
    """Section 4 (with ``--predict``): mean and 90 % interval over the seeds of every quantity."""
    p = content.get("prediction")
    if not p:
        return []
    lines = ["## 4. Prediction", "", f"Condition: {p['condition']}. Model: {p['model']}. "
             f"Mean over {p['seeds']} seeds and 90 % interval = 5th to 95th percentile of the seeds' values: "
             "the spread of one test run, not of the model's error. A quantity undefined for some seeds "
             "(CVFU of a strip with an empty cell) is over the seeds that define it (column seeds).", "",
             "| quantity | mean | 90 % interval | unit | seeds |", "|---|---|---|---|---|"]
    ratio = off_scale(content)
    if ratio is not None:
        lines[-2:-2] = ["**This predicts the reduced model of the run settings, not the device**: the same "
                        f"model gives {_fmt(ratio, 2)} × the measured values at the measured condition "
                        "(see the scale note at the top).", ""]
    for q in p["quantities"]:
        lines.append(f"| {q['name']} | {_fmt(q['mean'])} | [{_fmt(q['lo'])}, {_fmt(q['hi'])}] | {q['unit']} | "
                     f"{q.get('seeds', p['seeds'])} |")
    return lines + [""]


def write_report(content: dict, out, scene: str, preset: str, source: str, plot: bool = True) -> Path:
    """Write ``report.md``, ``report.json`` and (with matplotlib) ``waterfall.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    content = {**content, "scene": scene, "preset": preset, "source": source}
    (out / "report.json").write_text(json.dumps(content, indent=2, default=float))
    text = markdown(content, scene, preset, source)
    if plot:
        waterfall(content, out / "waterfall.png")
        text += "\n".join(figure_lines(content))
    (out / "report.md").write_text(text)
    return out / "report.md"


def rerender(out, scene: str | None = None, preset: str | None = None, source: str | None = None,
             command: str | None = None) -> Path:
    """Write ``report.md`` again from the ``report.json`` in ``out`` (e.g. after a change of this module).

    ``command``: the command that made the report, shown when report.json does not hold it."""
    out = Path(out)
    content = json.loads((out / "report.json").read_text())
    scene, preset, source = (scene or content.get("scene", "?"), preset or content.get("preset", "?"),
                             source or content.get("source", "?"))
    if command and not content.get("command"):
        content["command"] = command
    text = markdown(content, scene, preset, source)
    if (out / "waterfall.png").is_file():
        text += "\n".join(figure_lines(content))
    (out / "report.md").write_text(text)
    return out / "report.md"
