"""The gap diagnosis wired to the metering scene: derived flow harmonics, Table 20 data, effects on the device,
the diagnose pipeline end to end (fast: a closed-form stand-in for the simulation; slow: real tiny runs)."""

import argparse
import json
import math

import numpy as np
import pytest

from warpdem.calibration.gap import runner as gap_runner
from warpdem.cli import gap as cli
from warpdem.errors import ParameterError
from warpdem.calibration.gap.data import study_data
from warpdem.calibration.gap.effects import build_with_effects, effects_for_scene, mesh_stage
from warpdem.calibration.gap.observables import derived, flow_harmonics, groove_frequency, scene_observables
from warpdem.scenes.base import Measurement, advance, get_scene


def test_flow_harmonics_read_the_amplitudes_at_the_groove_frequency():
    # Z = 6 grooves at 35 rpm: 3.5 Hz; flow sampled every 0.05 s (Nyquist 10 Hz: harmonics 1 and 2 only)
    dt, f = 0.05, 3.5
    t = dt * (np.arange(60) + 0.5)
    flow = 100.0 + 12.0 * np.cos(2 * math.pi * f * t) + 5.0 * np.sin(2 * math.pi * 2 * f * t + 0.3)
    amp = flow_harmonics(flow, t, (2.0, 3.0), f, dt)
    assert len(amp) == 2
    assert amp[0] == pytest.approx(12.0, rel=0.02) and amp[1] == pytest.approx(5.0, rel=0.03)
    # a run shorter than 4 periods gives none, a zero shaft speed none
    assert flow_harmonics(flow[:20], t[:20], (0.5, 1.0), f, dt) == []
    assert flow_harmonics(flow, t, (2.0, 3.0), 0.0, dt) == []


def test_metering_derived_observable_uses_z_n_over_60():
    p = {"grooves": 7, "shaft_speed_rpm": 30.0, "flow_window_s": 0.02}
    assert groove_frequency(p) == pytest.approx(3.5)
    t = 0.02 * (np.arange(150) + 0.5)
    res = {"mass_flow_g_per_s": Measurement((50 + 8 * np.cos(2 * math.pi * 3.5 * t)).tolist(), "g/s"),
           "flow_time_s": Measurement(t.tolist(), "s"), "sampling_window_s": Measurement([1.5, 2.5], "s")}
    amp = derived("metering", p, res)["flow_harmonics_g_per_s"]
    assert amp.unit == "g/s" and len(amp.value) == 3  # 3 x 3.5 Hz < 25 Hz Nyquist
    assert amp.value == pytest.approx([8.0, 0.0, 0.0], abs=0.2)
    assert derived("drop", p, res) == {}


def test_table20_is_one_metering_condition_with_the_compared_observables():
    real = study_data(["table20_soilbin"])
    (scene, cond), = real.conditions()
    assert scene == "metering"
    p = get_scene("metering").resolve(cond, preset="tiny")  # every column is a metering parameter
    assert (p["grooves"], p["shaft_speed_rpm"], p["inscribed_diameter_mm"]) == (7, 35, 37)
    names = {o.observable for o in real.observations.values()}
    assert {n.split("[")[0] for n in names} == {"cell_masses_g", "cvfu_pct", "mean_cell_mass_g"}
    assert {n.split("[")[0] for n in names} <= set(scene_observables("metering"))
    cells = np.array([next(o for o in real.observations.values() if o.observable == f"cell_masses_g[{k}]").values
                      for k in range(1, 6)])
    mean = next(o for o in real.observations.values() if o.observable == "mean_cell_mass_g")
    assert mean.values == pytest.approx(cells.mean(axis=0), abs=1e-3)
    assert mean.stats()[0] == pytest.approx(21.55, abs=0.01)


def test_stage_results_are_observables_mapped_to_their_stage():
    from warpdem.calibration.gap.locate import localise, stage_of
    from warpdem.scenes.metering import STAGES

    known = scene_observables("metering")
    for _, mass, flow, _ in STAGES:  # every stage's mass and flow can be named by a data file, with its unit
        assert known[mass].unit == "g" and known[flow].unit == "g/s"
    assert [stage_of(f) for _, _, f, _ in STAGES] == ["conveying", "outlet", "free fall", "ground"]
    assert stage_of("cells_flow_g_per_s") == "ground" and stage_of("cell_masses_g[3]") == "ground"
    where = localise(["c"] * 3, ["wheel_flow_g_per_s", "mean_mass_flow_g_per_s", "cells_flow_g_per_s"],
                     np.array([0.0, 1.0, 3.0]))
    assert {g["group"]: g["share"] for g in where["stage"]} == pytest.approx({"conveying": 0.0, "outlet": 0.1,
                                                                             "ground": 0.9})


