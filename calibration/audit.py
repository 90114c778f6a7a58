"""Audit of the study's published regressions, recomputed from its own data tables.

Every printed number is compared with the value recomputed from the data table it was derived from, within a
tolerance tied to its printed precision: half a unit of the last printed digit (``0.2485`` -> ±0.00005;
``< 0.0001`` -> the recomputed value must be below 0.0001). Values that depend on rounded inputs (a prediction
at an optimum printed to whole millimetres) are checked against the range the prediction takes over the
rounding box of those inputs. A printed number that disagrees is tested against the other recomputed quantities
of its row or equation, so a swapped column or a shifted coefficient is named as such.

Sections (the study's table and equation numbers):
- Table 8 (effects, SS, F, p, ranking) from Table 7 (Plackett-Burman, centre point as a curvature term);
- Table 9 (relative errors, column ranges against Table 6, link to Table 10's centre);
- Eq. 8 and Table 11 from Table 10, and the calibrated point that should hit 22.57°, with its t-test;
- Eq. 12 and Table 17 from Table 16, and the optimum of Eq. 13 (D 37 mm, Z 7, 63°, 7.95 %);
- Eq. 14 and Table 19 from Table 18, and the optimum of Eq. 15 (L 31 mm, n 28 rpm, −1°, 10.33 %);
- Tables 16 and 18's centre points against the sampling distribution of a CVFU read from five cells (its SD
  between independent runs, by Monte Carlo and in closed form): whether they can be independent runs, and so
  whether the lack-of-fit tests of Tables 17 and 19 mean anything.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from warpdem.calibration.doe import Factor, design_from_natural
from warpdem.calibration.optimize import optimize_surface, t_test_one_sample
from warpdem.calibration.rsm import ResponseSurface, fit_surface, parse_term, term_name

AGREES, DISAGREES, NOTE = "agrees", "disagrees", "note"


# --- data ----------------------------------------------------------------------------------------------------


def _data_text(name: str) -> str:
    try:
        from importlib.resources import files

        return files("warpdem.calibration").joinpath("data", name).read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError, TypeError):
        return (Path(__file__).parent / "data" / name).read_text(encoding="utf-8")


def load_table(name: str) -> list[dict[str, str]]:
    """Rows of a CSV file in ``calibration/data`` as dicts of strings ('#' lines are comments)."""
    lines = [ln for ln in _data_text(name).splitlines() if ln.strip() and not ln.startswith("#")]
    return list(csv.DictReader(io.StringIO("\n".join(lines))))


def _column(rows, key) -> np.ndarray:
    return np.array([float(r[key]) for r in rows])


# --- printed precision ---------------------------------------------------------------------------------------


def printed_tolerance(printed: str) -> float:
    """Half a unit of the last printed digit: "0.2485" -> 5e-5, "318.1" -> 0.05, "37" -> 0.5."""
    s = printed.strip().lstrip("<>≤ ").strip()
    mant = s.lower().split("e")[0]
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    scale = 10.0 ** int(s.lower().split("e")[1]) if "e" in s.lower() else 1.0
    return 0.5 * 10.0**-decimals * scale * (1 + 1e-9)


def printed_agrees(printed: str, value: float) -> bool:
    """True when ``value`` rounds to the printed number (or satisfies a printed bound such as "<0.0001")."""
    s = printed.strip().replace(" ", "")
    if s.startswith("<"):
        return value < float(s[1:])
    return abs(float(s) - value) <= printed_tolerance(s)


# --- report structure ----------------------------------------------------------------------------------------


@dataclass
class Finding:
    """One comparison. ``printed`` is the printed string (None for a number the paper omits)."""

    item: str
    quantity: str
    printed: str | None
    recomputed: float | str | None
    tolerance: float | str | None
    status: str
    note: str = ""


@dataclass
class Section:
    title: str
    source: str
    findings: list[Finding] = field(default_factory=list)

    def add(self, item, quantity, printed, recomputed, tolerance, status, note=""):
        self.findings.append(Finding(item, quantity, printed, recomputed, tolerance, status, note))

    def number(self, item: str, quantity: str, printed: str | None, value: float, alternatives: dict | None = None,
               note: str = "") -> bool:
        """Compare a printed number with its recomputed value; on disagreement name a matching alternative."""
        if printed is None or printed.strip() == "":
            self.add(item, quantity, None, value, None, DISAGREES, note or "not printed")
            return False
        ok = printed_agrees(printed, value)
        tol = "bound" if printed.strip().startswith("<") else printed_tolerance(printed)
        if not ok and alternatives:
            hits = [f"{k} ({v:.6g})" for k, v in alternatives.items() if printed_agrees(printed, v)]
            if hits:
                note = (note + "; " if note else "") + "matches the recomputed " + " and ".join(hits)
        self.add(item, quantity, printed, float(value), tol, AGREES if ok else DISAGREES, note if not ok else "")
        return ok

    def counts(self) -> dict[str, int]:
        out = {AGREES: 0, DISAGREES: 0, NOTE: 0}
        for f in self.findings:
            out[f.status] += 1
        return out


@dataclass
class AuditReport:
    sections: list[Section]

    @property
    def disagreements(self) -> list[tuple[str, Finding]]:
        return [(s.title, f) for s in self.sections for f in s.findings if f.status == DISAGREES]

    def to_dict(self) -> dict:
        total = {AGREES: 0, DISAGREES: 0, NOTE: 0}
        for s in self.sections:
            for k, v in s.counts().items():
                total[k] += v
        return {"summary": total,
                "sections": [{"title": s.title, "source": s.source, "counts": s.counts(),
                              "findings": [asdict(f) for f in s.findings]} for s in self.sections]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False, default=float)

    def text(self, show_agreements: bool = False) -> str:
        lines = ["Audit of the study's published regressions, recomputed from its own data tables", ""]
        for s in self.sections:
            c = s.counts()
            lines.append(f"== {s.title}")
            lines.append(f"   from {s.source}: {c[AGREES]} agree, {c[DISAGREES]} disagree, {c[NOTE]} notes")
            for f in s.findings:
                if f.status == AGREES and not show_agreements:
                    continue
                tag = {AGREES: "ok", DISAGREES: "DISAGREES", NOTE: "note"}[f.status]
                rec = f"{f.recomputed:.6g}" if isinstance(f.recomputed, float) else f.recomputed
                tol = f" (±{f.tolerance:.2g})" if isinstance(f.tolerance, float) else (
                    f" ({f.tolerance})" if isinstance(f.tolerance, str) else "")
                body = f"{f.item} {f.quantity}: printed {f.printed if f.printed is not None else '—'}, recomputed {rec}{tol}"
                lines.append(f"   {tag:<10}{body}")
                if f.note:
                    lines.append(f"   {'':<10}  {f.note}")
            lines.append("")
        t = self.to_dict()["summary"]
        lines.append(f"Total: {t[AGREES]} agree, {t[DISAGREES]} disagree, {t[NOTE]} notes.")
        return "\n".join(lines)


# --- shared helpers ------------------------------------------------------------------------------------------


def _stars(p: float) -> str:
    return "**" if p < 0.01 else ("*" if p < 0.05 else "")


def _anova_section(sec: Section, fit: ResponseSurface, printed_rows: list[dict], columns: dict[str, str]):
    """Compare a printed ANOVA with the recomputed one. ``columns`` maps printed header -> quantity
    ("ss", "ms", "df", "f", "p", "stars")."""
    rec = fit.anova_dict()
    for row in printed_rows:
        src = row["source"]
        key = src if src in rec else term_name(parse_term(src)) if src not in ("Model", "Residual") else src
        r = rec[key]
        values = {"ss": r.ss, "ms": r.ms, "f": r.f, "p": r.p}
        for header, quantity in columns.items():
            printed = row.get(header, "")
            if quantity == "df":
                sec.add(src, "df", printed, float(r.df), 0.0, AGREES if int(printed) == r.df else DISAGREES)
                continue
            if quantity == "stars":
                if r.p is not None:
                    want = _stars(r.p)
                    sec.add(src, "significance mark", printed or "(none)", want or "(none)", None,
                            AGREES if (printed or "") == want else DISAGREES)
                continue
            value = values[quantity]
            if value is None:
                if printed.strip():
                    # A number printed where the quantity is undefined (e.g. a mean square for Cor Total).
                    match = printed_agrees(printed, r.ss)
                    what = {"ms": "mean square", "ss": "sum of squares", "f": "F-value", "p": "p-value"}[quantity]
                    sec.add(src, f"{what} (column printed as '{header[8:].replace('_', ' ')}')", printed, None, None,
                            DISAGREES, f"no {what} is defined for this row"
                            + (f"; the printed number is its sum of squares ({r.ss:.6g})" if match else ""))
                continue
            if not printed.strip():
                continue  # a blank cell is an omission of layout, not a number to check
            label = {"ss": "sum of squares", "ms": "mean square", "f": "F-value", "p": "p-value"}[quantity]
            if header.startswith("printed_"):
                label += f" (column printed as '{header[8:].replace('_', ' ')}')"
            alts = {n: v for n, v in (("sum of squares", r.ss), ("mean square", r.ms)) if v is not None and n != label.split(" (")[0]}
            sec.number(src, label, printed, value, alts if quantity in ("ss", "ms") else None)


def _equation_section(sec: Section, fit: ResponseSurface, eq_rows: list[dict]):
    """Compare printed coded coefficients term by term; name the recomputed term a wrong one matches."""
    printed = {("Intercept" if r["term"] == "Intercept" else term_name(parse_term(r["term"]))): r["coefficient"] for r in eq_rows}
    recomputed = {"Intercept": float(fit.coefficients[0])}
    recomputed.update({term_name(t): float(b) for t, b in zip(fit.terms, fit.coefficients[1:])})
    for name, value in recomputed.items():
        alts = {f"{k} coefficient": v for k, v in recomputed.items() if k != name}
        if name not in printed:
            sec.add(name, "coefficient", None, value, None, DISAGREES, "term missing from the printed equation")
        else:
            sec.number(name, "coefficient", printed[name], value, alts)
    for name in printed:
        if name not in recomputed:
            sec.add(name, "coefficient", printed[name], None, None, DISAGREES, "term not in the fitted model")


def _prediction_range(fit: ResponseSurface, factors, natural, half_widths) -> tuple[float, float]:
    """Min and max of the fitted surface over the box natural ± half_widths (rounding box of printed inputs)."""
    nb = [(x - h, x + h) for x, h in zip(natural, half_widths)]
    boxed = [Factor(f.name, f.low, f.high, f.unit) for f in factors]  # integer factors fixed by a zero width
    lo = optimize_surface(fit, boxed, "minimize", natural_bounds=nb).value
    hi = optimize_surface(fit, boxed, "maximize", natural_bounds=nb).value
    return lo, hi


def _optimum_section(sec: Section, fit: ResponseSurface, factors, printed_point, printed_value: str,
                     label: str, extra_fits: dict | None = None):
    """Check a printed minimum: the prediction at the printed point and whether it is the model's minimum."""
    names = [f.name for f in factors]
    half = [0.0 if f.integer else printed_tolerance(p) for f, p in zip(factors, printed_point)]
    point = [float(p) for p in printed_point]
    at = float(fit.predict_natural(point)[0])
    lo, hi = _prediction_range(fit, factors, point, half)
    pv = float(printed_value)
    tol = printed_tolerance(printed_value)
    ok = lo - tol <= pv <= hi + tol
    where = ", ".join(f"{n} {p}" for n, p in zip(names, printed_point))
    sec.add(f"{label} at {where}", "predicted value", printed_value, at, f"[{lo:.4g}, {hi:.4g}] over the rounding box",
            AGREES if ok else DISAGREES,
            "" if ok else f"the recomputed model gives {lo:.4g} to {hi:.4g} over the rounding box of the printed levels")
    for name, other in (extra_fits or {}).items():
        v = float(other.predict_natural(point)[0])
        elo, ehi = _prediction_range(other, factors, point, half)
        good = elo - tol <= pv <= ehi + tol
        sec.add(f"{label} at {where}", f"predicted value by {name}", printed_value, v,
                f"[{elo:.4g}, {ehi:.4g}] over the rounding box", AGREES if good else DISAGREES, "")
    best = optimize_surface(fit, factors, "minimize")
    loc = ", ".join(f"{n} {v:.4g}" for n, v in zip(names, best.natural))
    ok_min = pv <= best.value + tol
    sec.add(f"{label}", "minimum of the fitted model inside the bounds", printed_value, float(best.value), tol,
            AGREES if ok_min else DISAGREES, "" if ok_min else f"the model's minimum is at {loc}")
    for f, p, v in zip(factors, printed_point, best.natural):
        t = 0.5 if f.integer else printed_tolerance(p)
        good = abs(float(p) - v) <= t
        sec.add(label, f"{f.name} of the minimum", p, float(v), t, AGREES if good else DISAGREES,
                "" if good else f"the printed level does not round from the model's minimiser ({loc})")
    return best


