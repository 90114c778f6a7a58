"""Checkpoints hold data, not code: a checkpoint is read with ``numpy.load(allow_pickle=False)`` and a JSON
manifest, only into the stages and outputs the rebuilt simulation has, against what they declare
(``checkpoint_state()``, :mod:`warpdem.engine.checkpoint_state`). A crafted file — a pickle payload of the earlier
format, an object array, a manifest naming a module that runs code on import — runs nothing and is refused; a file
that does not match the declarations is refused naming the field; the declarations cover everything a run
changes, for every scene and the gap effects' stages."""

from __future__ import annotations

import ast
import json
import pickle
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from test_robust_helpers import assert_same_state, box_sim, state_of

from warpdem.cli import main
from warpdem.engine.accounting import start_accounting
from warpdem.engine.checkpoint import (FORMAT, Checkpointer, CheckpointError, checkpoint_files, latest_checkpoint,
                                       load_checkpoint, restore, save_checkpoint, saved_objects, snapshot,
                                       write_checkpoint)
from warpdem.engine.checkpoint_state import declared
from warpdem.engine.solver import Stage
from warpdem.engine.watchdog import install_watchdog
from warpdem.scenes.run import advance
from warpdem.scenes.scene import SceneOutputs, get_scene

ROOT = Path(__file__).resolve().parents[1]


def _box(**kw):
    sim = box_sim(**kw)
    install_watchdog(sim)
    start_accounting(sim)
    return sim


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A checkpoint of the box mid-insertion (watchdog stage, factory RNG and queue, ledger, the slots left)."""
    sim = _box()
    advance(sim, duration=0.006)
    return load_checkpoint(save_checkpoint(sim, tmp_path_factory.mktemp("saved") / "checkpoint_0000000750.npz"))


def _rewritten(ck, path, change) -> Path:
    """``ck`` with ``change(entries, manifest, meta)`` applied, written with a valid checksum (anyone can
    recompute it) to ``path``."""
    entries = dict(ck.entries)
    manifest, meta = json.loads(json.dumps(ck.manifest)), json.loads(json.dumps(ck.meta))
    change(entries, manifest, meta)
    for name, value in (("manifest", manifest), ("meta", meta)):
        entries[name] = np.frombuffer(json.dumps(value).encode(), dtype=np.uint8)
    return write_checkpoint(path, entries)


class _Payload:
    """Unpickling this writes the marker file: what a pickle received from someone else could do instead."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return exec, (f"open({str(self.marker)!r}, 'w').write('code ran')",)


def test_the_payload_would_run_if_unpickled(tmp_path):
    # the crafted payload of the tests below is live: unpickling it writes its marker
    marker = tmp_path / "ran"
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.read_text() == "code ran"


def test_an_earlier_pickle_checkpoint_is_refused_unread(saved, tmp_path, capsys):
    marker = tmp_path / "ran"

    def earlier(entries, manifest, meta):
        meta["format"] = "warpdem-checkpoint-1"
        del entries["manifest"]
        entries["host"] = np.frombuffer(pickle.dumps({"stages": [_Payload(marker)]}), dtype=np.uint8)

    path = _rewritten(saved, tmp_path / "old" / "checkpoints" / "checkpoint_0000000750.npz", earlier)
    with pytest.raises(CheckpointError, match="earlier warpdem .*pickle.*not read.*without --resume"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="no valid checkpoint .*earlier warpdem"):
        latest_checkpoint(tmp_path / "old")
    rc = main(["run", "drop", "--preset", "tiny", "--device", "cpu", "--no-render", "--resume", str(tmp_path / "old")])
    err = capsys.readouterr().err
    assert rc == 2 and "earlier warpdem" in err and "Traceback" not in err
    assert not marker.exists(), "the pickle was read"


def test_an_object_array_is_refused_unread(saved, tmp_path):
    marker = tmp_path / "ran"
    entries = dict(saved.entries, **{"stage0.world_failed": np.array([_Payload(marker)], dtype=object)})
    path = write_checkpoint(tmp_path / "c.npz", entries)  # numpy pickles an object array into the file
    with pytest.raises(CheckpointError, match="incomplete or corrupt .*allow_pickle"):
        restore(_box(), path)
    assert not marker.exists()


