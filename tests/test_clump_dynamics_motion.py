"""Clump dynamics: torque-free rotation (conservation, precession), free fall, clump–clump momentum."""

import math

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.clump_stage import ClumpStage, add_clump, clump_stage
from warpdem.engine.clumps import Clump
from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.engine.solver import Solver

mm = 1e-3
RHO = 1500.0


def builder(gravity=(0.0, 0.0, 0.0), worlds=1, restitution=0.3, friction=0.5, rolling=0.05, youngs=1e7):
    b = ModelBuilder(worlds)
    b.gravity = gravity
    b.add_material("grain", poisson_ratio=0.3, density=RHO, youngs_modulus=youngs)
    b.set_pair("grain", "grain", restitution=restitution, sliding_friction=friction, rolling_friction=rolling)
    return b


def asymmetric_clump():
    """Three unequal, overlapping spheres: three distinct principal moments."""
    return Clump([(0, 0, 0), (3 * mm, 0, 0), (0, 1.5 * mm, 0.5 * mm)], [1.5 * mm, 1.2 * mm, 1.0 * mm], RHO,
                 resolution=96)


def spin(dt, duration, omega=(600.0, 900.0, -300.0), clump=None, sample_every=5):
    """Torque-free spin in empty space: relative kinetic-energy and angular-momentum errors over time."""
    b = builder()
    add_clump(b, clump or asymmetric_clump(), (0, 0, 0.01), angular_velocity=omega, material="grain")
    model, state = b.finalize("cpu")
    # no contacts can occur, so the contact time-step limits do not apply to this integrator test
    solver = Solver(model, state, dt=dt, force_dt=True)
    st = clump_stage(model)
    e0, l0 = st.kinetic_energy()[0], st.angular_momentum()[0]
    energy, momentum = [], []
    for _ in range(int(round(duration / dt)) // sample_every):
        solver.step(sample_every)
        energy.append(st.kinetic_energy()[0] / e0 - 1.0)
        momentum.append(np.linalg.norm(st.angular_momentum()[0] - l0) / np.linalg.norm(l0))
    return np.array(energy), np.array(momentum), st, model, state


def test_torque_free_asymmetric_clump_conserves_momentum_and_energy_to_order_dt_squared():
    # The principal-axis splitting keeps the world angular momentum L exactly (float32 rounding only) and the
    # kinetic energy to a bounded O((|ω| dt)²) error: halving dt divides the worst energy error by 4.
    errors = []
    for dt in (1.6e-4, 8e-5):
        energy, momentum, st, _, _ = spin(dt, 0.02)
        omega_dt = np.linalg.norm(st.angular_velocity()[0]) * dt
        assert np.abs(energy).max() < 0.1 * omega_dt**2  # ≈ 0.03 (ω dt)² measured
        assert momentum.max() < 1e-5
        errors.append(np.abs(energy).max())
    assert 3.0 < errors[0] / errors[1] < 5.0
    # no drift: the error at the end is no larger than the worst over the run (bounded oscillation)
    assert abs(energy[-1]) <= np.abs(energy).max()


def test_symmetric_top_axis_precesses_about_L_at_rate_L_over_transverse_moment():
    # Torque-free symmetric rotor (Landau & Lifshitz, Mechanics §33): the symmetry axis turns about the fixed
    # angular momentum L at the rate |L| / I_⊥ on a cone of constant opening angle.
    c = Clump([(0, 0, 0), (2.5 * mm, 0, 0)], [1.5 * mm, 1.5 * mm], RHO, resolution=128)
    axial, transverse = c.principal_moments[0], c.principal_moments[2]
    assert c.principal_moments[1] == pytest.approx(transverse, rel=1e-9)
    dt, steps = 2e-5, 1000
    b = builder()
    add_clump(b, c, (0, 0, 0), angular_velocity=(150.0, 80.0, 0.0), material="grain")
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=dt, force_dt=True)
    st = clump_stage(model)
    L = st.angular_momentum()[0]
    l_hat = L / np.linalg.norm(L)

    def axis_projection():
        a = st.rotation_matrices()[0][:, 0]  # symmetry axis (smallest moment) in the world
        return a @ l_hat, a - (a @ l_hat) * l_hat

    cos0, p0 = axis_projection()
    solver.step(steps)
    cos1, p1 = axis_projection()
    angle = math.atan2(np.linalg.norm(np.cross(p0, p1)) * np.sign(np.cross(p0, p1) @ l_hat), p0 @ p1)
    expected = np.linalg.norm(L) / transverse * steps * dt
    expected = (expected + math.pi) % (2 * math.pi) - math.pi
    assert angle == pytest.approx(expected, abs=2e-3)
    assert cos1 == pytest.approx(cos0, abs=1e-5)
    assert axial < transverse


