"""Metering scene: the fluted-wheel device at the ``tiny`` preset as a batch of two worlds that differ
only in shaft speed — five cell masses, every one of them receiving fertilizer (so a DOE at ``tiny`` has a
defined CVFU), a finite CVFU, a positive outlet flow, a closing mass balance, more flow from the faster shaft,
frames with the particle fields and the wheel turned by ω t — plus closed-form checks of the helpers (slot
activation, landing interpolation, windowed rates, factory box, time step) and bad input."""

import math

import numpy as np
import pytest

from warpdem.io import frames as io
from warpdem.engine.builder import ModelBuilder
from warpdem.errors import ParameterError
from warpdem.engine.insertion import activate_particles, slot_capacity
from warpdem.engine.materials import Material
from warpdem.engine.particles import paper_size_distribution
from warpdem.scenes import metering
from warpdem.scenes.run import RunOptions, run_scene
from warpdem.scenes.measure import cvfu
from warpdem.engine.solver import Solver, advise_time_step

SPEEDS = (90.0, 60.0)  # rpm: the tiny preset's, and a slower shaft


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("metering")
    scene = metering.SCENE
    worlds = [scene.resolve({"shaft_speed_rpm": n}, preset="tiny") for n in SPEEDS]
    captured = {}
    measure = scene.measure

    def keep(sim):  # keep the simulation for the checks below
        captured["sim"] = sim
        return measure(sim)

    scene.measure = keep
    try:
        results = run_scene(scene, worlds, [3, 4], "cpu", RunOptions(out=out, preset="tiny", frame_interval=0.1))
    finally:
        scene.measure = measure
    return out, worlds, results, captured["sim"]


def _value(result, name):
    return result[name].value


def test_tiny_reports_five_cells_finite_cvfu_and_positive_flow(tiny_run):
    _, worlds, results, _ = tiny_run
    r = results[0]
    cells = np.array(_value(r, "cell_masses_g"))
    assert cells.shape == (5,) and np.all(cells >= 0.0)
    assert cells.sum() <= _value(r, "on_ground_g") + 1e-9 <= _value(r, "generated_g") + 1e-9
    # the device discharges all through the strip: fertilizer in each of the five cells, at both speeds
    for other in results:
        assert np.all(np.array(_value(other, "cell_masses_g")) > 0.0), _value(other, "cell_masses_g")
    # CVFU = sample SD / mean (eqs. 9-11), recomputed from the reported cells
    assert math.isfinite(_value(r, "cvfu_pct"))
    assert _value(r, "cvfu_pct") == pytest.approx(100 * cells.std(ddof=1) / cells.mean(), rel=1e-9)
    assert _value(r, "cvfu_pct") == pytest.approx(cvfu(cells))
    assert _value(r, "mean_cell_mass_g") == pytest.approx(cells.mean())
    assert _value(r, "mean_mass_flow_g_per_s") > 0.0
    flow = np.array(_value(r, "mass_flow_g_per_s"))
    assert flow.shape == np.array(_value(r, "flow_time_s")).shape and flow.max() > 0.0 and flow.min() >= 0.0
    # the generated mass is the preset's to within one particle (~0.13 g at most)
    assert _value(r, "generated_g") == pytest.approx(worlds[0]["fertilizer_mass_g"], abs=0.15)
    torque = np.array(_value(r, "shaft_torque_over_time_N_m"))
    assert torque.size and np.all(np.isfinite(torque)) and math.isfinite(_value(r, "shaft_torque_N_m"))


def test_mass_balance_closes(tiny_run):
    _, _, results, sim = tiny_run
    left = sim.state.world_left_domain.numpy()
    for w, r in enumerate(results):
        parts = _value(r, "in_device_g") + _value(r, "on_ground_g") + _value(r, "left_domain_g")
        # generated (factory, float64 host sums) against the slots' float32 masses
        assert parts == pytest.approx(_value(r, "generated_g"), rel=1e-6)
        # every particle that left the domain was counted by the engine; some had landed first
        assert _value(r, "left_domain_count") == left[w]
    landing = sim.outputs.landing
    active = sim.state.particle_active.numpy().astype(bool)
    assert not np.any(active & ~landing.ever_active)  # every active particle was seen by the recorder


