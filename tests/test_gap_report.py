"""The gap CLI's help and checks before any run, condition numbering, and the markdown / JSON report's wording."""

import argparse
import json

import numpy as np
import pytest

from warpdem.calibration.gap import runner as gap_runner
from warpdem.cli import gap as cli
from warpdem.calibration.gap.observables import selected
from warpdem.errors import ParameterError, WarpDEMError


def _parse(argv):
    parser = argparse.ArgumentParser()
    cli.register(parser)
    return parser.parse_args(argv)


def _no_simulation(*args, **kwargs):
    raise AssertionError("a simulation started before the input was checked")


def test_diagnose_help_says_defaults_and_outputs(capsys):
    with pytest.raises(SystemExit):
        _parse(["diagnose", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for part in ("(default: small)", "default: 4", "(default: gap-report)", "report.md", "report.json",
                 "waterfall.png", "--no-plot do not draw", "--device DEVICE Warp device", "in file order"):
        assert part in text


def test_observables_command_lists_names_and_units(capsys):
    assert cli.run(_parse(["observables", "metering"])) == 0
    out = capsys.readouterr().out
    assert "cell_masses_g[k]" in out and "k = 1 … cell_count (default 5)" in out
    assert any(line.split()[:2] == ["cvfu_pct", "%"] for line in out.splitlines())
    with pytest.raises(ParameterError, match="did you mean 'metering'"):
        cli.run(_parse(["observables", "meterin"]))


def test_simulated_units_are_checked_against_the_list():
    assert selected("drop", {"restitution": (0.4, ""), "drop_height_mm": (20.0, "mm")}) == {"restitution": (0.4, "")}
    with pytest.raises(WarpDEMError, match="reports restitution in 'mm'"):
        selected("drop", {"restitution": (0.4, "mm")})


@pytest.mark.parametrize("row, extra, message", [
    ("metering,cell_mass_g[1],1,20,g", [], "did you mean 'cell_masses_g\\[1\\]'"),
    ("metering,cvfu_pct,1,8,rpm", [], "unit = 'rpm'"),
    ("metering,cvfu_pct,1,8,%", ["--heldout", "1"], "at most 0 of the 1 conditions"),
    ("metering,cvfu_pct,1,8,%", ["--heldout", "x"], "--heldout = 'x'"),
    ("metering,cvfu_pct,1,8,%", ["--effects", "cohesoin"], "did you mean 'cohesion'"),
    ("metering,cvfu_pct,1,8,%", ["--preset", "smal"], "did you mean 'small'"),
    ("metering,cvfu_pct,1,8,%", ["--predict", "shaft_sped_rpm=30"], "shaft_sped_rpm"),
    ("metering,cvfu_pct,1,8,%", ["--parameters", "pair.fertilizer.PLA.restitutoin"],
     "did you mean 'pair.fertilizer.PLA.restitution'"),
])
def test_diagnose_rejects_bad_input_before_any_simulation(tmp_path, monkeypatch, row, extra, message):
    monkeypatch.setattr(gap_runner, "simulate", _no_simulation)
    path = tmp_path / "real.csv"
    path.write_text("scene,observable,replicate,value,unit\n" + row + "\n")
    with pytest.raises(ParameterError, match=message):
        cli.run(_parse(["diagnose", "--real", str(path), "--no-plot", "--out", str(tmp_path / "rep"), *extra]))


def _fake_drop(scene, preset, conditions, seeds, variants, device=None, overrides=None):
    """Closed-form stand-in for drop runs: restitution 0.5 − 0.1 · drag coefficient, plus seed noise."""
    out = []
    for v in variants:
        cd = (v or {}).get("air_drag", {}).get("drag_coefficient", 0.0)
        out.append([[{"restitution": (0.5 - 0.1 * cd + 0.002 * np.random.default_rng(s).standard_normal(), "")}
                     for s in seeds] for _ in conditions])
    return out


def _drop_report(tmp_path, monkeypatch, heights, extra, measured=0.42, simulate=_fake_drop, out="rep"):
    monkeypatch.setattr(gap_runner, "simulate", simulate)
    rows = ["scene,observable,replicate,value,unit,drop_height_mm,material"]
    rows += [f"drop,restitution,{k},{measured + 0.004 * (k - 2)},-,{h},PA" for h in heights for k in (1, 2, 3)]
    path = tmp_path / "real.csv"
    path.write_text("\n".join(rows) + "\n")
    out = tmp_path / out
    assert cli.run(_parse(["diagnose", "--real", str(path), "--preset", "tiny", "--effects", "air_drag",
                           "--out", str(out), "--no-plot", *extra])) == 0
    return json.loads((out / "report.json").read_text()), (out / "report.md").read_text()


def test_condition_numbers_are_file_order_in_the_report_and_for_heldout(tmp_path, monkeypatch):
    # file order 50, 20, 35 mm; sorted labels would put 20 first
    content, text = _drop_report(tmp_path, monkeypatch, (50, 20, 35), ["--heldout", "2"])
    assert "Condition 1: drop_height_mm=50." in text and "Condition 2: drop_height_mm=20." in text
    roles = {r["condition"]: r["role"] for r in content["ledger"]}
    assert roles == {"drop_height_mm=50": "train", "drop_height_mm=20": "heldout", "drop_height_mm=35": "train"}
    ledger = [line.split("|") for line in text.splitlines() if "restitution [" in line]
    assert {cells[1].strip(): cells[3].strip() for cells in ledger} == {"1": "train", "2": "heldout", "3": "train"}
    assert content["condition_parameters"][1] == {"drop_height_mm": 20, "material": "PA"}
    # held out: the report says so, and the JSON carries what a script needs to read it
    assert content["in_sample"] is False and "held-out conditions: 2." in text and "rms z (held-out rows)" in text
    assert content["thresholds"]["alpha"] == 0.05 and content["thresholds"]["min_shrink"] == 0.3
    assert content["ranking"][0]["recalibrated_units"] == {"drag_coefficient": "-"}
    assert content["command"].startswith("warpdem gap diagnose --real ") and "--heldout 2" in content["command"]


def test_in_sample_report_defines_its_terms_and_never_says_held_out(tmp_path, monkeypatch):
    content, text = _drop_report(tmp_path, monkeypatch, (50, 20), [])
    assert content["in_sample"] is True and "held-out" not in text and "| heldout |" not in text
    assert "rms z (training rows)" in text and "In-sample only" in text
    # the definitions come right after the verdict paragraph, before the run settings and the ledger
    assert text.index("**Verdict:") < text.index("## How to read this") < text.index("## 0. How the simulation")
    for part in ("z** = (sim − real) / SE with SE = sqrt(sd_sim² / n_sim + sd_real² / n_real)",
                 "z < 0: the simulation is too low", "R** (shrink) = 1 − rms z_with / rms z_without",
                 "1 closes the gap, 0 no help", "groove filling → conveying → outlet → free fall → ground",
                 "over 100 bootstrap resamples", "*unexplained*:", "*no significant gap*:",
                 "`restitution` [-]: coefficient of restitution", "Made with: `warpdem gap diagnose --real"):
        assert part in text
    assert "**air drag** (`air_drag`): Air drag on the granules" in text and "prior [" in text


def test_rerender_of_an_older_report_json_puts_the_scale_first_with_cause_and_remedy(tmp_path):
    from warpdem.calibration.gap.report import rerender

    # the keys of a report.json written before in_sample, thresholds and condition_parameters were stored
    row = {"condition": "shaft_speed_rpm=35", "observable": "cell_masses_g[1]", "unit": "g", "role": "train",
           "sim_mean": 0.1, "sim_sd": 0.1, "real_mean": 22.0, "real_sd": 1.8, "real_n": 5, "gap": -21.9, "z": -27.0,
           "significant": True}
    old = {"verdict": "unexplained", "best": None, "ledger": [row, {**row, "observable": "cvfu_pct", "unit": "%"}],
           "localisation": {"condition": [{"group": "shaft_speed_rpm=35", "share": 1.0, "rms_z": 27.0, "rows": 2}]},
           "ranking": [{"effect": "cohesion", "title": "cohesion (simplified JKR)", "recalibrated":
                        {"cohesion_energy_density": 5940.0}, "heldout_shrink": 0.0015, "interval_90": [-0.005, 0.02],
                        "train_rms_z": 27.0, "heldout_rms_z": 27.0}],
           "alias_groups": [["cohesion"]], "prediction": None, "conditions": 1, "scene": "metering", "preset": "tiny",
           "source": "t.csv", "settings": {"preset_overrides": {
               "cell_length_mm": {"value": 40.0, "default": 200.0},
               "fertilizer_mass_g": {"value": 15.0, "default": 2000.0},
               "sampling_start_s": {"value": 0.6, "default": 2.0}},
               "set": {"sampling_start_s": 1.6}, "seeds": 5, "grid": 3, "effects": ["cohesion"], "heldout": []}}
    (tmp_path / "report.json").write_text(json.dumps(old))
    text = rerender(tmp_path, command="warpdem gap diagnose --study --scene metering --preset tiny").read_text()
    scale = text.index("**First, the scale: the simulation gives 0.0045 × the measured values**")
    assert scale < text.index("ranks first") < text.index("## How to read this")
    assert "`cell_length_mm` = 40.0 (scene default 200.0) and `fertilizer_mass_g` = 15.0" in text
    assert "rerun with `--preset paper` or give the measured test setup (`cell_length_mm`" in text
    assert "Made with: `warpdem gap diagnose --study --scene metering --preset tiny`" in text
    # a parameter set twice appears once, with its effective value; a single candidate is no alias group
    assert text.count("sampling_start_s") == 1 and "`sampling_start_s` = 1.6 (instead of the preset's 0.6" in text
    assert "cannot tell apart; telling them apart needs another observable or condition): none." in text
    assert "cohesion_energy_density = 5.94e+03 J/m^3" in text and "prior [0, 12000]" in text
    assert "held-out" not in text and "- **by condition**: condition 1 100 %" in text


def test_a_prediction_without_an_accepted_effect_says_so_and_what_its_interval_is(tmp_path, monkeypatch):
    content, text = _drop_report(tmp_path, monkeypatch, (50, 20), ["--predict", "drop_height_mm=30"], measured=0.5)
    assert content["verdict"] == "no significant gap" and content["alias_groups"] == []
    assert "Model: no candidate effect applied (none was accepted)." in text
    assert "Mean over 5 seeds and 90 % interval = 5th to 95th percentile of the seeds' values" in text
    assert "No compared quantity differs from its measurement beyond noise" in text


def test_diagnose_with_a_store_again_simulates_nothing_and_reports_the_same(tmp_path, monkeypatch):
    store = str(tmp_path / "runs.sqlite")
    first, _ = _drop_report(tmp_path, monkeypatch, (50, 20, 35), ["--heldout", "2", "--store", store,
                                                                   "--chunk-worlds", "10"])
    again, _ = _drop_report(tmp_path, monkeypatch, (50, 20, 35), ["--heldout", "2", "--store", store],
                            simulate=_no_simulation, out="rep2")
    assert first["settings"]["worlds_read_from_store"] == 0 and first["settings"]["worlds_simulated"] > 0
    assert again["settings"]["worlds_simulated"] == 0
    assert again["settings"]["worlds_read_from_store"] == first["settings"]["worlds_simulated"]
    assert again["verdict"] == first["verdict"] and again["ranking"] == first["ranking"]
    assert "--store" in again["command"]
    with pytest.raises(ParameterError, match="--chunk-worlds"):
        cli.run(_parse(["diagnose", "--study", "--scene", "metering", "--chunk-worlds", "0", "--no-plot",
                        "--out", str(tmp_path / "x")]))
