"""The rig report (warpdem.calibration.rigs, `warpdem calibrate rigs`) at the tiny preset.

Physics checked: the drop rig returns the input restitution within 1 % on every plate material (eq. 7); the
incline rig's simulated distances equal the closed form of the standard rolling model, and its μr sweep stops
falling with μr on PLA (μr > μs = 0.173: the granule slides without spinning), which is why the study's
inversion has no solution there. The report states the study's number, ours with its seed spread and the
relative error; the repose variants run in batches of one stiffness and rolling law.
"""

import json
import math

import numpy as np
import pytest
import warp as wp

from warpdem.calibration.rigs import (REPOSE_VARIANTS, VERIFICATION_POINT, doe_stiffness_scale, drop_rig,
                                      incline_readings, incline_rig, plan_repose_batches, report_markdown)
from warpdem.cli import main
from warpdem.errors import ParameterError

wp.config.quiet = True


def test_drop_rig_returns_the_input_restitution():
    d = drop_rig("tiny", "cpu", seeds=(0, 1, 2))
    assert [r["material"] for r in d["rows"]] == ["fertilizer", "PA", "PC", "PLA"]
    for r in d["rows"]:
        assert r["sim"]["n"] == 3
        assert abs(r["relative_error"]) < 0.01 and r["within_target"], r
        assert r["sim"]["sd"] == pytest.approx(0.0, abs=1e-9)  # one sphere on a plane: deterministic


def test_incline_rig_matches_closed_form_and_pla_has_no_solution():
    d = incline_rig("tiny", "cpu", seeds=(0, 1, 2), readings=("lowest_point",))
    rows = {r["material"]: r for r in d["rows"]}
    closed = {(c["reading"], c["mu_s_choice"], c["material"]): c for c in d["closed_form"]}
    for m, r in rows.items():
        assert r["sim_mm"]["mean"] == pytest.approx(closed[("lowest_point", "table13", m)]["distance_mm"], rel=0.01)
        assert r["relative_error"] == pytest.approx(r["sim_mm"]["mean"] / r["study_mm"] - 1.0)
    assert rows["PA"]["inversion"]["monotonic"] and rows["PC"]["inversion"]["monotonic"]
    assert not rows["PLA"]["inversion"]["monotonic"]
    pla = [s["distance_mm"] for s in rows["PLA"]["sweep"] if s["mu_r"] >= 0.18]
    assert max(pla) - min(pla) < 0.01 * min(pla)  # slides to rest at mu_s g: no longer depends on mu_r
    text = report_markdown({"preset": "tiny", "device": "cpu", "seeds": [0, 1, 2], "wall_time_s": 1.0,
                            "rigs": {"incline": d}})
    assert "| lowest_point | PLA | 230.36 |" in text and "not monotonic: no solution" in text


def test_no_release_height_gives_table2_for_all_three_materials():
    """The study's own numbers decide against every reading: at Table 5's μr the heights that reproduce Table 2
    differ between materials by far more than 5 %, whether the granule slides (Table 13's μs) or rolls."""
    rows = incline_readings("small")
    for reading in ("lowest_point", "centre", "along_incline"):
        for choice in ("table13", "rolls"):
            h = [r["height_for_table2_mm"] for r in rows if r["reading"] == reading and r["mu_s_choice"] == choice]
            assert len(h) == 3 and all(math.isfinite(x) for x in h)
            assert max(h) / min(h) > 1.10, (reading, choice, h)
    # the height found reproduces Table 2 in the closed form (lowest-point reading: centre descent = height)
    from warpdem.scenes.incline import rolling_distance_closed_form

    pa = next(r for r in rows if (r["reading"], r["mu_s_choice"], r["material"]) == ("lowest_point", "table13", "PA"))
    d = rolling_distance_closed_form(1e-3 * pa["height_for_table2_mm"], 2.145e-3, 0.156, 0.276)["distance"]
    assert 1e3 * d == pytest.approx(212.09, rel=1e-6)


def test_repose_batches_and_variants():
    worlds, batches = plan_repose_batches(["table13", "verification", "table13_stiffness_1", "standard_rolling",
                                           "half_fill"], "tiny")
    assert batches == [((0.002, "epsd"), ["table13", "verification"]), ((1.0, "epsd"), ["table13_stiffness_1"]),
                       ((0.002, "standard"), ["standard_rolling"]), ((0.002, "epsd"), ["half_fill"])]
    assert worlds["half_fill"]["fill_mass_g"] == pytest.approx(0.5 * worlds["table13"]["fill_mass_g"])
    v = worlds["verification"]
    for key, value in VERIFICATION_POINT.items():
        a, b, prop = key.split(".")[1:]
        assert v.pair(a, b, prop, None) == value
    # G 5.5 MPa at nu 0.3 is E 14.3 MPa, 0.146 of Table 13's 98 MPa
    assert doe_stiffness_scale() == pytest.approx(14.3e6 / 9.8e7, rel=1e-9)
    assert plan_repose_batches(["verification_doe_stiffness"], "small")[1][0][0][0] == pytest.approx(0.1459, abs=1e-4)
    with pytest.raises(ParameterError, match="variant"):
        plan_repose_batches(["table_13"], "tiny")
    with pytest.raises(ParameterError, match="variants"):
        plan_repose_batches(["table13", "table13"], "tiny")
    assert set(REPOSE_VARIANTS) >= {"paper_cylinder", "lift_8mm_per_s", "lift_50mm_per_s"}