# --- sections ------------------------------------------------------------------------------------------------


def _plackett_burman() -> Section:
    sec = Section("Table 8: Plackett-Burman significance", "Table 7 (12 runs + 1 centre run), levels of Table 6")
    t6 = load_table("table06_plackett_burman_factors.csv")
    t7 = load_table("table07_plackett_burman.csv")
    t8 = load_table("table08_plackett_burman_significance_printed.csv")
    factors = [Factor(r["factor"], float(r["low"]), float(r["high"]), r["unit"]) for r in t6]
    names = [f.name for f in factors]
    design = design_from_natural(factors, np.column_stack([_column(t7, n) for n in names]))
    y = _column(t7, "angle_of_repose_deg")
    # Curvature: with one centre run, an A² column (1 on factorial runs, 0 at the centre) is the curvature
    # indicator Design-Expert separates from the residual; the residual keeps the 3 df of the 12 factorial runs.
    fit = fit_surface(design, y, terms=[(j,) for j in range(8)] + [(0, 0)], response="angle of repose [deg]")
    rows = fit.anova_dict()
    letters = [term_name((j,)) for j in range(8)]
    effects = {n: 2.0 * fit.coefficient(L) for n, L in zip(names, letters)}
    implied = []
    for r8 in t8:
        n = r8["factor"]
        a = rows[letters[names.index(n)]]
        sec.number(n, "effect", r8["effect"], effects[n])
        sec.number(n, "sum of squares", r8["sum_of_squares"], a.ss)
        sec.number(n, "F-value", r8["f_value"], a.f, note="residual = 12 factorial runs (3 df), centre run as curvature")
        sec.number(n, "p-value", r8["p_value"], a.p)
        implied.append(float(r8["sum_of_squares"]) / float(r8["f_value"]))
    ranking = sorted(names, key=lambda n: -abs(effects[n]))
    for r8 in t8:
        rank = ranking.index(r8["factor"]) + 1
        sec.add(r8["factor"], "significance ranking", r8["significance_ranking"], str(rank), None,
                AGREES if int(r8["significance_ranking"]) == rank else DISAGREES)
    pooled = (fit.ss_residual + rows["A²"].ss) / (fit.df_residual + 1)
    sec.add("all factors", "residual mean square implied by the printed SS/F", f"{np.median(implied):.4g}",
            fit.ms_residual, None, NOTE,
            f"the printed F-values divide SS by {np.median(implied):.4g}; the data give {fit.ms_residual:.4g} "
            f"(3 df, centre run as curvature, as Design-Expert does) or {pooled:.4g} (4 df, centre run pooled); "
            "the printed p-values agree with the recomputed ones (3 residual df) but the printed F-values are "
            f"{fit.ms_residual / np.median(implied):.3g} times the recomputed ones, so F and p cannot come from one residual")
    significant = sorted(n for n in names if rows[letters[names.index(n)]].p < 0.05)
    sec.add("X4, X5, X7", "factors significant at p < 0.05 (text)", "X4, X5, X7", ", ".join(significant), None,
            AGREES if significant == ["X4", "X5", "X7"] else DISAGREES)
    c = rows["A²"]
    centre = float(y[design.center_mask][0])
    sec.add("curvature", "centre-point curvature (not printed)", None, c.ss, None, NOTE,
            f"the centre run ({centre:.4g}°) lies above all 12 factorial runs (max {y[~design.center_mask].max():.4g}°); "
            f"curvature SS {c.ss:.4g}, F {c.f:.3g}, p {c.p:.3g}: the first-order screening model does not hold "
            "across the Table 6 box")
    return sec, effects


