"""Peer benchmarks: the settle scene's geometry, the LIGGGHTS and Yade cases generated from it, the log parser,
the ratio table, and (where the peers are installed) real runs of a tiny scene."""

import json
import math
import re
import shutil

import numpy as np
import pytest

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.tools.peers import run as peers
from warpdem.tools.peers.scene import settle_scene

R = 2.145e-3
A = 2.2 * R

# A LIGGGHTS 3.8 log of settle.in (N = 125, 1000 untimed + 200 timed steps), captured from a run here and cut
# to the lines the parser reads and their neighbours.
LOG_SNIPPET = """\
LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled 2022-01-26-19:42:32 by buildd, git commit unknown)
  orthogonal box = (0 0 0) to (0.014157 0.014157 0.070785)
  1 by 1 by 1 MPI processor grid
  125 atoms
Setting up run at Sat Dec 12 06:38:21 2026

Memory usage per processor = 11.0188 Mbytes
    Step    Atoms         KinEng       contacts 
       0      125              0              0 
    1000      125  3.6461997e-05              0 
Loop time of 0.00879887 on 1 procs for 1000 steps with 125 atoms, finish time Sat Dec 12 06:38:21 2026

Pair  time (%) = 0.00409152 (46.5005)
Total # of neighbors = 282
Ave neighs/atom = 2.256
Neighbor list builds = 0
Dangerous builds = 0
Setting up run at Sat Dec 12 06:38:21 2026

Memory usage per processor = 11.4775 Mbytes
    Step    Atoms         KinEng       contacts 
    1000      125  3.6461997e-05              0 
    1200      125   4.875896e-05             18 
Loop time of 0.00156917 on 1 procs for 200 steps with 125 atoms, finish time Sat Dec 12 06:38:21 2026

Pair  time (%) = 0.000802987 (51.1727)
Total # of neighbors = 290
Ave neighs/atom = 2.32
Neighbor list builds = 0
Dangerous builds = 0
"""


# --------------------------------------------------------------------------------------------------------------
# Scene geometry


@pytest.mark.parametrize("n, k, layers", [(125, 3, 14), (8000, 24, 14), (32000, 48, 14), (14, 1, 14), (1, 1, 1)])
def test_lattice_sites_and_layers(n, k, layers):
    # k = ceil(sqrt(N / 14)) sites per side; layers = ceil(N / k^2) <= 14; side = k * 2.2 R.
    s = settle_scene(n, 10)
    assert s.sites_per_side == k
    assert s.layer_count == layers
    assert s.box_side == pytest.approx(k * A, rel=1e-12)
    assert k * k * (layers - 1) < n <= k * k * layers


def test_lattice_positions_clear_of_walls_and_each_other():
    s = settle_scene(300, 10)
    x = s.positions()
    assert x.shape == (300, 3)
    # Each centre sits (i + 1/2) a from the walls: 0.1 R clearance to walls and floor, 0.2 R between spheres.
    assert x[:, :2].min() - R == pytest.approx(0.1 * R, rel=1e-9)
    assert s.box_side - x[:, :2].max() - R == pytest.approx(0.1 * R, rel=1e-9)
    assert x[:, 2].min() - R == pytest.approx(0.1 * R, rel=1e-9)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2) + np.eye(len(x))
    assert d.min() == pytest.approx(A, rel=1e-9)
    # Layers are filled from the floor: the first k^2 spheres all lie in the lowest layer.
    k2 = s.sites_per_side**2
    assert np.allclose(x[:k2, 2], 0.5 * A)


def test_jittered_lattice_stays_clear_and_is_reproducible():
    s = settle_scene(300, 10, jitter=0.099, seed=3)
    x = s.positions()
    offset = x - settle_scene(300, 10).positions()
    assert np.abs(offset).max() <= 0.099 * R
    assert np.abs(offset).max() > 0.09 * R  # 900 uniform draws reach near the bound
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2) + np.eye(len(x))
    assert d.min() > 2 * R
    assert x[:, :2].min() > R and x[:, :2].max() < s.box_side - R and x[:, 2].min() > R
    assert np.array_equal(x, settle_scene(300, 10, jitter=0.099, seed=3).positions())


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(n=0, steps=10), "n"),
        (dict(n=2.5, steps=10), "n"),
        (dict(n=10, steps=0), "steps"),
        (dict(n=10, steps=10, settle_time=-1.0), "settle_time"),
        (dict(n=10, steps=10, jitter=0.1), "jitter"),
        (dict(n=10, steps=10, seed=-1), "seed"),
    ],
)
def test_bad_scene_input_names_the_field(kwargs, field):
    with pytest.raises(ParameterError) as err:
        settle_scene(**kwargs)
    assert err.value.field == field


