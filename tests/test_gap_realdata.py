"""Real data as it comes: means without SD (the stated measurement CV, its false-alarm rate on null redraws and
the verdict's sensitivity to it), impossible values refused when read, set-up values and shared factors as
hypotheses, effects that mimic them reported as aliases, and the study's Table 2 on the incline's closed form."""

import math

import numpy as np
import pytest
from scipy.stats import norm

from test_gap_stats import _evaluate

from warpdem.calibration.gap import runner as gap_runner
from warpdem.calibration.gap.attribution import (Rows, critical_cv_factor, cv_sensitivity, diagnose,
                                                 measured_rows, row_tests, run_diagnosis)
from warpdem.calibration.gap.data import parse_real_data, study_data
from warpdem.calibration.gap.effects import EFFECTS
from warpdem.calibration.gap.ledger import DEFAULT_CV, MEASUREMENT_CV, holm, measurement_sd, welch_tests
from warpdem.calibration.gap.parameters import (catalogue, offered_hypotheses, scene_values, setup_candidates,
                                                shared_candidates)
from warpdem.errors import ParameterError
from warpdem.scenes.base import get_scene
from warpdem.scenes.incline import _main_pair, centre_descent, rolling_distance_closed_form

HEAD = "scene,observable,replicate,value,unit,sd,cv,n,material\n"


# --- means without spread: a stated CV, tested on null redraws -------------------------------------------------

@pytest.mark.parametrize("seed, sim_sd", [(101, 0.0), (202, 0.0), (303, 0.02)])
def test_means_without_sd_keep_the_false_alarm_rate_at_the_stated_cv(seed, sim_sd):
    # null ledgers of 3 published means of 5 repeats each, no SD, measured with the default CV (10 %) and a
    # simulation at the truth (exact, or with a 2 % seed spread over 5 seeds): each row a test on the stated
    # CV; the per-row rate is α and the ledger's (Holm) at most α. Seeds of the redraws are not the tuned ones.
    rng = np.random.default_rng(seed)
    truth = np.array([212.09, 244.09, 230.36])
    names = ["rolling_distance_mm"] * 3
    rates, ledgers = [], []
    for _ in range(2000):
        reps = truth[:, None] * (1.0 + DEFAULT_CV.cv * rng.standard_normal((3, 5)))
        sd, dof, source, assumed = measurement_sd(names, reps.mean(1), np.full(3, np.nan), np.full(3, 5))
        assert np.all(source == "stated") and assumed.all() and np.all(np.isinf(dof))
        sim = truth[:, None] * (1.0 + sim_sd * rng.standard_normal((3, 5)))
        s_sd = sim.std(1, ddof=1) if sim_sd else np.zeros(3)
        _, _, _, p, _ = welch_tests(sim.mean(1), s_sd, 5, reps.mean(1), sd, 5, dof)
        rates.append(np.mean(p < 0.05))
        ledgers.append(holm(p)[0].any())
    assert 0.035 <= float(np.mean(rates)) <= 0.07
    assert float(np.mean(ledgers)) <= 0.07


def test_a_single_replicate_gets_the_stated_cv_and_a_pooled_file_cv_first():
    # the file's own replicates of an observable give its rows without spread their pooled CV (and ν)
    names = ["cell_masses_g[1]", "cell_masses_g[2]", "cell_masses_g[3]", "cvfu_pct"]
    mean, sd, n = np.array([20.0, 22.0, 21.0, 8.0]), np.array([2.0, 2.2, np.nan, np.nan]), np.array([5, 5, 1, 1])
    out_sd, dof, source, assumed = measurement_sd(names, mean, sd, n)
    assert source.tolist() == ["pooled replicates", "pooled replicates", "file's replicates", "stated"]
    assert out_sd[2] == pytest.approx(0.1 * 21.0) and dof[2] == 8
    assert out_sd[3] == pytest.approx(MEASUREMENT_CV["cvfu_pct"].cv * 8.0) and assumed.tolist() == [0, 0, 0, 1]
    # --measurement-cv: a CV for every row without spread; "none": such rows have none (the old rule)
    over = measurement_sd(names, mean, sd, n, cv_override=0.05)
    assert over[2].tolist()[2:] == ["override", "override"] and over[0][3] == pytest.approx(0.4)
    assert math.isnan(measurement_sd(names, mean, sd, n, cv_override="none")[0][3])


