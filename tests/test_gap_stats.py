"""The gap ledger's statistics on data drawn from a known null (numpy only, no DEM), the acceptance rule of the
attribution, parameter re-fits against effects, and the scale warning on exact zeros."""

import math

import numpy as np
import pytest

from warpdem.calibration.gap.attribution import Rows, alias_groups, diagnose
from warpdem.calibration.gap.effects import EFFECTS
from warpdem.calibration.gap.ledger import holm, welch_tests
from warpdem.calibration.gap.parameters import ParameterCandidate, complexity, parameter_candidates
from warpdem.calibration.gap.report import _scale_ratio
from warpdem.scenes.base import get_scene


def _null_ledgers(rng, redraws, rows, seeds=5, replicates=3, sim_sd=1.0, real_sd=1.0):
    """Ledgers of ``rows`` rows whose simulation and measurement share their mean (the null): p [redraw, row]."""
    sim = rng.normal(0.0, sim_sd, (redraws, rows, seeds))
    real = rng.normal(0.0, real_sd, (redraws, rows, replicates))
    ps = []
    for k in range(redraws):
        _, _, _, p, _ = welch_tests(sim[k].mean(1), sim[k].std(1, ddof=1), seeds, real[k].mean(1),
                                    real[k].std(1, ddof=1), replicates)
        ps.append(p)
    return np.array(ps)


@pytest.mark.parametrize("sim_sd, real_sd", [(1.0, 1.0), (1.0, 0.5), (1.0, 0.2)])
def test_null_rows_reject_at_the_nominal_rate_and_the_ledger_at_most_alpha(sim_sd, real_sd):
    # 3 replicates and 5 seeds, as a user's data, the replicates as noisy as the seeds or less: Welch's t keeps
    # the per-row rate at α and Holm the ledger's chance of any gap at about α
    rng = np.random.default_rng(12)
    p = _null_ledgers(rng, 600, 12, sim_sd=sim_sd, real_sd=real_sd)
    per_row = float(np.mean(p < 0.05))
    assert 0.035 <= per_row <= 0.065
    ledger = float(np.mean([holm(row)[0].any() for row in p]))
    assert ledger <= 0.10


def test_welch_is_liberal_in_the_far_tail_when_three_replicates_carry_the_noise():
    # the known limit of the Welch–Satterthwaite approximation (and of any test that sees only the row): when
    # the measured SD is 3–5 x the seed SD and comes from 3 replicates, a replicate SD drawn small makes ν look
    # like the seeds' 4 while the truth is closer to 2; at Holm's α / 12 this gives 10–17 % of 12-row null
    # ledgers (measured here; the README and the report say so). The bound keeps a regression visible.
    rng = np.random.default_rng(12)
    p = _null_ledgers(rng, 600, 12, sim_sd=0.25, real_sd=1.0)
    assert 0.04 <= float(np.mean(p < 0.05)) <= 0.075
    assert float(np.mean([holm(row)[0].any() for row in p])) <= 0.20


def test_normal_reading_of_z_is_what_made_null_ledgers_show_gaps():
    # the rule the ledger replaced: |z| > 3 as if normal; with 3 replicates of the only noise (a deterministic
    # simulation: ν = 2) it rejects ~9.5 % of rows, so most 12-row null ledgers "show a gap"
    rng = np.random.default_rng(3)
    real = rng.normal(0.0, 1.0, (600, 12, 3))
    se, z, dof, p, note = welch_tests(np.zeros((600, 12)), 0.0, 5, real.mean(2), real.std(2, ddof=1), 3)
    assert np.all(dof == 2) and np.all(note == 1)
    assert np.mean(np.abs(z) > 3) > 0.07
    assert np.mean(np.any(np.abs(z) > 3, axis=1)) > 0.5
    assert np.mean([holm(row)[0].any() for row in p]) <= 0.10


def test_edge_cases_of_the_row_test():
    se, z, dof, p, note = welch_tests(
        [1.0, 1.0, 1.0, 1.0, 1.0], [0.0, 0.1, 0.0, 0.1, 0.0], [5, 5, 5, 1, 5],
        [1.0, 0.9, 0.9, 0.9, 0.9], [0.0, math.nan, 0.0, 0.1, math.nan], [3, 1, 3, 3, 1])
    assert p[0] == 1.0 and z[0] == 0.0 and note[0] == 5  # both exact and equal: no gap
    # one replicate: it borrows the simulation's SD, ν = 4 (the seeds')
    assert note[1] == 4 and se[1] == pytest.approx(0.1 * math.sqrt(1 / 5 + 1)) and dof[1] == pytest.approx(4.0)
    assert p[2] == 0.0 and note[2] == 5  # both exact, several samples each, and different: an exact gap
    # one seed: it borrows the replicates' SD, and their degrees of freedom (one estimate, ν = 2)
    assert note[3] == 3 and se[3] == pytest.approx(0.1 * math.sqrt(1 + 1 / 3)) and dof[3] == pytest.approx(2.0)
    # an exact simulation against a single measurement says nothing about noise: not testable, never rejected
    assert note[4] == 6 and math.isnan(p[4]) and math.isnan(z[4])
    rejected, adjusted = holm(p)
    assert not rejected[4] and rejected[2] and not rejected[0]