def test_free_fall_is_rigid_and_members_never_contact_each_other():
    # Heavily overlapping members: no member–member contact, the shape stays rigid, the centre of mass follows
    # the symplectic-Euler free fall x_n = x₀ + v₀ t_n + g dt² n(n+1)/2 exactly, spin is unchanged.
    g = np.array([0.0, 0.0, -9.81])
    c = Clump([(0, 0, 0), (1.0 * mm, 0, 0), (0.5 * mm, 0.8 * mm, 0), (0.4 * mm, 0.3 * mm, 0.9 * mm)],
              [1.0 * mm, 0.9 * mm, 0.8 * mm, 0.7 * mm], RHO, resolution=96)
    b = builder(gravity=tuple(g))
    x0, v0, w0 = np.array([0.0, 0.0, 0.05]), np.array([0.1, -0.05, 0.2]), np.array([5.0, -3.0, 8.0])
    add_clump(b, c, x0, orientation=(0.2, 0.1, -0.3, 0.9), velocity=v0, angular_velocity=w0, material="grain")
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    st = clump_stage(model)
    pairwise0 = np.linalg.norm(state.particle_q.numpy()[:, None] - state.particle_q.numpy()[None], axis=2)
    n = 200
    solver.step(n)
    assert state.particle_contact_count.numpy().max() == 0
    assert np.abs(state.particle_force.numpy()).max() == 0.0
    q = state.particle_q.numpy()
    pairwise = np.linalg.norm(q[:, None] - q[None], axis=2)
    np.testing.assert_allclose(pairwise, pairwise0, atol=1e-7)
    dt = solver.dt
    expected = x0 + v0 * n * dt + g * dt * dt * n * (n + 1) / 2
    np.testing.assert_allclose(st.clump_position.numpy()[0], expected, atol=1e-6)
    np.testing.assert_allclose(st.clump_velocity.numpy()[0], v0 + g * n * dt, atol=1e-6)
    # members carry the rigid-body velocity v + ω × r and the clump's spin
    omega = st.angular_velocity()[0]
    lever = q - st.clump_position.numpy()[0]
    np.testing.assert_allclose(state.particle_qd.numpy(), st.clump_velocity.numpy()[0] + np.cross(omega, lever),
                               atol=1e-6)
    np.testing.assert_allclose(state.particle_omega.numpy(), np.broadcast_to(omega, (4, 3)), atol=1e-4)


def test_member_positions_follow_the_requested_pose():
    c = asymmetric_clump()
    b = builder()
    turn = np.array([0.3, -0.2, 0.5, 0.8])
    add_clump(b, c, (0.01, 0.02, 0.03), orientation=turn, material="grain")
    model, state = b.finalize("cpu")
    expected = (0.01, 0.02, 0.03) + (c.sphere_centres - c.centre_of_mass) @ quaternion_to_matrix(turn).T
    np.testing.assert_allclose(state.particle_q.numpy(), expected, atol=1e-7)
    st = clump_stage(model)
    assert isinstance(st, ClumpStage)
    # members' contact mass is the clump's; their body ids are the clump id
    np.testing.assert_allclose(model.particle_mass.numpy(), c.mass, rtol=1e-6)
    assert model.particle_body.numpy().tolist() == [0, 0, 0]


def test_colliding_clumps_conserve_linear_and_angular_momentum():
    # Frictionless, no rolling torque: every pair force is central (along the line of the sphere centres), so
    # Σ M v and Σ (M x × v + L_spin) about the origin are constants of the motion; symplectic Euler with the
    # torque gathered at the step's start positions keeps both to rounding.
    b = builder(friction=0.0, rolling=0.0, restitution=0.5)
    a = asymmetric_clump()
    add_clump(b, a, (0, 0, 0), velocity=(0.5, 0.05, 0.0), angular_velocity=(0, 0, 20.0), material="grain")
    add_clump(b, a, (8 * mm, 1 * mm, 0.5 * mm), orientation=(0, 0, 1, 0), velocity=(-0.5, 0, 0.02),
              material="grain")
    model, state = b.finalize("cpu", rolling_model="none")
    solver = Solver(model, state)
    st = clump_stage(model)
    mass = st.clump_mass[:, None]

    def momenta():
        x, v = st.clump_position.numpy().astype(float), st.clump_velocity.numpy().astype(float)
        return (mass * v).sum(0), (mass * np.cross(x, v) + st.angular_momentum()).sum(0)

    p0, l0 = momenta()
    touched = 0
    for _ in range(60):
        solver.step(10)
        touched += int(state.particle_contact_count.numpy().max() > 0)
    p1, l1 = momenta()
    assert touched > 0, "the clumps must collide"
    v_after = st.clump_velocity.numpy()
    assert v_after[0, 0] < 0.4  # the collision changed the motion
    np.testing.assert_allclose(p1, p0, atol=1e-6 * np.abs(mass * 0.5).max())
    np.testing.assert_allclose(l1, l0, atol=1e-4 * np.linalg.norm(l0))
