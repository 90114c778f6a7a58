"""Incline rolling scene: a sphere rolling down a 30° plate onto a horizontal plate, against closed forms.

Physics checked: on the horizontal plate the standard rolling model decelerates a rolling sphere at
(5/7) μr g; the whole rolling distance follows from the incline roll (or slide, when μs is too small to roll),
the landing (angular momentum about the contact point, less the rolling-torque impulse μr R m v sin θ) and that
deceleration (warpdem.scenes.incline.rolling_distance_closed_form). dt ≈ 9 µs resolves every contact, so the
simulation agrees with the closed form to about 0.4 %.
"""

import math

import numpy as np
import pytest
import warp as wp

from warpdem.errors import ParameterError
from warpdem.scenes.run import RunOptions, advance, run_scene
from warpdem.scenes.scene import get_scene
from warpdem.scenes.incline import (SCENE, invert_distances, measured_rolling_distances,
                                    rolling_distance_closed_form)

wp.config.quiet = True
G = 9.81
R = 4.29e-3 / 2


@pytest.fixture(scope="module")
def sweep():
    """One batch at the tiny preset (10 mm release): PA with μr 0.10, 0.15, 0.20 (μr 0.20 slides down the incline,
    since (2/7) tan 30° + (5/7) 0.2 > μs = 0.276), PLA with μr 0.15 (μs = 0.173: slides down, then on the plate
    until it rolls) and PLA with μr 0.20 > μs (friction cannot spin it up: it slides to rest at μs g)."""
    cases = [("PA", 0.10), ("PA", 0.15), ("PA", 0.20), ("PLA", 0.15), ("PLA", 0.20)]
    worlds = [SCENE.resolve({"material": m, "rolling_friction": mu}, (), "tiny") for m, mu in cases]
    sim = SCENE.build(worlds, [0] * len(worlds), "cpu")
    advance(sim)
    return cases, sim, SCENE.measure(sim)


def test_distance_decreases_with_rolling_friction(sweep):
    cases, _, results = sweep
    d = [r["rolling_distance_mm"].value for r in results[:3]]
    assert all(r["stopped"].value for r in results)
    assert d[0] > d[1] > d[2] > 0.0


def test_distance_equals_closed_form(sweep):
    """Rolling and sliding cases: simulated distance within 1 % of the closed form (they agree to ~0.4 %)."""
    cases, _, results = sweep
    for (m, mu), r in zip(cases, results):
        d, cf = r["rolling_distance_mm"].value, r["closed_form_distance_mm"].value
        assert d == pytest.approx(cf, rel=0.01), (m, mu, d, cf)
        assert abs(r["lateral_offset_mm"].value) < 1e-6


def test_plate_deceleration_and_incline_speed(sweep):
    """Rolling on the plate (v = R ω), dv/dt = −(5/7) μr g (1 %); sliding without spin, −μs g (1 %); at the foot
    the speed is √(2 a s) of the incline roll or slide (2 %)."""
    cases, sim, results = sweep
    t = np.array(sim.outputs.time)
    x = np.array(sim.outputs.position)
    v = np.array(sim.outputs.velocity)
    omega = np.array(sim.outputs.angular_velocity)
    for w, ((m, mu), r) in enumerate(zip(cases, results)):
        mu_s = 0.276 if m == "PA" else 0.173
        on_plate = (x[:, w, 0] > 0.01) & (v[:, w, 0] > 0.02)
        rolling = on_plate & (np.abs(v[:, w, 0] - R * omega[:, w, 1]) < 1e-3)
        sliding = on_plate & (R * np.abs(omega[:, w, 1]) < 1e-3)
        sel, decel = (sliding, mu_s * G) if mu > mu_s else (rolling, 5.0 / 7.0 * mu * G)
        assert sel.sum() > 20, (m, mu)
        slope = np.polyfit(t[sel], v[sel, w, 0], 1)[0]
        assert -slope == pytest.approx(decel, rel=0.01), (m, mu)
        cf = rolling_distance_closed_form(0.01, R, mu, mu_s)
        assert r["foot_speed_m_per_s"].value == pytest.approx(cf["foot_speed"], rel=0.02)


def test_closed_form_limits():
    # no rolling resistance on the plate: it never stops; μr = tan θ with enough μs: held on the incline
    assert rolling_distance_closed_form(0.1, R, 0.0, 0.5)["distance"] == math.inf
    assert math.isnan(rolling_distance_closed_form(0.1, R, math.tan(math.radians(30)), 1.0)["distance"])
    # rolling case by hand: v1² = 2 (5/7) g (sin θ − μr cos θ) h / sin θ, v2 = (5/7)(v1 cos θ + 0.4 v1 − μr v1 sin θ)
    th, mu, h = math.radians(30), 0.12, 0.1
    v1 = math.sqrt(2 * 5 / 7 * G * (math.sin(th) - mu * math.cos(th)) * h / math.sin(th))
    v2 = 5 / 7 * v1 * (math.cos(th) + 0.4 - mu * math.sin(th))
    cf = rolling_distance_closed_form(h, R, mu, 0.5)
    assert cf["slides"] == 0.0
    assert cf["distance"] == pytest.approx(R * math.tan(th / 2) + v2**2 / (2 * 5 / 7 * mu * G), rel=1e-12)


