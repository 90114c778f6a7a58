"""Campaigns: a DOE table runs as one batch of worlds, equal to its rows run one by one; the SQLite store keeps
each (row, seed) once, refuses a changed spec naming the change, and exports CSV; bad campaign files are clear
errors.

The drop scene is the cheap rig for the mechanics: its factors here (particle diameter, friction) leave every
world's simulated duration the same, so a batch and a single run sample the same instants.
"""

from __future__ import annotations

import csv
import sqlite3

import numpy as np
import pytest

from warpdem.calibration import campaign as cp
from warpdem.calibration.store import CampaignStore, StoreError, spec_differences, spec_hash
from warpdem.errors import ParameterError

DROP_BBD = {
    "name": "drop-bbd", "scene": "drop", "preset": "tiny", "device": "cpu",
    "responses": ["restitution", "rebound_height_mm"],
    "design": {"kind": "bbd", "center_points": 5},
    "factors": [{"name": "particle_diameter_mm", "low": 8.0, "high": 12.0},
                {"name": "sliding_friction", "levels": [0.2, 0.5, 0.8]},
                {"name": "rolling_friction", "low": 0.05, "high": 0.3}],
    "fixed": {"dt": 2.5e-5, "drop_height_mm": 10.0, "restitution": 0.5},
}


def drop_campaign(**over) -> cp.Campaign:
    d = {**DROP_BBD, **over}
    return cp.campaign_from_dict(d)


def test_bbd_tasks_and_seeds():
    c = drop_campaign(seeds_per_row=2, seed=10)
    tasks = c.tasks()
    assert len(tasks) == 2 * 17
    # distinct seeds: row r, replicate k -> 10 + 2 r + k
    assert [t.seed for t in tasks] == [10 + i for i in range(34)]
    assert {(t.row, t.replicate) for t in tasks} == {(r, k) for r in range(17) for k in range(2)}
    nat = c.design().natural
    for t in tasks:
        assert t.params["particle_diameter_mm"] == pytest.approx(nat[t.row, 0])
        assert t.params["drop_height_mm"] == 10.0
    # 12-digit rounding: 0.5 - 0.3 shows as 0.2
    assert tasks[0].params["sliding_friction"] == 0.2


def test_seventeen_row_bbd_is_one_batch_and_equals_rows_one_by_one(tmp_path):
    c = drop_campaign()
    built = []
    from warpdem.scenes import drop

    original = drop.SCENE.build

    def counting_build(worlds, seeds, device=None):
        built.append(len(worlds))
        return original(worlds, seeds, device)

    drop.SCENE.build = counting_build
    try:
        result = cp.run_campaign(c, tmp_path / "s.sqlite")
    finally:
        drop.SCENE.build = original
    assert built == [17], "17 rows on the CPU are one simulation of 17 worlds"
    assert result.complete and len(result.rows) == 17
    assert all(r.provenance["batch_worlds"] == 17 for r in result.rows)
    one_by_one = [cp.run_batch(c.spec(), [t], "cpu")[0] for t in c.tasks()]
    for stored, single in zip(result.rows, one_by_one):
        assert (stored.row, stored.seed) == single[:2]
        for name in c.responses:
            assert stored.responses[name] == pytest.approx(single[2][name], rel=1e-6, abs=1e-9)
    # the physics is there: a Hertz bounce at e = 0.5 rebounds to ~e² h (within the scene's sampling)
    e = result.response("restitution")
    assert np.all(np.abs(e - 0.5) < 0.03)
    h2 = result.response("rebound_height_mm")
    assert np.allclose(h2, 10.0 * e**2, rtol=1e-6)
    # provenance of every row
    p = result.rows[0].provenance
    assert p["device"] == "cpu" and p["dt"] == pytest.approx(2.5e-5) and p["seed"] == 0 and p["wall_time_s"] > 0
    assert "warpdem_version" in p
    # a quadratic fit over the stored lines works (diameter is the only active factor)
    fit = result.fit("restitution", "quadratic")
    assert abs(fit.coefficient("A")) > 1e3 * max(abs(fit.coefficient("B")), abs(fit.coefficient("C")), 1e-15)


