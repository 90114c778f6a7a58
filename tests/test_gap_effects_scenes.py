"""Every (scene, effect) pair the registries give (a scene's mechanisms, an effect's needs) builds at the ``tiny``
preset and starts: one batch per scene, world 0 without effects, one world per effect at the middle of its prior.
Then each scene's own physics with its effects, one run per scene (the incline: particle_shape over its prior
grid)."""

import math

import numpy as np
import pytest

from warpdem.calibration.gap.effects import EFFECTS, build_with_effects, effects_for_scene
from warpdem.calibration.gap.observables import declared_scenes
from warpdem.scenes.run import advance
from warpdem.scenes.scene import get_scene

G = 9.81


def _middle(name):
    return {p.name: 0.5 * (p.lo + p.hi) for p in EFFECTS[name].params}


def _with_each(scene_name):
    """World 0 without effects, then one world per effect the scene supports, at the middle of its prior."""
    return [None] + [{e: _middle(e)} for e in effects_for_scene(scene_name)]


@pytest.mark.parametrize("scene_name", declared_scenes())
def test_every_effect_a_scene_supports_builds_and_starts(scene_name):
    """The scene's batch with every effect it supports, run 50 ms (or to its end): finite particles in every
    world; a scene filled by factories is filling every world; a factory fill of clumps (particle_shape) leaves
    no free sphere, one clump per granule delivered."""
    scene = get_scene(scene_name)
    settings = _with_each(scene_name)
    worlds = [scene.resolve({}, preset="tiny") for _ in settings]
    sim = build_with_effects(scene, worlds, list(range(len(settings))), "cpu", settings)
    advance(sim, duration=min(0.05, sim.duration))
    m, s = sim.model, sim.state
    on = s.particle_active.numpy() != 0
    counts = np.bincount(m.particle_world.numpy()[on], minlength=len(settings))
    assert np.isfinite(s.particle_q.numpy()[on]).all() and np.isfinite(s.particle_qd.numpy()[on]).all()
    assert (counts > 0).all(), counts
    shaped = [w for w, x in enumerate(settings) if x and "particle_shape" in x]
    if shaped and sim.outputs.factories:
        from warpdem.engine.clump_stage import clump_stage

        w = shaped[0]
        free = on & (m.particle_body.numpy() < 0) & (m.particle_world.numpy() == w)
        clumps = clump_stage(m)
        mine = (clumps.clump_active.numpy() != 0) & (clumps.clump_world.numpy() == w)
        assert free.sum() == 0 and mine.sum() == sim.outputs.factories[w].delivered_count > 0
        assert clumps.clump_mass[mine].sum() == pytest.approx(sim.outputs.factories[w].delivered_mass, rel=0.01)


def _run(scene_name, settings, values=None):
    scene = get_scene(scene_name)
    worlds = [scene.resolve(values or {}, preset="tiny") for _ in settings]
    sim = build_with_effects(scene, worlds, list(range(len(settings))), "cpu", settings)
    advance(sim)
    return sim, scene.measure(sim)


@pytest.fixture(scope="module")
def drop():
    return _run("drop", _with_each("drop"))


def test_drop_with_each_effect(drop):
    _, results = drop
    e = {name: r["restitution"].value for name, r in zip(["none"] + effects_for_scene("drop"), results)}
    assert all(0.0 < v < 1.0 for v in e.values()), e
    assert e["none"] == pytest.approx(0.422, abs=0.02)  # Table 13 fertilizer-PA
    assert e["ground_bounce"] == pytest.approx(0.25, abs=0.03)  # the soil's restitution, middle of its prior
    assert e["cohesion"] <= e["none"] + 1e-3 and e["air_drag"] <= e["none"] + 1e-3


SHAPE_GRID = EFFECTS["particle_shape"].prior_grid(4)
INCLINE = [None, {"cohesion": _middle("cohesion")}, {"air_drag": _middle("air_drag")}] + [
    {"particle_shape": g} for g in SHAPE_GRID]


def test_clumps_start_seated_on_the_incline_like_the_sphere():
    """The clump that replaces the sphere touches the incline (gap 0 to 1 µm, as the sphere does) with its long
    axis in the plate, neither overlapping it (the issue: up to 0.35 mm) nor hovering."""
    from warpdem.engine.clump_stage import clump_stage

    scene = get_scene("incline")
    worlds = [scene.resolve({}, preset="tiny") for _ in INCLINE]
    sim = build_with_effects(scene, worlds, list(range(len(INCLINE))), "cpu", INCLINE)
    m, s = sim.model, sim.state
    q, r = s.particle_q.numpy().astype(np.float64), m.particle_radius.numpy()
    world, body, active = m.particle_world.numpy(), m.particle_body.numpy(), s.particle_active.numpy() != 0
    point, normal = m.plane_point.numpy(), m.plane_normal.numpy()
    start = m.world_plane_start.numpy()
    for w in range(len(INCLINE)):
        planes = range(start[w], start[w + 1])
        incline = next(k for k in planes if normal[k][2] < 0.99)
        on = active & (world == w)
        gap = (q[on] - point[incline]) @ normal[incline] - r[on]
        assert gap.min() == pytest.approx(0.0, abs=1e-6), (w, gap)
        floor = next(k for k in planes if normal[k][2] >= 0.99)
        assert ((q[on] - point[floor]) @ normal[floor] - r[on]).min() > 5e-3  # 10 mm release: far above the plate
        if "particle_shape" in (INCLINE[w] or {}):
            assert (body[on] >= 0).all() and on.sum() == 2
            assert gap.max() == pytest.approx(0.0, abs=1e-6)  # both members on the plate: lying, not standing
    assert clump_stage(m).clump_count == len(SHAPE_GRID)


