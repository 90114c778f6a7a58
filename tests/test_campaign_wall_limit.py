"""``--wall-limit SECONDS``: a run, a DOE campaign or the calibration pipeline that outlasts one command checkpoints
when its wall time passes, exits 0, prints the one-line command that resumes it, and the resumed run ends bitwise
where an uninterrupted CPU run ends (a GPU command is killed after 10 minutes, so no study-scale step may depend on
finishing inside one).

(``warpdem calibrate --wall-limit`` is tested in test_pipeline_paper.py, on its smoke run.) A limit of 1 µs has always passed by the end of the first interval, and every command advances at least one
interval, so these tests stop at a known place without timing anything.
"""

from __future__ import annotations

import json
import shlex
import time
import types

import numpy as np
import pytest

from test_campaign_batches import drop_campaign
from test_campaign_resume import CAMPAIGN_TOML
from warpdem import cli
from warpdem.calibration import campaign as cp
from warpdem.calibration.store import CampaignStore
from warpdem.errors import ParameterError

PASSED = "0.000001"
"""A wall-time limit [s] that has passed when the first interval ends."""


def _warpdem(argv, capsys) -> tuple[int, list[str]]:
    """Run ``warpdem ARGV`` in this process; the exit code and the lines printed on stdout."""
    capsys.readouterr()
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().out.strip().splitlines()


def _resume_line(lines) -> list[str]:
    """The resume command printed last, as arguments after the program name."""
    assert "resume with:" in lines[-2], lines
    words = shlex.split(lines[-1])
    assert words[0] == "warpdem"
    return words[1:]


def test_run_wall_limit_then_resume_is_bitwise(tmp_path, capsys):
    base = ["run", "drop", "--preset", "tiny", "--device", "cpu", "--seeds", "2", "--set", "dt=1e-5", "--no-render"]
    code, _ = _warpdem(base + ["--out", tmp_path / "whole"], capsys)
    assert code == 0
    code, lines = _warpdem(base + ["--out", tmp_path / "cut", "--wall-limit", PASSED], capsys)
    assert code == 0 and "wall-time limit reached at t = " in lines[-2]
    argv = _resume_line(lines)
    assert argv[-2:] == ["--resume", str(tmp_path / "cut")] and argv[:-2] == [str(a) for a in base] + [
        "--out", str(tmp_path / "cut"), "--wall-limit", PASSED]
    assert not (tmp_path / "cut" / "summary.json").exists()
    code, lines = _warpdem(argv, capsys)  # the printed command: one more interval, then stopped again
    assert code == 0 and _resume_line(lines) == argv, "the resume line replaces --resume, never repeats it"
    code, lines = _warpdem(argv[:argv.index("--wall-limit")] + argv[argv.index("--wall-limit") + 2:], capsys)
    assert code == 0 and "resume with:" not in "\n".join(lines)
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    cut = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert cut["simulated_time_s"] == whole["simulated_time_s"]
    assert cut["worlds"] == whole["worlds"] and cut["mass_balance"] == whole["mass_balance"]


def test_wall_limit_needs_an_output_folder(capsys):
    with pytest.raises(ParameterError, match="--wall-limit = 10.0 is invalid: accepted a value together with --out"):
        from warpdem.cli import run as run_cli

        run_cli.run(types.SimpleNamespace(scene="drop", list_params=False, preset="tiny", set=[], device="cpu",
                                          seed=None, seeds=1, out=None, frames=None, force_dt=False, no_render=True,
                                          checkpoint_every=None, resume=None, wall_limit=10.0))
    assert cli.main(["run", "drop", "--preset", "tiny", "--out", "x", "--wall-limit", "0"]) == 2
    assert "--wall-limit = 0.0 is invalid: accepted a value in (0, inf)" in capsys.readouterr().err


@pytest.mark.parametrize("scene_name, duration, measured", [("incline", 0.03, False), ("metering", 0.15, True)])
def test_advance_stopped_twice_then_finished_equals_uninterrupted_state(tmp_path, scene_name, duration, measured):
    """Engine level, every dynamic array and the scene's results compared: the incline rig (tangential and
    rolling history on two planes) and the metering device while its factories fill it and the wheel turns
    (meshes, factory RNG, sensors), each stopped twice by a passed deadline and resumed from its checkpoints."""
    from warpdem.engine.checkpoint import Checkpointer, latest_checkpoint
    from warpdem.scenes.run import WallLimitReached, advance
    from warpdem.scenes.scene import get_scene

    scene = get_scene(scene_name)
    p = scene.resolve({}, preset="tiny")

    def build():
        return scene.build([p, p], [0, 1], "cpu")

    whole = build()
    advance(whole, duration=duration)
    cut = build()
    with pytest.raises(WallLimitReached) as stop:
        advance(cut, duration=duration, control=Checkpointer(tmp_path), deadline=0.0)
    assert 0.0 < stop.value.time < duration and stop.value.checkpoint.is_file()
    for deadline in (0.0, None):
        cut = build()
        control = Checkpointer(tmp_path, resume_from=latest_checkpoint(tmp_path))
        try:
            advance(cut, duration=duration, control=control, deadline=deadline)
        except WallLimitReached as again:
            assert deadline is not None and again.time > stop.value.time
    assert cut.state.time == whole.state.time and cut.state.step_count == whole.state.step_count
    for name, arr in vars(whole.state).items():
        if hasattr(arr, "numpy"):
            assert np.array_equal(arr.numpy(), getattr(cut.state, name).numpy()), name
    if not measured:  # the particle has not reached the incline's foot yet: no rolling distance to measure
        return
    a, b = scene.measure(whole), scene.measure(cut)
    assert [{k: m.as_dict() for k, m in r.items()} for r in a] == [{k: m.as_dict() for k, m in r.items()} for r in b]