def test_every_metering_effect_attaches_to_the_device():
    scene = get_scene("metering")
    settings = [None, {"cohesion": {"cohesion_energy_density": 5000.0}},
                {"shaft_ripple": {"ripple_amplitude": 0.2, "ripple_order": 1.0}},
                {"housing_vibration": {"amplitude_m": 3e-4, "frequency_hz": 20.0}},
                {"delivery_tube": {"tube_diameter_m": 0.03}},
                {"ground_bounce": {"soil_restitution": 0.2, "soil_friction": 0.6}},
                {"air_drag": {"drag_coefficient": 0.8}},
                {"size_width": {"width_factor": 1.5}}]
    assert {e for x in settings[1:] for e in x} <= set(effects_for_scene("metering"))
    worlds = [scene.resolve({}, preset="tiny") for _ in settings]
    sim = build_with_effects(scene, worlds, list(range(len(settings))), "cpu", settings)
    m = sim.model
    coh = m.pair_cohesion.numpy().reshape(len(settings), m.material_count, -1)
    assert coh[1].max() == 5000.0 and coh[0].max() == 0.0 and coh[2:].max() == 0.0
    names = [type(e).__name__ for e in m.extensions]
    assert {"RippleStage", "DragStage"} <= set(names) and names.count("MeshBodiesStage") == 2  # device + tube
    tube = [e for e in m.extensions if type(e).__name__ == "MeshBodiesStage"][1]
    assert [int(w) for w in tube.body_world] == [4]
    # the tube's exit becomes a stage of the path in its world only, 10 mm above the ground, under the outlet
    stages = sim.outputs.stage_gates
    assert list(stages) == ["wheel", "outlet", "tube_exit"] and stages["tube_exit"].worlds == {4}
    exit_gate = stages["tube_exit"].gate
    assert exit_gate.point[2] == pytest.approx(sim.outputs.ground_height[4] + 0.01)
    assert stages["tube_exit"].height[4] == pytest.approx(exit_gate.point[2])
    bodies = mesh_stage(m)
    shaken = {int(bodies.body_world[b]) for b in range(bodies.body_count)
              if bodies.kinematics[b].oscillation_frequency == 20.0}
    assert shaken == {3}
    widened = [type(f.size_distribution).__name__ == "WidenedSizes" for f in sim.outputs.factories]
    assert widened == [False] * 7 + [True]  # only world 7's fill draws the wider law
    advance(sim, duration=0.01)  # the stages run on the device scene
    assert np.isfinite(sim.state.particle_q.numpy()).all()


@pytest.mark.slow
def test_the_tube_exit_balances_with_the_outlet_and_what_lies_between():
    # a tiny run (~1 min on the CPU) with a 30 mm tube: over the run, the outlet's net mass = what fell past
    # the tube's exit height + what is between the outlet gate and that height at the end; the tube itself
    # (inside its radius) takes part of it, since the bare tube is narrower than the outlet
    scene = get_scene("metering")
    worlds = [scene.resolve({}, preset="tiny")]
    sim = build_with_effects(scene, worlds, [7], "cpu", [{"delivery_tube": {"tube_diameter_m": 0.03}}])
    advance(sim)
    r = scene.measure(sim)[0]
    stages = sim.outputs.stage_gates
    outlet, tube = stages["outlet"].gate, stages["tube_exit"].gate
    q = sim.state.particle_q.numpy().astype(float)
    between = (q[:, 2] >= tube.point[2]) & (q[:, 2] < sim.outputs.gate_z) & sim.state.particle_active.numpy().astype(bool)
    held = float(sim.model.particle_mass.numpy().astype(float)[between].sum())
    out_net = float(outlet.mass_in.sum() - outlet.mass_out.sum())
    exit_net = float(tube.mass_in.sum() - tube.mass_out.sum())
    assert exit_net > 0.5 * out_net and exit_net + held == pytest.approx(out_net, rel=1e-5)
    assert r["tube_exit_mass_g"].value > 0.0 and r["tube_exit_flow_g_per_s"].unit == "g/s"


def _fake_simulate(scene, preset, conditions, seeds, variants, device=None, overrides=None):
    """Closed-form stand-in for the metering runs: a delivery tube of diameter D evens the cells (CVFU
    12 − 200 (D − 0.02) %) and does not change the mean cell mass; cohesion lowers every cell by k / 1000 g."""
    out = []
    for v in variants:
        per_c = []
        for _ in conditions:
            per_s = []
            for s in seeds:
                rng = np.random.default_rng(s)
                d = (v or {}).get("delivery_tube", {}).get("tube_diameter_m", 0.02)
                k = (v or {}).get("cohesion", {}).get("cohesion_energy_density", 0.0)
                cvfu = 12.0 - 200.0 * (d - 0.02) + 0.2 * rng.standard_normal()
                cells = 21.5 - k / 1000.0 + 0.3 * rng.standard_normal(5)
                flat = {f"cell_masses_g[{i + 1}]": (float(c), "g") for i, c in enumerate(cells)}
                flat["cvfu_pct"] = (float(cvfu), "%")
                flat["mean_cell_mass_g"] = (float(cells.mean()), "g")
                per_s.append(flat)
            per_c.append(per_s)
        out.append(per_c)
    return out