def _between_wheel_and_outlet(sim, world):
    """Mass [kg] now between the wheel's stage gate and the outlet's: outside the tip circle in the gate's
    sector, inside the housing (x over the gate's span, below the housing top z < inlet height + tip radius)
    and above the outlet gate."""
    from warpdem.geometry.metering import MeteringDeviceParams, housing_outline

    wheel = sim.outputs.stage_gates["wheel"].gate
    z_top = housing_outline(MeteringDeviceParams.from_dict(metering.device_params(sim.worlds[world])))["z_top"]
    q = sim.state.particle_q.numpy().astype(float)
    r = np.hypot(q[:, 1], q[:, 2])
    phi = np.degrees(np.arctan2(q[:, 2], q[:, 1]))
    start, end = wheel.angles
    inside = ((r >= wheel.radius) & (np.mod(phi - start, 360.0) <= end - start) & (q[:, 0] >= wheel.axial_range[0])
              & (q[:, 0] <= wheel.axial_range[1]) & (q[:, 2] > sim.outputs.gate_z) & (q[:, 2] < z_top))
    mine = (sim.model.particle_world.numpy() == world) & sim.state.particle_active.numpy().astype(bool)
    return float(sim.model.particle_mass.numpy().astype(float)[inside & mine].sum())


def test_stage_gates_balance_wheel_outlet_and_what_lies_between(tiny_run):
    # every granule that reaches the outlet left a groove through the wheel's gate: over the whole run, the
    # wheel's net outward mass = the outlet's net downward mass + what is between the two gates at the end
    _, _, results, sim = tiny_run
    gates = sim.outputs.stage_gates
    assert list(gates) == ["wheel", "outlet"]  # no delivery tube in the scene's own build
    wheel, outlet = gates["wheel"].gate, gates["outlet"].gate
    for w, r in enumerate(results):
        through_wheel = float(wheel.mass_in[:, w].sum() - wheel.mass_out[:, w].sum())
        through_outlet = float(outlet.mass_in[:, w].sum() - outlet.mass_out[:, w].sum())
        held = _between_wheel_and_outlet(sim, w)
        assert through_outlet > 0.0 and held > 0.0
        assert through_wheel == pytest.approx(through_outlet + held, rel=1e-5)
        # the reported stages: grams over the sampled window, flow = mass / window; the cells' = their sum
        cells = np.array(_value(r, "cell_masses_g"))
        assert _value(r, "cells_mass_g") == pytest.approx(cells.sum())
        strip = 5 * 1e-3 * metering.SCENE.resolve({}, preset="tiny")["cell_length_mm"]  # 5 cells at 1 m/s
        assert _value(r, "cells_flow_g_per_s") == pytest.approx(cells.sum() / strip)
        window = _value(r, "sampling_window_s")
        length = window[1] - window[0]  # the sample intervals inside it span it to within a hook interval
        assert _value(r, "outlet_mass_g") == pytest.approx(_value(r, "mean_mass_flow_g_per_s") * length,
                                                           rel=2 * metering.HOOK_INTERVAL / length)
        assert 0.0 < _value(r, "wheel_mass_g") <= 1e3 * through_wheel
        assert r["wheel_flow_g_per_s"].unit == "g/s" and r["wheel_mass_g"].unit == "g"
        assert "tube_exit_mass_g" not in r
    # the wheel's window opens earlier than the outlet's by the extra fall from the wheel's lowest point
    assert metering.stage_window(1.0, 0.2, 0.0, -0.2)[0] == pytest.approx(1.0 - math.sqrt(0.4 / metering.G))


def test_stage_window_and_window_total_closed_form():
    assert metering.stage_window(2.0, 1.0, -0.063, -0.263) == pytest.approx((2.0 - math.sqrt(0.4 / 9.81),
                                                                             3.0 - math.sqrt(0.4 / 9.81)))
    start, end = np.arange(10) * 0.1, np.arange(1, 11) * 0.1
    total, span = metering.window_total(start, end, np.arange(10.0), (0.2, 0.5))
    assert total == pytest.approx(2.0 + 3.0 + 4.0) and span == pytest.approx(0.3)


def test_faster_shaft_gives_more_flow(tiny_run):
    _, _, results, sim = tiny_run
    gate = sim.outputs.gate
    outflow = gate.mass_in.sum(axis=0) - gate.mass_out.sum(axis=0)  # [world] kg through the outlet
    assert outflow[0] > outflow[1] > 0.0
    assert _value(results[0], "on_ground_g") > _value(results[1], "on_ground_g")


