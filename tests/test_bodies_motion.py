"""Kinematic mesh bodies: device poses equal the motion laws, contact velocity
includes the wall's motion, a turntable carries a particle at ω r with the reaction torque of its friction,
batched worlds with different meshes and speeds equal separate runs, and bad input is refused by name."""

import math

import numpy as np
import pytest

from warpdem.engine.bodies import Kinematics, MeshBodies, add_mesh_body
from warpdem.engine.builder import ModelBuilder
from warpdem.errors import CapacityError, ParameterError
from warpdem.geometry import chute, plate, tube
from warpdem.engine.contact_model import ContactModel
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver

SOFT = Material("soft", poisson_ratio=0.3, density=2500.0, youngs_modulus=1.0e7)
R = 0.005
MASS = SOFT.density * 4.0 / 3.0 * math.pi * R**3
G = 9.81
DT = 7e-5  # below t_Hertz/10 of these 5 mm spheres at 5 m/s


def _builder(world_count=1, gravity=(0, 0, -G), mu=0.5, mu_r=0.3, e=0.5):
    b = ModelBuilder(world_count)
    b.add_material(SOFT)
    b.gravity = gravity
    b.set_pair("soft", "soft", restitution=e, sliding_friction=mu, rolling_friction=mu_r)
    return b


def _resting_z(weight=MASS * G):
    e_eff = ContactModel.effective_youngs_modulus(SOFT, SOFT)
    return R - (weight / (4.0 / 3.0 * e_eff * math.sqrt(R))) ** (2.0 / 3.0)


def _quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_device_poses_follow_the_motion_laws():
    laws = {
        "ramped": Kinematics.rotate((0.01, -0.02, 0.0), (1, 1, 0), 7.0, ramp_time=0.004),
        "spinning": Kinematics.rotate((0, 0, 0), (0, 0, 1), -40.0),
        "sliding": Kinematics.translate((0.5, 0.0, -0.1)),
        "table": Kinematics.translate_table([0.0, 0.002, 0.005], [(0, 0, 0), (1.0, 0, 0), (1.0, -2.0, 0.5)]),
        "shaking": Kinematics.oscillate(0.002, 150.0, (0, 1, 1), phase=0.3),
        "composed": Kinematics.rotate((0, 0, 0), (0, 1, 0), 3.0, ramp_time=0.01)
        + Kinematics.oscillate(0.001, 80.0, (0, 0, 1)) + Kinematics.translate((0, 0.2, 0)),
    }
    b = _builder()
    for name, law in laws.items():
        add_mesh_body(b, plate(0.01, 0.01), "soft", kinematics=law, name=name)
    b.add_particle((5.0, 5.0, 5.0), R, "soft")  # far from every body
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=DT)
    stage = b.stages[0].stage
    probe = np.array([0.003, -0.004, 0.002])
    for steps in (1, 53, 90):  # t = 0.07, 3.8, 10.1 ms: inside and after the ramps and the table
        solver.step(steps)
        stage.before_contacts(solver)  # poses at the current clock
        t = stage.step_count * solver.dt
        tf = stage.body_transform.numpy()
        for b_idx, name in enumerate(stage.body_names):
            law = laws[name]
            rot, shift = law.pose(t)
            np.testing.assert_allclose(tf[b_idx, :3], shift, atol=2e-6, err_msg=name)
            np.testing.assert_allclose(_quat_matrix(tf[b_idx, 3:]), rot, atol=2e-6, err_msg=name)
            x = rot @ probe + shift
            v_dev = stage.body_linear_velocity.numpy()[b_idx] + np.cross(
                stage.body_angular_velocity.numpy()[b_idx], x - stage.body_center.numpy()[b_idx])
            np.testing.assert_allclose(v_dev, law.point_velocity(x, t), atol=1e-5, err_msg=name)
    # host closed forms: after the ramp θ = ω (t − T/2); the table's displacement is its trapezoid integral
    assert laws["ramped"].angle(0.01) == pytest.approx(7.0 * (0.01 - 0.002))
    d, v = laws["table"].translation(0.006)
    np.testing.assert_allclose(d, [0.001 + 0.003 + 0.001, -0.003 - 0.002, 0.00075 + 0.0005], atol=1e-12)
    np.testing.assert_allclose(v, [1.0, -2.0, 0.5])