def test_store_resumes_without_repeating_and_refuses_another_spec(tmp_path):
    path = tmp_path / "s.sqlite"
    c = drop_campaign(batch_size=5, design={"kind": "bbd", "center_points": 3})
    stored_batches = []

    class StopAfterTwo(Exception):
        pass

    def on_batch(results):
        stored_batches.append(len(results))
        if len(stored_batches) == 2:
            raise StopAfterTwo

    with pytest.raises(StopAfterTwo):
        cp.run_campaign(c, path, on_batch=on_batch)
    with CampaignStore(path) as st:
        done = st.rows(c.name, "done")
        assert len(done) == 10 and len(st.rows(c.name)) == 15
        finished_before = {(r.row, r.seed): r.provenance["wall_time_s"] for r in done}
    ran = []
    result = cp.run_campaign(c, path, on_batch=lambda r: ran.extend((x[0], x[1]) for x in r))
    assert sorted(ran) == sorted((t.row, t.seed) for t in c.tasks() if (t.row, t.seed) not in finished_before)
    assert result.complete and len(result.rows) == 15
    for r in result.rows:  # the first ten were not run again
        if (r.row, r.seed) in finished_before:
            assert r.provenance["wall_time_s"] == finished_before[(r.row, r.seed)]
    # a third call runs nothing
    ran.clear()
    cp.run_campaign(c, path, on_batch=lambda r: ran.extend(r))
    assert ran == []
    # the primary key forbids a second line per (campaign, row, seed)
    db = sqlite3.connect(path)
    with pytest.raises(sqlite3.IntegrityError):
        db.execute("INSERT INTO rows (campaign, row, seed, replicate, params_json, status) VALUES (?, 0, 0, 0, '{}', 'done')", (c.name,))
    db.close()
    with CampaignStore(path) as st, pytest.raises(StoreError, match="not pending"):
        st.record(c.name, [(0, 0, {}, {})])
    # the same name with another spec: an error naming the difference
    changed = drop_campaign(design={"kind": "bbd", "center_points": 4})
    with pytest.raises(StoreError, match=r"design\.center_points: 3 -> 4"):
        cp.run_campaign(changed, path)
    # device and batch size are not part of the identity
    assert spec_hash(drop_campaign(batch_size=2).spec()) == spec_hash(drop_campaign(device="cuda:0").spec())


def test_export_csv(tmp_path):
    c = drop_campaign(design={"kind": "full_factorial", "levels": 2}, factors=DROP_BBD["factors"][:2])
    cp.run_campaign(c, tmp_path / "s.sqlite")
    with CampaignStore(tmp_path / "s.sqlite") as st:
        st.export_csv(c.name, tmp_path / "out.csv")
    rows = list(csv.DictReader(open(tmp_path / "out.csv")))
    assert len(rows) == 4
    assert {"row", "seed", "status", "particle_diameter_mm", "restitution", "response.restitution",
            "provenance.device", "provenance.dt"} <= set(rows[0])
    assert [float(r["particle_diameter_mm"]) for r in rows] == [8.0, 12.0, 8.0, 12.0]
    assert all(r["status"] == "done" and float(r["response.restitution"]) > 0.4 for r in rows)


def test_spec_differences_and_hash():
    a = {"design": {"kind": "bbd", "center_points": 3}, "scene": "drop"}
    b = {"design": {"kind": "bbd", "center_points": 5}, "scene": "drop", "seed": 1}
    assert spec_differences(a, b) == ["design.center_points: 3 -> 5", 'seed: "<absent>" -> 1']
    assert spec_hash(a) == spec_hash({"scene": "drop", "design": {"center_points": 3, "kind": "bbd"}})
    assert spec_hash(a) != spec_hash(b)


