"""Triangle lists of the particle–mesh contacts: a Verlet list for triangles must find exactly the
contacts a test of every triangle finds, on moving and rotating bodies, and inactive particles must do nothing.

- Against brute force in the kernel: the same scene with a skin so large that every triangle of every body is in
  every list (each step tests all of them) gives bitwise the same particle forces, torques and slots at every
  step as the default skin, whose lists hold a few triangles and are rebuilt as the particles move through the
  turning and shaking bodies' frames (each body's list is sorted by face, so only the touched triangles decide
  the arithmetic; the bodies' reactions agree to rounding, their sums running in work-list order).
- Against brute force in NumPy: on random spheres pressed into faceted concave walls, the surviving contacts of
  rules 1 and 2 (:mod:`warpdem.kernels.mesh_contacts`) computed from all triangles in float64 equal the slots the
  kernels fill: the same count and the same normals per particle.
"""

import math

import numpy as np
import pytest

from warpdem.engine.bodies import Kinematics, MeshBodies
from warpdem.engine.builder import ModelBuilder
from warpdem.engine.insertion import activate_particles
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver
from warpdem.errors import CapacityError
from warpdem.geometry import chute, plate, tube

SOFT = Material("soft", poisson_ratio=0.3, density=2500.0, youngs_modulus=1.0e7)


def _drum_scene(skin=None, capacity=32, seed=3, count=120):
    """Spheres of 3–5 mm tumbling in a 64-facet drum turning at 20 rad/s about x, with a shaking plate inside
    (oscillating along z at 30 Hz): (model, state, stage, solver)."""
    rng = np.random.default_rng(seed)
    b = ModelBuilder()
    b.add_material(SOFT)
    b.gravity = (0.0, 0.0, -40.0)  # presses the spheres onto the drum within the few steps of a test
    b.set_pair("soft", "soft", restitution=0.1, sliding_friction=0.4, rolling_friction=0.05)
    bodies = MeshBodies(candidate_capacity=capacity, skin=skin)
    drum = tube(inner_diameter=0.1, height=0.05, wall_thickness=0.0, segments=64, base_center=(0.0, 0.0, -0.025))
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # the tube's axis z onto x
    bodies.add((np.asarray(drum.vertices) @ turn.T, drum.faces), "soft", name="drum",
               kinematics=Kinematics.rotate((0, 0, 0), (1, 0, 0), 20.0, ramp_time=0.005))
    shaker = plate(0.03, 0.03, center=(0.0, 0.0, -0.03), divisions=(3, 3))
    bodies.add(shaker, "soft", name="shaker", kinematics=Kinematics.oscillate(0.004, 30.0, (0, 0, 1)))
    b.add_stage(bodies)
    b.add_plane((-0.025, 0, 0), (1, 0, 0), "soft")
    b.add_plane((0.025, 0, 0), (-1, 0, 0), "soft")
    # lattice sites 11 mm apart inside the drum, above the shaker: no two spheres overlap at the start
    sites = np.array([(x, y, z) for x in np.arange(-0.0165, 0.017, 0.011) for y in np.arange(-0.033, 0.034, 0.011)
                      for z in np.arange(-0.044, 0.012, 0.011) if math.hypot(y, z) < 0.045])
    chosen = sites[rng.choice(len(sites), size=min(count, len(sites)), replace=False)]
    for c in chosen:  # thrown outwards at 0.8 m/s onto the drum, or down onto the shaker
        out = np.array([0.0, c[1], c[2]]) / max(math.hypot(c[1], c[2]), 1e-9)
        b.add_particle(c + rng.uniform(-5e-4, 5e-4, 3), float(rng.uniform(0.003, 0.005)), "soft",
                       velocity=tuple(0.8 * out + rng.normal(0.0, 0.2, 3)))
    model, state = b.finalize("cpu", rolling_model="epsd")
    return model, state, bodies.stage, Solver(model, state, dt=2e-5)


def _snapshot(state, stage):
    return [a.numpy().copy() for a in (state.particle_q, state.particle_force, state.particle_torque,
                                       stage.slot_body, stage.slot_normal, stage.slot_tangential_spring)]


def _reactions(stage):
    return np.concatenate([stage.body_force.numpy(), stage.body_torque.numpy()]).astype(float)


