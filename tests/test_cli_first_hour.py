"""A new user's first hour: bad input of every long command refused
before anything is written, progress and a resume line for long work, a reused run folder cleared of the old
series, quiet consoles (native stderr and warnings), readable results and provenance in every JSON output.

The long commands are exercised with their simulations stood in for (a closed-form drop in ``gap diagnose``),
so each check here runs in seconds; the README's own commands run for real in tests/test_readme_commands.py."""

import json
import os
import sys
import warnings

import numpy as np
import pytest

from warpdem.calibration.gap import runner as gap_runner
from warpdem.cli import build_parser, main
from warpdem.engine.warp_logging import NativeStderr
from warpdem.io import frames as io, run_folder
from warpdem.scenes import run as scene_run
from warpdem.scenes.scene import Measurement

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TABLE20 = os.path.join(ROOT, "calibration", "gap", "data", "table20_soilbin_cells.csv")
DATA = os.path.join(ROOT, "calibration", "gap", "data")


def _no_simulation(*args, **kwargs):
    raise AssertionError("a simulation started before the input was checked")


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty working folder; no scene may be built or simulated in it (bad input fails before)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(gap_runner, "simulate", _no_simulation)
    return tmp_path


BAD = [
    # (name, argv, fragments of the one error line)
    ("gap-real-is-a-folder", ["gap", "diagnose", "--real", DATA], ["--real", "not a folder", "did you mean",
                                                                     "table20_soilbin_cells.csv"]),
    ("gap-real-missing", ["gap", "diagnose", "--real", os.path.join(DATA, "table20_soilbin_cell.csv")],
     ["not found", "did you mean 'table20_soilbin_cells.csv'"]),
    ("gap-no-data", ["gap", "diagnose"], ["--real = 'none'", "--study"]),
    ("gap-seeds", ["gap", "diagnose", "--real", TABLE20, "--seeds", "3"], ["--seeds = 3", ">= 5"]),
    ("gap-grid", ["gap", "diagnose", "--real", TABLE20, "--grid", "0"], ["--grid = 0", "[3, 50]"]),
    ("gap-predict", ["gap", "diagnose", "--real", TABLE20, "--predict", "foo"], ["--predict = 'foo'", "key=value"]),
    ("gap-preset", ["gap", "diagnose", "--real", TABLE20, "--preset", "tiyn"], ["did you mean 'tiny'"]),
    ("gap-scene", ["gap", "diagnose", "--real", TABLE20, "--scene", "meterign"], ["did you mean 'metering'"]),
    ("gap-effect", ["gap", "diagnose", "--real", TABLE20, "--effects", "cohesoin"], ["did you mean 'cohesion'"]),
    ("gap-heldout", ["gap", "diagnose", "--real", TABLE20, "--heldout", "9"], ["--heldout = 9", "condition numbers in [1, 1]"]),
    ("gap-parameter", ["gap", "diagnose", "--real", TABLE20, "--parameters", "pair.fertilizer.PLA.restitutoin"],
     ["did you mean 'pair.fertilizer.PLA.restitution'"]),
    ("gap-set", ["gap", "diagnose", "--real", TABLE20, "--set", "shaft_sped_rpm=30"], ["shaft_sped_rpm"]),
    ("gap-predict", ["gap", "diagnose", "--real", TABLE20, "--predict", "grooves=0"], ["grooves"]),
    ("gap-chunk", ["gap", "diagnose", "--real", TABLE20, "--chunk-worlds", "0"], ["--chunk-worlds = 0"]),
    ("gap-workers", ["gap", "diagnose", "--real", TABLE20, "--workers", "0"], ["--workers = 0"]),
    ("gap-out-is-a-file", ["gap", "diagnose", "--real", TABLE20, "--out", "{file}"], ["--out", "is a file"]),
    ("selftest-scene", ["gap", "selftest", "--scene", "dorp", "--json", "s/x.json"], ["did you mean 'drop'"]),
    ("selftest-effect", ["gap", "selftest", "--effects", "air_dragg", "--json", "s/x.json"], ["air_dragg"]),
    ("rigs-typo", ["calibrate", "rigs", "--rigs", "drop,inclne"], ["--rigs = 'inclne'", "did you mean 'incline'"]),
    ("rigs-variant", ["calibrate", "rigs", "--variants", "tabel13"], ["did you mean 'table13'"]),
    ("rigs-seeds", ["calibrate", "rigs", "--seeds", "0"], ["--seeds = 0"]),
    ("paper-stages", ["calibrate", "paper", "--stages", "rollng,repose"], ["--stages = 'rollng'",
                                                                          "did you mean 'rolling'"]),
    ("doe-design-kind", ["doe", "{campaign}", "--store", "runs/d.sqlite"], ["design.kind = 'bdd'",
                                                                           "did you mean 'bbd'"]),
    ("run-resume-without-checkpoints", ["run", "drop", "--preset", "tiny", "--out", "runs/drop", "--resume",
                                        "runs"], ["--resume = 'runs'", "checkpoint"]),
    ("run-unstable-dt", ["run", "drop", "--preset", "tiny", "--set", "dt=1e-3", "--out", "runs/drop"],
     ["dt = 0.001", "--force-dt"]),
]


