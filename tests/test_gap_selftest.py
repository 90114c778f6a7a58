"""The withheld-cause check at the tiny preset (real drop-test simulations), and the CLI around it.

The CI cases are the drop and incline scenes (CASES["drop"], CASES["incline"]): 60 null redraws, every offered
effect (the incline's clumps included), parameter errors and two effects at once, 3 replicates with 5 % noise,
other seeds and half the step for the synthetic data. The repose and metering cases run on demand
(``warpdem gap selftest --scene S``; their measured rates are in calibration/gap/reports/)."""

import json

import pytest

from warpdem.cli import gap as cli
from warpdem.calibration.gap.selftest import CASES, TARGETS, run_selftest


@pytest.fixture(scope="module")
def result():
    return run_selftest("drop", "tiny", device="cpu")


def test_selftest_drop_meets_the_targets_without_false_alarms(result):
    cfg = CASES["drop"]
    nulls = [c for c in result["cases"] if c["label"] == "null"]
    assert len(nulls) == cfg.null_redraws >= 20
    total = sum(sum(r.values()) for r in result["confusion_matrix"].values())
    assert total == len(result["cases"])
    assert {"null", "parameter", "unexplained"} <= set(result["confusion_matrix"]["null"])
    assert result["ledger_false_alarm_rate"] <= 0.10 and result["attribution_false_alarm_rate"] <= 0.10
    assert result["detectable_effect_cases"] >= 2 and result["detectable_parameter_cases"] >= 2
    assert result["top1_rate"] >= 0.9 and result["mean_shrink"] >= 0.7
    assert result["parameter_rate"] >= 0.9  # a restitution error of 1.16-1.25 x, re-fitted as such
    assert all(t["met"] for t in result["targets"].values() if t["measured"] is not None)
    assert set(result["targets"]) == set(TARGETS)
    for case in result["cases"]:
        if case["truth"] == "ground_bounce" and case["chosen"] == "ground_bounce":
            # recalibration recovers the hidden soil restitution (the fine lattice steps 0.015 of it)
            got = next(r for r in case["ranking"] if r["name"] == "ground_bounce")["recalibrated"]
            assert got["soil_restitution"] == pytest.approx(case["hidden"]["ground_bounce"]["soil_restitution"],
                                                            abs=0.05)
        for r in case["ranking"]:
            lo, hi = r["interval"]
            if r["shrink"] is not None and lo is not None:
                assert lo <= r["shrink"] <= hi  # R is inside its own interval


def test_selftest_incline_every_effect_runs_and_parameter_errors_are_re_fits():
    from warpdem.calibration.gap.effects import effects_for_scene

    cfg = CASES["incline"]
    # the incline's case runs its clumps too (an effect added to the library need not join it)
    assert "particle_shape" in cfg.effects and set(cfg.effects) <= set(effects_for_scene("incline"))
    out = run_selftest("incline", "tiny", device="cpu")
    assert out["ledger_false_alarm_rate"] <= 0.10 and out["attribution_false_alarm_rate"] <= 0.10
    assert out["detectable_parameter_cases"] >= 3
    assert out["parameter_rate"] >= 0.9 and out["mean_shrink"] >= 0.7
    # set-up errors (release height, incline angle, release reading) hidden too: diagnosed, mostly found; the
    # measured rate (0.79 at seed 2026, 11 of 14) is below the 0.9 target where a μr re-fit closes the same rows
    assert out["detectable_setup_cases"] >= 3 and out["setup_rate"] >= 0.6
    shapes = [c for c in out["cases"] if c["truth"] == "particle_shape"]
    assert shapes and all(c["verdict"] for c in shapes)  # clumps diagnosed end to end, no crash
    # a diagnosis never names an effect on a dataset made without one
    assert all(c["chosen"] is None for c in out["cases"] if c["label"] == "null")


def test_diagnose_cli_writes_a_report(tmp_path, result):
    # synthetic measurement: the drop on soil of restitution 0.25, three heights, one held out; the PA
    # restitution re-fit is tried too (by default) and cannot reach 0.25 from its prior [0.30, 0.55]
    rows = ["scene,observable,replicate,value,unit,drop_height_mm,material"]
    for h, e in ((20, 0.25), (50, 0.25), (35, 0.25)):
        for k, noise in enumerate((-0.004, 0.0, 0.004, 0.002, -0.002), 1):
            rows.append(f"drop,restitution,{k},{e + noise},-,{h},PA")
    path = tmp_path / "real.csv"
    path.write_text("\n".join(rows) + "\n")
    import argparse

    parser = argparse.ArgumentParser()
    cli.register(parser)
    args = parser.parse_args(["diagnose", "--real", str(path), "--preset", "tiny", "--heldout", "3",
                              "--effects", "ground_bounce,air_drag", "--set", "dt=5e-6", "--out",
                              str(tmp_path / "rep"), "--no-plot"])
    assert cli.run(args) == 0
    content = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert content["best"] == "ground_bounce"
    assert content["ranking"][0]["heldout_shrink"] > 0.7
    assert "Verdict: explained by ground_bounce" in (tmp_path / "rep" / "report.md").read_text()


def _flat(value):
    return {f"cell_masses_g[{k}]": (value, "g") for k in range(1, 6)} | {"cvfu_pct": (float("nan"), "%"),
                                                                       "shaft_torque_N_m": (1e-3, "N m")}


def test_a_case_whose_unmodified_runs_measure_nothing_is_refused_before_its_runs():
    from warpdem.calibration.gap.selftest import check_informative
    from warpdem.errors import ParameterError

    cfg = CASES["metering"]
    filled = [[_flat(1.0 + 0.1 * s) for s in range(3)] for _ in cfg.conditions]
    check_informative(cfg, "tiny", filled)  # cvfu NaN alone is one silent row of 6 (torque is not a compared observable)
    empty = [list(c) for c in filled]
    empty[1] = [_flat(0.0) for _ in range(3)]  # the cells of condition 2 stay empty in every seed
    with pytest.raises(ParameterError, match=r"--preset.*'tiny'.*condition .*6 of 6 rows"):
        check_informative(cfg, "tiny", empty)


def test_the_tiny_metering_case_runs_where_the_tiny_device_delivers_into_every_cell():
    # the study's 25-45 rpm leave tiny's cells empty at its sampling time; the case's tiny conditions do not
    from warpdem.calibration.gap.attribution import simulate
    from warpdem.calibration.gap.selftest import check_informative
    from warpdem.scenes.scene import get_scene

    cfg = CASES["metering"].at_preset("tiny")
    assert cfg.conditions != CASES["metering"].conditions and CASES["metering"].at_preset("small") is CASES["metering"]
    assert all(h < len(cfg.conditions) for h in cfg.heldout)
    res = simulate(get_scene("metering"), "tiny", cfg.conditions, [0], [None], "cpu")[0]
    check_informative(cfg, "tiny", res)
    for cond, (r,) in zip(cfg.conditions, res):
        assert r["mean_cell_mass_g"][0] > 0.3, cond
        assert sum(r[f"cell_masses_g[{k}]"][0] > 0 for k in range(1, 6)) >= 4, cond