def test_diagnose_cli_on_table20_reports_in_sample_shrink_and_the_optimum(tmp_path, monkeypatch):
    monkeypatch.setattr(gap_runner, "simulate", _fake_simulate)
    parser = argparse.ArgumentParser()
    cli.register(parser)
    args = parser.parse_args(["diagnose", "--study", "--scene", "metering", "--preset", "tiny", "--grid", "4",
                              "--effects", "cohesion,delivery_tube", "--predict", "optimum",
                              "--out", str(tmp_path / "rep"), "--no-plot"])
    assert cli.run(args) == 0
    content = json.loads((tmp_path / "rep" / "report.json").read_text())
    # measured CVFU 8.68 %: the stand-in's tube closes it at D = 0.02 + (12 − 8.68) / 200 ≈ 0.0366 m
    assert content["best"] == "delivery_tube" and content["in_sample"] is True
    assert content["ranking"][0]["recalibrated"]["tube_diameter_m"] == pytest.approx(0.0366, abs=0.002)
    # R over every row: the cell rows, which the tube does not move, keep their (within-noise) part of the gap
    assert content["ranking"][0]["heldout_shrink"] > 0.5
    assert content["ranking"][0]["interval_90"][0] <= content["ranking"][0]["heldout_shrink"] \
        <= content["ranking"][0]["interval_90"][1]
    names = [q["name"] for q in content["prediction"]["quantities"]]
    assert names == [f"cell_masses_g[{k}]" for k in range(1, 6)] + ["cvfu_pct", "mean_cell_mass_g"]
    assert "working_length_mm=31.0" in content["prediction"]["condition"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "In-sample only" in text and "Verdict: explained by delivery_tube" in text and "held-out" not in text
    assert "Model: with delivery_tube (tube_diameter_m=" in text
    assert "`cell_length_mm` = 40.0 (default 200.0)" in text


def test_diagnose_refuses_a_preset_whose_cells_stay_empty_before_the_candidate_runs(tmp_path, monkeypatch):
    # tiny samples from 0.65 s, when a 35 rpm shaft has not yet filled its grooves: every cell is empty
    calls = []

    def empty(scene, preset, conditions, seeds, variants, device=None, overrides=None):
        calls.append(len(variants))
        out = _fake_simulate(scene, preset, conditions, seeds, variants, device, overrides)
        return [[[{k: ((0.0 if k != "cvfu_pct" else math.nan), u) for k, (_, u) in flat.items()} for flat in per_s]
                 for per_s in per_c] for per_c in out]

    monkeypatch.setattr(gap_runner, "simulate", empty)
    parser = argparse.ArgumentParser()
    cli.register(parser)
    args = parser.parse_args(["diagnose", "--study", "--scene", "metering", "--preset", "tiny",
                              "--effects", "cohesion,delivery_tube", "--out", str(tmp_path / "rep"), "--no-plot"])
    with pytest.raises(ParameterError, match=r"--preset = 'tiny'.*7 of 7 rows are NaN or 0.*small"):
        cli.run(args)
    assert calls == [1]  # only the unmodified model was run


@pytest.mark.slow
def test_diagnose_on_table20_runs_the_metering_scene_at_tiny(tmp_path):
    # real tiny runs (~10 min on 2 cores): 5 seeds x (baseline + 3 tube diameters), then the optimum
    parser = argparse.ArgumentParser()
    cli.register(parser)
    args = parser.parse_args(["diagnose", "--study", "--scene", "metering", "--preset", "tiny", "--grid", "3",
                              "--effects", "delivery_tube", "--set", "sampling_start_s=1.6", "--predict",
                              "optimum", "--out", str(tmp_path / "rep"), "--no-plot"])
    assert cli.run(args) == 0
    content = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert len(content["ledger"]) == 7 and content["in_sample"]
    assert content["verdict"] in ("explained by delivery_tube", "unexplained", "no significant gap")
    cells = [r for r in content["ledger"] if r["observable"].startswith("cell_masses_g")]
    assert all(r["sim_mean"] > 0 for r in cells)  # the strip is reached at 35 rpm with the later start
