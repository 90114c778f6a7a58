"""Each effect of the gap library moves the observable its physics says it should."""

import math

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.calibration.gap.effects import EFFECTS, build_with_effects
from warpdem.calibration.gap.hook import builder_hook
from warpdem.errors import ParameterError
from warpdem.scenes.base import advance, get_scene
from warpdem.engine.solver import Solver

G = 9.81


def _drop(settings, height=20.0, dt=5e-6):
    scene = get_scene("drop")
    worlds = [scene.resolve({"drop_height_mm": height, "dt": dt}, preset="tiny") for _ in settings]
    sim = build_with_effects(scene, worlds, list(range(len(settings))), "cpu", settings)
    advance(sim)
    return [r["restitution"].value for r in scene.measure(sim)]


def test_air_drag_matches_quadratic_drag_free_fall():
    # v(t) = v_t tanh(g t / v_t), v_t = sqrt(2 m g / (rho C_d A)) for a sphere falling from rest in still air
    b = ModelBuilder(2)
    b.add_material("g", poisson_ratio=0.3, density=1580.0, youngs_modulus=1e8)
    b.set_pair("g", "g", 0.5, 0.5, 0.0)
    r = 2.145e-3
    for w in range(2):
        b.add_particle((0, 0, 0), r, "g", world=w)
    with builder_hook(lambda bb: EFFECTS["air_drag"].before_finalize(bb, 1, {"drag_coefficient": 1.0})):
        model, state = b.finalize("cpu", rolling_model="none")
    Solver(model, state, dt=1e-4, force_dt=True).run(1.0)
    v = -state.particle_qd.numpy()[:, 2]
    m = 1580.0 * 4 / 3 * math.pi * r**3
    vt = math.sqrt(2 * m * G / (1.2 * 1.0 * math.pi * r**2))
    assert v[0] == pytest.approx(G * 1.0, rel=2e-3)  # world 0: no drag, v = g t
    assert v[1] == pytest.approx(vt * math.tanh(G / vt), rel=5e-3)
    assert v[1] < v[0] * 0.97  # drag slows free fall


def test_ground_bounce_sets_the_restitution_of_the_ground():
    e_plain, e_soil = _drop([None, {"ground_bounce": {"soil_restitution": 0.2, "soil_friction": 0.5}}])
    assert e_plain == pytest.approx(0.422, abs=0.02)  # Table 13 fertilizer-PA
    assert e_soil == pytest.approx(0.2, abs=0.02)     # the drop test now measures the soil's e


def test_cohesion_lowers_low_speed_restitution_and_fills_the_pair_table():
    scene = get_scene("drop")
    worlds = [scene.resolve({"drop_height_mm": 5.0, "dt": 5e-6}, preset="tiny") for _ in range(2)]
    sim = build_with_effects(scene, worlds, [0, 1], "cpu", [None, {"cohesion": {"cohesion_energy_density": 12000}}])
    coh = sim.model.pair_cohesion.numpy().reshape(2, sim.model.material_count, -1)
    assert coh[0].max() == 0.0 and coh[1].max() == 12000.0
    advance(sim)
    e0, e1 = (r["restitution"].value for r in scene.measure(sim))
    assert e1 < e0 - 1e-3  # adhesion energy takes a share of the small impact energy


def _builder_with_spheres(world_count=2, n=20):
    b = ModelBuilder(world_count)
    b.add_material("fertilizer", poisson_ratio=0.3, density=1580.0, youngs_modulus=1e8)
    b.set_pair("fertilizer", "fertilizer", 0.4, 0.4, 0.1)
    rng = np.random.default_rng(0)
    for w in range(world_count):
        b.add_particles(rng.uniform(0, 0.1, (n, 3)), rng.uniform(1.5e-3, 2.5e-3, n), "fertilizer", world=w)
    return b


def test_particle_shape_keeps_volume_and_turns_spheres_into_clumps():
    b = _builder_with_spheres()
    r0 = np.concatenate([b.spheres(w).radius for w in range(2)])
    with builder_hook(lambda bb: EFFECTS["particle_shape"].before_finalize(bb, 1, {"aspect_ratio": 1.5})):
        model, state = b.finalize("cpu")
    active = state.particle_active.numpy()
    body = model.particle_body.numpy()
    assert active[:20].all() and not active[20:40].any()  # world 1's spheres stay as inactive slots
    assert (body[40:] >= 0).all() and len(body) == 40 + 40  # two members per clump
    from warpdem.engine.clump_stage import clump_stage

    masses = clump_stage(model).clump_mass
    assert masses == pytest.approx(1580.0 * 4 / 3 * math.pi * r0[20:40] ** 3, rel=5e-3)