def test_holm_step_down_matches_its_definition():
    p = np.array([0.01, 0.04, 0.03, 0.005])
    rejected, adjusted = holm(p, 0.05)
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 → 0.02, 0.03, 0.06, 0.06 (monotone)
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert rejected.tolist() == [True, False, False, True]


def _rows(real_values, train):
    n = len(real_values)
    return Rows([(i, "y") for i in range(n)], np.array([v.mean() for v in real_values]),
                np.array([v.std(ddof=1) for v in real_values]), np.full(n, len(real_values[0])), list(real_values),
                np.array(train), ["-"] * n)


def _flat_rows(n, train):
    """n rows measured as 0 ± 0.1 over 5 replicates (summaries only)."""
    return Rows([(i, "y") for i in range(n)], np.zeros(n), np.full(n, 0.1), np.full(n, 5), [None] * n,
                np.array(train), ["-"] * n)


def _evaluate(base, shifts):
    """evaluate() of a fake model: the unmodified [row, seed] array plus shifts[name](values) [rows]."""
    def evaluate(variants):
        out = []
        for v in variants:
            arr = base.copy()
            for name, values in (v or {}).items():
                arr = arr + np.asarray(shifts[name](values))[:, None]
            out.append(arr)
        return out
    return evaluate


def test_a_gap_on_training_rows_only_explains_nothing():
    # condition 1 (training) differs beyond noise, the held-out condition does not: no blind judgement
    rng = np.random.default_rng(5)
    real = [np.array([1.0, 1.01, 0.99]), 0.5 + 0.01 * rng.standard_normal(3)]
    base = np.array([[0.5] * 5, [0.5] * 5]) + 0.001 * rng.standard_normal((2, 5))
    shifts = {"cohesion": lambda v: np.array([v["cohesion_energy_density"] / 12000.0, 0.0])}
    d = diagnose(_rows(real, [True, False]), _evaluate(base, shifts), EFFECTS,
                 {"cohesion": EFFECTS["cohesion"].prior_grid(4)}, bootstrap=20)
    assert d.significant[0] and not d.significant[1]
    assert d.verdict == "no gap on the held-out conditions" and d.best is None


def test_a_parameter_re_fit_is_preferred_to_an_effect_that_explains_as_well():
    # a restitution 0.8 x the model's value lowers every row by 0.2 e0; "ground_bounce" (two parameters)
    # can do the same: the re-fit (one parameter, no new physics) is chosen and both form an alias group
    e0 = 0.42
    param = ParameterCandidate("pair.fertilizer.PA.restitution", e0, 0.7 * e0, 1.3 * e0, "restitution")
    cat = {"ground_bounce": EFFECTS["ground_bounce"], param.name: param}
    rng = np.random.default_rng(8)
    base = np.full((4, 5), e0)
    truth = 0.8 * e0
    real = [truth + 0.004 * rng.standard_normal(3) for _ in range(4)]
    shifts = {param.name: lambda v: np.full(4, v[param.name] - e0),
              "ground_bounce": lambda v: np.full(4, (v["soil_restitution"] - 0.1) / 0.3 * (truth - e0) * 1.6)}
    grids = {n: c.prior_grid(4 if len(c.params) == 1 else 7) for n, c in cat.items()}
    d = diagnose(_rows(real, [True, True, False, False]), _evaluate(base, shifts), cat, grids, bootstrap=30)
    assert complexity(param) == 1 and complexity(EFFECTS["ground_bounce"]) == 3
    assert d.best == param.name and d.candidates[0].kind == "parameter"
    assert d.candidates[0].best[param.name] == pytest.approx(truth, abs=0.02)
    assert any(param.name in g and "ground_bounce" in g for g in d.alias_groups)
    # the effect mimics the re-fit on the measured rows: it is the re-fit's alias, not the cause
    assert d.verdict == f"re-fit {param.name} (alias: ground_bounce)"
    assert next(c for c in d.candidates if c.name == "ground_bounce").alias_of == param.name


def test_the_drop_offers_the_restitution_of_each_plate_material_around_its_table_value():
    cands = parameter_candidates(get_scene("drop"), "tiny", [{"material": "PA"}, {"material": "PLA"}])
    assert set(cands) == {"pair.fertilizer.PA.restitution", "pair.fertilizer.PLA.restitution"}
    pa = cands["pair.fertilizer.PA.restitution"]
    assert pa.value == pytest.approx(0.422) and (pa.lo, pa.hi) == pytest.approx((0.7 * 0.422, 1.3 * 0.422))
    assert pa.material == "PA" and pa.title == "re-fit fertilizer–PA restitution"
    # a value set with --set moves the prior's centre
    moved = parameter_candidates(get_scene("drop"), "tiny", [{"material": "PA"}], {"restitution": 0.5})
    assert moved["pair.fertilizer.PA.restitution"].value == pytest.approx(0.5)
    incline = parameter_candidates(get_scene("incline"), "tiny", [{"material": "PC"}])
    assert set(incline) == {f"pair.fertilizer.PC.{p}" for p in ("restitution", "sliding_friction",
                                                                "rolling_friction")}


