"""Checkpoint / restart: a run restarted from a checkpoint ends bitwise in the same state as a straight run
(CPU), a checkpoint cut short or altered is refused, and a restart with other inputs is refused."""

import json
from collections import namedtuple
from dataclasses import dataclass
import shutil

import numpy as np
import pytest
from test_robust_helpers import assert_same_state, box_sim, state_of

from warpdem.engine.accounting import mass_balance, start_accounting
from warpdem.engine.checkpoint_state import HostArray, Record, Rng, Rows
from warpdem.engine.checkpoint import (CheckpointError, Checkpointer, checkpoint_files, latest_checkpoint,
                                load_checkpoint, save_checkpoint)
from warpdem.cli import main
from warpdem.scenes.run import advance
from warpdem.scenes.scene import SceneOutputs
from warpdem.engine.watchdog import install_watchdog


def _box(**kw):
    sim = box_sim(**kw)
    install_watchdog(sim)
    start_accounting(sim)
    return sim


def test_box_restart_equals_straight_run_bitwise(tmp_path):
    # straight run with checkpoints every 5 ms (the factory inserts until ~16 ms, so the restart point lies
    # mid-insertion: RNG, queue, counters and activated slots' radii and masses must all come back)
    a = _box()
    advance(a, control=Checkpointer(tmp_path / "a", every=0.005, keep=10))
    files = checkpoint_files(tmp_path / "a")
    assert [round(load_checkpoint(f).time, 6) for f in files] == [0.02, 0.015, 0.01, 0.005]
    middle = load_checkpoint(files[2])
    # contacts with history exist at the restart, between particles and with the walls
    assert middle.entries["state/contact_partner"].max() >= 0 and middle.entries["state/wall_key"].max() >= 0
    assert np.abs(middle.entries["state/contact_tangential_spring"]).max() > 0
    assert 0 < a.outputs.factories[0].delivered_count
    b = _box()
    advance(b, control=Checkpointer(tmp_path / "b", every=0.005, keep=10, resume_from=middle))
    assert_same_state(state_of(a), state_of(b))
    fa, fb = a.outputs.factories[0], b.outputs.factories[0]
    assert (fa.delivered_count, fa.delivered_mass) == (fb.delivered_count, fb.delivered_mass) == (8, fa.delivered_mass)
    assert fa.rng.random() == fb.rng.random()
    assert mass_balance(b)["closed"] and mass_balance(b) == mass_balance(a)


def test_restart_without_restoring_differs(tmp_path):
    # the comparison above can fail: a run that restarts from the wrong step does not match
    a = _box()
    advance(a, control=Checkpointer(tmp_path / "a", every=0.005, keep=10))
    b = _box()
    advance(b, duration=0.015)
    b.state.time = 0.0
    assert not np.array_equal(a.state.particle_q.numpy(), b.state.particle_q.numpy())


def _drop(args, capsys):
    rc = main(["run", "drop", "--preset", "tiny", "--device", "cpu", "--no-render", *args])
    return rc, capsys.readouterr()


def test_drop_scene_resume_through_the_cli(tmp_path, capsys):
    straight = tmp_path / "straight"
    rc, _ = _drop(["--out", str(straight), "--checkpoint-every", "0.03"], capsys)
    assert rc == 0
    ends = {f.name: load_checkpoint(f) for f in checkpoint_files(straight)}
    assert len(ends) == 2  # the newest two are kept
    # a run killed after the 0.09 s checkpoint: only that one is left
    killed = tmp_path / "killed"
    shutil.copytree(straight / "checkpoints", killed / "checkpoints")
    newest = checkpoint_files(killed)[0]
    newest.unlink()
    resumed = tmp_path / "resumed"
    rc, out = _drop(["--out", str(resumed), "--checkpoint-every", "0.03", "--resume", str(killed)], capsys)
    assert rc == 0, out.err
    s1 = json.loads((straight / "summary.json").read_text())
    s2 = json.loads((resumed / "summary.json").read_text())
    assert s1["results"] == s2["results"] and s1["simulated_time_s"] == s2["simulated_time_s"]
    assert s2["mass_balance"]["closed"]
    final_straight = ends[newest.name].entries
    final_resumed = load_checkpoint(resumed / "checkpoints" / newest.name).entries
    for key in final_straight:
        if key.startswith("state/"):
            np.testing.assert_array_equal(final_straight[key], final_resumed[key], err_msg=key)


