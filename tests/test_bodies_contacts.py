"""Particle–mesh contacts against closed forms and the analytic plane.

A triangulated plane must act exactly like warpdem's analytic plane (one contact, same Hertz–Mindlin law):
same restitution and contact duration of an impact wherever it lands (face, edge, vertex), same speed of a
sphere rolling across many triangle edges, and a sphere on a vertex of valence 6 is held by its weight alone.
A concave 90° corner gives one Hertz contact per wall; a finely faceted smooth wall gives one.
"""

import math

import numpy as np
import pytest

from warpdem.engine.bodies import MeshBodies, add_mesh_body
from warpdem.engine.builder import ModelBuilder
from warpdem.geometry import chute, plate, tube
from warpdem.engine.contact_model import ContactModel
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver
from warpdem.tools.verify import _impact

SOFT = Material("soft", poisson_ratio=0.3, density=2500.0, youngs_modulus=1.0e7)
R = 0.01
MASS = SOFT.density * 4.0 / 3.0 * math.pi * R**3
E_EFF = ContactModel.effective_youngs_modulus(SOFT, SOFT)
FINE_PLATE = dict(size_x=0.2, size_y=0.2, divisions=(20, 50))  # 2 000 triangles, cells 10 mm x 4 mm


def _scene(wall, position, velocity=(0, 0, 0), omega=(0, 0, 0), gravity=(0, 0, 0), mu=0.3, mu_r=0.0, e=0.5,
           rolling="none"):
    """One sphere and either the analytic plane z = 0 (``wall`` None) or the mesh ``wall``."""
    b = ModelBuilder()
    b.add_material(SOFT)
    b.gravity = gravity
    b.set_pair("soft", "soft", restitution=e, sliding_friction=mu, rolling_friction=mu_r)
    bodies = None
    if wall is None:
        b.add_plane((0, 0, 0), (0, 0, 1), "soft")
    else:
        bodies = add_mesh_body(b, wall, "soft", name="wall")
    b.add_particle(position, R, "soft", velocity=velocity, angular_velocity=omega)
    model, state = b.finalize("cpu", rolling_model=rolling)
    return model, state, bodies


def _static_overlap(weight):
    return (weight / (4.0 / 3.0 * E_EFF * math.sqrt(R))) ** (2.0 / 3.0)


def _bounce(wall, xy, velocity):
    model, state, _ = _scene(wall, (xy[0], xy[1], R + 1e-7), velocity=velocity)
    # contact time of the normal Hertz impact at 1 m/s is ~2.2 ms; 400 steps per contact
    solver = Solver(model, state, dt=5.5e-6)
    _, _, duration = _impact(solver, lambda: R - float(state.particle_q.numpy()[0, 2]), 4000)
    return duration, state.particle_qd.numpy()[0].astype(float), state.particle_omega.numpy()[0].astype(float)


@pytest.mark.parametrize("wall,xy", [
    (plate(0.2, 0.2), (0.0013, 0.0007)),         # 2 triangles, near the shared diagonal
    (plate(**FINE_PLATE), (0.0, 0.0)),           # on a vertex of valence 6
    (plate(**FINE_PLATE), (0.005, 0.0012)),      # on an edge between two cells
    (plate(**FINE_PLATE), (0.0031, 0.0013)),     # inside a face
], ids=["2tri", "2000tri-vertex", "2000tri-edge", "2000tri-face"])
def test_impact_on_triangulated_plane_equals_analytic_plane(wall, xy):
    # oblique impact with friction: normal restitution, tangential rebound and spin all follow the plane's law
    velocity = (0.3, -0.2, -1.0)
    t_plane, v_plane, w_plane = _bounce(None, xy, velocity)
    t_mesh, v_mesh, w_mesh = _bounce(wall, xy, velocity)
    assert v_plane[2] == pytest.approx(0.5, rel=0.01)  # e of the pair
    assert v_mesh[2] / -velocity[2] == pytest.approx(v_plane[2] / -velocity[2], rel=0.005)
    assert t_mesh == pytest.approx(t_plane, rel=0.005)
    np.testing.assert_allclose(v_mesh[:2], v_plane[:2], rtol=0.005, atol=1e-5)
    np.testing.assert_allclose(w_mesh, w_plane, rtol=0.005, atol=1e-3)


def _roll(wall, steps=120, every=10):
    """A sphere rolling diagonally (0.4, 0.3) m/s under EDEM standard rolling friction μ_r = 0.1."""
    delta = _static_overlap(MASS * 9.81)
    v0 = np.array([0.4, 0.3, 0.0])
    omega = np.cross([0, 0, 1.0], v0) / R  # rolling without slip: v = ω × (R ẑ)
    model, state, bodies = _scene(wall, (-0.0523, -0.0311, R - delta), velocity=v0, omega=omega,
                                  gravity=(0, 0, -9.81), mu=0.5, mu_r=0.1, rolling="standard")
    solver = Solver(model, state, dt=1.4e-4)
    speeds, springs, positions = [], [], []
    for _ in range(steps):
        solver.step(every)
        speeds.append(float(np.linalg.norm(state.particle_qd.numpy()[0, :2])))
        positions.append(state.particle_q.numpy()[0].copy())
        if bodies is not None:
            st = bodies.stage
            used = st.slot_body.numpy()[: st.slot_count] >= 0
            springs.append(float(np.linalg.norm(st.slot_tangential_spring.numpy()[: st.slot_count][used], axis=1).sum()))
    return np.array(speeds), np.array(springs), np.array(positions)