def test_designs_from_campaign_files():
    pb = drop_campaign(design={"kind": "pb", "center_points": 1})
    assert pb.design().run_count == 4 + 1  # 3 factors -> the 4-run PB, plus a centre point
    assert cp.default_model(pb) == "linear"
    ccd = drop_campaign(design={"kind": "ccd", "center_points": 2})
    assert ccd.design().run_count == 8 + 6 + 2 and cp.default_model(ccd) == "quadratic"
    sa = drop_campaign(design={"kind": "steepest_ascent", "start": [8.0, 0.2, 0.05], "path_step": [1.0, 0.1, 0.05],
                               "step_count": 4})
    nat = sa.design().natural
    assert np.allclose(nat[:, 0], [8, 9, 10, 11]) and cp.default_model(sa) is None
    integer = cp.campaign_from_dict({**DROP_BBD, "factors": [
        {"name": "particle_diameter_mm", "low": 8, "high": 12, "integer": True},
        {"name": "sliding_friction", "low": 0.2, "high": 0.8},
        {"name": "rolling_friction", "low": 0.1, "high": 0.3}], "design": {"kind": "ccd", "center_points": 1}})
    d = integer.tasks()
    assert all(float(t.params["particle_diameter_mm"]).is_integer() for t in d)


@pytest.mark.parametrize("change, field", [
    ({"design": {"kind": "bb"}}, "design.kind"),
    ({"design": {"kind": "bbd", "alpha": 1.0}}, "design.alpha"),
    ({"design": {"kind": "bbd", "center_points": -1}}, "center_points"),
    ({"responses": []}, "responses"),
    ({"seeds_per_row": 0}, "seeds_per_row"),
    ({"batch_size": 0}, "batch_size"),
    ({"preset": "huge"}, "preset"),
    ({"factors": [{"name": "x", "levels": [0, 0.3, 1]}]}, "factors[0].levels"),
    ({"factors": [{"name": "x", "low": 1.0}]}, "factors[0]"),
    ({"factors": [{"name": "x", "low": 0, "high": 1, "step": 2}]}, "factors[0].step"),
    ({"factors": [{"name": "x", "low": 1, "high": 0}]}, "factor x.high"),
    ({"fixed": {"sliding_friction": 0.3}}, "fixed"),
    ({"sceen": "drop"}, "campaign key"),
])
def test_bad_campaign_is_a_clear_error(change, field):
    with pytest.raises(ParameterError) as err:
        cp.campaign_from_dict({**DROP_BBD, **change})
    assert err.value.field == field


def test_bad_names_and_ranges_fail_before_the_store_is_written(tmp_path):
    """The campaign is checked whole against its scene (factors, responses, every design point) before the
    store exists: the error names the typed value and a did-you-mean, and the fixed file then runs."""
    cases = [
        (dict(responses=["restitutoin"]), r"responses\[0\] = 'restitutoin' is invalid.*did you mean 'restitution'"),
        (dict(factors=[{"name": "sliding_frictoin", "low": 0.2, "high": 0.8}, *DROP_BBD["factors"][:1],
                       DROP_BBD["factors"][2]]), r"factors\[0\] parameter = 'sliding_frictoin'.*did you mean 'sliding_friction'"),
        (dict(factors=[*DROP_BBD["factors"][:2], {"name": "pair.fertilizer.PA.rollng_friction", "low": 0.1, "high": 0.3}]),
         r"factors\[2\] pair.fertilizer.PA.rollng_friction = 'rollng_friction'.*did you mean 'rolling_friction'"),
        # the centre (0.3) is in range, the design points at the low edge are not
        (dict(factors=[DROP_BBD["factors"][0], {"name": "sliding_friction", "low": -0.2, "high": 0.8},
                       DROP_BBD["factors"][2]]), r"design row 0: sliding_friction = -0.2 is invalid"),
        (dict(responses=["dt_s"]), r"responses\[0\] = 'dt_s' is invalid: accepted a scalar result of scene 'drop'"),
    ]
    for k, (change, message) in enumerate(cases):
        store = tmp_path / f"sub{k}" / "s.sqlite"
        with pytest.raises(ParameterError, match=message):
            cp.run_campaign(drop_campaign(**change), store)
        assert not store.parent.exists(), "nothing written before the check"
    assert cp.run_campaign(drop_campaign(), tmp_path / "sub0" / "s.sqlite").complete  # created like run --out