def test_moving_wall_hits_a_resting_sphere_at_one_plus_e_its_speed():
    # in the wall's frame the sphere arrives at V and leaves at e V, so it leaves at (1 + e) V in the world
    speed, e = 0.5, 0.6
    b = _builder(gravity=(0, 0, 0), mu=0.0, mu_r=0.0, e=e)
    add_mesh_body(b, plate(0.05, 0.05, center=(0, 0, -1e-6)), "soft", kinematics=Kinematics.translate((0, 0, speed)))
    b.add_particle((0, 0, R), R, "soft")
    model, state = b.finalize("cpu", rolling_model="none")
    solver = Solver(model, state, dt=2e-6)
    solver.run(0.004)
    assert state.particle_qd.numpy()[0, 2] == pytest.approx((1 + e) * speed, rel=0.005)


def _turntable(worlds, steps=0, every=25):
    """Per world: (mesh, ω [rad/s] or None for no body, extra fixed mesh or None). One particle per world at
    radius 30 mm resting on a plate turning about z; returns positions, velocities and the body stage."""
    b = _builder(len(worlds))
    bodies = MeshBodies()
    b.add_stage(bodies)
    for w, (mesh, omega, extra) in enumerate(worlds):
        if omega is not None:
            bodies.add(mesh, "soft", world=w, name="table",
                       kinematics=Kinematics.rotate((0, 0, 0), (0, 0, 1), omega, ramp_time=0.1))
        if extra is not None:
            bodies.add(extra, "soft", world=w, name="trough")
        b.add_particle((0.03, 0.0, _resting_z()), R, "soft", world=w)
        b.add_particle((-0.02, 0.025, _resting_z()), R, "soft", world=w)
    model, state = b.finalize("cpu", rolling_model="epsd")
    solver = Solver(model, state, dt=DT)
    stage = bodies.stage
    for _ in range(steps // every):
        solver.step(every)
        stage.record(solver)
    return state, stage, solver


def test_turntable_carries_a_particle_at_omega_r_and_the_torque_balances_its_friction():
    omega, ramp, rho = 5.0, 0.1, 0.03
    state, stage, solver = _turntable([(plate(0.1, 0.1, divisions=(8, 8)), omega, None)], steps=2500)
    h = stage.history("table")
    t = h["time"]
    q, v = state.particle_q.numpy(), state.particle_qd.numpy()
    # after the ramp both particles ride with the table: speed ω r, radius unchanged
    for k in range(2):
        r_k = np.linalg.norm(q[k, :2])
        assert np.linalg.norm(v[k, :2]) == pytest.approx(omega * r_k, rel=0.01)
    assert np.linalg.norm(q[0, :2]) == pytest.approx(rho, rel=0.002)
    # during the ramp the friction accelerates them tangentially, m r² ω/T about the axis each; the table
    # feels the opposite torque (their own spin is held by rolling resistance)
    radii2 = (0.03**2) + (0.02**2 + 0.025**2)
    during = (t > 0.03) & (t < 0.095)
    assert h["torque_mean"][during, 2].mean() == pytest.approx(-MASS * radii2 * omega / ramp, rel=0.03)
    # after it the torque vanishes and the table feels the particles' centripetal pull outwards plus weight
    after = t > 0.13
    assert abs(h["torque_mean"][after, 2].mean()) < 0.02 * MASS * radii2 * omega / ramp
    f = h["force_mean"][after].mean(axis=0)
    assert f[2] == pytest.approx(-2 * MASS * G, rel=0.005)
    outward = MASS * omega**2 * (q[0, :2] + q[1, :2])  # Σ m ω² r r̂ (instantaneous directions)
    np.testing.assert_allclose(stage.force("table")[:2], outward, rtol=0.03, atol=0.03 * np.linalg.norm(outward))
    # the reaction each step is exactly minus the particles' contact forces, and their moments about the axis
    q = state.particle_q.numpy().astype(float)  # positions the next step's contacts see
    solver.step()
    fp = state.particle_force.numpy().astype(float)
    tp = state.particle_torque.numpy().astype(float)
    np.testing.assert_allclose(stage.force("table"), -fp.sum(0), rtol=1e-5, atol=1e-9)
    expected = -(np.cross(q, fp) + tp).sum(0)
    np.testing.assert_allclose(stage.torque("table"), expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())


def test_spinning_drum_wall_takes_a_sliding_particle_to_omega_r_and_its_torque_balances_the_friction():
    # a 48-sided drum about z at ω; the particle is pressed on the inner wall by its own circling and starts
    # 40 % slower than the wall: friction drags it over the facets' creases up to ω ρ while holding its weight
    # (rolling resistance keeps it from rolling down the wall)
    omega, radius, start = 60.0, 0.045, 0.6
    b = _builder(mu=0.6, mu_r=0.4)
    bodies = add_mesh_body(b, tube(inner_diameter=2 * radius, height=0.08, wall_thickness=0.0, segments=48,
                                   base_center=(0, 0, -0.04)), "soft", name="drum",
                           kinematics=Kinematics.rotate((0, 0, 0), (0, 0, 1), omega))
    rho = radius - R
    b.add_particle((rho, 0.0, 0.0), R, "soft", velocity=(0, start * omega * rho, 0),
                   angular_velocity=(0, 0, start * omega))
    model, state = b.finalize("cpu", rolling_model="epsd")
    solver = Solver(model, state, dt=DT)
    stage = bodies.stage
    inertia = 0.4 * MASS * R**2

    def angular_momentum():
        q, v, w = (a.numpy()[0].astype(float) for a in (state.particle_q, state.particle_qd, state.particle_omega))
        return MASS * (q[0] * v[1] - q[1] * v[0]) + inertia * w[2]

    l0 = angular_momentum()
    solver.step(1500)  # 0.1 s, a turn of the drum
    q, v = state.particle_q.numpy()[0], state.particle_qd.numpy()[0]
    rho_end = np.linalg.norm(q[:2])
    assert np.linalg.norm(v[:2]) == pytest.approx(omega * rho_end, rel=0.01)
    assert abs(q[2]) < 0.01  # held up by friction; it slipped down only while sliding
    # the drum's angular impulse about its axis is minus the particle's gain of angular momentum (gravity has
    # no moment about z), and was mostly spent in the sliding phase
    gain = angular_momentum() - l0
    assert gain > 0.1 * l0
    assert stage.body_angular_impulse.numpy()[0, 2] == pytest.approx(-gain, rel=0.005)
    assert state.particle_contact_count.numpy()[0] == 1


def test_batch_of_worlds_with_different_meshes_and_speeds_equals_separate_runs():
    fine, coarse = plate(0.1, 0.1, divisions=(8, 8)), plate(0.12, 0.1, divisions=(3, 2))
    trough = chute(length=0.06, width=0.07, wall_height=0.02, incline_deg=0.0, start=(-0.03, 0.0, 0.0))
    worlds = [(fine, 5.0, None), (coarse, -3.0, None), (fine, 8.0, trough), (None, None, None)]
    steps = 600
    state, stage, _ = _turntable(worlds, steps=steps)
    assert len(stage.meshes) == 3  # the fine plate is uploaded once for worlds 0 and 2
    q = state.particle_q.numpy().reshape(len(worlds), 2, 3)
    torques = [stage.history(("table", w))["torque_mean"] for w in range(3)]
    for w, row in enumerate(worlds):
        s1, st1, _ = _turntable([row], steps=steps)
        np.testing.assert_allclose(q[w], s1.particle_q.numpy(), rtol=0, atol=1e-7)
        if row[1] is not None:
            np.testing.assert_allclose(torques[w], st1.history("table")["torque_mean"], rtol=1e-4, atol=1e-9)
    # world 3 has no body: its particles fall freely, untouched by the other worlds' tables
    t = steps * DT
    np.testing.assert_allclose(q[3, :, 2], _resting_z() - 0.5 * G * t**2 - 0.5 * G * t * DT, rtol=1e-4)
    assert abs(q[0, 0, 1] - q[1, 0, 1]) > 1e-3  # the worlds really differ


def test_bad_input_is_refused_by_name():
    with pytest.raises(ParameterError, match="axis_direction"):
        Kinematics.rotate((0, 0, 0), (0, 0, 0), 1.0)
    with pytest.raises(ParameterError, match="ramp_time"):
        Kinematics.rotate((0, 0, 0), (0, 0, 1), 1.0, ramp_time=-1.0)
    with pytest.raises(ParameterError, match="table_times"):
        Kinematics.translate_table([0.0, 0.2, 0.1], [(0, 0, 0)] * 3)
    with pytest.raises(ParameterError, match="frequency"):
        Kinematics.oscillate(0.001, 0.0, (0, 0, 1))
    with pytest.raises(ParameterError, match="two rotations"):
        Kinematics.rotate((0, 0, 0), (0, 0, 1), 1.0) + Kinematics.rotate((0, 0, 0), (1, 0, 0), 1.0)
    with pytest.raises(ParameterError, match="degenerate"):
        MeshBodies().add((np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), [[0, 1, 2]]), "soft")
    with pytest.raises(ParameterError, match="mesh"):
        MeshBodies().add("wheel.stl", "soft")
    with pytest.raises(ParameterError, match="merge_angle_deg"):
        MeshBodies(merge_angle_deg=120.0)
    bodies = MeshBodies()
    bodies.add(plate(0.1, 0.1), "soft", name="floor")
    with pytest.raises(ParameterError, match="name"):
        bodies.add(plate(0.1, 0.1), "soft", name="floor")
    # unknown material, missing pair, world out of range: at finalize, naming the field
    for material, world, field in (("steel", None, "material"), ("pla", None, "pair"), ("soft", 3, "world")):
        b = _builder()
        b.add_material("pla", poisson_ratio=0.35, density=1250.0, youngs_modulus=3.5e9)
        add_mesh_body(b, plate(0.1, 0.1), material, world=world)
        b.add_particle((0, 0, 0.01), R, "soft")
        with pytest.raises(ParameterError, match=field):
            b.finalize("cpu")