@pytest.fixture(scope="module")
def incline():
    return _run("incline", INCLINE)


def test_incline_with_each_effect_is_measured_per_world(incline):
    """Every world gives a finite distance of its own granule (sphere or clump) that stopped; the clumps of the
    prior grid stay within physical bounds: a foot speed below free fall from the release height and a mean
    distance no longer than the sphere's and a mean below it (the shape adds resistance to rolling; the issue saw
    means of 28 / 517 / 472 / 3233 mm and 10 m/s at the foot)."""
    sim, results = incline
    p = sim.worlds[0]
    h, radius = 1e-3 * p["release_height_mm"], 0.5e-3 * p["particle_diameter_mm"]
    d = np.array([r["rolling_distance_mm"].value for r in results])
    assert np.isfinite(d).all() and all(r["stopped"].value for r in results), d
    sphere = results[0]["closed_form_distance_mm"].value
    assert d[0] == pytest.approx(sphere, rel=0.02)
    assert d[1] <= d[0] + 0.5 and d[2] <= d[0] + 0.5  # cohesion and drag only take energy
    shapes = d[3:]
    foot = np.array([r["foot_speed_m_per_s"].value for r in results[3:]])
    assert (foot <= math.sqrt(2 * G * (h + radius))).all(), foot
    assert (shapes >= -1e3 * radius).all() and shapes.max() <= 1.05 * d[0], shapes
    assert shapes.mean() < d[0]  # its observable: shape resists rolling (tiny, CPU: 34.2 mm -> 21 mm on average)


def test_a_pile_of_nearly_round_clumps_keeps_its_contacts():
    # the prior's low end, λ = 1.05: the two members nearly coincide, so each touches both members of every
    # neighbour; with the scene's 16 slots the filling cylinder overflowed by t = 0.10 s (the selftest's coarse
    # grid crashed there). The effect raises the model's floor to 32 slots; the run then passes that point.
    scene = get_scene("repose")
    worlds = [scene.resolve({"lift_speed_mm_per_s": 50.0}, preset="tiny")]
    sim = build_with_effects(scene, worlds, [0], "cpu", [{"particle_shape": {"aspect_ratio": 1.05}}])
    assert sim.model.contact_slot_count == 32
    advance(sim, duration=0.15)  # raises on an overflow (Solver.check)
    assert int(sim.solver.overflow.numpy()[0]) == 0


@pytest.fixture(scope="module")
def repose():
    return _run("repose", _with_each("repose"))


@pytest.mark.slow
def test_repose_with_each_effect(repose):
    sim, results = repose
    for name, r in zip(["none"] + effects_for_scene("repose"), results):
        assert 5.0 < r["repose_angle_deg"].value < 60.0, (name, r["repose_angle_deg"].value)
        assert r["pile_mass_g"].value == pytest.approx(r["generated_g"].value, rel=0.02)
        assert r["particles_in_cylinder"].value == 0
    angle = {name: r["repose_angle_deg"].value for name, r in zip(["none"] + effects_for_scene("repose"), results)}
    # its observable: clumps interlock (tiny, CPU: 10.6 deg for spheres, 16.2 / 18.9 deg at aspect 1.3 / 1.6)
    assert angle["particle_shape"] > angle["none"] + 2.0, angle


@pytest.fixture(scope="module")
def metering():
    return _run("metering", _with_each("metering"))


@pytest.mark.slow
def test_metering_with_each_effect(metering):
    sim, results = metering
    for name, r in zip(["none"] + effects_for_scene("metering"), results):
        cells = np.array(r["cell_masses_g"].value)
        assert np.isfinite(cells).all() and cells.sum() > 0.0, name
        assert math.isfinite(r["cvfu_pct"].value) and r["mean_mass_flow_g_per_s"].value > 0.0, name
        assert r["generated_g"].value == pytest.approx(25.0, rel=0.05), name


def test_a_clump_fill_resumes_from_a_checkpoint_as_if_never_stopped(tmp_path):
    from warpdem.engine.checkpoint import restore, save_checkpoint

    scene = get_scene("repose")

    def build():
        return build_with_effects(scene, [scene.resolve({}, preset="tiny")], [0], "cpu",
                                  [{"particle_shape": {"aspect_ratio": 1.4}}])

    a = build()
    advance(a, duration=0.04)
    path = save_checkpoint(a, tmp_path / "fill.npz")
    b = build()
    restore(b, path)
    for sim in (a, b):
        advance(sim, duration=0.02)
    np.testing.assert_array_equal(a.state.particle_q.numpy(), b.state.particle_q.numpy())
    fill = [next(e for e in s.model.extensions if type(e).__name__ == "ClumpFill") for s in (a, b)]
    assert fill[0].converted.sum() == fill[1].converted.sum() > 0