def _steepest_ascent(effects) -> Section:
    sec = Section("Table 9: steepest-ascent path", "Table 9 itself, Table 6 levels, Table 10 centre, Table 8 effects")
    t6 = {r["factor"]: r for r in load_table("table06_plackett_burman_factors.csv")}
    t9 = load_table("table09_steepest_ascent.csv")
    t10 = load_table("table10_box_behnken_repose.csv")
    target = float(next(r["printed"] for r in load_table("optima_printed.csv") if r["quantity"] == "target_deg"))
    for r in t9:
        err = abs(float(r["angle_of_repose_deg"]) - target) / target * 100.0
        sec.number(f"run {r['run']}", "relative error [%]", r["relative_error_pct"], err)
    cols = {"X4": "X4_ff_static", "X5": "X5_ff_rolling", "X7": "X7_fPA_static"}
    for fac, col in cols.items():
        v = _column(t9, col)
        lo, hi = float(t6[fac]["low"]), float(t6[fac]["high"])
        inside = bool(np.all((v >= lo - 1e-12) & (v <= hi + 1e-12)))
        fits = [k for k, c in t6.items() if np.all(v >= float(c["low"]) - 1e-12) and np.all(v <= float(c["high"]) + 1e-12)
                and abs((v.max() - v.min()) - (float(c["high"]) - float(c["low"]))) < 1e-9]
        sec.add(f"column {col}", f"values inside the Table 6 range of {fac} [{lo:g}, {hi:g}]",
                f"{v.min():g} … {v.max():g}", "inside" if inside else "outside", None, AGREES if inside else DISAGREES,
                "" if inside else f"the column spans exactly the Table 6 range of {', '.join(fits) or 'no factor'}: "
                "the X5 and X7 headers of Table 9 are swapped")
    run2 = t9[1]
    centre = [r for r in t10 if float(r["col1_printed_X4_ff_static"]) == float(t10[-1]["col1_printed_X4_ff_static"])][-1]
    t10_cols = {"X4": "col1_printed_X4_ff_static", "X5": "col2_printed_X5_ff_rolling", "X7": "col3_printed_X7_fPA_static"}
    for fac in cols:
        a, b = float(run2[cols[fac]]), float(centre[t10_cols[fac]])
        sec.add(fac, "Table 9 run 2 (chosen centre) vs Table 10 centre", run2[cols[fac]], b, 0.0,
                AGREES if a == b else DISAGREES,
                "" if a == b else "the text says run 2 became the Box-Behnken centre; the X5 and X7 values are exchanged")
    # Direction of the path in Table 6 coded units versus the direction of the first-order effects.
    step = np.array([float(t9[1][c]) - float(t9[0][c]) for c in cols.values()])
    half = np.array([0.5 * (float(t6[f]["high"]) - float(t6[f]["low"])) for f in cols])
    grad = np.array([effects[f] for f in cols])
    for lab, h in (("as headed", half), ("with X5/X7 swapped", half[[0, 2, 1]])):
        d = step / h
        cosang = float(d @ grad / np.linalg.norm(d) / np.linalg.norm(grad))
        sec.add("path", f"coded step per run {lab}", None, ", ".join(f"{x:.3g}" for x in d), None, NOTE,
                f"angle to the steepest-ascent direction of the Table 8 effects (X4:X5:X7 = "
                f"{grad[0]:.3g}:{grad[1]:.3g}:{grad[2]:.3g}) is {np.degrees(np.arccos(min(1.0, cosang))):.1f}°; "
                "the path also starts at the low corner, not at the design centre")
    return sec