def test_load_campaign_file_errors(tmp_path):
    from warpdem.cli.config import ConfigError, load_campaign

    bad = tmp_path / "bad.toml"
    bad.write_text('scene = "drop"\n[design\n')
    with pytest.raises(ConfigError, match="bad.toml"):
        load_campaign(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_campaign(tmp_path / "missing.toml")
    missing = tmp_path / "m.toml"
    missing.write_text('scene = "drop"\nresponses = ["restitution"]\n[design]\nkind = "bbd"\n')
    with pytest.raises(ParameterError, match="m.toml: factors"):
        load_campaign(missing)
    (tmp_path / "file").write_text("")
    with pytest.raises(StoreError, match="cannot create folder"):
        CampaignStore(tmp_path / "file" / "s.sqlite")
    with pytest.raises(StoreError, match="is a directory"):
        CampaignStore(tmp_path)


def test_one_dt_for_the_whole_campaign_whatever_the_batch_size(tmp_path):
    """Without a fixed dt each drop world would get its own Hertz-time step and a batch the smallest of its
    worlds', so results moved with --batch-size; the campaign runs every row at the smallest over its design."""
    from warpdem.scenes.drop import SCENE

    def campaign(batch_size):
        return drop_campaign(design={"kind": "full_factorial", "levels": 2}, batch_size=batch_size,
                             factors=[{"name": "particle_diameter_mm", "low": 6.0, "high": 12.0},
                                      {"name": "restitution", "low": 0.4, "high": 0.6}],
                             fixed={"drop_height_mm": 3.0})

    alone = [SCENE.build([SCENE.resolve(t.params, preset="tiny")], [t.seed], "cpu").solver.dt
             for t in campaign(1).tasks()]
    assert len(set(alone)) > 1, "the rows alone would run at different steps"
    wide = cp.run_campaign(campaign(4), tmp_path / "wide.sqlite")
    narrow = cp.run_campaign(campaign(1), tmp_path / "narrow.sqlite")
    for result, path in ((wide, "wide"), (narrow, "narrow")):
        with CampaignStore(tmp_path / f"{path}.sqlite") as st:
            assert st.value("drop-bbd", "dt")["dt"] == min(alone)
        assert {r.provenance["dt"] for r in result.rows} == {min(alone)}
        assert all(r.params["dt"] == min(alone) for r in result.rows)
    assert [r.responses for r in wide.rows] == [r.responses for r in narrow.rows]


def test_executors_do_not_import_the_campaign_module():
    """The campaign imports its executors; the executors (run on Dask workers) never import the campaign back."""
    import ast

    from warpdem.calibration import executors

    tree = ast.parse(open(executors.__file__, encoding="utf-8").read())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    names += [f"{n.module}.{a.name}" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names]
    assert not [n for n in names if n.startswith("warpdem.calibration.campaign")], names


def test_a_factor_every_world_of_a_build_must_share_gives_one_batch_per_level():
    """A repose DOE over the stiffness scale (one material table per build): its batches split by level instead
    of failing at the build with 'one value for every world of a batch'; other rows still fill a batch."""
    from warpdem.scenes.scene import batch_wide_parameters, get_scene

    c = cp.campaign_from_dict({
        "name": "repose-stiffness", "scene": "repose", "preset": "tiny", "device": "cpu",
        "responses": ["repose_angle_deg"], "seeds_per_row": 2, "design": {"kind": "full_factorial", "levels": 2},
        "factors": [{"name": "stiffness_scale", "low": 0.005, "high": 0.01},
                    {"name": "pair.fertilizer.fertilizer.sliding_friction", "low": 0.3, "high": 0.6}]})
    shared = batch_wide_parameters(get_scene("repose"))
    assert "stiffness_scale" in shared and "dt" in shared
    tasks = c.tasks()
    groups = cp.batches(tasks, 16, shared)
    assert sorted(len(g) for g in groups) == [4, 4]  # 2 levels x (2 friction levels x 2 seeds)
    assert all(len({t.params["stiffness_scale"] for t in g}) == 1 for g in groups)
    assert sorted((t.row, t.seed) for g in groups for t in g) == sorted((t.row, t.seed) for t in tasks)
    assert [len(g) for g in cp.batches(tasks, 3, shared)] == [3, 1, 3, 1]
    assert [len(g) for g in cp.batches(tasks, 3)] == [3, 3, 2]  # nothing shared: consecutive groups