def test_frames_carry_the_fields_and_the_wheel_turns_by_omega_t(tiny_run):
    out, worlds, _, _ = tiny_run
    frames = io.open_frames(out)
    assert len(frames) >= 5
    p = frames.read_particles("last")
    for name in ("speed", "radius", "material_id", "world_id", "particle_id", "velocity"):
        assert name in p.point_data
    assert set(np.unique(p.point_data["world_id"]).tolist()) == {0, 1}
    r = np.asarray(p.point_data["radius"])
    sizes = paper_size_distribution()
    assert r.min() >= sizes.diameter_min / 2 * (1 - 1e-6) and r.max() <= sizes.diameter_max / 2 * (1 + 1e-6)
    np.testing.assert_allclose(p.point_data["speed"], np.linalg.norm(p.point_data["velocity"], axis=1), rtol=1e-5)
    bodies = frames.read_bodies("last")
    names = list(bodies.field_data["body_name"])
    t = frames.particles[-1][0]
    for w, n in enumerate(SPEEDS):
        k = [i for i, name in enumerate(names) if name == "wheel" and bodies.field_data["body_world_id"][i] == w][0]
        x, y, z, c = bodies.field_data["body_quaternion"][k]
        angle = 2 * math.atan2(x, c)  # rotation about +x
        expected = math.remainder(n * 2 * math.pi / 60 * t, 2 * math.pi)
        assert math.remainder(angle - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
        np.testing.assert_allclose(bodies.field_data["body_axis"][k], [1, 0, 0])


def test_windowed_rates_closed_form():
    # intervals of 1 ms carrying 2 g each: 2 g/ms = 2000 g/s in every full window
    start = np.arange(0.0, 0.1, 0.001)
    end = start + 0.001
    t, rate = metering.windowed(start, end, np.full((100, 1), 2.0), 0.02)
    np.testing.assert_allclose(t, 0.01 + 0.02 * np.arange(5))
    np.testing.assert_allclose(rate[:, 0], 2000.0)
    t, rate = metering.windowed(start, end, np.arange(100.0), 0.05)  # k g in interval k
    np.testing.assert_allclose(rate[:, 0], [sum(range(50)) / 0.05, sum(range(50, 100)) / 0.05])


def test_landing_is_interpolated_to_the_first_touch_in_ground_coordinates():
    b = ModelBuilder(2)
    b.add_material(Material("m", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7))
    b.set_pair("m", "m", restitution=0.5, sliding_friction=0.5, rolling_friction=0.1)
    b.add_particles([[0, 0, 0.1], [0, 0, 0.1]], 0.002, "m", world=0)
    b.add_particles([[0, 0, 0.1]], 0.002, "m", world=1)
    model, _ = b.finalize("cpu")
    rec = metering.LandingRecorder(model, ground_height=[0.0, -0.01], ground_speed=[1.0, 2.0])
    radius = model.particle_radius.numpy()
    mass = model.particle_mass.numpy()
    v = np.array([[0.3, 0.5, -2.0], [0.0, 0.0, -0.5], [0.0, -0.1, -2.0]])  # straight lines (exact interpolation)
    # particle 0 is caught within the tolerance before it touches (extrapolated), particle 2 after (interpolated)
    x0 = np.array([[0, 0, 0.0105], [0, 0.02, 0.05], [0, 0.03, 0.0113]])
    # touch times: lowest point x0_z - r reaches the ground
    touch = (x0[:, 2] - radius - np.array([0.0, 0.0, -0.01])) / -v[:, 2]
    for t in np.arange(0.0, 0.02, 0.001):
        q = x0 + v * t
        rec.sample(t, q, np.ones(3, np.int32), radius, mass)
    assert rec.landed[[0, 2]].all() and not rec.landed[1]
    for i, speed in ((0, 1.0), (2, 2.0)):
        assert rec.landing_time[i] == pytest.approx(touch[i], abs=1e-9)
        assert rec.landing_s[i] == pytest.approx(x0[i, 1] + v[i, 1] * touch[i] + speed * touch[i], abs=1e-9)
        assert rec.landing_mass[i] == pytest.approx(mass[i])


def test_activate_particles_sets_size_mass_and_inertia():
    b = ModelBuilder(1)
    b.add_material(Material("m", poisson_ratio=0.3, density=1500.0, youngs_modulus=1e7))
    b.set_pair("m", "m", restitution=0.5, sliding_friction=0.5, rolling_friction=0.1)
    slots = b.reserve(4, 0.003, "m")
    model, state = b.finalize("cpu")
    r = np.array([0.001, 0.003])
    activate_particles(model, state, slots[[1, 3]], [[0, 0, 0], [0.1, 0, 0]], (0.0, 0.0, -1.0), r, 1500.0)
    m = 1500.0 * 4 / 3 * math.pi * r**3
    np.testing.assert_allclose(model.particle_mass.numpy()[slots[[1, 3]]], m, rtol=1e-6)
    np.testing.assert_allclose(model.particle_inv_inertia.numpy()[slots[[1, 3]]], 1 / (0.4 * m * r**2), rtol=1e-5)
    np.testing.assert_array_equal(state.particle_active.numpy(), [0, 1, 0, 1])
    np.testing.assert_allclose(state.particle_qd.numpy()[slots[3]], [0, 0, -1])
    # one free fall step later the new particles move; the reserved ones do not
    Solver(model, state, dt=1e-5).step(1)
    assert state.particle_q.numpy()[slots[1], 2] < 0.0 and np.all(state.particle_q.numpy()[slots[0]] == 0.0)
    with pytest.raises(ParameterError, match="inactive"):
        activate_particles(model, state, slots[[1]], [[0, 0, 1]], (0, 0, 0), 0.001, 1500.0)
    with pytest.raises(ParameterError, match="radius"):
        activate_particles(model, state, slots[[0]], [[0, 0, 1]], (0, 0, 0), 0.004, 1500.0)


def test_slot_capacity_covers_the_generated_count():
    sizes = paper_size_distribution()
    rng = np.random.default_rng(1)
    mass = 0.05  # kg
    cap = slot_capacity(sizes, mass, 1580.0)
    for _ in range(20):
        d, _ = sizes.sample(cap + 200, rng)
        needed = int(np.searchsorted(np.cumsum(1580.0 * math.pi / 6 * d**3), mass, side="right"))
        assert needed <= cap
    assert cap < 1.2 * mass / (1580.0 * sizes.mean_particle_volume())


def test_factory_box_lies_inside_the_hopper():
    from warpdem.geometry import MeteringDeviceParams, metering_device_geometry

    dev = metering.device_params(metering.SCENE.resolve(preset="tiny"))
    geom = metering_device_geometry(dev)
    d = MeteringDeviceParams.from_dict(dev)
    for h, depth in ((0.0, 0.04), (0.06, 0.05), (0.15, 0.05)):
        box = metering.factory_box(geom, dev, h, depth)
        z0 = geom["hopper"].mesh.bounds[0][2]
        assert box.lo[2] == pytest.approx(z0 + h) and box.hi[2] == pytest.approx(z0 + h + depth)
        # the hopper's half-width at the box's bottom, where it is narrowest (walls flare linearly)
        f = min(h / d.hopper_height, 1.0)
        assert box.hi[1] == pytest.approx(0.5 * (d.inlet_width + (d.hopper_top - d.inlet_width) * f))
        assert box.hi[0] - box.lo[0] == pytest.approx(d.housing_width + (d.hopper_top - d.housing_width) * f)
    assert metering.factory_box(geom, dev, 0.0, 0.04).hi[1] == pytest.approx(d.inlet_width / 2)
    # the tiny preset's box: only over the fluted wheel, x in [0, L]
    over_wheel = metering.factory_box(geom, dev, 0.0, 0.04, span="wheel")
    assert (over_wheel.lo[0], over_wheel.hi[0]) == pytest.approx((0.0, d.wheel.working_length))
    assert metering.SCENE.resolve(preset="tiny")["factory_span"] == "wheel"


def test_time_step_matches_the_solver_advice_for_the_smallest_particle():
    from warpdem.scenes.materials import GROUND_MATERIAL, MATERIALS

    fert = MATERIALS["fertilizer"]
    r = paper_size_distribution().diameter_min / 2
    walls = [MATERIALS["PA"], MATERIALS["PLA"], GROUND_MATERIAL]
    ours = metering.time_step_advice(fert, walls, r, impact_speed=3.0)
    b = ModelBuilder(1)
    for m in [fert] + walls:
        b.add_material(m)
    b.add_particles([[0, 0, 0.1], [0.1, 0, 0.1]], r, "fertilizer")
    for k, m in enumerate(walls):
        b.set_pair("fertilizer", m.name, restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
        b.add_plane((0, 0, -k), (0, 0, 1), m.name)
    b.set_pair("fertilizer", "fertilizer", restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
    model, state = b.finalize("cpu")
    ref = advise_time_step(model, state, impact_speed=3.0)
    assert ours.rayleigh_time == pytest.approx(ref.rayleigh_time, rel=1e-6)
    assert ours.hertz_time == pytest.approx(ref.hertz_time, rel=1e-5)


def test_bad_input_is_refused_by_name():
    scene = metering.SCENE
    with pytest.raises(ParameterError, match="shaft_speed_rpm"):
        scene.resolve({"shaft_speed_rpm": -5}, preset="tiny")
    with pytest.raises(ParameterError, match="grooves"):
        scene.resolve({"grooves": 2.5}, preset="tiny")
    with pytest.raises(ParameterError, match="inscribed_diameter_mm"):
        scene.resolve({"inscribed_diameter_mm": 70}, preset="tiny")
    with pytest.raises(ParameterError, match="did you mean"):
        scene.resolve(sets=["shaft_sped_rpm=30"], preset="tiny")
    a = scene.resolve(preset="tiny")
    b = scene.resolve({"stiffness_scale": 0.02}, preset="tiny")
    with pytest.raises(ParameterError, match="stiffness_scale"):
        scene.build([a, b], [0, 1], "cpu")
    with pytest.raises(ParameterError, match="grooves"):  # grooves so many that they intersect
        scene.build([scene.resolve({"grooves": 30, "inscribed_diameter_mm": 20}, preset="tiny")], [0], "cpu")
    with pytest.raises(ParameterError, match="dt"):
        scene.build([scene.resolve({"dt": 1e-3}, preset="tiny")], [0], "cpu")