def _repose() -> tuple[Section, Section]:
    sec = Section("Eq. 8 and Table 11: Box-Behnken on the angle of repose", "Table 10 (15 runs, 3 centre runs)")
    t10 = load_table("table10_box_behnken_repose.csv")
    cols = ["col1_printed_X4_ff_static", "col2_printed_X5_ff_rolling", "col3_printed_X7_fPA_static"]
    nat = np.column_stack([_column(t10, c) for c in cols])
    factors = [Factor(c.split("_", 1)[1], float(nat[:, j].min()), float(nat[:, j].max())) for j, c in enumerate(cols)]
    y = _column(t10, "angle_of_repose_deg")
    fit = fit_surface(design_from_natural(factors, nat), y, response="angle of repose [deg]")
    _equation_section(sec, fit, [r for r in load_table("equations_08_12_14_printed.csv") if r["equation"] == "8"])
    _anova_section(sec, fit, load_table("table11_anova_repose_printed.csv"),
                   {"printed_mean_square": "ms", "degrees_of_freedom": "df", "printed_sum_of_squares": "ss", "p_value": "p"})
    st = {r["quantity"]: r["printed"] for r in load_table("paper_statistics_printed.csv") if r["table"] == "11"}
    sec.number("fit", "R²", st["r2"], fit.r2)
    sec.number("fit", "adjusted R²", st["r2_adjusted"], fit.r2_adjusted)
    sec.number("fit", "CV %", st["cv_percent"], fit.cv_percent)
    sec.number("fit", "adequate precision", st["adequate_precision"], fit.adequate_precision)
    sec.number("text", "lack-of-fit p", st["lack_of_fit_p_text"], fit.anova_dict()["Lack of Fit"].p)
    sec.add("fit", "predicted R² (not printed)", None, fit.r2_predicted, None, NOTE, "")

    # Which physical factor is B and which is C? Eq. 8's text: B = fertilizer-PA static friction (0.276 at the
    # optimum), C = fertilizer-fertilizer rolling friction (0.177). Table 10 heads column 2 "X5" (rolling).
    opt = {r["quantity"]: r["printed"] for r in load_table("optima_printed.csv") if r["study"] == "repose"}
    a, b, c = opt["A_ff_static"], opt["B_fPA_static"], opt["C_ff_rolling"]
    as_eq8 = float(fit.predict_natural([float(a), float(b), float(c)])[0])
    as_t10 = float(fit.predict_natural([float(a), float(c), float(b)])[0])
    target = opt["target_deg"]
    sec.add("Table 10 column 2", "factor named by the header vs by Eq. 8", "X5 (f-f rolling) in Table 10; B (f-PA static) in Eq. 8",
            f"Eq. 8 at the calibrated point: {as_eq8:.4g}° with column 2 = f-PA static, {as_t10:.4g}° with column 2 = f-f rolling",
            None, DISAGREES,
            f"only Eq. 8's naming brings the calibrated point (Table 12: 0.402, 0.276, 0.177) near the {target}° target, "
            "so the X5/X7 headers of Table 10 contradict Eq. 8 and Table 12")

    osec = Section("Repose optimum and verification t-test", "Eq. 8 recomputed from Table 10; verification runs in the text")
    point = [a, b, c]
    half = [printed_tolerance(p) for p in point]
    lo, hi = _prediction_range(fit, factors, [float(p) for p in point], half)
    t = float(target)
    ok = lo <= t <= hi
    osec.add("calibrated point A 0.402, B 0.276, C 0.177", "Eq. 8 prediction vs the 22.57° target", target, as_eq8,
             f"[{lo:.4g}, {hi:.4g}] over the rounding box", AGREES if ok else DISAGREES,
             "" if ok else "the printed calibrated point does not hit the target on its own model within the rounding of its levels")
    best = optimize_surface(fit, factors, "target", target=t)
    osec.add("target solution nearest the design centre", "A, B, C", None,
             ", ".join(f"{v:.4g}" for v in best.natural), None, NOTE,
             f"one of a surface of points where Eq. 8 = {t}°: prediction {best.value:.4g}°")
    runs = [float(v) for v in opt["verification_runs_deg"].split(";")]
    tt = t_test_one_sample(runs, t)
    osec.number("verification runs " + ", ".join(f"{v:g}" for v in runs), "one-sample t vs 22.57°", opt["t_value"], tt.t,
                note=f"t = (x̄ − 22.57)/(s/√3) with x̄ = {tt.mean:.4g}, s = {tt.sd:.4g}")
    from scipy import stats

    tc4 = float(stats.t.ppf(0.975, 4))
    osec.number("verification runs", f"critical t (two-sided 5 %, df = {tt.df})", opt["t_critical"], tt.t_critical,
                note=f"the printed value is t(0.975, 4) = {tc4:.4g}, the df of five samples, not of the three runs")
    osec.add("verification runs", "conclusion: no significant difference", "|t| < t_crit", str(not tt.significant), None,
             AGREES if not tt.significant else DISAGREES, f"p = {tt.p:.3g}")
    return sec, osec