def test_inversion_of_a_known_line():
    """A sweep that is exactly d = a + b/μr is inverted exactly by the reciprocal fit, and the linear fit of the
    study (Table 4) gives the μr where its line crosses the measurement."""
    mu = np.linspace(0.1, 0.2, 11)
    d = 20.0 + 30.0 / mu
    out = invert_distances(mu, d, 20.0 + 30.0 / 0.137)
    assert out["mu_r_reciprocal"] == pytest.approx(0.137, rel=1e-9)
    b, a = np.polyfit(mu, d, 1)
    assert out["mu_r_linear"] == pytest.approx((20.0 + 30.0 / 0.137 - a) / b, rel=1e-9)
    assert not out["extrapolated"] and out["monotonic"]
    assert not invert_distances([0.1, 0.2, 0.3], [5.0, 3.0, 3.0], 4.0)["monotonic"]
    assert invert_distances(mu, d, 100.0)["extrapolated"]
    with pytest.raises(ParameterError, match="mu_r"):
        invert_distances([0.1, 0.1], [1.0, 2.0], 1.5)


def test_table2_ships_with_the_package():
    assert measured_rolling_distances() == {"PA": 212.09, "PC": 244.09, "PLA": 230.36}


def test_registered_and_summary(tmp_path):
    scene = get_scene("incline")
    p = scene.resolve({"release_height_mm": 5.0, "rolling_friction": 0.2}, (), "tiny")
    results = run_scene(scene, [p], [0], "cpu", RunOptions(out=tmp_path, preset="tiny"))
    assert (tmp_path / "summary.json").is_file()
    assert results[0]["rolling_distance_mm"].value > 0.0


def test_bad_input():
    with pytest.raises(ParameterError, match="incline_deg"):
        SCENE.resolve({"incline_deg": 90.0})
    with pytest.raises(ParameterError, match="rolling_model"):
        SCENE.resolve({"rolling_model": "typeC"})
    a = SCENE.resolve({"rolling_model": "standard"}, (), "tiny")
    b = SCENE.resolve({"rolling_model": "epsd"}, (), "tiny")
    with pytest.raises(ParameterError, match="rolling_model"):
        SCENE.build([a, b], [0, 1], "cpu")
    with pytest.raises(ParameterError, match="duration_s"):
        SCENE.build([SCENE.resolve({"rolling_friction": 0.0}, (), "tiny")], [0], "cpu")


def test_release_readings_place_the_particle_and_match_the_closed_form():
    """Each reading of "released 100 mm above the horizontal plate" (here 10 mm, tiny; one world each) puts the
    sphere at rest on the incline where it says (lowest point or centre at that height, or the contact point
    that far from the foot along the incline), and the rolling distance is the closed form's for the centre's
    descent (1 %)."""
    from warpdem.scenes.incline import RELEASE_READINGS, centre_descent

    worlds = [SCENE.resolve({"release_reading": reading}, (), "tiny") for reading in RELEASE_READINGS]
    h, th = 0.01, math.radians(30.0)
    sim = SCENE.build(worlds, [0] * len(worlds), "cpu")
    q = sim.state.particle_q.numpy()
    for (x, _, z), reading, p in zip(q, RELEASE_READINGS, worlds):
        assert x * math.sin(th) + z * math.cos(th) == pytest.approx(R, rel=1e-5)  # touching the incline
        contact = np.array([x, z]) - R * np.array([math.sin(th), math.cos(th)])
        expected = {"lowest_point": z - R, "centre": z, "along_incline": -contact[0] / math.cos(th)}[reading]
        assert expected == pytest.approx(h, rel=1e-5), reading
        assert centre_descent(p) == pytest.approx(z - R, rel=1e-5)
    advance(sim)
    for p, r in zip(worlds, SCENE.measure(sim)):
        cf = rolling_distance_closed_form(centre_descent(p), R, 0.156, 0.276)
        assert r["rolling_distance_mm"].value == pytest.approx(1e3 * cf["distance"], rel=0.01), p["release_reading"]


def test_chosen_reading_is_the_lowest_point_height():
    """The reading the scene uses by default (module docstring: the evidence): the lowest point of the granule
    100 mm above the horizontal plate, at the study's rig (small)."""
    p = SCENE.resolve({}, (), "small")
    assert p["release_reading"] == "lowest_point" and p["release_height_mm"] == 100.0
    with pytest.raises(ParameterError, match="release_height_mm"):
        SCENE.build([SCENE.resolve({"release_reading": "centre", "release_height_mm": 1.0}, (), "tiny")], [0], "cpu")


def test_pla_table2_is_below_every_distance_of_a_sphere():
    """PLA (μs 0.173 < the 0.276 a 30° roll needs): the sphere slides down; once μr ≥ μs it slides to rest at
    μs g without spinning, so the distance stops falling at ~247 mm (100 mm release) and no μr gives Table 2's
    230.36 mm."""
    d = [1e3 * rolling_distance_closed_form(0.1, R, mu, 0.173)["distance"] for mu in np.linspace(0.0, 1.0, 201)[1:]]
    assert min(d) > measured_rolling_distances()["PLA"] + 10.0
    assert d[-1] == pytest.approx(min(d), rel=1e-3)