def test_rolling_across_triangle_edges_keeps_plane_speed_and_history():
    plane_speed, _, _ = _roll(None)
    mesh_speed, springs, positions = _roll(plate(**FINE_PLATE))
    # it rolled over many cells: ~0.17 m along (0.8, 0.6) crosses > 15 edges of the 10 mm x 4 mm grid
    travel = positions[-1] - positions[0]
    assert abs(travel[0]) / 0.01 + abs(travel[1]) / 0.004 > 15
    assert plane_speed[-1] < 0.9 * plane_speed[0]  # rolling friction (5/7) μ_r g decelerates it
    np.testing.assert_allclose(mesh_speed, plane_speed, rtol=0.01)
    # the tangential spring that balances the rolling torque is carried across edges, never reset
    steady = springs[5:]
    assert steady.min() > 0.5 * np.median(steady) > 0.0


def test_sphere_on_vertex_of_six_triangles_is_held_by_its_weight():
    mesh = plate(**FINE_PLATE)
    vertex = int(np.argmin(np.linalg.norm(mesh.vertices, axis=1)))
    assert np.count_nonzero(np.any(mesh.faces == vertex, axis=1)) == 6
    for apex in (0.0, 0.5e-3):  # flat vertex, and the apex of a shallow convex cone
        verts = np.array(mesh.vertices)
        verts[vertex, 2] = apex
        weight = MASS * 9.81
        model, state, bodies = _scene((verts, mesh.faces), (0, 0, apex + R - _static_overlap(weight)),
                                      gravity=(0, 0, -9.81))
        solver = Solver(model, state, dt=1e-4)
        forces = []
        for _ in range(50):
            solver.step(4)
            forces.append(state.particle_force.numpy()[0].astype(float))
            assert state.particle_contact_count.numpy()[0] == 1
        f = np.mean(forces, axis=0)
        assert f[2] == pytest.approx(weight, rel=0.005)
        assert abs(f[0]) + abs(f[1]) < 1e-4 * weight
        np.testing.assert_allclose(bodies.stage.force("wall"), -state.particle_force.numpy()[0], rtol=1e-6)


def _pressed(mesh, position, merge_angle_deg=15.0):
    b = ModelBuilder()
    b.add_material(SOFT)
    b.gravity = (0, 0, 0)
    b.set_pair("soft", "soft", restitution=0.5, sliding_friction=0.3, rolling_friction=0.0)
    bodies = MeshBodies(merge_angle_deg=merge_angle_deg)
    bodies.add(mesh, "soft", name="wall")
    b.add_stage(bodies)
    b.add_particle(position, R, "soft")
    model, state = b.finalize("cpu", rolling_model="none")
    Solver(model, state, dt=1e-6).step()
    return state.particle_force.numpy()[0].astype(float), int(state.particle_contact_count.numpy()[0]), bodies.stage


def test_concave_corner_feels_both_walls():
    # floor z = 0 and the side wall y = w/2 of a flat trough, both finely triangulated; the sphere is pushed
    # δ into each: each wall pushes with the Hertz force 4/3 E* √R δ^1.5 along its own normal
    width, delta = 0.06, 2e-4
    trough = chute(length=0.1, width=width, wall_height=0.05, incline_deg=0.0, divisions=13)
    f_hertz = 4.0 / 3.0 * E_EFF * math.sqrt(R) * delta**1.5
    force, count, stage = _pressed(trough, (0.0371, width / 2 - (R - delta), R - delta))
    assert count == 2
    np.testing.assert_allclose(force, [0.0, -f_hertz, f_hertz], rtol=2e-3, atol=1e-4 * f_hertz)
    np.testing.assert_allclose(stage.force("wall"), -force, rtol=1e-6)


def test_faceted_smooth_wall_is_one_contact_and_crease_angle_sets_it():
    # a sphere pressed against a 64-sided drum from inside, across the crease between two facets (5.6°)
    drum = tube(inner_diameter=0.2, height=0.1, wall_thickness=0.0, segments=64)
    # the facets' planes are 0.1 m from the axis, the crease at angle 0 (a vertex of the polygon); a centre
    # on the crease's bisector at x overlaps each facet by δ when 0.1 − x cos(π/64) = R − δ
    delta = 2e-4
    position = ((0.1 - (R - delta)) / math.cos(math.pi / 64), 0.0, 0.05)
    force, count, _ = _pressed(drum, position)
    assert count == 1
    # the deeper facet (a tie here, broken by index) pushes with the Hertz force of δ along its own normal
    f_hertz = 4.0 / 3.0 * E_EFF * math.sqrt(R) * delta**1.5
    assert np.linalg.norm(force) == pytest.approx(f_hertz, rel=2e-3)
    assert force[0] < 0.0
    assert abs(force[1] / force[0]) == pytest.approx(math.tan(math.pi / 64), rel=2e-3)
    # with a merge angle below the crease angle the two facets count as two walls
    _, count_sharp, _ = _pressed(drum, position, merge_angle_deg=2.0)
    assert count_sharp == 2