def test_a_manifest_naming_code_runs_nothing(saved, tmp_path, monkeypatch):
    # a module that would run code when imported, on the path, named wherever the earlier format named classes
    marker = tmp_path / "ran"
    (tmp_path / "evil_ckpt_module.py").write_text(f"open({str(marker)!r}, 'w').write('imported')\n"
                                                   "class Payload:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    def stage_named(entries, manifest, meta):
        manifest["stage0"]["type"] = "evil_ckpt_module.Payload"

    def object_tagged(entries, manifest, meta):
        manifest["stage0"]["fields"]["failures"] = [["obj", {}, "evil_ckpt_module", "Payload"]]

    def outputs_named(entries, manifest, meta):
        manifest["outputs"] = {"type": "evil_ckpt_module", "fields": {"__reduce__": "evil_ckpt_module.Payload"}}

    for change, where in ((stage_named, r"stage0: expected a Watchdog"), (object_tagged, r"stage0\.failures\[0\]"),
                          (outputs_named, r"outputs: expected a BoxOutputs")):
        path = _rewritten(saved, tmp_path / f"{change.__name__}.npz", change)
        with pytest.raises(CheckpointError, match=where):
            restore(_box(), path)
    assert not marker.exists() and "evil_ckpt_module" not in sys.modules


def test_reading_never_unpickles_or_imports(saved, tmp_path, monkeypatch):
    calls = []
    real_load = np.load

    def load(*args, **kwargs):
        calls.append(kwargs.get("allow_pickle"))
        return real_load(*args, **kwargs)

    def forbidden(*args, **kwargs):
        raise AssertionError("a checkpoint was unpickled or made an import")

    monkeypatch.setattr(np, "load", load)
    sim = _box()
    advance(sim, duration=0.004, control=Checkpointer(tmp_path, every=0.002))
    for name in ("loads", "load", "Unpickler"):
        monkeypatch.setattr(pickle, name, forbidden)
    monkeypatch.setattr("importlib.import_module", forbidden)
    b = _box()
    advance(b, duration=0.004, control=Checkpointer(tmp_path / "b", every=0.002,
                                                     resume_from=latest_checkpoint(tmp_path)))
    assert calls and all(flag is False for flag in calls), calls
    ck = load_checkpoint(checkpoint_files(tmp_path)[0])
    assert ck.meta["format"] == FORMAT and "host" not in ck.entries
    assert all(a.dtype != object for a in ck.entries.values())


def test_no_module_pickles_or_lets_numpy_unpickle():
    found = []
    for path in [*(ROOT / "warpdem").rglob("*.py"), *(ROOT / "scenes").rglob("*.py"),
                 *(ROOT / "calibration").rglob("*.py"), *(ROOT / "kernels").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            found += [f"{path.name}: import {n}" for n in names if n.split(".")[0] in ("pickle", "dill", "cloudpickle",
                                                                                         "marshal", "shelve")]
            if isinstance(node, ast.keyword) and node.arg == "allow_pickle" and not (
                    isinstance(node.value, ast.Constant) and node.value.value is False):
                found.append(f"{path.name}:{node.lineno} allow_pickle={ast.unparse(node.value)}")
    assert not found


QUEUE = "outputs.factories[0]._queue"

MISMATCHES = {
    "missing array": (lambda e, m, meta: e.pop("stage0.world_failed"),
                      r"stage0\.world_failed: expected an array of dtype int32 and shape \(1,\), found no such array"),
    "extra array": (lambda e, m, meta: e.update({"stage0.spare": np.zeros(3)}), r"stage0\.spare: .*an extra array"),
    "wrong dtype": (lambda e, m, meta: e.update({"stage0._energy": e["stage0._energy"].astype(np.float32)}),
                    r"stage0\._energy: expected an array of dtype float64 .*found dtype float32"),
    "wrong shape": (lambda e, m, meta: e.update({QUEUE: e[QUEUE][:, None]}),
                    r"outputs\.factories\[0\]\._queue: expected an array of dtype float64 and shape \('any',\)"),
    "field of the wrong type": (
        lambda e, m, meta: m["outputs"]["fields"]["factories"][0]["fields"].update(delivered_count="8"),
        r"outputs\.factories\[0\]\.delivered_count: expected an int, found str '8'"),
    "unknown stage": (lambda e, m, meta: m.update(stage1=m["stage0"]),
                      r"stage1: expected nothing \(this run has no such stage or part\)"),
    "stage of another class": (lambda e, m, meta: m["stage0"].update(type="MeshBodiesStage"),
                               r"stage0: expected a Watchdog \(as this run has\), found a str 'MeshBodiesStage'"),
    "missing field": (lambda e, m, meta: m["stage0"]["fields"].pop("scan_count"),
                      r"stage0\.scan_count: .*a missing field"),
    "extra field": (lambda e, m, meta: m["stage0"]["fields"].update(run_this="import os"),
                    r"stage0\.run_this: .*an extra field"),
    "generator of another kind": (
        lambda e, m, meta: m["outputs"]["fields"]["factories"][0]["fields"].update(rng={"bit_generator": "MT19937"}),
        r"outputs\.factories\[0\]\.rng: expected the state of a PCG64 generator"),
    "more factories than the run has": (
        lambda e, m, meta: m["outputs"]["fields"]["factories"].append(m["outputs"]["fields"]["factories"][0]),
        r"outputs\.factories: expected 1 entries \(as this run has\), found 2"),
    "a list where a number is": (lambda e, m, meta: m["stage0"]["fields"].update(scan_count=[1]),
                                 r"stage0\.scan_count: expected an int, found list"),
    "loop position of another shape": (lambda e, m, meta: m.update(loop={"start": 0.0}),
                                       r"loop: expected a record of \['frames', 'next_checkpoint'"),
    "state array of another shape": (lambda e, m, meta: e.update({"state/particle_q": e["state/particle_q"][:-1]}),
                                     r"state/particle_q: expected an array of dtype float32 and shape \(30, 3\)"),
    "manifest entry disagreeing with the array": (
        lambda e, m, meta: m["stage0"]["fields"]["_energy"].update(shape=[7]),
        r"stage0\._energy: expected its manifest entry"),
    "stages of other classes": (lambda e, m, meta: meta["stage_types"].append("RippleStage"),
                                r"stage_types = \['Watchdog'\] in this run but \['Watchdog', 'RippleStage'\]"),
}


@pytest.mark.parametrize("case", sorted(MISMATCHES))
def test_a_file_that_does_not_match_the_declarations_is_refused_naming_the_field(saved, tmp_path, case):
    change, message = MISMATCHES[case]
    path = _rewritten(saved, tmp_path / "c.npz", change)
    with pytest.raises(CheckpointError, match=message):
        restore(_box(), path)


def test_the_unchanged_file_is_accepted(saved, tmp_path):
    # the cases above are refused for their change alone: the same file rewritten unchanged restores
    b = _box()
    restore(b, _rewritten(saved, tmp_path / "c.npz", lambda e, m, meta: None))
    assert b.outputs.factories[0].delivered_count == saved.manifest["outputs"]["fields"]["factories"][0]["fields"][
        "delivered_count"] > 0


@dataclass
class _Forgetful(SceneOutputs):
    """Outputs whose author added a record and forgot to declare it."""

    record: list = field(default_factory=list)


class _Undeclared(Stage):
    """A stage written without a checkpoint declaration."""


def test_an_undeclared_stage_stops_a_run_that_checkpoints_before_it_starts(tmp_path):
    sim = _box(factory=False)
    sim.model.extensions.append(_Undeclared())
    with pytest.raises(CheckpointError, match=r"stage1: a _Undeclared declares no checkpoint state"):
        advance(sim, control=Checkpointer(tmp_path, every=0.005))
    assert sim.state.step_count == 0 and not list(tmp_path.iterdir())


def test_an_undeclared_field_or_stage_is_an_error_when_saving(tmp_path):
    sim = _box(factory=False)
    sim.outputs = _Forgetful()
    with pytest.raises(CheckpointError, match=r"outputs\.record: a field of _Forgetful neither saved nor static"):
        save_checkpoint(sim, tmp_path / "a.npz")
    sim = _box(factory=False)
    sim.model.extensions.append(_Undeclared())
    with pytest.raises(CheckpointError, match=r"stage1: a _Undeclared declares no checkpoint state"):
        save_checkpoint(sim, tmp_path / "b.npz")
    assert not list(tmp_path.iterdir()), "nothing is written"


# -- the declarations cover what a run changes ------------------------------------------------------------------
CACHES = {"_launch_args": "the mesh stage's launch structs, built again at the first step of a solver",
          "_launches": "the device feeder's recorded launches, recorded again at its first placement"}
"""Attributes that change during a run without being state: caches rebuilt from the state."""


def _value(v):
    """A comparable copy of an attribute's value (arrays by their values, objects by identity)."""
    if isinstance(v, wp.array):
        return ("array", v.numpy().copy())
    if isinstance(v, np.ndarray):
        return ("array", v.copy())
    if isinstance(v, (int, float, str, bool, type(None))):
        return ("value", v)
    if isinstance(v, (list, tuple, dict)):
        return ("container", json.dumps(v, default=lambda x: id(x)))
    return ("object", id(v))


def _same(a, b) -> bool:
    if a[0] != b[0]:
        return False
    if a[0] == "array":
        return a[1].shape == b[1].shape and np.array_equal(a[1], b[1], equal_nan=True)
    return a[1] == b[1] or (isinstance(a[1], float) and np.isnan(a[1]) and np.isnan(b[1]))


def _undeclared_changes(sim, duration: float) -> list[str]:
    objects = saved_objects(sim)
    before = {key: {n: _value(v) for n, v in vars(obj).items()} for key, obj in objects.items()}
    advance(sim, duration=duration)
    changed = []
    for key, obj in objects.items():
        spec = declared(obj, key)
        for name, value in vars(obj).items():
            if name in spec or name in CACHES:
                continue
            if name not in before[key] or not _same(before[key][name], _value(value)):
                changed.append(f"{key}.{name} ({type(obj).__name__})")
    return changed


SCENE_RUNS = [("drop", None, 0.03), ("incline", None, 0.03), ("repose", None, 0.05), ("metering", None, 0.05),
              ("repose", {"particle_shape": {"aspect_ratio": 1.4}}, 0.05),
              ("metering", {"air_drag": {"drag_coefficient": 0.5}, "shaft_ripple": {"ripple_amplitude": 0.05,
                                                                                      "ripple_order": 2.0},
                            "delivery_tube": {"tube_diameter_m": 0.03}}, 0.05)]


def _build(scene_name, effects):
    from warpdem.calibration.gap.effects import build_with_effects

    scene = get_scene(scene_name)
    p = scene.resolve({}, preset="tiny")
    sim = build_with_effects(scene, [p, p], [0, 1], "cpu", [effects, None])
    install_watchdog(sim)
    start_accounting(sim)
    return sim


@pytest.mark.parametrize("scene_name, effects, duration", SCENE_RUNS)
def test_the_declarations_cover_what_a_run_changes(scene_name, effects, duration):
    """Every attribute of a saved object that a run changes is declared (or is one of the known caches)."""
    assert not _undeclared_changes(_build(scene_name, effects), duration)


def test_the_coverage_check_can_fail(monkeypatch):
    from warpdem.engine.watchdog import Watchdog

    full = Watchdog.checkpoint_state
    monkeypatch.setattr(Watchdog, "checkpoint_state", lambda self: {k: v for k, v in full(self).items()
                                                                    if k != "scan_count"})
    assert _undeclared_changes(_box(), 0.004) == ["stage0.scan_count (Watchdog)"]


@pytest.mark.parametrize("scene_name, effects, duration", [SCENE_RUNS[2], SCENE_RUNS[5]])
def test_a_resumed_run_ends_where_the_straight_run_ends(tmp_path, scene_name, effects, duration):
    """The scenes not resumed elsewhere (the repose rig; the metering device with the effects' stages: drag,
    shaft ripple, a second mesh stage and its stage gate) restart bitwise on the CPU from a mid-run checkpoint:
    the state and everything the stages and outputs declare."""
    a = _build(scene_name, effects)
    advance(a, duration=duration, control=Checkpointer(tmp_path / "a", every=duration / 2, keep=5))
    middle = load_checkpoint(checkpoint_files(tmp_path / "a")[-1])
    assert 0.0 < middle.time < a.state.time
    b = _build(scene_name, effects)
    advance(b, duration=duration, control=Checkpointer(tmp_path / "b", every=duration / 2, keep=5, resume_from=middle))
    assert_same_state(state_of(a), state_of(b))
    ends = snapshot(a), snapshot(b)
    assert sorted(ends[0]) == sorted(ends[1])
    for key, value in ends[0].items():
        other = ends[1][key]
        assert (value.dtype, value.shape, value.tobytes()) == (other.dtype, other.shape, other.tobytes()), key


def test_a_campaign_batch_with_an_earlier_checkpoint_says_how_to_start_it_again(tmp_path):
    from test_campaign_batches import drop_campaign

    from warpdem.calibration import campaign as cp

    c = drop_campaign(batch_size=6)
    store = tmp_path / "cut.sqlite"
    with pytest.raises(cp.CampaignInterrupted):  # a passed deadline: batch 0 is checkpointed after one interval
        cp.run_campaign(c, store, deadline=0.0)
    (path,) = cp.checkpoint_root(store, c.name).glob("batch-*/checkpoint_*.npz")
    marker = tmp_path / "ran"

    def earlier(entries, manifest, meta):
        meta["format"] = "warpdem-checkpoint-1"
        entries["host"] = np.frombuffer(pickle.dumps(_Payload(marker)), dtype=np.uint8)

    _rewritten(load_checkpoint(path), path, earlier)
    with pytest.raises(CheckpointError, match="earlier warpdem .*remove that folder and run the same command") as err:
        cp.run_campaign(c, store)
    assert str(path.parent) in str(err.value) and not marker.exists()
    for old in path.parent.iterdir():  # what the message says: remove the batch's folder, run the same command
        old.unlink()
    path.parent.rmdir()
    assert cp.run_campaign(c, store).complete