def _mean_rows(values, cv="", sd="", n=5, materials=("PA", "PC", "PLA")):
    text = HEAD + "".join(f"incline,rolling_distance_mm,mean,{v},mm,{sd},{cv},{n},{m}\n"
                          for v, m in zip(values, materials))
    real = parse_real_data(text, "t.csv")
    return measured_rows("incline", [{"material": m} for m in materials], real, [])


def test_a_mean_without_sd_is_a_testable_row_with_the_stated_cv_and_its_critical_cv():
    rows = _mean_rows([200.0])
    assert rows.real_sd[0] == pytest.approx(DEFAULT_CV.cv * 200.0) and rows.sd_source[0] == "stated"
    sim = np.full((1, 5), 230.0)  # an exact simulation (a sphere), 15 % above
    t = row_tests(sim, rows)
    se = DEFAULT_CV.cv * 200.0 / math.sqrt(5)
    assert t.z[0] == pytest.approx(30.0 / se) and math.isinf(t.dof[0]) and t.significant[0]
    # the CV at which the verdict changes: |gap| √n / (z_crit |mean|) with one row, z_crit = Φ⁻¹(1 − α/2)
    f = critical_cv_factor(sim, rows)
    expected = 30.0 * math.sqrt(5) / (norm.ppf(0.975) * 200.0)
    assert f * DEFAULT_CV.cv == pytest.approx(expected, rel=2e-3)
    below, above = rows.with_cv_factor(0.99 * f), rows.with_cv_factor(1.01 * f)
    assert row_tests(sim, below).significant[0] and not row_tests(sim, above).significant[0]
    # the file's own cv, and its sd, replace the stated one
    assert _mean_rows([200.0], cv="0.03").real_sd[0] == pytest.approx(6.0)
    assert _mean_rows([200.0], sd="4.5").sd_source[0] == "file" or _mean_rows([200.0], sd="4.5").real_sd[0] == 4.5


def test_a_small_gap_at_the_stated_cv_is_not_testable_unless_the_cv_is_smaller_never_agreement():
    rows = _mean_rows([200.0, 240.0, 230.0])
    base = np.array([[206.0] * 5, [247.0] * 5, [236.0] * 5])  # +3 %: within a 10 % CV of 5 repeats
    cat = {"air_drag": EFFECTS["air_drag"]}
    d = diagnose(rows, _evaluate(base, {"air_drag": lambda v: np.full(3, -10.0 * v["drag_coefficient"])}), cat,
                 {"air_drag": EFFECTS["air_drag"].prior_grid(4)}, bootstrap=10)
    assert not d.significant.any()
    x = 100 * d.critical_cv_factor * DEFAULT_CV.cv
    assert d.verdict == f"not testable unless the measurement CV is below {x:.2g} %" and "no significant" not in d.verdict
    # Holm's first step over 3 rows on the largest gap (+3 % of 200 mm): 3 % √5 / Φ⁻¹(1 − α/6)
    assert x == pytest.approx(100 * 0.03 * math.sqrt(5) / norm.ppf(1 - 0.05 / 6), rel=2e-3)
    # no CV at all (--measurement-cv none): "not testable", the candidates ranked on the relative gap, untested
    real = parse_real_data(HEAD + "".join(f"incline,rolling_distance_mm,mean,{v},mm,,,5,{m}\n" for v, m in
                                          zip((200.0, 240.0, 230.0), ("PA", "PC", "PLA"))), "t.csv")
    bare = measured_rows("incline", [{"material": m} for m in ("PA", "PC", "PLA")], real, [], cv="none")
    d = diagnose(bare, _evaluate(base, {"air_drag": lambda v: np.full(3, -10.0 * v["drag_coefficient"])}), cat,
                 {"air_drag": EFFECTS["air_drag"].prior_grid(4)}, bootstrap=10)
    assert d.verdict == "not testable" and d.best is None
    top = d.candidates[0]
    assert not top.tested and not top.accepted and top.shrink > 0.5  # drag shortens the distances: it closes


