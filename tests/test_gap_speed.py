"""The diagnosis' speed machinery: one batch across conditions and candidates (equal to separate runs), the
cache that noise redraws re-use, and lockstep diagnosis of many datasets."""

import json
import os

import numpy as np
import pytest

from warpdem.calibration.gap import runner as gap_runner
from warpdem.calibration.gap.attribution import Rows, Runner, diagnosis_steps, drive, simulate
from warpdem.calibration.gap.effects import EFFECTS
from warpdem.scenes.base import get_scene

CONDITIONS = [{"drop_height_mm": 20.0, "material": "PA"}, {"drop_height_mm": 30.0, "material": "PLA"}]
VARIANTS = [None, {"pair.fertilizer.PA.restitution": {"pair.fertilizer.PA.restitution": 0.35}},
            {"air_drag": {"drag_coefficient": 1.0}}]


def test_one_batch_across_conditions_and_candidates_equals_separate_runs(monkeypatch):
    builds = []
    real_build = gap_runner.build_with_effects
    monkeypatch.setattr(gap_runner, "build_with_effects",
                        lambda *a, **k: builds.append(len(a[1])) or real_build(*a, **k))
    scene = get_scene("drop")
    together = simulate(scene, "tiny", CONDITIONS, [0, 1], VARIANTS, "cpu", {"dt": 5e-6})
    assert builds == [len(CONDITIONS) * 2 * len(VARIANTS)]  # every world in one build
    alone = simulate(scene, "tiny", CONDITIONS[1:], [1], VARIANTS[1:2], "cpu", {"dt": 5e-6})
    assert together[1][1][1]["restitution"][0] == pytest.approx(alone[0][0][0]["restitution"][0], rel=1e-9)
    # the re-fit lowers the PA drop only (a pair parameter of PA), the condition on PLA keeps its restitution
    assert together[1][0][0]["restitution"][0] < together[0][0][0]["restitution"][0] - 0.03
    assert together[1][1][0]["restitution"][0] == pytest.approx(together[0][1][0]["restitution"][0], rel=1e-9)


def test_runner_simulates_each_variant_once(monkeypatch):
    calls = []

    def fake(scene, preset, conditions, seeds, variants, device=None, overrides=None):
        calls.append(len(variants))
        return [[[{"y": (float(s), "-")} for s in seeds] for _ in conditions] for _ in variants]

    monkeypatch.setattr(gap_runner, "simulate", fake)
    runner = Runner(get_scene("drop"), "tiny", CONDITIONS, [0, 1, 2])
    runner.results(VARIANTS)
    runner.results(VARIANTS[::-1] + [{"air_drag": {"drag_coefficient": 0.5}}])
    assert calls == [3, 1] and runner.runs == 4 * 2 * 3


def test_lockstep_diagnoses_ask_for_the_union_of_their_runs_once_a_round():
    rows = Rows([(i, "y") for i in range(2)], np.zeros(2), np.full(2, 0.01), np.full(2, 3), [None, None],
                np.array([True, False]), ["-", "-"])
    base = np.full((2, 5), 0.5)
    asked = []

    def evaluate(variants):
        asked.append(len(variants))
        out = []
        for v in variants:
            k = (v or {}).get("cohesion", {}).get("cohesion_energy_density", 0.0)
            out.append(base - 0.8 * k / 12000.0)
        return out

    grids = {"cohesion": EFFECTS["cohesion"].prior_grid(4)}
    results = drive([diagnosis_steps(rows, EFFECTS, grids, 10, seed) for seed in range(5)], evaluate)
    assert len(results) == 5 and all(d.best == "cohesion" for d in results)
    # the baseline, the coarse grid, then the fine rounds: the five identical datasets share every request
    assert asked[:2] == [1, 4] and len(asked) <= 4


