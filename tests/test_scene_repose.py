"""Cylinder-lifting repose scene at the tiny preset: a pile forms, its angle is finite with a spread over the
sectors, more friction gives a steeper pile (two worlds of one batch), and every generated particle is
accounted for (active or left the domain).

The angle measurement itself is checked against synthetic cones of known angle in tests/test_measure_repose.py;
here the physics: a pile of frictional spheres at rest stands at an angle that grows with the particle-particle
sliding and rolling friction, and a lifted cylinder leaves no particle inside.
"""

import math

import numpy as np
import pytest
import warp as wp

from warpdem.engine.accounting import mass_balance, start_accounting
from warpdem.errors import ParameterError
from warpdem.scenes.run import advance
from warpdem.scenes.scene import get_scene
from warpdem.scenes.repose import SCENE, lift_kinematics, timeline

wp.config.quiet = True


@pytest.fixture(scope="module")
def batch():
    """World 0: Table 13 (μs 0.413, μr 0.181 between particles; 0.276, 0.156 on PA); world 1: μs 0.8, μr 0.4
    between particles and on PA."""
    low = SCENE.resolve({}, (), "tiny")
    high = SCENE.resolve({"sliding_friction": 0.8, "rolling_friction": 0.4,
                          "pair.fertilizer.fertilizer.sliding_friction": 0.8,
                          "pair.fertilizer.fertilizer.rolling_friction": 0.4}, (), "tiny")
    sim = SCENE.build([low, high], [0, 0], "cpu")
    start_accounting(sim)
    advance(sim)
    return sim, SCENE.measure(sim)


def test_pile_has_a_finite_angle_with_a_spread(batch):
    _, results = batch
    for r in results:
        angle, sd = r["repose_angle_deg"].value, r["repose_angle_sd_deg"].value
        assert 5.0 < angle < 60.0
        assert math.isfinite(sd) and sd > 0.0
        assert r["repose_angle_deg"].sd == sd
        assert r["particles_in_cylinder"].value == 0
        assert r["settled"].value


def test_more_friction_gives_a_steeper_pile(batch):
    _, (low, high) = batch
    assert high["repose_angle_deg"].value > low["repose_angle_deg"].value + 3.0
    assert high["pile_height_mm"].value > low["pile_height_mm"].value


def test_the_cone_reading_is_the_chord_of_the_pile(batch):
    """cone_angle_deg = atan(height / base radius) of the pile's own results, and more friction steepens it too
    (how it compares with the flank fit depends on the pile's shape: tests/test_measure_repose.py)."""
    _, (low, high) = batch
    for r in (low, high):
        chord = math.degrees(math.atan2(r["pile_height_mm"].value, r["pile_radius_mm"].value))
        assert r["cone_angle_deg"].value == pytest.approx(chord, rel=1e-12)
    assert high["cone_angle_deg"].value > low["cone_angle_deg"].value


def test_mass_balance_closes(batch):
    sim, results = batch
    balance = mass_balance(sim)
    assert balance["closed"]
    for w, r in enumerate(results):
        row = balance["worlds"][w]
        assert row["generated"] == r["generated_count"].value > 100
        assert r["active_count"].value + r["left_domain_count"].value == r["generated_count"].value
        # the factory stops at the last particle that does not exceed the fill mass
        fill = SCENE.presets["tiny"]["fill_mass_g"]
        assert fill - 0.2 < r["generated_g"].value <= fill + 1e-9
        if r["left_domain_count"].value == 0:
            assert r["pile_mass_g"].value == pytest.approx(r["generated_g"].value, rel=1e-5)


def test_timeline_and_lift():
    """Fill time = mass / rate; the cylinder rests until the lift, then rises by the lift height at the speed."""
    p = SCENE.resolve({"fill_mass_g": 100.0, "fill_rate_g_per_s": 400.0, "settle_s": 0.2,
                       "lift_speed_mm_per_s": 20.0, "lift_height_mm": 60.0}, (), "small")
    line = timeline(p)
    assert line["fill_end"] == pytest.approx(0.25)
    assert line["lift_start"] == pytest.approx(0.45)
    kin = lift_kinematics(line["lift_start"], 0.06, 0.02)
    assert kin.pose(0.44)[1][2] == pytest.approx(0.0, abs=1e-12)
    assert kin.translation(1.0)[1][2] == pytest.approx(0.02)
    assert kin.pose(line["lift_end"] + 1.0)[1][2] == pytest.approx(0.06, rel=1e-9)
    # auto lift height: 1.3 x the fill height at 58 % solids + 10 mm, at most the cylinder
    auto = timeline(SCENE.resolve({}, (), "paper"))
    h = 1.0 / (1580.0 * 0.58 * math.pi * 0.05**2)
    assert auto["fill_height"] == pytest.approx(h)
    assert auto["lift_height"] == pytest.approx(min(1.3 * h + 0.01, 0.2))


def test_registered_and_bad_input():
    assert get_scene("repose") is SCENE
    with pytest.raises(ParameterError, match="rolling_model"):
        SCENE.resolve({"rolling_model": "typeA"})
    with pytest.raises(ParameterError, match="fill_mass_g"):
        SCENE.build([SCENE.resolve({"fill_mass_g": 400.0}, (), "tiny")], [0], "cpu")
    a = SCENE.resolve({}, (), "tiny")
    b = SCENE.resolve({"stiffness_scale": 0.1}, (), "tiny")
    with pytest.raises(ParameterError, match="stiffness_scale"):
        SCENE.build([a, b], [0, 1], "cpu")