def test_the_verdict_sensitivity_finds_where_a_refit_stops_being_within_noise():
    # a gap of +20 % that one factor closes to ±3 %: at the stated 10 % CV it is explained; at a CV below
    # ~3 % √5 / 2.4 the ±3 % residuals differ beyond noise (unexplained); far above, nothing differs at all
    rows = _mean_rows([200.0, 240.0, 230.0])
    truth = np.array([200.0, 240.0, 230.0])
    resid = np.array([0.03, -0.03, 0.0])
    base = (1.2 * truth)[:, None] * np.ones((3, 5))
    from warpdem.calibration.gap.parameters import ParameterCandidate

    cand = ParameterCandidate("stiffness_scale", 1.0, 0.5, 1.5, "stiffness_scale")
    cat = {cand.name: cand}
    # linear in the parameter: the model at 0.5, the truth ± 3 % at 1.5
    shift = {cand.name: lambda v: (truth * (1 + resid) - 1.2 * truth) * (v[cand.name] - 0.5)}
    ev = _evaluate(base, shift)
    grids = {cand.name: cand.prior_grid(5)}
    d = diagnose(rows, ev, cat, grids, bootstrap=20)
    assert d.verdict == f"re-fit {cand.name}"
    sens = cv_sensitivity(d, ev, cat, bootstrap=20)
    lo, hi = sens["holds"]
    assert sens["verdict_at_1"] == d.verdict and sens["below"] == "unexplained"
    # the residual's critical CV: 0.03 √5 / z with Holm's first step over 3 rows (z = Φ⁻¹(1 − α/6))
    assert lo * DEFAULT_CV.cv == pytest.approx(0.03 * math.sqrt(5) / norm.ppf(1 - 0.05 / 6), rel=0.1)
    # above the ledger's own critical CV (the +20 % gap within noise) nothing differs: not testable unless …
    assert sens["above"].startswith("not testable unless")
    assert hi == pytest.approx(d.critical_cv_factor, rel=0.02)
    assert d.critical_cv_factor * DEFAULT_CV.cv == pytest.approx(0.2 * math.sqrt(5) / norm.ppf(1 - 0.05 / 6),
                                                                 rel=2e-3)


# --- impossible values -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("row, message", [
    ("incline,rolling_distance_mm,mean,-212.09,mm,,,5,PA", r"t.csv line 2 value = -212.09 .*rolling_distance_mm >= 0 mm"),
    ("repose,repose_angle_deg,mean,95,deg,,,5,PA", r"t.csv line 2 value = 95.0 .*repose_angle_deg in \[0, 90\] deg"),
    ("repose,pile_mass_g,1,-3,g,,,,PA", r"line 2 value = -3.0 .*a mass"),
    ("incline,rolling_distance_mm,mean,212,mm,,1.5,5,PA", r"line 2 cv = 1.5 .*a fraction in \[0, 1\)"),
    ("incline,rolling_distance_mm,mean,212,mm,3,0.1,5,PA", r"line 2 cv .*sd or cv, not both"),
    ("incline,rolling_distance_mm,mean,212,mm,-3,,5,PA", r"line 2 sd = -3.0"),
    ("incline,rolling_distance_mm,mean,212,mm,,,2.5,PA", r"line 2 n = '2.5'"),
    ("incline,rolling_distance_mm,1,212,mm,4,,,PA", r"line 2 sd = '4' .*empty on a replicate row"),
])
def test_impossible_values_are_refused_naming_file_line_and_field(row, message):
    with pytest.raises(ParameterError, match=message):
        parse_real_data(HEAD + row + "\n", "t.csv")


def test_a_signed_observable_may_be_negative_and_the_shipped_data_read():
    ok = parse_real_data(HEAD + "incline,lateral_offset_mm,1,-1.5,mm,,,,PA\n", "t.csv")
    assert next(iter(ok.observations.values())).values == [-1.5]
    assert len(study_data().observations) > 0