def test_report_of_a_repose_result_names_study_and_error():
    row = dict(variant="table13", description="Table 13", stiffness_scale=0.01, rolling_model="epsd",
               angle_deg={"mean": 30.0, "sd": 1.0, "n": 3, "values": [29.0, 30.0, 31.0]},
               cone_angle_deg={"mean": 25.0, "sd": 0.5, "n": 3, "values": [24.5, 25.0, 25.5]},
               error_deg=30.0 - 22.57, within_target=False)
    result = {"preset": "small", "device": "cpu", "seeds": [0, 1, 2], "wall_time_s": 1.0,
              "rigs": {"repose": {"rows": [row], "target_deg": 22.57, "tolerance_deg": 1.5,
                                  "edem_verification_deg": [22.10, 22.34, 22.77]}}}
    text = report_markdown(result)
    assert "30.00 ± 1.00" in text and "+7.43" in text and "| no / no |" in text
    assert "+2.43" in text  # the cone reading's error
    assert "vs EDEM 22.40 ± 0.34" in text and "+7.60" in text
    row.update(cone_angle_deg={"mean": 23.2, "sd": 0.3, "n": 3, "values": [22.9, 23.2, 23.5]})
    assert "| +0.63 |" in report_markdown(result) and "| no / yes |" in report_markdown(result)


def test_cli_writes_report_json_and_plot(tmp_path):
    out = tmp_path / "rigs"
    assert main(["calibrate", "rigs", "--rigs", "drop", "--preset", "tiny", "--seeds", "1", "--device", "cpu",
                 "--out", str(out)]) == 0
    result = json.loads((out / "rigs.json").read_text())
    assert result["preset"] == "tiny" and result["device"] == "cpu"
    assert len(result["rigs"]["drop"]["rows"]) == 4
    assert "Drop test" in (out / "rigs.md").read_text()
    assert (out / "drop.png").stat().st_size > 1000
    assert main(["calibrate", "rigs", "--rigs", "dorp", "--preset", "tiny", "--out", str(out)]) == 2
    assert main(["calibrate", "rigs", "--seeds", "0", "--preset", "tiny", "--out", str(out)]) == 2
    assert main(["calibrate", "rigs", "--variants", "nope", "--preset", "tiny", "--out", str(out)]) == 2
    assert main(["calibrate", "rigs", "--first-seed", "-1", "--preset", "tiny", "--out", str(out)]) == 2


def test_first_seed_runs_the_seeds_that_follow_it(tmp_path):
    """--first-seed S --seeds N runs seeds S … S+N-1 (a study split over processes, each its own seeds)."""
    out = tmp_path / "rigs"
    assert main(["calibrate", "rigs", "--rigs", "drop", "--preset", "tiny", "--seeds", "2", "--first-seed", "4",
                 "--device", "cpu", "--out", str(out)]) == 0
    result = json.loads((out / "rigs.json").read_text())
    assert result["seeds"] == [4, 5] and result["rigs"]["drop"]["seeds"] == [4, 5]
    assert "--first-seed 4" in result["command"]


@pytest.mark.slow
def test_repose_factor_study_runs_batch_by_batch(tmp_path):
    """Two variants of different rolling laws run as two batches of 3 seeds; the JSON holds both, each angle a
    finite mean with a seed spread and the cylinder empty."""
    from warpdem.calibration.rigs import repose_factors

    path = tmp_path / "factors.json"
    out = repose_factors(("table13", "standard_rolling"), "tiny", "cpu", seeds=(0, 1, 2), json_path=path, log=None)
    assert json.loads(path.read_text())["rows"] == json.loads(json.dumps(out["rows"]))
    assert [r["rolling_model"] for r in out["rows"]] == ["epsd", "standard"]
    for r in out["rows"]:
        assert r["angle_deg"]["n"] == 3 and 3.0 < r["angle_deg"]["mean"] < 60.0 and r["angle_deg"]["sd"] > 0.0
        assert r["error_deg"] == pytest.approx(r["angle_deg"]["mean"] - 22.57)
        assert r["particles_in_cylinder"] == 0