@pytest.mark.parametrize("name,argv,fragments", BAD, ids=[c[0] for c in BAD])
def test_bad_input_is_one_line_and_writes_nothing(name, argv, fragments, fresh, capsys):
    (fresh / "notes.txt").write_text("a file")
    (fresh / "c.toml").write_text('scene = "drop"\npreset = "tiny"\nresponses = ["restitution"]\n[design]\n'
                                  'kind = "bdd"\n[[factors]]\nname = "drop_height_mm"\nlow = 20\nhigh = 40\n')
    os.makedirs(fresh / "runs")
    before = sorted(fresh.rglob("*"))
    args = [a.replace("{file}", "notes.txt").replace("{campaign}", "c.toml") for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert sorted(fresh.rglob("*")) == before, "a refused command wrote files (gap-report/, calibration_run/ ...)"


def test_argparse_choices_say_did_you_mean(capsys):
    for argv, hint in ((["calibrate", "rig"], "did you mean 'rigs'?"), (["rnu", "drop"], "did you mean 'run'?"),
                       (["verify", "--case", "rolling_standrd"], "did you mean 'rolling_standard'")):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2 and hint in capsys.readouterr().err


def test_verbose_is_taken_after_every_sub_command():
    parser, _ = build_parser()
    for argv in (["gap", "effects", "--verbose"], ["gap", "diagnose", "--study", "--verbose"],
                 ["calibrate", "rigs", "--verbose"], ["run", "drop", "--verbose"]):
        assert parser.parse_args(argv).verbose is True, argv
    assert parser.parse_args(["gap", "effects"]).verbose is False


# --- quiet console --------------------------------------------------------------------------------------------


def test_native_stderr_is_captured_and_python_stderr_is_not(capfd):
    with NativeStderr() as native:
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver.\n")
        print("a progress line", file=sys.stderr)
    err = capfd.readouterr().err
    assert "CUDA driver" in native.text and "CUDA driver" not in err
    assert "a progress line" in err


def _noisy(args):
    """A command that writes as Warp's native code and the factories do."""
    from warpdem.engine.particles import InsertionWarning

    os.write(2, b"/tmp/wp_kernels_0a1b/broadphase.cpp:100:30: warning: implicit conversion\n")
    for world in range(3):
        warnings.warn(f"factory (world {world}): placed 21 of 22 due particles", InsertionWarning)
    return 0


def test_commands_are_quiet_unless_verbose(monkeypatch, capfd):
    from warpdem.cli import gap

    monkeypatch.setattr(gap, "run", _noisy)
    assert main(["gap", "effects"]) == 0
    err = capfd.readouterr().err
    assert "implicit conversion" not in err and "particles.py" not in err
    assert err.count("warpdem: warning: factory (world 0)") == 1 and "2 more InsertionWarning(s)" in err
    assert main(["gap", "effects", "--verbose"]) == 0
    assert "implicit conversion" in capfd.readouterr().err  # (the warnings go to pytest's own record here)


def test_warp_initialises_quietly_in_python(tmp_path):
    """The README's ten-line example: no banner, no CUDA line (a fresh interpreter, so Warp starts there)."""
    import subprocess

    code = ("from warpdem import ModelBuilder, Material\nb = ModelBuilder()\n"
            "b.add_material(Material('f', poisson_ratio=0.3, density=1500.0, youngs_modulus=1e7))\n"
            "b.set_pair('f', 'f', restitution=0.5, sliding_friction=0.5, rolling_friction=0.1)\n"
            "b.add_particle((0, 0, 0.01), 0.002, 'f')\nb.finalize(device='cpu')\nprint('done')\n")
    env = {k: v for k, v in os.environ.items() if k != "WARPDEM_VERBOSE"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0 and run.stdout.strip() == "done", run.stderr
    assert "initialized" not in run.stdout + run.stderr and "CUDA" not in run.stderr, run.stderr


# --- run: a reused folder, Ctrl-C ------------------------------------------------------------------------------

DROP = ["run", "drop", "--preset", "tiny", "--device", "cpu", "--no-render", "--set", "drop_height_mm=3"]


def test_a_reused_run_folder_is_cleared_of_the_old_series(tmp_path, capsys):
    out = tmp_path / "runs" / "drop"
    (out / "frames").mkdir(parents=True)
    (out / "renders").mkdir()
    (out / "checkpoints").mkdir()
    for stale in ("frames/particles_000099.vtp", "renders/movie.mp4", "checkpoints/checkpoint_0000000001.npz",
                  "cell_masses.csv"):
        (out / stale).write_text("from an earlier run")
    (out / "frames" / "particles.pvd").write_text("<VTKFile/>")
    (out / "summary.json").write_text(json.dumps({"outputs": {"cells": str(out / "cell_masses.csv")}}))
    (out / "run.log").write_text("earlier line\n")
    assert main(DROP + ["--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"{out} held an earlier run: removed its frames/, renders/, checkpoints/" in err
    for stale in ("frames/particles_000099.vtp", "renders", "checkpoints", "cell_masses.csv"):
        assert not (out / stale).exists(), stale
    assert (out / "run.log").read_text().startswith("earlier line")  # the log keeps its lines
    assert len(io.open_frames(out)) >= scene_run.DEFAULT_FRAME_COUNT - 1


def test_clear_previous_run_leaves_a_folder_that_is_not_a_run_alone(tmp_path):
    (tmp_path / "renders").mkdir()
    (tmp_path / "renders" / "mine.png").write_text("a user's picture")
    assert run_folder.clear_previous_run(tmp_path) == [] and (tmp_path / "renders" / "mine.png").is_file()


class _CtrlCAfterTheFirstInterval(scene_run.StopRequest):
    def __enter__(self):
        super().__enter__()
        self.requested = True  # as if Ctrl-C came during the first interval
        return self


def test_ctrl_c_checkpoints_and_the_printed_command_resumes_bitwise(tmp_path, monkeypatch, capsys):
    whole = tmp_path / "whole"
    assert main(DROP + ["--out", str(whole)]) == 0
    expected = json.loads((whole / "summary.json").read_text())["results"]
    capsys.readouterr()
    out = tmp_path / "cut"
    original = scene_run.StopRequest
    monkeypatch.setattr(scene_run, "StopRequest", _CtrlCAfterTheFirstInterval)
    assert main(DROP + ["--out", str(out)]) == 130
    printed = capsys.readouterr().out
    assert "interrupted (Ctrl-C) at t = " in printed and "resume with:" in printed
    resume = printed.strip().splitlines()[-1].split()
    assert resume[:2] == ["warpdem", "run"] and resume[-2:] == ["--resume", str(out)]
    assert "interrupted (Ctrl-C)" in (out / "run.log").read_text()
    assert list((out / "checkpoints").glob("checkpoint_*.npz"))
    monkeypatch.setattr(scene_run, "StopRequest", original)
    assert main(resume[1:]) == 0
    assert json.loads((out / "summary.json").read_text())["results"] == expected


def test_stop_request_stops_at_the_interval_then_at_once(capsys):
    stop = scene_run.StopRequest()
    stop._handler(2, None)
    assert stop.requested and "stopping at the end of this interval" in capsys.readouterr().err
    with pytest.raises(KeyboardInterrupt):
        stop._handler(2, None)


# --- gap diagnose: progress, a store by default, Ctrl-C -------------------------------------------------------


def _fake_drop(scene, preset, conditions, seeds, variants, device=None, overrides=None, progress=None):
    """Closed-form stand-in for drop runs (restitution 0.5 − 0.1 · drag coefficient plus seed noise) that
    reports progress as the real one does."""
    out = []
    for k, v in enumerate(variants):
        cd = (v or {}).get("air_drag", {}).get("drag_coefficient", 0.0)
        out.append([[{"restitution": (0.5 - 0.1 * cd + 0.002 * np.random.default_rng(s).standard_normal(), "")}
                     for s in seeds] for _ in conditions])
        if progress is not None:
            progress((k + 1) * len(conditions) * len(seeds))
    return out


def _drop_csv(tmp_path) -> str:
    rows = ["scene,observable,replicate,value,unit,drop_height_mm,material"]
    rows += [f"drop,restitution,{k},{0.42 + 0.004 * (k - 2)},-,{h},PA" for h in (20, 50) for k in (1, 2, 3)]
    path = tmp_path / "real.csv"
    path.write_text("\n".join(rows) + "\n")
    return str(path)


def test_gap_diagnose_shows_progress_and_keeps_a_store_under_out(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(gap_runner, "simulate", _fake_drop)
    monkeypatch.chdir(tmp_path)
    argv = ["gap", "diagnose", "--real", _drop_csv(tmp_path), "--preset", "tiny", "--effects", "air_drag",
            "--parameters", "none", "--no-plot"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "stage 1, the unmodified model: 10 worlds (1 variant x 2 conditions x 5 seeds)" in err
    assert "candidate air_drag" in err and "/" in err and "left" in err
    assert (tmp_path / "gap-report" / "runs.sqlite").is_file()
    content = json.loads((tmp_path / "gap-report" / "report.json").read_text())
    assert content["versions"]["warpdem"] and content["command"].startswith("warpdem gap diagnose")
    simulated = content["settings"]["worlds_simulated"]
    # the same command again simulates nothing: every world comes back from the store
    monkeypatch.setattr(gap_runner, "simulate", _no_simulation)
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"{simulated} worlds read back from the store gap-report/runs.sqlite" in err


def test_gap_diagnose_ctrl_c_keeps_the_finished_worlds_and_prints_the_command(tmp_path, monkeypatch, capsys):
    calls = []

    def stopped(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt
        calls.append(1)
        return _fake_drop(*args, **kwargs)

    monkeypatch.setattr(gap_runner, "simulate", stopped)
    monkeypatch.chdir(tmp_path)
    argv = ["gap", "diagnose", "--real", _drop_csv(tmp_path), "--preset", "tiny", "--effects", "air_drag",
            "--parameters", "none", "--no-plot", "--out", "g"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "interrupted; 10 finished worlds are kept in g/runs.sqlite" in err
    assert err.strip().splitlines()[-1] == "warpdem " + " ".join(argv)
    monkeypatch.setattr(gap_runner, "simulate", _fake_drop)
    assert main(argv) == 0 and "10 worlds read back from the store" in capsys.readouterr().err


# --- readable results -----------------------------------------------------------------------------------------


def test_verify_prints_inequalities_as_inequalities():
    from warpdem.tools.verify import _above, _result

    assert _above("c", "drift", 0.02, 1e-3).describe().split()[:4] == ["sim", "0.02", ">", "0.001"]
    assert "tol" not in _above("c", "drift", 0.02, 1e-3).describe()
    assert "abs. error" in _result("c", "q", 1e-7, 0.0, 1e-6, absolute=True).describe()
    assert "rel. error" in _result("c", "q", 1.01, 1.0, 0.02).describe()


def test_verify_json_carries_provenance(tmp_path, capsys):
    path = tmp_path / "v" / "verify.json"
    assert main(["verify", "--device", "cpu", "--case", "rolling_standard", "--json", str(path)]) == 0
    record = json.loads(path.read_text())
    assert record["command"] == f"warpdem verify --device cpu --case rolling_standard --json {path}"
    assert set(record["versions"]) == {"warpdem", "warp", "numpy", "python"}


def test_selftest_summary_says_which_targets_were_met():
    from warpdem.cli.gap import selftest_summary

    result = {"preset": "tiny", "device": "cpu", "null_redraws": 60, "detectable_effect_cases": 0,
              "detectable_parameter_cases": 4, "wall_time_s": 12.0, "ledger_false_alarm_rate": 0.05,
              "attribution_false_alarm_rate": 0.0, "top1_rate": None, "parameter_rate": 1.0, "mean_shrink": 0.6,
              "targets": {"ledger_false_alarm_rate": {"target": "<= 0.1", "met": True},
                          "top1_rate": {"target": ">= 0.9", "met": None},
                          "mean_shrink": {"target": ">= 0.7", "met": False},
                          "parameter_rate": {"target": ">= 0.9", "met": True}}}
    text = selftest_summary("drop", result)
    assert "ledger false alarms" in text and "target <= 0.1" in text
    assert "2 of 3 measurable targets met: not met mean held-out shrink R; 1 not measurable" in text
    assert "{" not in text  # no raw JSON


def test_demo_torque_text_follows_its_sign():
    from warpdem.cli.demo import torque_meaning

    assert torque_meaning(2e-3).startswith("> 0: the shaft drives")
    assert torque_meaning(-2e-3).startswith("< 0: the fertilizer pushes the wheels round")


def test_list_params_shows_what_auto_resolves_to(capsys):
    assert main(["run", "drop", "--list-params", "--preset", "tiny"]) == 0
    rows = {line.split()[0]: line.split()[1:3] for line in capsys.readouterr().out.splitlines() if line.strip()}
    from warpdem.scenes.materials import pair_defaults

    assert rows["restitution"] == [f"{pair_defaults('fertilizer', 'PA')['restitution']:g}", "(auto)"]
    assert rows["dt"][0] == "auto"  # known only once the particles are built


def test_help_texts_name_presets_groups_and_formats(capsys):
    for argv, parts in ((["run", "--help"], ["paper-soft-0.3", "paper-soft-0.03", "minutes on a CPU"]),
                        (["bench", "--help"], ["settle and scaling:", "softening:", "compare:", "(default: 200)",
                                               "batch      the operating Box-Behnken design"]),
                        (["doe", "--help"], ["python -m pydoc warpdem.calibration.campaign"]),
                        (["gap", "diagnose", "--help"], ["runs.sqlite", "how long"])):
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        for part in parts:
            assert " ".join(part.split()) in text, (argv, part)


# --- a repose measurement that fails says why -----------------------------------------------------------------


def test_a_failed_repose_measurement_says_why():
    from warpdem.calibration.rigs import _failures, report_markdown
    from warpdem.errors import ParameterError
    from warpdem.scenes.measure import repose_angle
    from warpdem.scenes.repose import measurement_failure

    layer = np.array([[0.004 * i, 0.004 * j, 0.002] for i in range(-5, 6) for j in range(-5, 6)])
    with pytest.raises(ParameterError) as err:
        repose_angle(layer, np.full(len(layer), 0.002), centre=(0, 0, 0), floor_height=0.0)
    reason = measurement_failure(err.value)
    assert reason.startswith("no angle of repose: the flank fit needs a pile whose flank spans")
    m = Measurement
    results = [{"repose_angle_deg": m(21.0), "measurement_failure": m(None)},
               {"repose_angle_deg": m(float("nan")), "measurement_failure": m(reason)}]
    failed = _failures([0, 1], results)
    assert failed == [{"seed": 1, "reason": reason}]
    row = {"variant": "table13", "description": "Table 13", "stiffness_scale": 0.002, "rolling_model": "epsd",
           "angle_deg": {"mean": 21.0, "sd": float("nan"), "n": 1, "values": [21.0]},
           "cone_angle_deg": {"mean": 20.0, "sd": float("nan"), "n": 1, "values": [20.0]}, "error_deg": -1.57,
           "within_target": False, "failed_seeds": failed}
    text = report_markdown({"preset": "tiny", "device": "cpu", "seeds": [0, 1], "wall_time_s": 1.0,
                            "rigs": {"repose": {"rows": [row], "edem_verification_deg": [22.1, 22.34, 22.77],
                                                "target_deg": 22.57, "tolerance_deg": 1.5}}})
    assert "(1 of 2 seeds gave no angle)" in text