def test_size_width_widens_the_factory_fill_and_keeps_the_mean_particle_mass():
    from warpdem.engine.particles import BoxRegion, Factory, paper_size_distribution

    base = paper_size_distribution()
    b = _builder_with_spheres(2, 1)
    for w in range(2):
        f = Factory(BoxRegion((0, 0, 0), (0.05, 0.05, 0.05)), base, 1580.0, total_mass=0.01, world=w)
        b.add_factory(f, 10, 0.5 * base.diameter_max, "fertilizer")
    for w, s in ((0, 0.5), (1, 2.0)):
        EFFECTS["size_width"].before_finalize(b, w, {"width_factor": s})
    d0, _ = base.sample(40000, np.random.default_rng(3))
    narrow, wide = (b.world_factories(w)[0].size_distribution.sample(40000, np.random.default_rng(3))[0]
                    for w in range(2))
    for d in (narrow, wide):  # the same mean particle volume: the slots the scene reserved still suffice
        assert np.mean(d**3) == pytest.approx(np.mean(d0**3), rel=0.01)
        assert d.max() <= base.diameter_max + 1e-12 and d.min() >= 0.7 * base.diameter_min - 1e-12
    assert np.std(narrow) == pytest.approx(0.5 * np.std(d0), rel=0.1)
    assert np.std(wide) > 1.3 * np.std(d0)


def _rotating_body_builder():
    from warpdem.engine.bodies import Kinematics, add_mesh_body
    from warpdem.geometry.primitives import plate

    b = ModelBuilder(2)
    b.add_material("fertilizer", poisson_ratio=0.3, density=1580.0, youngs_modulus=1e8)
    b.add_material("PA", poisson_ratio=0.3, density=1130.0, youngs_modulus=2e9)
    b.set_pair("fertilizer", "fertilizer", 0.4, 0.4, 0.1)
    b.set_pair("fertilizer", "PA", 0.4, 0.4, 0.1)
    b.add_particle((0, 0, 0.5), 2e-3, "fertilizer")
    b.add_particle((0, 0, 0.5), 2e-3, "fertilizer", world=1)
    add_mesh_body(b, plate(0.05, 0.05), "PA", kinematics=Kinematics.rotate((0, 0, 0), (0, 0, 1), 4 * math.pi),
                  name="wheel")
    add_mesh_body(b, plate(0.05, 0.05, center=(0, 0, -0.1)), "PA", name="housing")
    return b


def test_shaft_ripple_modulates_the_speed_at_its_own_frequency():
    b = _rotating_body_builder()
    with builder_hook(lambda bb: EFFECTS["shaft_ripple"].before_finalize(bb, 1, {"ripple_amplitude": 0.2,
                                                                               "ripple_order": 2.0})):
        model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=1e-4, force_dt=True)
    stage = next(e for e in model.extensions if type(e).__name__ == "MeshBodiesStage")
    wheel = [stage.index("wheel", 0), stage.index("wheel", 1)]
    times, omega = [], []
    for _ in range(300):
        solver.step(40)
        times.append((stage.step_count - 1) * 1e-4)
        omega.append(stage.body_angular_velocity.numpy()[wheel, 2])
    omega = np.array(omega)
    t = np.array(times)
    assert omega[:, 0] == pytest.approx(4 * math.pi, rel=1e-5)
    # ω = ω0 (1 + ε cos 2π f t) with f = 2 × shaft frequency (2 Hz)
    assert omega[:, 1] == pytest.approx(4 * math.pi * (1 + 0.2 * np.cos(2 * math.pi * 4.0 * t)), rel=1e-4, abs=1e-4)
    from warpdem.scenes.measure import harmonic_amplitudes

    amp = harmonic_amplitudes(omega[:, 1], 4e-3, 4.0, 1)[0]
    assert amp == pytest.approx(0.2 * 4 * math.pi, rel=0.05)
    assert harmonic_amplitudes(omega[:, 0], 4e-3, 4.0, 1)[0] < 1e-3


def test_housing_vibration_shakes_only_fixed_bodies_of_its_world():
    b = _rotating_body_builder()
    EFFECTS["housing_vibration"].before_finalize(b, 1, {"amplitude_m": 3e-4, "frequency_hz": 20.0})
    bodies = b.mesh_bodies()
    shaken = [(x.name, x.world) for x in bodies if x.kinematics.oscillation_frequency == 20.0]
    assert shaken == [("housing", 1)]
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=1e-4, force_dt=True)
    solver.step(125)  # a quarter period of 20 Hz: the housing is at +A
    stage = model.extensions[0]
    centre = stage.body_center.numpy()
    assert centre[stage.index("housing", 1), 2] - centre[stage.index("housing", 0), 2] == pytest.approx(3e-4, rel=2e-2)


def test_effects_refuse_bad_values_and_unsupported_scenes():
    with pytest.raises(ParameterError, match="cohesion_energy_density"):
        EFFECTS["cohesion"].check({"cohesion_energy_density": -1.0})
    scene = get_scene("drop")
    w = [scene.resolve({}, preset="tiny")]
    with pytest.raises(ParameterError, match="effect 'shaft_ripple' on scene 'drop'.*supports the scenes: metering"):
        build_with_effects(scene, w, [0], "cpu", [{"shaft_ripple": {"ripple_amplitude": 0.1}}])
    with pytest.raises(ParameterError, match="effect 'particle_shape' on scene 'drop'.*incline, repose"):
        build_with_effects(scene, w, [0], "cpu", [{"particle_shape": {"aspect_ratio": 1.2}}])


def test_gap_effects_lists_the_scenes_each_effect_supports(capsys):
    from warpdem.cli import main

    assert main(["gap", "effects"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line and not line[0].isspace()}
    assert set(lines) == set(EFFECTS)
    for name, effect in EFFECTS.items():
        assert lines[name].endswith("scenes: " + ", ".join(effect.scenes))
    assert lines["particle_shape"].endswith("scenes: incline, repose")