def test_triangle_lists_equal_testing_every_triangle_bitwise():
    model, state, stage, solver = _drum_scene()
    triangles = sum(int(m.indices.shape[0]) // 3 for m in stage.meshes.values())
    # the brute force: every triangle within R + 1 m, i.e. every triangle, is listed and tested every step
    _, state_all, stage_all, solver_all = _drum_scene(skin=1.0, capacity=triangles)
    references = stage.candidate_reference.numpy().copy()
    rebuilt = np.zeros(model.particle_count, bool)
    listed = []
    contacts = 0
    for _ in range(50):
        solver.step(15)
        solver_all.step(15)
        now = stage.candidate_reference.numpy()
        rebuilt |= np.any((now != references).reshape(stage.body_stride, model.particle_count, 4), axis=(0, 2))
        references = now.copy()
        listed.append(stage.listed_triangles().mean())
        contacts += int(np.count_nonzero(stage.slot_body.numpy() >= 0))
        for a, b in zip(_snapshot(state, stage), _snapshot(state_all, stage_all)):
            assert np.array_equal(a, b)
        # the bodies sum their particles' reactions in the order of the step's contact list (rebuilt lists
        # last), so only to rounding
        np.testing.assert_allclose(_reactions(stage), _reactions(stage_all), rtol=1e-5,
                                   atol=1e-6 * np.abs(_reactions(stage_all)).max())
    assert contacts > 200  # the spheres touched the drum and the shaker throughout
    assert rebuilt.mean() > 0.5  # lists were rebuilt as the spheres moved through the bodies' frames
    assert np.mean(listed) < 0.05 * triangles  # and held a few triangles, not all of them
    assert np.all(stage_all.listed_triangles() == triangles)


# -- NumPy brute force of rules 1 and 2 --------------------------------------------------------------------------
def _closest_points(p, a, b, c):
    """Closest point [K, T, 3] of each triangle (a, b, c) [T, 3] to each point p [K, 3] (Ericson §5.1.5)."""
    p = p[:, None, :]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        out = a + ab * (vb * denom)[..., None] + ac * (vc * denom)[..., None]
        regions = [  # in the kernel's order of tests, the last one written wins: write them in reverse
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
             b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * (d2 / (d2 - d6))[..., None]),
            ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, out.shape)),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * (d1 / (d1 - d3))[..., None]),
            ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, out.shape)),
            ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, out.shape)),
        ]
    for mask, value in regions:
        out = np.where(mask[..., None], value, out)
    return out