def test_truncated_checkpoint_is_refused(tmp_path, capsys):
    sim = _box(factory=False)
    sim.solver.step(20)
    path = save_checkpoint(sim, tmp_path / "checkpoint_0000000020.npz")
    assert not list(tmp_path.glob("*.tmp"))  # written to a temporary file, then renamed
    assert load_checkpoint(path).step_count == 20
    raw = path.read_bytes()
    cut = tmp_path / "cut" / "checkpoint_0000000040.npz"
    cut.parent.mkdir()
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="incomplete or corrupt.*cut short"):
        load_checkpoint(cut)
    # one flipped byte in an array: the zip CRC or the checksum catches it
    bad = bytearray(raw)
    bad[len(raw) // 3] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(bad))
    with pytest.raises(CheckpointError, match="corrupt|checksum"):
        load_checkpoint(tmp_path / "flip.npz")
    # a folder whose newest file is cut short falls back to the older valid one, with a warning
    shutil.copy(path, cut.parent / path.name)
    warnings = []
    assert latest_checkpoint(cut.parent, warn=warnings.append).step_count == 20
    assert "checkpoint_0000000040.npz" in warnings[0]
    # through the CLI: the cut file itself is refused with exit code 2 and no traceback
    rc, out = _drop(["--resume", str(cut)], capsys)
    assert rc == 2 and "incomplete or corrupt" in out.err and "Traceback" not in out.err


def test_resume_with_other_inputs_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    rc, _ = _drop(["--set", "drop_height_mm=2", "--out", str(run), "--checkpoint-every", "0.01"], capsys)
    assert rc == 0
    rc, out = _drop(["--set", "drop_height_mm=3", "--resume", str(run)], capsys)
    assert rc == 2
    assert "world 0 parameter drop_height_mm = 3.0 in this run but 2.0 in the checkpoint" in out.err
    assert "Traceback" not in out.err
    rc, out = _drop(["--resume", str(tmp_path / "nothing")], capsys)
    assert rc == 2 and "--resume" in out.err and "checkpoint" in out.err


def test_checkpoint_every_needs_out_and_a_positive_interval(capsys):
    rc, out = _drop(["--checkpoint-every", "0.01"], capsys)
    assert rc == 2 and "--checkpoint-every" in out.err and "--out" in out.err
    rc, out = _drop(["--out", "x", "--checkpoint-every", "-1"], capsys)
    assert rc == 2 and "--checkpoint-every = -1" in out.err and "(0, inf)" in out.err


Marker = namedtuple("Marker", "name center")


@dataclass
class HostOutputs(SceneOutputs):
    """A scene's own outputs: a named tuple, a list a hook holds, an RNG."""

    marker: Marker = None
    history: list = None
    rng: np.random.Generator = None

    def checkpoint_state(self) -> dict:  # what a checkpoint saves of them: declared, never looked up from the file
        return {**super().checkpoint_state(), "marker": Record(Marker, name=str, center=HostArray(np.float64, (2,))),
                "history": Rows(HostArray(np.int64, (3,))), "rng": Rng()}


def test_host_objects_come_back_with_their_types(tmp_path):
    # named tuples (e.g. the metering outlets), lists held by hooks, RNGs and objects made during the run
    a = _box(factory=False)
    history = []
    a.outputs = HostOutputs(marker=Marker("outlet", np.array([1.0, 2.0])), history=history, rng=np.random.default_rng(5))
    a.outputs.rng.random(3)
    history.append(np.arange(3))
    path = save_checkpoint(a, tmp_path / "c.npz")
    b = _box(factory=False)
    kept = []
    b.outputs = HostOutputs(marker=Marker("x", np.zeros(2)), history=kept, rng=np.random.default_rng(0))
    from warpdem.engine.checkpoint import restore

    restore(b, path)
    assert isinstance(b.outputs.marker, Marker) and b.outputs.marker.name == "outlet"
    np.testing.assert_array_equal(b.outputs.marker.center, [1.0, 2.0])
    assert b.outputs.history is kept and len(kept) == 1  # the same list object, refilled
    assert b.outputs.rng.random() == a.outputs.rng.random()