def _cvfu(table: int, data_name: str, anova_name: str, equation: str, printed_opt: str, cols: list[str],
          title: str, extra_printed_equation: bool = False) -> tuple[Section, Section, ResponseSurface]:
    levels = [r for r in load_table("table14_table15_factor_levels.csv") if r["table"] == str(table)]
    factors = [Factor(r["name"], float(r["low"]), float(r["high"]), r["unit"], r["integer"] == "1") for r in levels]
    data = load_table(data_name)
    nat = np.column_stack([_column(data, c) for c in cols])
    fit = fit_surface(design_from_natural(factors, nat), _column(data, "cvfu_pct"), response="CVFU [%]")
    src = f"Table {int(data_name[5:7])} (17 runs, 5 centre runs), coding of Table {table}"
    sec = Section(f"Eq. {equation} and Table {int(anova_name[5:7])}: {title}", src)
    eq_rows = [r for r in load_table("equations_08_12_14_printed.csv") if r["equation"] == equation]
    _equation_section(sec, fit, eq_rows)
    _anova_section(sec, fit, load_table(anova_name),
                   {"printed_mean_square": "ms", "degrees_of_freedom": "df", "f_value": "f", "p_value": "p",
                    "significance": "stars"})
    st = {r["quantity"]: r["printed"] for r in load_table("paper_statistics_printed.csv") if r["table"] == anova_name[5:7]}
    sec.number("text", "R²", st["r2_text"], fit.r2)
    rows = fit.anova_dict()
    order = ">".join(sorted("ABC", key=lambda L: -rows[L].f))
    sec.add("text", "order of the main effects by F", st["effect_order_text"], order, None,
            AGREES if order == st["effect_order_text"] else DISAGREES)
    for q, v in (("adjusted R²", fit.r2_adjusted), ("predicted R²", fit.r2_predicted), ("CV %", fit.cv_percent),
                 ("adequate precision", fit.adequate_precision)):
        sec.add("fit", f"{q} (not printed)", None, float(v), None, NOTE, "")

    opt = {r["quantity"]: r["printed"] for r in load_table("optima_printed.csv") if r["study"] == printed_opt}
    keys = [k for k in opt if k != "predicted_cvfu_pct"]
    osec = Section(f"Optimum of Eq. {int(equation) + 1} ({title})", f"Eq. {equation} recomputed from {src.split(' (')[0]}")
    extra = {}
    if extra_printed_equation:
        printed_eq = _printed_surface(eq_rows, factors)
        extra = {f"the printed Eq. {equation}": printed_eq}
    _optimum_section(osec, fit, factors, [opt[k] for k in keys], opt["predicted_cvfu_pct"], "printed optimum", extra)
    return sec, osec, fit


