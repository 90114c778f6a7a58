"""The gap report's device-path section (calibration/gap/path.py): the stage ledger, the bounds and the CVFU
split for Table 20 against stand-in simulated results, and its place in the report of `warpdem gap diagnose`."""

import argparse
import json

import numpy as np
import pytest

from warpdem.calibration.gap import runner as gap_runner
from warpdem.calibration.gap.bounds import counting_cv, cv_split
from warpdem.calibration.gap.data import study_data
from warpdem.calibration.gap.path import path_markdown, path_section
from warpdem.cli import gap as cli

FLOWS = {"wheel_flow_g_per_s": 22.6, "mean_mass_flow_g_per_s": 22.3, "cells_flow_g_per_s": 22.0}


def _seed(s: int) -> dict:
    """One seed's flat results: 22 g/s at the cells, a little more upstream (filling), 4.4 g cells."""
    rng = np.random.default_rng(s)
    flat = {k: (v + 0.2 * rng.standard_normal(), "g/s") for k, v in FLOWS.items()}
    flat.update({"wheel_mass_g": (22.6 * 1.0, "g"), "outlet_mass_g": (22.3, "g"), "cells_mass_g": (22.0, "g"),
                 "cvfu_pct": (12.0 + rng.standard_normal(), "%"), "mean_cell_mass_g": (4.4, "g")})
    return flat


def _table20():
    real = study_data(["table20_soilbin"])
    return real, [c for _, c in real.conditions()]


def test_section_for_table20_has_the_stage_ledger_bounds_and_split():
    real, conditions = _table20()
    seeds = [_seed(s) for s in range(5)]
    section = path_section("metering", "paper", conditions, [seeds], real)
    c = section["conditions"][0]
    assert [r["stage"] for r in c["stages"]] == ["wheel", "outlet", "cells"]  # no tube in these runs
    cells = c["stages"][-1]
    # the measured cells' flow: 21.55 g per 200 mm at 1 m/s (the scene's defaults: Table 20 gives no set-up)
    assert cells["real_flow_g_per_s"]["mean"] == pytest.approx(107.77, abs=0.01)
    assert c["test_setup"]["from"]["cell_length_mm"].startswith("scene default")
    sim = np.mean([s["cells_flow_g_per_s"][0] for s in seeds])
    assert cells["sim_flow_g_per_s"]["mean"] == pytest.approx(sim) and cells["real_over_sim"] == pytest.approx(
        107.77 / sim, abs=0.01)
    assert cells["sim_g_per_turn"] == pytest.approx(sim * 60 / 35)
    assert cells["sim_psi"] == pytest.approx(cells["sim_g_per_turn"] / c["bounds"]["eq1_g_per_turn"])
    assert c["stages"][0]["real_flow_g_per_s"] is None and c["stages"][0]["path_stage"] == "conveying"
    wheel = np.mean([s["wheel_flow_g_per_s"][0] for s in seeds])
    assert c["sim_wheel_to_cells_pct"] == pytest.approx(100 * (sim / wheel - 1))
    m = c["measured"]
    assert m["stage"] == "cells" and m["level"] == "beyond the swept cylinder" and m["setup_question"]
    assert m["reference"] == "simulated" and m["reconcile"]["wheels_into_one_strip"] == pytest.approx(107.77 / sim,
                                                                                                      abs=0.01)
    cv = c["cv"]
    assert cv["real_cvfu_pct"]["mean"] == pytest.approx(8.682, abs=1e-3) and cv["real_cell_mass_g"]["mean"] \
        == pytest.approx(21.553, abs=1e-3)
    assert cv["sim_counting_pct"] == pytest.approx(100 * counting_cv(4.4))
    split = cv_split(cv["sim_cvfu_pct"]["mean"], 8.682, 4.4, 21.5532)
    assert cv["split"]["flow_level_pct"] == pytest.approx(split.flow_level_pct, abs=1e-3)
    assert json.loads(json.dumps(section)) == section  # JSON as it stands
    text = "\n".join(path_markdown(section))
    for part in ("## The device's path", "| groove discharge at the wheel | conveying |", "| ground cells | ground |",
                 "mean cell mass · V / ℓ", "beyond the swept cylinder", "A set-up or data question",
                 "wheels (or rows) discharging into one strip", "flow level", "uniformity", "counting CV",
                 "one alias group", "tachometer", "groove-passing frequency"):
        assert part in text, part
    assert path_section("drop", "tiny", conditions, [seeds], real) is None and path_markdown(None) == []


def test_section_without_simulated_stages_or_measured_cvfu():
    # older stand-ins report no stage flows: only the measured cells' row; without a measured CVFU, no split
    real, conditions = _table20()
    seeds = [{"cvfu_pct": (10.0, "%"), "mean_cell_mass_g": (1.0, "g")} for _ in range(3)]
    c = path_section("metering", "tiny", conditions, [seeds], real)["conditions"][0]
    assert [r["stage"] for r in c["stages"]] == ["cells"] and c["stages"][0]["sim_flow_g_per_s"] is None
    assert c["measured"]["reference"] == "eq. 1 at psi = 1" and "split" in c["cv"]
    assert c["parameters"]["cell_length_mm"] == 40.0  # the preset's cells, beside the test's 200 mm
    assert "### Condition" in "\n".join(path_markdown({"preset": "tiny", "conditions": [c]}))


def test_diagnose_report_carries_the_section(tmp_path, monkeypatch):
    def fake(scene, preset, conditions, seeds, variants, device=None, overrides=None):
        return [[[_seed(s) for s in seeds] for _ in conditions] for _ in variants]

    monkeypatch.setattr(gap_runner, "simulate", fake)
    parser = argparse.ArgumentParser()
    cli.register(parser)
    args = parser.parse_args(["diagnose", "--real", "calibration/gap/data/table20_soilbin_cells.csv",
                              "--preset", "tiny", "--effects", "delivery_tube", "--parameters", "none", "--grid", "3",
                              "--out", str(tmp_path / "rep"), "--no-plot"])
    assert cli.run(args) == 0
    content = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert content["path"]["preset"] == "tiny" and content["path"]["conditions"][0]["measured"]["setup_question"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert text.index("## 2. Where the gap is") < text.index("## The device's path") < text.index("## 3. Which")