# --------------------------------------------------------------------------------------------------------------
# LIGGGHTS case


def _variables(text):
    return dict(re.findall(r"^variable\s+(\S+)\s+(?:equal|string)\s+(\S+)\s*$", text, flags=re.M))


@pytest.mark.parametrize("n", [125, 8000])
def test_liggghts_case_has_the_scene(tmp_path, n):
    scene = settle_scene(n, 2000)
    peers.write_liggghts_case(scene, tmp_path, repeats=3)
    data = (tmp_path / "settle.data").read_text()
    # Header: atom count, one type, box [0, k a]^2 x [0, (layers + 1) a].
    assert int(re.search(r"^(\d+) atoms$", data, re.M).group(1)) == n
    bounds = {ax: tuple(map(float, m)) for *m, ax in re.findall(r"^(\S+) (\S+) ([xyz])lo \3hi$", data, re.M)}
    assert bounds["x"] == (0.0, pytest.approx(scene.sites_per_side * A, rel=1e-12))
    assert bounds["y"] == bounds["x"]
    assert bounds["z"][1] == pytest.approx((scene.layer_count + 1) * A, rel=1e-12)
    atoms = np.array([list(map(float, line.split())) for line in data.split("Atoms\n\n", 1)[1].splitlines()])
    assert atoms.shape == (n, 7)
    assert np.array_equal(atoms[:, 0], np.arange(1, n + 1))
    assert np.allclose(atoms[:, 2], 2 * R) and np.allclose(atoms[:, 3], 1580.0)
    assert np.allclose(atoms[:, 4:], scene.positions(), rtol=0, atol=1e-15)
    layers = np.unique(np.round(atoms[:, 6] / A - 0.5))
    assert len(layers) == 14
    # The input: variables for the box, the step counts (0.3 s / 1e-5 s untimed), the material.
    text = (tmp_path / "settle.in").read_text()
    v = _variables(text)
    assert float(v["box_side"]) == pytest.approx(bounds["x"][1], rel=1e-12)
    assert int(v["settle_steps"]) == 30000 and int(v["timed_steps"]) == 2000 and int(v["timed_repeats"]) == 3
    assert float(v["dt"]) == 1e-5 and float(v["youngs"]) == 9.8e7 and float(v["rolling_friction"]) == 0.181
    assert v["rolling"] == "epsd2" and v["data_file"] == "settle.data"
    # Every ${name} the template reads is defined in the header.
    assert set(re.findall(r"\$\{(\w+)\}", text.split("\n\n", 1)[1])) <= set(v)
    assert len(re.findall(r"^run\s", text, re.M)) == 2  # settling, and the timed run inside the repeat loop
    assert re.search(r"^variable\s+repeat\s+loop\s+\$\{timed_repeats\}", text, re.M)
    assert len(re.findall(r"^fix\s+\S+\s+all\s+wall/gran\s.*primitive type 1 [xyz]plane", text, re.M)) == 5


def test_liggghts_rolling_model_and_repeats_are_checked():
    with pytest.raises(ParameterError) as err:
        peers.liggghts_input(settle_scene(10, 10), rolling="epsd")
    assert err.value.field == "rolling"
    with pytest.raises(ParameterError) as err:
        peers.liggghts_input(settle_scene(10, 10), repeats=0)
    assert err.value.field == "repeats"


def test_parse_liggghts_log_takes_the_second_run():
    out = peers.parse_liggghts_log(LOG_SNIPPET)
    assert out["wall_s"] == 0.00156917
    assert out["steps"] == 200 and out["n"] == 125 and out["procs"] == 1
    assert out["version"] == "LIGGGHTS-PUBLIC 3.8.0"
    assert out["contacts_per_particle"] == pytest.approx(18 / 125)
    assert out["neighbours_per_particle"] == 2.32