def test_a_stopped_diagnosis_resumes_from_its_store(monkeypatch, tmp_path):
    """Chunks of at most 12 worlds (2 variants x 2 conditions x 3 seeds); a run killed after its first chunk
    keeps that chunk in the store, and the same runs started again simulate only the rest."""
    from warpdem.calibration.store import CampaignStore

    calls = []

    def fake(scene, preset, conditions, seeds, variants, device=None, overrides=None):
        if len(calls) == 1 and fake.kill:
            raise KeyboardInterrupt  # the wall-time limit, after the first chunk
        calls.append(len(variants))
        return [[[{"y": (float(s) + 10 * c, "-")} for s in seeds] for c, _ in enumerate(conditions)]
                for _ in variants]

    fake.kill = True
    monkeypatch.setattr(gap_runner, "simulate", fake)
    variants = VARIANTS + [{"air_drag": {"drag_coefficient": 0.5}}]
    path = tmp_path / "runs.sqlite"
    with CampaignStore(path) as store:
        runner = Runner(get_scene("drop"), "tiny", CONDITIONS, [0, 1, 2], store=store, chunk_worlds=12)
        with pytest.raises(KeyboardInterrupt):
            runner.results(variants)
    assert calls == [2]
    fake.kill = False
    with CampaignStore(path) as store:
        again = Runner(get_scene("drop"), "tiny", CONDITIONS, [0, 1, 2], store=store, chunk_worlds=12)
        assert again.loaded == 2 * 2 * 3
        res = again.results(variants)
        # another set of seeds is another campaign: nothing of it is read back
        other = Runner(get_scene("drop"), "tiny", CONDITIONS, [0, 1], store=store)
        assert other.loaded == 0 and other.cache == {}
    assert calls == [2, 2] and again.runs == 2 * 2 * 3
    assert [[[flat["y"][0] for flat in seeds] for seeds in v] for v in res] == [[[0, 1, 2], [10, 11, 12]]] * 4
    with pytest.raises(Exception, match="chunk_worlds"):
        Runner(get_scene("drop"), "tiny", CONDITIONS, [0], chunk_worlds=0)


def test_worker_processes_give_the_results_of_one_process_and_feed_the_store(tmp_path):
    from warpdem.calibration.store import CampaignStore

    scene = get_scene("drop")
    one = Runner(scene, "tiny", CONDITIONS, [0, 1], "cpu", {"dt": 5e-6}).results(VARIANTS)
    store = CampaignStore(tmp_path / "runs.sqlite")
    lines = []
    with Runner(scene, "tiny", CONDITIONS, [0, 1], "cpu", {"dt": 5e-6}, store, 4, lines.append, workers=2) as two:
        got = two.results(VARIANTS)
        assert len(two._pools) == 2
    assert two._pools == []  # the with block stopped its worker processes
    # the stage's line, then one per chunk (three chunks of one variant, over two processes): worlds done of total
    assert two.runs == 12 and len(lines) == 4 and "12 worlds (3 variants x 2 conditions x 2 seeds)" in lines[0]
    assert [line.split()[0] for line in lines[1:]] == ["4/12", "8/12", "12/12"]
    for a, b in zip(np.ravel(one), np.ravel(got)):
        assert b["restitution"][0] == pytest.approx(a["restitution"][0], rel=1e-9)
    again = Runner(scene, "tiny", CONDITIONS, [0, 1], "cpu", {"dt": 5e-6}, store, workers=2)
    assert again.loaded == 12 and again.results(VARIANTS) == json.loads(json.dumps(got)) and again.runs == 0  # nothing left to simulate


def test_a_worker_refuses_to_run_code_that_changed_on_disk_since_its_parent_started(tmp_path, monkeypatch):
    package = tmp_path / "edited_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = gap_runner.code_fingerprint(("edited_pkg",))
    assert gap_runner.code_fingerprint(("edited_pkg",)) == before
    os.utime(package / "__init__.py", ns=(1, 1))  # an edit: a new modification time
    assert gap_runner.code_fingerprint(("edited_pkg",)) != before

    monkeypatch.setattr(gap_runner, "_LOADED_CODE", None)
    gap_runner._start_worker({}, False, "the parent's older code")
    with pytest.raises(RuntimeError, match="changed on disk.*--store"):
        gap_runner._simulate_in_worker("drop", "tiny", CONDITIONS, [0], [None], None)


def test_a_bad_worker_count_is_refused_naming_the_flag():
    from warpdem.errors import ParameterError

    for bad in (0, -2, 1.5):
        with pytest.raises(ParameterError, match="--workers"):
            gap_runner.worker_processes("cpu", bad)
    assert gap_runner.worker_processes("cpu", 1) == {}
    assert list(gap_runner.worker_processes("cpu", 3)) == ["cpu-0", "cpu-1", "cpu-2"]
    from warpdem.calibration.executors import visible_gpus

    if not visible_gpus():  # a CUDA request where none is visible says so, and how to use the CPU instead
        with pytest.raises(ParameterError, match="no visible GPU.*--device cpu --workers 2"):
            gap_runner.worker_processes("cuda:0", 2)