def test_scale_ratio_leaves_out_exact_zeros():
    row = {"sim_mean": 0.0, "real_mean": 22.0}
    assert math.isnan(_scale_ratio([row, {"sim_mean": 0.0, "real_mean": 0.0}]))
    assert _scale_ratio([row, row, {"sim_mean": 21.0, "real_mean": 22.0}]) == pytest.approx(21 / 22)
    assert _scale_ratio([{"sim_mean": 5.0, "real_mean": 0.0}, {"sim_mean": 20.0, "real_mean": 10.0}]) == 2.0


def test_diagnose_finds_the_effect_that_closes_a_linear_gap_and_reports_aliases():
    # truth: real = 0; unmodified sim = 0.5; "cohesion" shifts every row by −0.8 k / 12000 (k in its prior),
    # "air_drag" does nothing: cohesion must close the held-out gap, air_drag not
    rng = np.random.default_rng(0)
    rows = _flat_rows(4, [True, True, True, False])
    base = 0.5 + 0.01 * rng.standard_normal((4, 5))
    shifts = {"cohesion": lambda v: np.full(4, -0.8 * v["cohesion_energy_density"] / 12000.0),
              "air_drag": lambda v: np.zeros(4)}
    grids = {n: EFFECTS[n].prior_grid(4) for n in shifts}
    d = diagnose(rows, _evaluate(base, shifts), EFFECTS, grids, bootstrap=20)
    assert d.best == "cohesion" and d.verdict == "explained by cohesion"
    top = d.candidates[0]
    # the fine stage runs θ on a lattice of 0.1 coded units = 600 J/m^3 of this prior
    assert top.best["cohesion_energy_density"] == pytest.approx(0.5 / 0.8 * 12000, abs=600)
    assert top.shrink > 0.9 and top.interval[0] > 0.5 and top.interval[0] <= top.shrink <= top.interval[1]
    assert not d.candidates[1].accepted
    # the same change twice is one alias group
    sig = np.array([1.0, 2.0, 3.0])
    from types import SimpleNamespace

    cands = [SimpleNamespace(name="a", signature=sig), SimpleNamespace(name="b", signature=2 * sig),
             SimpleNamespace(name="c", signature=-sig)]
    assert alias_groups(cands) == [["a", "b"]]  # "c" is like no other: in no group


def test_diagnose_says_no_gap_within_noise():
    rows = _flat_rows(3, [True, True, False])
    base = 0.01 * np.random.default_rng(1).standard_normal((3, 5))
    grids = {"air_drag": EFFECTS["air_drag"].prior_grid(4)}
    d = diagnose(rows, _evaluate(base, {"air_drag": lambda v: np.full(3, 0.1 * v["drag_coefficient"])}),
                 EFFECTS, grids, bootstrap=10)
    assert d.verdict == "no significant gap" and d.best is None
    assert not any(c.accepted for c in d.candidates)


def test_pooling_the_replicate_cv_per_observable_calibrates_the_tail_and_keeps_the_rate():
    # the case Welch alone cannot calibrate (replicate SD 4 x the seed SD, 3 replicates): with the relative SD
    # of each observable pooled over its 4 conditions (ν = 8 for the measured side) the ledger is back at ≈ α
    from warpdem.calibration.gap.ledger import pooled_relative_sd

    rng = np.random.default_rng(21)
    names = [f"{o}" for o in ("a", "b", "c") for _ in range(4)]  # 3 observables x 4 conditions
    level = np.repeat([10.0, 50.0, 200.0], 4)
    any_gap, rates = [], []
    for _ in range(600):
        sim = level[:, None] * (1 + 0.0125 * rng.standard_normal((12, 5)))
        real = level[:, None] * (1 + 0.05 * rng.standard_normal((12, 3)))
        sd, dof = pooled_relative_sd(names, real.mean(1), real.std(1, ddof=1), np.full(12, 3))
        assert np.all(dof == 8)
        _, _, _, p, _ = welch_tests(sim.mean(1), sim.std(1, ddof=1), 5, real.mean(1), sd, 3, dof)
        rates.append(np.mean(p < 0.05))
        any_gap.append(holm(p)[0].any())
    assert 0.035 <= float(np.mean(rates)) <= 0.065
    assert float(np.mean(any_gap)) <= 0.08


def test_a_row_no_seed_measured_is_not_testable_and_warns_nothing():
    import warnings

    from warpdem.calibration.gap.attribution import row_tests

    rows = Rows(keys=[(0, "a"), (0, "b")], real_mean=np.array([1.0, 2.0]), real_sd=np.array([0.1, 0.1]),
                real_n=np.array([3, 3]), real_values=[None, None], train=np.array([True, True]), units=["", ""])
    sim = np.array([[1.0, 1.1, 0.9], [np.nan, np.nan, np.nan]])  # row b: every seed NaN (e.g. no mass sampled)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = row_tests(sim, rows)
    assert np.isfinite(t.z[0]) and not np.isfinite(t.z[1]) and not t.significant[1]
