"""Clump dynamics with contacts: rest on a plane, batch == separate runs, domain exit, restart, bad input."""

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.clump_stage import add_clump, clump_stage
from warpdem.engine.clumps import Clump
from warpdem.errors import ParameterError
from warpdem.engine.solver import Solver

mm = 1e-3
RHO = 1500.0
E, NU = 1e6, 0.3
G = 9.81


def tripod():
    """Three spheres in an L: rests on all three."""
    return Clump([(0, 0, 0), (4 * mm, 0, 0), (0, 3 * mm, 1 * mm)], [3 * mm, 2.5 * mm, 2 * mm], RHO, resolution=96)


def drop_builder(worlds=1, restitution=(0.3,), poses=((0.3, 0.2, 0.1, 0.9),), spins=((3.0, -5.0, 2.0),)):
    b = ModelBuilder(worlds)
    b.gravity = (0.0, 0.0, -G)
    b.add_material("grain", poisson_ratio=NU, density=RHO, youngs_modulus=E)
    for w in range(worlds):
        b.set_pair("grain", "grain", restitution=restitution[w], sliding_friction=0.5, rolling_friction=0.05,
                   world=w)
        add_clump(b, tripod(), (0, 0, 0.02), orientation=poses[w], velocity=(0.05, 0, 0),
                  angular_velocity=spins[w], material="grain", world=w)
    b.add_plane((0, 0, 0), (0, 0, 1), "grain")
    return b


def test_clump_dropped_on_a_plane_comes_to_rest_on_its_members_within_the_hertz_overlap():
    b = drop_builder()
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    st = clump_stage(model)
    solver.run(0.45)
    assert np.linalg.norm(st.clump_velocity.numpy()[0]) < 1e-4  # m/s, from ~0.5 m/s at impact
    assert np.linalg.norm(st.angular_velocity()[0]) < 1e-2  # rad/s
    q = state.particle_q.numpy()
    overlap = model.particle_radius.numpy() - q[:, 2]
    # all three members touch the plane, none deeper than a Hertz contact of the smallest member carrying the
    # whole weight: δ = (3 M g / (4 E* √R))^(2/3), E* = E / (2 (1 − ν²))
    mass = st.clump_mass[0]
    e_star = E / (2 * (1 - NU**2))
    delta_max = (3 * mass * G / (4 * e_star * np.sqrt(2 * mm))) ** (2 / 3)
    assert np.all(overlap > 0.0)
    assert overlap.max() < delta_max
    assert state.particle_contact_count.numpy().tolist() == [1, 1, 1]
    # the plane holds exactly the weight, and the contact torques balance about the centre of mass
    force = state.particle_force.numpy()
    assert force[:, 2].sum() == pytest.approx(mass * G, rel=1e-3)
    torque = np.cross(q - st.clump_position.numpy()[0], force).sum(0) + state.particle_torque.numpy().sum(0)
    assert np.linalg.norm(torque) < 1e-3 * mass * G * 4 * mm


def test_clumps_in_a_batch_of_worlds_equal_separate_runs():
    poses = ((0.3, 0.2, 0.1, 0.9), (0.0, 0.6, 0.0, 0.8))
    spins = ((3.0, -5.0, 2.0), (0.0, 10.0, -4.0))
    restitution = (0.3, 0.6)
    duration = 0.1

    def final(b):
        model, state = b.finalize("cpu")
        solver = Solver(model, state)
        solver.run(duration)
        st = clump_stage(model)
        return state.particle_q.numpy(), st.clump_orientation.numpy(), solver.dt

    batch_q, batch_orient, dt = final(drop_builder(2, restitution, poses, spins))
    for w in range(2):
        q, orient, dt_w = final(drop_builder(1, restitution[w:w + 1], poses[w:w + 1], spins[w:w + 1]))
        assert dt_w == dt
        np.testing.assert_allclose(batch_q[3 * w:3 * w + 3], q, atol=1e-7)
        np.testing.assert_allclose(batch_orient[w], orient[0], atol=1e-6)
    # the worlds really differ (different restitution and pose), so equality is not trivial
    assert np.abs(batch_q[:3] - batch_q[3:]).max() > 1e-3