class _PrintedSurface:
    """A quadratic surface with the printed coefficients (a term not printed has coefficient 0)."""

    def __init__(self, coefficients: dict, factors):
        self.coefficients_by_term = coefficients
        self.factors = factors

    def predict(self, coded):
        x = np.atleast_2d(np.asarray(coded, dtype=float))
        out = np.full(x.shape[0], self.coefficients_by_term.get((), 0.0))
        for t, b in self.coefficients_by_term.items():
            if t:
                out += b * np.prod(x[:, list(t)], axis=1)
        return out

    def predict_natural(self, natural):
        x = np.atleast_2d(np.asarray(natural, dtype=float))
        return self.predict(np.column_stack([f.to_coded(x[:, j]) for j, f in enumerate(self.factors)]))


def _printed_surface(eq_rows, factors) -> _PrintedSurface:
    coef = {}
    for r in eq_rows:
        t = () if r["term"] == "Intercept" else parse_term(r["term"])
        coef[t] = float(r["coefficient"])
    return _PrintedSurface(coef, factors)


def _twin_note(fit_s: ResponseSurface, fit_o: ResponseSurface) -> Section:
    sec = Section("Tables 17 and 19 side by side", "Tables 16 and 18")
    fs = fit_s.anova_dict()["Model"].f
    fo = fit_o.anova_dict()["Model"].f
    sec.add("Model", "F-value of the two independent Box-Behnken designs", "82.74 and 82.74", f"{fs:.6g} and {fo:.6g}",
            None, NOTE, f"R² {fit_s.r2:.6f} and {fit_o.r2:.6f}: the two experiments agree to 5 significant digits, "
            "which their data reproduce but which is unusual for independent simulations")
    return sec