def test_parse_liggghts_log_takes_the_shortest_repeat():
    # A third run (a repeat of the timed part) that ran faster and ended with other counts.
    third = LOG_SNIPPET[LOG_SNIPPET.rfind("Setting up run") :]
    third = third.replace("0.00156917", "0.00123").replace("1200      125   4.875896e-05             18",
                                                           "1400      125   2.1e-05             20")
    third = third.replace("Ave neighs/atom = 2.32", "Ave neighs/atom = 2.4")
    out = peers.parse_liggghts_log(LOG_SNIPPET + third)
    assert out["wall_s_all"] == [0.00156917, 0.00123]
    assert out["wall_s"] == 0.00123
    assert out["contacts_per_particle"] == pytest.approx(20 / 125)
    assert out["neighbours_per_particle"] == 2.4
    with pytest.raises(WarpDEMError, match="differ"):
        peers.parse_liggghts_log(LOG_SNIPPET + third.replace("for 200 steps", "for 300 steps"))


def test_parse_liggghts_log_refuses_an_unfinished_run():
    first_run_only = LOG_SNIPPET[: LOG_SNIPPET.rfind("Loop time")]
    with pytest.raises(WarpDEMError, match="second"):
        peers.parse_liggghts_log(first_run_only)


def test_record_refuses_lost_spheres():
    scene = settle_scene(125, 200)
    with pytest.raises(WarpDEMError, match="lost"):
        peers._record("liggghts", "x", scene, {"wall_s": 1.0, "n": 120, "steps": 200})


# --------------------------------------------------------------------------------------------------------------
# Yade case


def test_yade_rolling_stiffness_is_epsd_at_the_reference_contact():
    # Invert k_r = 2.25 k_n mu_r^2 R*^2, k_n = 2 E* sqrt(R* d): the Hertz force 4/3 E* sqrt(R*) d^1.5 at that
    # overlap must carry the weight of half the layers.
    s = settle_scene(8000, 10)
    e_star = 9.8e7 / (2 * (1 - 0.314**2))
    r_star = R / 2
    k_n = peers.yade_rolling_stiffness(s) / (2.25 * 0.181**2 * r_star**2)
    overlap = (k_n / (2 * e_star)) ** 2 / r_star
    weight = 0.5 * 14 * (4 / 3 * math.pi * R**3 * 1580) * 9.81
    assert 4 / 3 * e_star * math.sqrt(r_star) * overlap**1.5 == pytest.approx(weight, rel=1e-9)


def test_yade_case_files(tmp_path):
    scene = settle_scene(125, 200, settle_time=0.01)
    script = peers.write_yade_case(scene, tmp_path)
    p = json.loads((tmp_path / "params.json").read_text())
    assert p["n"] == 125 and p["steps"] == 200 and p["settle_steps"] == 1000
    assert p["eta"] == pytest.approx(0.181 / 2) and p["box_side"] == pytest.approx(3 * A)
    assert np.allclose(np.loadtxt(tmp_path / p["positions_file"]), scene.positions(), rtol=0, atol=1e-15)
    assert "Law2_ScGeom_MindlinPhys_Mindlin(includeMoment=True)" in script.read_text()


# --------------------------------------------------------------------------------------------------------------
# Ratio table and command line


def _write(path, rec):
    path.write_text(json.dumps(rec))
    return path