def test_a_clump_leaving_the_domain_is_deactivated_whole_and_counted_once_for_its_world():
    b = ModelBuilder(2)
    b.gravity = (0.0, 0.0, 0.0)
    b.add_material("grain", poisson_ratio=NU, density=RHO, youngs_modulus=E)
    b.set_pair("grain", "grain", restitution=0.5, sliding_friction=0.5, rolling_friction=0.05)
    b.set_domain((-0.05, -0.05, -0.05), (0.05, 0.05, 0.05))
    add_clump(b, tripod(), (0.04, 0, 0), velocity=(2.0, 0, 0), material="grain", world=1)
    add_clump(b, tripod(), (0.0, 0, 0), material="grain", world=1)
    add_clump(b, tripod(), (0.0, 0, 0), material="grain", world=0)
    b.add_particle((0.02, 0.02, 0.0), 1 * mm, "grain", world=0)
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    solver.run(0.01)  # 2 m/s × 10 ms = 20 mm: the first clump's leading member crosses x = 0.05 m
    st = clump_stage(model)
    assert st.clump_active.numpy().tolist() == [0, 1, 1]
    assert state.particle_active.numpy().tolist() == [0, 0, 0] + [1] * 7
    assert state.world_left_domain.numpy().tolist() == [0, 1]
    # the clump stops where it left: later steps neither move it nor count it again
    x = st.clump_position.numpy()[0].copy()
    solver.step(50)
    np.testing.assert_array_equal(st.clump_position.numpy()[0], x)
    assert state.world_left_domain.numpy().tolist() == [0, 1]


def test_restart_from_state_and_clump_arrays_continues_identically():
    def fresh():
        model, state = drop_builder().finalize("cpu")
        return model, state, Solver(model, state)

    model, state, solver = fresh()
    solver.step(700)  # in contact with the plane by now (tangential and rolling history matter)
    assert state.particle_contact_count.numpy().sum() > 0
    # copies: on the CPU wp.array.numpy() is a view of the live array
    saved = {k: np.array(v, copy=True) for k, v in state.numpy().items()}
    saved_clumps = {k: np.array(v.numpy(), copy=True) for k, v in clump_stage(model).state_arrays().items()}
    solver.step(300)

    model2, state2, solver2 = fresh()
    for name, value in saved.items():
        if name in ("time", "step_count"):
            setattr(state2, name, value.item())
        else:
            getattr(state2, name).assign(value)
    for name, arr in clump_stage(model2).state_arrays().items():
        arr.assign(saved_clumps[name])
    solver2.step(300)
    np.testing.assert_array_equal(state2.particle_q.numpy(), state.particle_q.numpy())
    for name, arr in clump_stage(model2).state_arrays().items():
        np.testing.assert_array_equal(arr.numpy(), clump_stage(model).state_arrays()[name].numpy())


def test_bad_clump_input_names_the_field():
    b = ModelBuilder(1)
    b.add_material("grain", poisson_ratio=NU, density=RHO, youngs_modulus=E)
    b.add_material("heavy", poisson_ratio=NU, density=2 * RHO, youngs_modulus=E)
    c = tripod()
    cases = [
        (dict(material="heavy"), "clump.density"),
        (dict(material="grain", position=(0, 0)), "clump.position"),
        (dict(material="grain", velocity=(0, np.nan, 0)), "clump.velocity"),
        (dict(material="grain", angular_velocity="fast"), "clump.angular_velocity"),
        (dict(material="grain", orientation=(0, 0, 0, 0)), "quaternion"),
        (dict(material="grain", world=1), "world"),
    ]
    for kwargs, field in cases:
        kwargs.setdefault("position", (0, 0, 0))
        with pytest.raises(ParameterError) as err:
            add_clump(b, c, **kwargs)
        assert err.value.field == field
    with pytest.raises(ParameterError) as err:
        add_clump(b, [(0, 0, 0)], (0, 0, 0), material="grain")
    assert err.value.field == "clump"
    # refused clumps left nothing behind: no spheres, no stage
    assert b.particle_count == 0 and b.stages == []
    with pytest.raises(ParameterError) as err:
        clump_stage(_plain_model())
    assert err.value.field == "model"


def _plain_model():
    b = ModelBuilder(1)
    b.add_material("grain", poisson_ratio=NU, density=RHO, youngs_modulus=E)
    b.set_pair("grain", "grain", restitution=0.5, sliding_friction=0.5, rolling_friction=0.05)
    b.add_particle((0, 0, 0), 1 * mm, "grain")
    return b.finalize("cpu")[0]