# --- set-up values and shared factors as hypotheses -------------------------------------------------------------

def test_the_incline_offers_set_up_values_and_shared_factors_over_its_materials():
    scene = get_scene("incline")
    conds = [{"material": m} for m in ("PA", "PC", "PLA")]
    offered = offered_hypotheses(scene, "small", conds)
    assert {"setup.release_height_mm", "setup.release_reading", "setup.incline_deg"} <= set(offered)
    assert {f"shared.wall.{p}" for p in ("restitution", "sliding_friction", "rolling_friction")} <= set(offered)
    # one material: the shared factor would be the single re-fit, so it is not offered
    assert not shared_candidates(scene, "small", [{"material": "PA"}])
    shared = offered["shared.wall.rolling_friction"]
    # one factor on every pair's value: Table 13's 0.156 / 0.154 / 0.157
    vals = scene_values(scene, "small", {"material": "PC"}, {shared.name: {shared.key: 1.2}})
    assert vals["pair.fertilizer.PC.rolling_friction"] == pytest.approx(1.2 * 0.154)
    assert vals["pair.fertilizer.PLA.rolling_friction"] == pytest.approx(1.2 * 0.157)
    # a set-up factor acts on each condition's own value; an offset adds; a reading replaces
    setups = setup_candidates(scene, "small", [{"release_height_mm": 80.0}, {"release_height_mm": 120.0}])
    h = setups["setup.release_height_mm"]
    assert h.hi == pytest.approx(1.3) and h.params[0].name == "release_height_mm_factor"
    assert scene_values(scene, "small", {"release_height_mm": 120.0}, {h.name: {h.key: 0.5}}) == \
        {"release_height_mm": 60.0}
    angle = offered["setup.incline_deg"]
    assert scene_values(scene, "small", {}, {angle.name: {angle.key: -2.0}}) == {"incline_deg": 28.0}
    reading = offered["setup.release_reading"]
    assert set(reading.choices) == {"centre", "along_incline"} and reading.discrete
    # a prior that would take a condition out of the scene's range is narrowed (L < 50 mm at 40 mm: × < 1.25)
    meter = setup_candidates(get_scene("metering"), "tiny", [{"working_length_mm": 40.0}])
    assert meter["setup.working_length_mm"].hi < 1.25 and "setup.shaft_speed_rpm" in meter


def test_an_effect_that_mimics_a_set_up_value_is_reported_as_its_alias():
    # the measured rows are 0.8 x the model at three release heights; a set-up factor on the release height
    # and air drag both lower every row alike (the same predictions on the measured rows): the set-up value is
    # named, air drag is its alias, never the cause
    scene = get_scene("incline")
    conds = [{"release_height_mm": h} for h in (80.0, 100.0, 120.0)]
    setup = setup_candidates(scene, "small", conds)["setup.release_height_mm"]
    cat = {"air_drag": EFFECTS["air_drag"], setup.name: setup}
    rng = np.random.default_rng(4)
    model = np.array([250.0, 310.0, 370.0])
    real = [0.8 * m * (1 + 0.01 * rng.standard_normal(3)) for m in model]
    rows = Rows([(i, "rolling_distance_mm") for i in range(3)], np.array([v.mean() for v in real]),
                np.array([v.std(ddof=1) for v in real]), np.full(3, 3), real, np.array([True, True, True]),
                ["mm"] * 3)
    shifts = {setup.name: lambda v: model * (v[setup.key] - 1.0),
              "air_drag": lambda v: -model * 0.2 * v["drag_coefficient"] / 1.0}
    grids = {n: c.prior_grid(4) for n, c in cat.items()}
    d = diagnose(rows, _evaluate(np.tile(model[:, None], 5), shifts), cat, grids, bootstrap=20)
    assert d.best == setup.name and d.candidates[0].kind == "setup"
    assert d.verdict == f"set-up {setup.name} (alias: air_drag)"
    drag = next(c for c in d.candidates if c.name == "air_drag")
    assert drag.accepted and drag.alias_of == setup.name
    assert any(setup.name in g and "air_drag" in g for g in d.producers)


