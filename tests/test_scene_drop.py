"""Drop scene (paper eq. 7): e = sqrt(rebound height / drop height) reproduces the input restitution of the
fertilizer on PA, PC and PLA (Table 13) within 1 %, in one batch of worlds with different heights."""

import json

import pytest

from warpdem.cli import main
from warpdem.scenes.run import run_scene
from warpdem.scenes.drop import SCENE
from warpdem.scenes.materials import pair_defaults


def test_drop_reproduces_input_restitution_on_each_material():
    worlds = [SCENE.resolve({"material": m, "drop_height_mm": h}, preset="tiny")
              for m in ("PA", "PC", "PLA") for h in (20.0, 35.0)]
    results = run_scene(SCENE, worlds, device="cpu")
    for w, r in zip(worlds, results):
        e_in = pair_defaults("fertilizer", w["material"])["restitution"]
        assert r["restitution"].value == pytest.approx(e_in, rel=0.01), (w["material"], w["drop_height_mm"])


def test_drop_restitution_follows_the_set_value(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "drop", "--preset", "tiny", "--set", "restitution=0.7", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"]["restitution"]["value"] == pytest.approx(0.7, rel=0.01)
    assert summary["params"]["restitution"] == 0.7