def test_slot_overflow_is_an_error_not_a_silent_drop():
    b = _builder(gravity=(0, 0, 0))
    add_mesh_body(b, chute(length=0.1, width=0.06, wall_height=0.05, incline_deg=0.0), "soft", slot_count=1)
    b.add_particle((0.05, 0.03 - R + 1e-4, R - 1e-4), R, "soft")  # in the corner: two walls, one slot
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=1e-5, check_every=1)
    with pytest.raises(CapacityError, match="slot_count"):
        solver.step()


def test_hertz_time_of_particle_mesh_pairs_limits_the_step():
    b = _builder()
    b.add_material("hard", poisson_ratio=0.3, density=7800.0, youngs_modulus=2e11)
    b.set_pair("soft", "hard", restitution=0.5, sliding_friction=0.5, rolling_friction=0.1)
    add_mesh_body(b, plate(0.1, 0.1), "hard")
    b.add_particle((0, 0, 0.01), R, "soft")
    model, state = b.finalize("cpu")
    e_star = ContactModel.effective_youngs_modulus(SOFT, model.materials.materials[1])
    expected = model.contact.contact_time(R, MASS, e_star, 5.0)
    solver = Solver(model, state)
    assert solver.advice.hertz_time == pytest.approx(expected, rel=1e-5)
    assert solver.dt <= 0.1 * expected * (1 + 1e-6)