# --- the study's Table 2 on the incline's closed form -----------------------------------------------------------

def _closed_form_incline(scene, preset, conditions, seeds, variants, device=None, overrides=None):
    """Runs of the incline scene by its closed form (the DEM matches it to 0.3 %, scenes/incline.py), every
    hypothesis applied through scene_values; effects are not modelled here (none is asked for)."""
    out = []
    for v in variants:
        per_cond = []
        for cond in conditions:
            base = {**cond, **(overrides or {})}
            p = scene.resolve({**base, **scene_values(scene, preset, base, v or {})}, preset=preset)
            cf = rolling_distance_closed_form(centre_descent(p), 0.5e-3 * p["particle_diameter_mm"],
                                              _main_pair(p, "rolling_friction"), _main_pair(p, "sliding_friction"),
                                              p["incline_deg"])
            per_cond.append([{"rolling_distance_mm": (1e3 * cf["distance"], "mm")} for _ in seeds])
        out.append(per_cond)
    return out


def test_table_2_names_a_cause_that_closes_the_three_gaps_with_one_parameter_set(monkeypatch):
    # the shipped rolling data against the model at `small` (100 mm release, Table 13 and 5): +59 / +35 / +13 %;
    # means of 5 repeats without SD at the stated 10 % CV. The verdict names a cause or an alias group, never
    # "no significant gap", and the named cause at one recalibrated value shrinks the three gaps by >= 0.7
    monkeypatch.setattr(gap_runner, "simulate", _closed_form_incline)
    scene = get_scene("incline")
    real = study_data(["table02_rolling"])
    conds = [c for _, c in real.conditions()]
    d, raw = run_diagnosis(scene, "small", conds, real, [], [], list(range(5)), bootstrap=40)
    assert d.significant.all() and d.verdict != "no significant gap"
    assert d.verdict.startswith(("re-fit", "set-up", "explained by"))
    best = d.candidates[0]
    assert best.accepted and best.shrink >= 0.7 and best.kind in ("shared", "setup")
    assert d.sensitivity is not None and d.sensitivity["verdict_at_1"].split(" (")[0] == d.verdict.split(" (")[0]
    # a single pair's re-fit acts on one material: it cannot close the other two
    single = [c for c in d.candidates if c.name.startswith("pair.")]
    assert single and all(c.shrink < 0.5 for c in single)


def test_the_selftest_hides_set_up_errors_where_they_apply():
    from warpdem.calibration.gap.selftest import CASES, PARAMETER_FACTORS, hidden_cases, score

    cfg = CASES["incline"]
    scene = get_scene("incline")
    cat = catalogue(scene, "tiny", cfg.conditions, cfg.effects, cfg.parameters)
    assert set(cfg.hidden_setup) <= set(cat) and CASES["repose"].hidden_setup and CASES["metering"].hidden_setup
    cases = hidden_cases(cfg, cat, np.random.default_rng(7))
    setups = [(truth, v) for label, truth, v in cases if label == "set-up"]
    assert len(setups) == cfg.magnitudes * len(cfg.hidden_setup)
    for truth, v in setups:
        cand = cat[truth]
        (value,) = v[truth].values()
        if cand.setup.mode == "factor":
            assert any(lo <= value <= hi for lo, hi in PARAMETER_FACTORS) and cand.lo <= value <= cand.hi
        elif cand.setup.mode == "offset":
            assert 0.5 * cand.hi <= abs(value) <= cand.hi
        else:
            assert value in cand.choices
    # a set-up case is scored as found when the set-up value is chosen or in the chosen alias group
    rec = {"label": "set-up", "truth": "setup.incline_deg", "predicted": "set-up", "chosen": "setup.incline_deg",
           "alias_group": ["setup.incline_deg"], "detectable": True, "ledger_gap": True, "chosen_shrink": 0.9}
    out = score([rec, {**rec, "chosen": "shared.wall.rolling_friction", "predicted": "parameter",
                       "alias_group": ["shared.wall.rolling_friction"]}], cfg.effects)
    assert out["setup_rate"] == 0.5 and out["confusion_matrix"]["set-up"]["set-up"] == 1