REPLICATE_SETS = 200_000
"""Monte Carlo sets of five independent centre runs (each a CVFU from five cells) per design."""


def soil_bin_cell_mass() -> float:
    """The mean grid mass of Table 20 [g] (21.55): the most the study's cells are known to hold."""
    rows = load_table("table20_soilbin.csv")
    return float(np.mean([float(r[f"grid{k}_g"]) for r in rows for k in range(1, 6)]))


def _replicates(fits: dict) -> Section:
    """Tables 16 and 18: can five centre runs, each a CVFU read from five cells, have been independent runs?

    ``fits``: {table number: its fitted quadratic ResponseSurface}. Method: between independent runs a CV read
    from five normal cells of CV θ has SD θ sqrt(1 − c4(5)²) = 0.341 θ (``bounds.cv_reading_sd``), checked here
    by a Monte Carlo of REPLICATE_SETS sets of five such readings at θ = the centre points' mean, which also
    gives P(the SD of five independent readings ≤ the printed centre points'); the chi-square of (n − 1) s² / σ²
    (4 df) is its normal-theory value. Counting noise is the floor: at Table 20's 21.55 g per cell (its grid masses,
:func:`soil_bin_cell_mass`) it alone gives
    a cell CV of 5.6 % (``bounds.counting_cv``), so even a device that adds no unevenness of its own yields
    readings scattered by ~1.9 points between independent runs."""
    from scipy import stats

    from warpdem.calibration.gap.bounds import counting_cv, cv_reading_sd, sample_cv_readings

    sec = Section("Tables 16 and 18: are the centre points independent runs?",
                  "Tables 16 and 18 (five centre runs each, a CVFU from five cells each), Tables 17 and 19 (lack of fit)")
    rng = np.random.default_rng(2026)
    cell = soil_bin_cell_mass()
    floor = 100.0 * cv_reading_sd(counting_cv(cell), 5)
    for table, anova in ((16, "17"), (18, "19")):
        fit = fits[table]
        centre = max(fit.replicate_groups(), key=len)
        y = fit.y[centre]
        mean, sd = float(y.mean()), float(y.std(ddof=1))
        expected = 100.0 * cv_reading_sd(mean / 100.0, 5)
        readings = 100.0 * sample_cv_readings(mean / 100.0, 5, (REPLICATE_SETS, len(y)), rng)
        mc_sd = float(readings.std(ddof=1))
        p_mc = float(np.mean(readings.std(axis=1, ddof=1) <= sd))
        p_chi2 = float(stats.chi2.cdf((len(y) - 1) * sd**2 / expected**2, len(y) - 1))
        runs = f"runs {min(centre) + 1}–{max(centre) + 1} ({y.min():.2f}–{y.max():.2f} %)"
        sec.add(f"Table {table} centre {runs}", "their SD vs that of five independent five-cell CVFU readings",
                f"{sd:.3g}", expected, f"P(SD ≤ {sd:.3g}) = {p_mc:.1e} (Monte Carlo), {p_chi2:.1e} (chi-square)",
                DISAGREES if p_mc < 0.01 else AGREES,
                f"the five centre points scatter by SD {sd:.3g} points about {mean:.3g} %; independent runs, each a "
                f"CVFU from five cells, scatter by {expected:.3g} points ({mc_sd:.3g} by Monte Carlo, "
                f"{REPLICATE_SETS} sets), {expected / sd:.1f} × more, and even a device adding nothing to counting noise "
                f"gives {floor:.2g} points at Table 20's {cell:.2f} g per cell: the centre points cannot be independent runs")
        sigma = 100.0 * np.array([cv_reading_sd(v / 100.0, 5) for v in fit.y])
        x2 = float(np.sum((fit.residuals / sigma) ** 2))
        sec.add(f"Table {table} all 17 runs", "residual SD of the quadratic model (not printed)", None,
                float(np.sqrt(fit.ms_residual)), None, NOTE,
                f"the model's residual SD is {np.sqrt(fit.ms_residual):.3g} points ({fit.df_residual} df) where each run, "
                f"read from five cells, carries {sigma.min():.2g}–{sigma.max():.2g}: Σ (r/σ)² = {x2:.3g}, "
                f"P(χ²_{fit.df_residual} ≤ that) = {stats.chi2.cdf(x2, fit.df_residual):.1e}; the whole table is "
                "smoother than independent five-cell readings can be")
        lof = next(r for r in load_table(f"table{anova}_anova_{'structural' if table == 16 else 'operating'}_printed.csv")
                   if r["source"] == "Lack of Fit")
        ms_pe = fit.ss_pure_error / fit.df_pure_error
        sec.add(f"Table {anova}", "lack-of-fit test", lof["p_value"], float(fit.anova_dict()["Lack of Fit"].p), None,
                NOTE, f"its pure error is the centre points' spread (MS {ms_pe:.3g}, SD {np.sqrt(ms_pe):.3g}), "
                f"{(expected / np.sqrt(ms_pe)) ** 2:.0f} × smaller in variance than the noise of independent runs "
                f"({expected:.3g}² points²): the replicates are not independent runs, so the test compares the "
                "model's misfit with a quantity that is not the runs' noise; 'lack of fit not significant' means "
                "nothing about the model's adequacy")
    return sec


def audit_paper() -> AuditReport:
    """Recompute every regression and effect table of the study from its data tables (package data)."""
    pb, effects = _plackett_burman()
    sa = _steepest_ascent(effects)
    rep, rep_opt = _repose()
    st, st_opt, fit_s = _cvfu(14, "table16_structural_bbd.csv", "table17_anova_structural_printed.csv", "12",
                              "structural", ["inscribed_diameter_mm", "grooves", "lead_angle_deg"], "structural parameters")
    op, op_opt, fit_o = _cvfu(15, "table18_operating_bbd.csv", "table19_anova_operating_printed.csv", "14",
                              "operating", ["working_length_mm", "shaft_speed_rpm", "flap_angle_deg"], "operating parameters",
                              extra_printed_equation=True)
    return AuditReport([pb, sa, rep, rep_opt, st, st_opt, op, op_opt, _twin_note(fit_s, fit_o),
                        _replicates({16: fit_s, 18: fit_o})])
