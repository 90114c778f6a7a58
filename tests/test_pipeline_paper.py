"""``warpdem calibrate paper``: the pipeline's stages run as resumable campaigns and the report sets our numbers
beside the study's.

The smoke test (CI) runs the rolling-friction stage at ``tiny`` and checks the inversion against the closed form
of the incline rig, the resume (a second call runs no simulation) and the report; a scene that is not installed
makes its stage a reported skip. The full ``tiny`` pipeline (every stage) is marked slow.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from warpdem.calibration import pipeline as pl
from warpdem.calibration.store import CampaignStore
from warpdem.errors import ParameterError


def test_rolling_stage_smoke_resume_and_report(tmp_path, capsys):
    # stopped by --wall-limit inside its first batch: exit 0, the same command printed to resume, no report yet
    from warpdem import cli

    argv = ["calibrate", "paper", "--preset", "tiny", "--device", "cpu", "--stages", "rolling", "--quiet",
            "--out", str(tmp_path), "--wall-limit", "0.000001"]
    assert cli.main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "wall-time limit reached in campaign 'rolling-PA': 0/" in lines[-2] and "resume with:" in lines[-2]
    assert lines[-1] == "warpdem " + " ".join(argv) and not (tmp_path / "report.md").exists()
    res = pl.run_pipeline("tiny", "cpu", tmp_path, stages=("rolling",))  # resumes it
    with CampaignStore(tmp_path / "pipeline.sqlite") as st:
        assert st.rows("rolling-PA")[0].provenance["resumed_at_s"] > 0.0, "from the checkpoint, not restarted"
    roll = res["stages"]["rolling"]["materials"]
    assert set(roll) == {"PA", "PC", "PLA"}
    from warpdem.scenes.incline import SCENE, rolling_distance_closed_form
    from warpdem.scenes.materials import pair_defaults

    p = SCENE.resolve({}, preset="tiny")
    for m, r in roll.items():
        # simulated distances fall with μr and follow the closed form of a sphere on the rig
        d = np.array(r["distances_mm"])
        assert np.all(np.diff(d) < 0)
        mu_s = pair_defaults("fertilizer", m)["sliding_friction"]
        cf = [1e3 * rolling_distance_closed_form(1e-3 * p["release_height_mm"], 0.5e-3 * p["particle_diameter_mm"], mu, mu_s)["distance"]
              for mu in pl.PLANS["tiny"].mu_r_values]
        assert d == pytest.approx(cf, rel=0.3)
        # the tiny rig (10 mm release) rolls far less than Table 2's 200+ mm: extrapolated, so not used downstream
        assert r["extrapolated"] and r["used"] is None and r["paper_mu_r"] == pl.PAPER["mu_r"][m]
    with CampaignStore(tmp_path / "pipeline.sqlite") as st:
        assert st.campaigns() == ["rolling-PA", "rolling-PC", "rolling-PLA"]
        first = {c: [r.provenance["wall_time_s"] for r in st.rows(c)] for c in st.campaigns()}
    again = pl.run_pipeline("tiny", "cpu", tmp_path, stages=("rolling",))
    assert again["stages"]["rolling"] == res["stages"]["rolling"]
    with CampaignStore(tmp_path / "pipeline.sqlite") as st:
        assert {c: [r.provenance["wall_time_s"] for r in st.rows(c)] for c in st.campaigns()} == first
    report = (tmp_path / "report.md").read_text()
    assert "| PA | 212.09 |" in report and "0.156" in report and "cannot match Table 2" in report
    assert json.loads((tmp_path / "pipeline.json").read_text())["preset"] == "tiny"


def test_missing_scene_is_a_reported_skip(tmp_path, monkeypatch):
    from warpdem.scenes.scene import SCENES

    monkeypatch.setitem(SCENES, "repose", "warpdem.scenes.no_such_scene")
    res = pl.run_pipeline("tiny", "cpu", tmp_path, stages=("repose",))
    assert "not available" in res["stages"]["repose"]["skipped"]
    assert "Skipped: scene 'repose' is not available" in (tmp_path / "report.md").read_text()


def test_table20_and_paper_numbers_shipped():
    from warpdem.calibration.audit import load_table

    soil = load_table("table20_soilbin.csv")
    assert len(soil) == 5
    # Table 20's CVFU column is the population SD over the mean of its five grids (checked on every replicate)
    for s in soil:
        g = np.array([float(s[f"grid{i}_g"]) for i in range(1, 6)])
        assert 100 * g.std() / g.mean() == pytest.approx(float(s["cvfu_pct"]), abs=0.01)
    assert pl.TABLE20_CONFIG["grooves"] == pl.PAPER["structural"]["grooves"] == 7


def test_bad_pipeline_input():
    with pytest.raises(ParameterError, match="--preset"):
        pl.run_pipeline("huge")
    with pytest.raises(ParameterError, match="stages"):
        pl.run_pipeline("tiny", stages=("repos",))


@pytest.mark.slow
def test_full_tiny_pipeline_end_to_end(tmp_path):
    res = pl.run_pipeline("tiny", "cpu", tmp_path)
    st = res["stages"]
    assert set(st) == set(pl.STAGES)
    if "skipped" not in st["metering"]:
        for key, spec in (("structural", pl.STRUCTURAL), ("operating", pl.OPERATING)):
            x = st["metering"][key]
            if "skipped" in x:  # a tiny device may land nothing in some cells: CVFU undefined, reported
                assert "no finite cvfu_pct" in x["skipped"]
                continue
            for name, lo, hi, integer in spec:
                v = x["optimum"][name]
                assert lo <= v <= hi and (not integer or v == int(v))
        t = st["metering"]["table20"]
        assert len(t["sim_cvfu_pct"]) == pl.PLANS["tiny"].table20_runs
    if "skipped" not in st["repose"]:
        assert len(st["repose"]["chosen"]) == 3
        assert len(st["repose"]["verification_deg"]) == pl.PLANS["tiny"].verification_runs
    assert (tmp_path / "report.md").read_text().startswith("# warpdem calibrate paper")