def test_clump_variants_have_the_shapes_they_name():
    """λ 1.36 is the study's sphericity 0.97 (two equal spheres 2a(λ − 1) apart: closed-form union volume and
    area), λ 1.6 is the prior's top; both run in Table 13's batch (same stiffness and rolling law)."""
    from warpdem.calibration.gap.effects import get_effect

    def sphericity(lam):
        h = 1.0 - (lam - 1.0)  # cap height each unit sphere loses to the other
        volume = 2.0 * (4.0 / 3.0 * math.pi - math.pi * h * h * (3.0 - h) / 3.0)
        area = 2.0 * (4.0 * math.pi - 2.0 * math.pi * h)
        return math.pi ** (1.0 / 3.0) * (6.0 * volume) ** (2.0 / 3.0) / area

    lam = {n: REPOSE_VARIANTS[n][1]["effects"]["particle_shape"]["aspect_ratio"] for n in ("clumps_sphericity", "clumps_1_6")}
    assert sphericity(lam["clumps_sphericity"]) == pytest.approx(0.97, abs=0.002)
    assert lam["clumps_1_6"] == get_effect("particle_shape").params[0].hi
    _, batches = plan_repose_batches(["table13", "clumps_sphericity", "clumps_1_6"], "small")
    assert [names for _, names in batches] == [["table13", "clumps_sphericity", "clumps_1_6"]]


def test_a_clump_variant_fills_the_cylinder_with_clumps(tmp_path):
    """The shape variant's granules are clumps (the effect is switched on per world) and give a pile."""
    from warpdem.calibration.rigs import repose_factors

    out = repose_factors(("clumps_sphericity",), "tiny", "cpu", seeds=(0,), log=None, command="warpdem x")
    row = out["rows"][0]
    assert out["command"] == "warpdem x"
    assert row["effects"] == {"particle_shape": {"aspect_ratio": 1.36}}
    assert 3.0 < row["angle_deg"]["mean"] < 60.0 and row["particles_in_cylinder"] == 0


def _factor_part(seeds, angles, dt=5.6e-5):
    row = {"variant": "paper_cylinder", "description": "d", "stiffness_scale": 0.01, "rolling_model": "epsd",
           "lift_speed_mm_per_s": 16.7, "cylinder_mm": [100.0, 200.0], "fill_mass_g": 1000.0, "effects": None,
           "angle_deg": {"mean": float(np.mean(angles)), "sd": None, "n": len(angles), "values": angles},
           "cone_angle_deg": {"mean": 0.0, "sd": None, "n": len(angles), "values": [a - 5.0 for a in angles]},
           "error_deg": 0.0, "within_target": False, "settled": True, "particles_in_cylinder": 0, "dt_s": dt,
           "batch_wall_s": 100.0}
    return {"rig": "repose", "preset": "small", "seeds": seeds, "target_deg": 22.57, "tolerance_deg": 1.5,
            "edem_verification_deg": [22.1, 22.34, 22.77], "device": "cpu",
            "wall_time_s": 100.0, "rows": [row], "command": f"run {seeds}"}


def test_merged_seed_runs_pool_the_angles_and_recompute_the_statistics(tmp_path):
    from warpdem.calibration.rigs import merge_repose_factors

    merged = merge_repose_factors([_factor_part([0], [30.0]), _factor_part([1, 2], [31.0, 23.0])])
    row = merged["rows"][0]
    assert merged["seeds"] == [0, 1, 2] and merged["merged_from"] == ["run [0]", "run [1, 2]"]
    assert row["angle_deg"]["n"] == 3 and row["angle_deg"]["mean"] == pytest.approx(28.0)
    assert row["angle_deg"]["sd"] == pytest.approx(np.std([30.0, 31.0, 23.0], ddof=1))
    assert row["cone_angle_deg"]["mean"] == pytest.approx(23.0)
    assert row["error_deg"] == pytest.approx(28.0 - 22.57) and row["batch_wall_s"] == 200.0
    with pytest.raises(ParameterError, match="seed 0 twice"):
        merge_repose_factors([_factor_part([0], [30.0]), _factor_part([0], [31.0])])
    with pytest.raises(ParameterError, match="dt_s"):
        merge_repose_factors([_factor_part([0], [30.0]), _factor_part([1], [31.0], dt=1e-5)])
    with pytest.raises(ParameterError, match="two or more"):
        merge_repose_factors([_factor_part([0], [30.0])])
    paths = []
    for k, part in enumerate([_factor_part([0], [30.0]), _factor_part([1], [32.0])]):
        paths.append(tmp_path / f"p{k}.json")
        paths[-1].write_text(json.dumps(part))
    out = tmp_path / "merged"
    assert main(["calibrate", "rigs", "--merge", *map(str, paths), "--out", str(out)]) == 0
    assert json.loads((out / "repose_factors.json").read_text())["rows"][0]["angle_deg"]["mean"] == 31.0
    assert main(["calibrate", "rigs", "--merge", str(paths[0]), str(tmp_path / "missing.json"),
                 "--out", str(out)]) == 2
