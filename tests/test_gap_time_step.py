"""One time step for every run of a gap diagnosis (DESIGN §6: a world's result does not depend on the worlds
it is built with), so chunked builds change no result."""

from __future__ import annotations

from warpdem.calibration.gap.parameters import catalogue
from warpdem.calibration.gap.runner import diagnosis_dt, prior_extremes, simulate
from warpdem.scenes.scene import get_scene

LOW, HIGH = {"drop_height_mm": 20.0, "material": "PA"}, {"drop_height_mm": 40.0, "material": "PA"}
BOUNCIER = {"pair.fertilizer.PA.restitution": {"pair.fertilizer.PA.restitution": 0.6}}


def _drop():
    scene = get_scene("drop")
    return scene, catalogue(scene, "tiny", [LOW, HIGH], ["air_drag"], ["pair.fertilizer.PA.restitution"])


def test_the_step_is_the_smallest_any_condition_or_prior_corner_needs():
    scene, cat = _drop()
    assert [len(prior_extremes(c)) for c in cat.values()] == [2, 2]
    dt = diagnosis_dt(scene, "tiny", [LOW, HIGH], cat)
    alone = [scene.build([scene.resolve(c, preset="tiny")], [0], "cpu").solver.dt for c in (LOW, HIGH)]
    assert alone[0] > alone[1], "the drop takes its step from the impact: the taller drop needs a smaller one"
    assert dt == min(alone)  # the tall drop's: restitution and drag do not change the step
    assert diagnosis_dt(scene, "tiny", [LOW, HIGH], cat, {"dt": 2e-6}) is None  # a step the user set stands


def test_with_the_one_step_a_world_gives_the_same_result_alone_and_beside_others():
    scene, cat = _drop()
    over = {"dt": diagnosis_dt(scene, "tiny", [LOW, HIGH], cat)}
    together = simulate(scene, "tiny", [LOW, HIGH], [0], [None, BOUNCIER], overrides=over)
    alone = simulate(scene, "tiny", [LOW], [0], [None], overrides=over)
    assert together[0][0][0] == alone[0][0][0]  # bitwise: the 20 mm drop does not see the 40 mm one's step
    without = simulate(scene, "tiny", [LOW, HIGH], [0], [None, BOUNCIER])
    by_itself = simulate(scene, "tiny", [LOW], [0], [None])
    assert without[0][0][0] != by_itself[0][0][0]  # what the one step fixes: the batch's own step moved it


def test_an_effect_that_changes_the_step_is_probed_too():
    # clumps of aspect ratio 1.6 are built of smaller spheres: a batch holding one ran every world at their step
    scene = get_scene("incline")
    cond = [{"material": "PA"}]
    cat = catalogue(scene, "small", cond, ["particle_shape"], [])
    own = scene.build([scene.resolve(cond[0], preset="small")], [0], "cpu").solver.dt
    assert diagnosis_dt(scene, "small", cond, cat) < own


def test_a_scene_whose_step_follows_from_batch_wide_values_keeps_its_own():
    scene = get_scene("metering")
    cat = catalogue(scene, "tiny", [{}], ["size_width"], ["pair.fertilizer.PLA.restitution", "stiffness_scale"])
    # size width and restitution leave the metering step alone; the stiffness changes it, but its worlds are
    # built apart (a batch-wide parameter), so nothing needs one step: the stores of earlier runs stay valid
    assert diagnosis_dt(scene, "tiny", [{}], cat) is None