def test_campaign_stopped_mid_batch_keeps_rows_and_resumes_bitwise(tmp_path, monkeypatch):
    """A batch stopped mid-way resumes from its checkpoint as the same group of rows; finished batches stay in
    the store and are never run again; the end equals the uninterrupted campaign exactly."""
    from warpdem.calibration import executors
    from warpdem.scenes import run

    c = drop_campaign(batch_size=6)  # 17 tasks -> batches of 6, 6, 5
    whole = cp.run_campaign(c, tmp_path / "whole.sqlite")
    store = tmp_path / "cut.sqlite"
    with pytest.raises(cp.CampaignInterrupted) as stop:  # passed at once: batch 0 does one interval
        cp.run_campaign(c, store, deadline=0.0)
    assert (stop.value.done, stop.value.total, stop.value.checkpointed) == (0, 17, 1)
    root = cp.checkpoint_root(store, c.name)
    assert root == (tmp_path / "cut.checkpoints" / c.name).resolve() and len(list(root.glob("batch-*/checkpoint_*.npz"))) == 1
    with CampaignStore(store) as st:
        first = st.value(c.name, "interrupted_batches")
        assert first == [[[t.row, t.seed] for t in c.tasks()[:6]]]
    # a clock that passes the deadline once the first batch is stored: batch 0 finishes from its checkpoint,
    # batch 1 is never started
    clock = types.SimpleNamespace(now=0.0, time=lambda: clock.now, perf_counter=time.perf_counter)
    monkeypatch.setattr(executors, "time", clock)
    monkeypatch.setattr(run, "time", clock)

    def passed(results):
        clock.now = 2.0

    with pytest.raises(cp.CampaignInterrupted) as stop:
        cp.run_campaign(c, store, deadline=1.0, on_batch=passed)
    assert (stop.value.done, stop.value.checkpointed) == (6, 0)
    assert not list(root.glob("batch-*")), "a finished batch's checkpoints are removed"
    monkeypatch.undo()
    with CampaignStore(store) as st:
        kept = {(r.row, r.seed): r.provenance for r in st.rows(c.name, "done")}
    assert all(p["resumed_at_s"] > 0.0 for p in kept.values()), "batch 0 resumed, not restarted"
    resumed = cp.run_campaign(c, store)
    assert resumed.complete
    for a, b in zip(resumed.rows, whole.rows):
        assert (a.row, a.seed, a.params) == (b.row, b.seed, b.params)
        assert a.responses == b.responses  # bitwise: the same floats
        if (a.row, a.seed) in kept:
            assert a.provenance == kept[(a.row, a.seed)], "a stored row is never run again"


def test_doe_cli_wall_limit_prints_the_resume_command(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.toml").write_text(CAMPAIGN_TOML.replace("batch_size = 2", "batch_size = 9"))
    argv = ["doe", "c.toml", "--store", "runs/c.sqlite", "--export", "runs/out/c.csv", "--quiet",
            "--wall-limit", PASSED]
    code, lines = _warpdem(argv, capsys)
    assert code == 0 and "wall-time limit reached in campaign 'drop-bbd': 0/17 (row, seed) runs stored, 1 batch" \
        in lines[-2]
    assert _resume_line(lines) == argv, "the same command resumes"
    code, lines = _warpdem(argv[:-2], capsys)
    assert code == 0 and "17/17" in lines[0]
    assert (tmp_path / "runs" / "out" / "c.csv").is_file(), "export folders are created like run --out's"
    # row numbers agree: screen table, CSV and store all count design rows from 0
    screen = [int(line.split()[0]) for line in lines[2:19]]
    assert lines[1].split()[0] == "row" and screen == list(range(17))
    import csv

    with open(tmp_path / "runs" / "out" / "c.csv", newline="") as f:
        assert [int(r["row"]) for r in csv.DictReader(f)] == list(range(17))
    with CampaignStore(tmp_path / "runs" / "c.sqlite") as st:
        assert [r.row for r in st.rows("drop-bbd")] == list(range(17))


def test_doe_cli_bad_file_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.toml").write_text(CAMPAIGN_TOML.replace('"rebound_height_mm"', '"rebound_hieght_mm"'))
    assert cli.main(["doe", "c.toml", "--store", "runs/c.sqlite"]) == 2
    err = capsys.readouterr().err
    assert "responses[1] = 'rebound_hieght_mm' is invalid" in err and "did you mean 'rebound_height_mm'" in err
    assert not (tmp_path / "runs").exists()


def test_doe_cli_output_paths_are_checked_before_work(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.toml").write_text(CAMPAIGN_TOML)
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    for option, value, problem in (("--export", "adir", "accepted a file path (this is a folder)"),
                                   ("--store", "afile/s.sqlite", "accepted a path whose folder can be created"),
                                   ("--plots", "afile", "accepted a folder")):
        argv = ["doe", "c.toml", "--store", "runs/s.sqlite", option, value]
        if option == "--store":
            argv = ["doe", "c.toml", option, value]
        assert cli.main(argv) == 2
        assert f"{option} = '{value}' is invalid: {problem}" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists(), "nothing run, nothing written"