def _surviving_normals(x, r, verts, faces, merge_cos):
    """Unit normals (sphere → wall) of the contacts of a sphere at x [3] of radius r with the mesh, by rules 1
    and 2 over all its triangles, in face order."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    points = _closest_points(x[None], a, b, c)[0]
    dist = np.linalg.norm(points - x, axis=1)
    touched = np.flatnonzero(dist < r)
    tol = 2e-6 * (np.linalg.norm(x) + r)
    survivors = []
    for f in touched:
        on = _closest_points(points[f][None], a[touched], b[touched], c[touched])[0]
        lies = np.linalg.norm(on - points[f], axis=1) <= tol
        rivals = touched[lies & (touched != f)]
        if np.any((rivals < f) | (np.linalg.norm(points[rivals] - points[f], axis=1) > tol)):
            continue
        survivors.append(f)
    normals = [(points[f] - x) / dist[f] for f in survivors]
    d = [dist[f] for f in survivors]
    keep = [s for s in range(len(survivors))
            if not any(u != s and normals[s] @ normals[u] > merge_cos and (d[u] < d[s] or (d[u] == d[s] and u < s))
                       for u in range(len(survivors)))]
    return np.array([normals[s] for s in keep]).reshape(-1, 3)


def test_contacts_equal_a_numpy_brute_force_on_random_spheres_in_concave_walls():
    rng = np.random.default_rng(11)
    trough = chute(length=0.1, width=0.06, wall_height=0.04, incline_deg=0.0, divisions=7)
    # 32 facets: neighbours 11.25° apart, within the merge angle (rule 2); the trough's corners are 90° (two walls)
    drum = tube(inner_diameter=0.12, height=0.06, wall_thickness=0.0, segments=32, base_center=(0.2, 0.0, 0.0))
    meshes = [(np.asarray(m.vertices, np.float32).astype(float), np.asarray(m.faces, np.int64))
              for m in (trough, drum)]
    b = ModelBuilder()
    b.add_material(SOFT)
    b.gravity = (0.0, 0.0, 0.0)
    b.set_pair("soft", "soft", restitution=0.5, sliding_friction=0.3, rolling_friction=0.0)
    bodies = MeshBodies()
    for k, mesh in enumerate(meshes):
        bodies.add(mesh, "soft", name=f"wall{k}")
    b.add_stage(bodies)
    spheres = []
    for k in range(400):  # near a random point of a random triangle (often near its edges), or in a corner
        verts, faces = meshes[k % 2]
        r = float(rng.uniform(0.002, 0.006))
        if k % 4 == 0:  # the trough's floor–wall corner: touches both, one, or none
            side = rng.choice([-1.0, 1.0])
            x = np.array([rng.uniform(0.0, 0.1), side * (0.03 - r * rng.uniform(0.6, 1.1)), r * rng.uniform(0.6, 1.1)])
        else:
            tri = verts[faces[rng.integers(len(faces))]]
            normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            normal /= np.linalg.norm(normal)
            x = rng.dirichlet((0.3, 0.3, 0.3)) @ tri - normal * r * rng.uniform(0.7, 1.2) + rng.normal(0.0, 0.3 * r, 3)
        spheres.append((x, r, k % 2))
        b.add_particle(x, r, "soft", world=0)
    model, state = b.finalize("cpu", rolling_model="none", contact_slots=32)
    positions = state.particle_q.numpy().astype(float)  # as the kernels see them (float32)
    Solver(model, state, dt=1e-7).step()
    stage = bodies.stage
    keys = stage.slot_body.numpy().reshape(model.particle_count, -1)
    normals = stage.slot_normal.numpy().reshape(model.particle_count, -1, 3)
    counts = []
    radii = model.particle_radius.numpy().astype(float)
    for i, (_, _, k) in enumerate(spheres):
        expected = _surviving_normals(positions[i], radii[i], *meshes[k], stage.merge_cos)
        mine = normals[i][keys[i] == k].astype(float)
        assert len(mine) == len(expected), f"sphere {i}"
        order = lambda n: n[np.lexsort(np.round(n, 4).T)]  # noqa: E731
        np.testing.assert_allclose(order(mine), order(expected), atol=2e-4)  # float32 kernels
        counts.append(len(expected))
    assert np.count_nonzero(np.array(counts) >= 2) > 20  # corners and creases, not only flat faces
    assert np.count_nonzero(np.array(counts) == 0) > 20


RESTING = (0.0101, 0.0203, 0.005 - 8.5e-6)  # the static Hertz overlap under its weight
SLIDE = 2e-4  # [m/s]: slow enough that the spring grows by about SLIDE · dt a step, far below its Coulomb limit


def _plate_scene(**stage_options):
    b = ModelBuilder()
    b.add_material(SOFT)
    b.gravity = (0.0, 0.0, -9.81)
    b.set_pair("soft", "soft", restitution=0.5, sliding_friction=0.3, rolling_friction=0.0)
    bodies = MeshBodies(**stage_options)
    bodies.add(plate(0.2, 0.2, divisions=(4, 4)), "soft", name="floor")
    b.add_stage(bodies)
    b.add_plane((RESTING[0] + 0.005 - 5e-6, 0.0, 0.0), (-1.0, 0.0, 0.0), "soft")  # a wall it leans on
    b.set_domain((-1, -1, -1), (1, 1, 1))
    b.add_particle(RESTING, 0.005, "soft", velocity=(0.0, SLIDE, 0.0))  # resting on the floor, creeping along y
    model, state = b.finalize("cpu", rolling_model="none")
    return model, state, bodies.stage, Solver(model, state, dt=1e-5)


def test_inactive_particle_is_left_alone_and_starts_clean_when_activated_again():
    model, state, stage, solver = _plate_scene()
    solver.step(20)
    assert np.count_nonzero(stage.slot_body.numpy() >= 0) == 1
    old = np.linalg.norm(stage.slot_tangential_spring.numpy(), axis=1).max()
    wall_keys = state.wall_key.numpy().copy()
    assert np.count_nonzero(wall_keys >= 0) == 1
    state.particle_active.assign(np.zeros(1, np.int32))  # taken out between steps, as a sink does
    solver.step(1)
    # its lists and mesh slot are cleared once; the plane kernel writes nothing for it
    assert np.all(stage.slot_body.numpy() < 0) and np.all(stage.slot_tangential_spring.numpy() == 0.0)
    assert np.all(stage.candidate_reference.numpy()[:, 3] < 0) and np.all(stage.candidate_end.numpy() == 0)
    assert np.array_equal(state.wall_key.numpy(), wall_keys)
    assert state.particle_contact_count.numpy()[0] == 0
    solver.step(5)
    # activated again where it was: a new contact, its spring built from zero this step
    activate_particles(model, state, [0], [RESTING], [0.0, SLIDE, 0.0], 0.005, SOFT.density)
    solver.step(1)
    fresh = np.linalg.norm(stage.slot_tangential_spring.numpy(), axis=1).max()
    assert np.count_nonzero(stage.slot_body.numpy() >= 0) == 1
    assert 0.0 < fresh <= SLIDE * solver.dt * 1.0001 < 0.2 * old


def test_list_overflow_is_an_error_naming_the_capacity():
    # the sphere sits over a vertex of the 4 x 4 plate: its list needs the 6 triangles around it
    model, state, stage, solver = _plate_scene(candidate_capacity=2)
    state.particle_q.assign(np.array([[0.0, 0.0, 0.0049]], np.float32))
    with pytest.raises(CapacityError, match="candidate_capacity"):
        solver.step(solver.check_every)


def test_mesh_skin_is_checked():
    from warpdem.errors import ParameterError

    for bad in (-1e-3, 2.0, math.nan):
        with pytest.raises(ParameterError, match="skin"):
            MeshBodies(skin=bad)
    with pytest.raises(ParameterError, match="candidate_capacity"):
        MeshBodies(candidate_capacity=0)