def test_ratio_table(tmp_path):
    ours = _write(tmp_path / "w.json", {"n": 8000, "steps": 10, "device_name": "cpu", "sphere_steps_per_s": 3.0e6,
                                        "contacts_per_particle": 3.8})
    lig = _write(tmp_path / "l.json", {"peer": "liggghts", "n": 8000, "sphere_steps_per_s": 1.5e6, "cpu": "X"})
    yade = _write(tmp_path / "y.json", {"peer": "yade", "n": 8000, "sphere_steps_per_s": 4.0e5, "cpu": "X"})
    other = _write(tmp_path / "o.json", {"peer": "liggghts", "n": 32000, "sphere_steps_per_s": 1.0e6})
    # A jittered-lattice record is another scene: no warpdem reference here.
    jit = _write(tmp_path / "j.json", {"peer": "liggghts", "n": 8000, "jitter": 0.05, "sphere_steps_per_s": 1e6})
    text = peers.ratio_table([ours], [lig, yade, other, jit])
    rows = {}
    for line in text.splitlines()[2:-1]:
        cells = re.split(r"\s{2,}", line.strip())
        rows[tuple(cells[:2])] = cells
    assert rows[("8000", "liggghts jitter 0.05")][-1] == "-"
    assert rows[("8000", "liggghts")][-1] == "2.00"  # 3e6 / 1.5e6
    assert rows[("8000", "yade")][-1] == "7.50"  # 3e6 / 4e5
    assert rows[("8000", "warpdem (cpu)")][-1] == "1.00"
    assert rows[("32000", "liggghts")][-1] == "-"
    assert text.splitlines()[-1] == "cpu: X"


def test_ratio_table_refuses_a_foreign_json(tmp_path):
    bad = _write(tmp_path / "bad.json", {"n": 10})
    with pytest.raises(ParameterError) as err:
        peers.ratio_table([bad], [])
    assert "sphere_steps_per_s" in str(err.value)


def test_cli_table_and_bad_input(tmp_path, capsys):
    ours = _write(tmp_path / "w.json", {"n": 10, "sphere_steps_per_s": 2.0})
    lig = _write(tmp_path / "l.json", {"peer": "liggghts", "n": 10, "sphere_steps_per_s": 1.0})
    from warpdem.cli.peers import main as peers_main

    assert peers_main(["table", str(ours), str(lig)]) == 0
    assert "2.00" in capsys.readouterr().out
    assert peers_main(["liggghts", "--n", "0", "--json", str(tmp_path / "x.json")]) == 2
    assert "n = 0" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------------------
# Real runs (skipped where the peer is not installed)


@pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts not installed (apt-get install -y liggghts)")
def test_liggghts_tiny_run(tmp_path):
    # Free fall: the lowest layer starts 0.1 R above the floor and neighbours 0.2 R apart, so nothing touches
    # before sqrt(2 * 0.1 R / g) = 6.6 ms; 200 steps of 1e-5 s from rest leave every sphere contact-free.
    rec = peers.run_liggghts(settle_scene(125, 200, settle_time=0.0), workdir=tmp_path / "fall", repeats=2)
    assert len(rec["wall_s_all"]) == 2 and rec["wall_s"] == min(rec["wall_s_all"])
    assert len(rec["cpu_s_all"]) == 2 and min(rec["cpu_s_all"]) >= 0.0
    assert rec["peer"] == "liggghts" and rec["version"].startswith("LIGGGHTS-PUBLIC 3.8")
    assert rec["n"] == 125 and rec["steps"] == 200 and rec["wall_s"] > 0
    assert rec["sphere_steps_per_s"] == pytest.approx(125 * 200 / rec["wall_s"])
    assert rec["contacts_per_particle"] == 0.0
    # Two repeats of 2 ms are still free fall (4 ms < 6.6 ms).
    # After 20 ms the bottom layers have landed and stacked: contacts exist.
    rec = peers.run_liggghts(settle_scene(125, 200, settle_time=0.02))
    assert rec["contacts_per_particle"] > 0.1


@pytest.mark.skipif(shutil.which("yade") is None, reason="yade not installed (apt-get install -y yade)")
def test_yade_tiny_run():
    rec = peers.run_yade(settle_scene(125, 200, settle_time=0.0), repeats=2)
    assert len(rec["wall_s_all"]) == 2 and rec["wall_s"] == min(rec["wall_s_all"])
    assert rec["peer"] == "yade" and rec["version"].startswith("Yade ")
    assert rec["n"] == 125 and rec["steps"] == 200 and rec["threads"] == 1
    assert rec["sphere_steps_per_s"] == pytest.approx(125 * 200 / rec["wall_s"])
    assert rec["contacts_per_particle"] == 0.0  # free fall, as in the LIGGGHTS case
