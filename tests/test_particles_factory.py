"""Insertion: regions, the overlap grid, and factories that follow a mass rate without overlaps."""

import math
import warnings

import numpy as np
import pytest
import trimesh

from warpdem.errors import ParameterError
from warpdem.engine.particles import (
    BoxRegion, CellGrid, CylinderRegion, Factory, InsertionWarning, MeshRegion, SizeClass, SizeDistribution,
    paper_size_distribution,
)

mm = 1e-3


def min_surface_gap(p, r):
    """Brute-force smallest r_i + r_j - |x_i - x_j| is negative overlap; returns min (|x_i - x_j| - r_i - r_j)."""
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1) - r[:, None] - r[None, :]
    d[np.diag_indices(len(p))] = np.inf
    return d.min()


def test_cell_grid_matches_brute_force():
    rng = np.random.default_rng(0)
    p = rng.random((400, 3)) * 0.05
    r = rng.uniform(1 * mm, 3 * mm, 400)
    q = rng.random((300, 3)) * 0.05
    qr = rng.uniform(1 * mm, 3 * mm, 300)
    grid = CellGrid(p, r, 6 * mm)
    brute = (np.linalg.norm(q[:, None] - p[None], axis=-1) < qr[:, None] + r[None]).any(axis=1)
    np.testing.assert_array_equal(grid.overlaps(q, qr), brute)
    # self query: i is hit iff some j < i overlaps it
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1) < r[:, None] + r[None]
    brute_self = np.array([dist[i, :i].any() for i in range(len(p))])
    np.testing.assert_array_equal(grid.overlaps(p, r, self_index=np.arange(len(p))), brute_self)


def test_factory_follows_rate_within_one_percent_and_never_overlaps():
    # paper: 2 kg at 5 kg/s; here 0.1 kg at 5 kg/s into a 10 cm box, dt = 1e-4 s
    dist = paper_size_distribution()
    f = Factory(BoxRegion((0, 0, 0), (0.1, 0.1, 0.1)), dist, 1500.0, rate=5.0, total_mass=0.1, seed=2,
                velocity=(0, 0, -1))
    dt = 1e-4
    pos, rad = np.zeros((0, 3)), np.zeros(0)
    for step in range(300):
        t = step * dt
        n = f.due(t, dt)
        p, r = f.place(n, pos, rad)
        pos, rad = np.vstack([pos, p]), np.concatenate([rad, r])
        if t + dt >= 0.004:  # after a few particle masses, the delivered mass tracks rate * t within 1 %
            expected = min(5.0 * (t + dt), 0.1)
            assert f.delivered_mass == pytest.approx(expected, rel=0.01)
    assert f.done and f.delivered_mass <= 0.1
    assert 0.1 - f.delivered_mass < f.particle_mass(0.5 * dist.diameter_max)
    assert f.deferred_count == 0 and f.delivered_count == len(pos)
    assert f.delivered_mass == pytest.approx(f.particle_mass(rad).sum(), rel=1e-12)
    assert min_surface_gap(pos, rad) >= 0.0
    assert np.all(pos - rad[:, None] >= 0.0) and np.all(pos + rad[:, None] <= 0.1)
    np.testing.assert_array_equal(f.initial_velocities(3), [[0, 0, -1]] * 3)


def test_factory_avoids_existing_particles_and_defers_when_full():
    dist = SizeDistribution([SizeClass.fixed("d", 1.0, 4 * mm)])
    box = BoxRegion((0, 0, 0), (0.02, 0.02, 0.02))
    # existing particles on a lattice fill the lower half of the box
    g = np.arange(2 * mm, 20 * mm, 4 * mm)
    ex = np.array([(x, y, z) for x in g for y in g for z in g[:2]])
    ex_r = np.full(len(ex), 2 * mm)
    f = Factory(box, dist, 1000.0, total_count=1000, seed=4, max_attempts=30)
    n = f.due(0.0, 1e-4)
    assert n == 1000
    with pytest.warns(InsertionWarning, match="deferred"):
        p, r = f.place(n, ex, ex_r)
    assert 0 < len(p) < 1000
    assert f.deferred_count == 1000 - len(p) and f.deferral_events == 1
    allp, allr = np.vstack([ex, p]), np.concatenate([ex_r, r])
    assert min_surface_gap(allp, allr) >= -1e-12
    assert f.due(1e-4, 1e-4) == f.deferred_count  # the deferred particles stay due


def test_a_factory_waiting_for_room_retries_only_patience_idle_rounds():
    dist = SizeDistribution([SizeClass.fixed("d", 1.0, 4 * mm)])
    box = BoxRegion((0, 0, 0), (0.02, 0.02, 0.02))
    g = np.arange(2 * mm, 20 * mm, 4 * mm)  # the box is full: a lattice of touching spheres
    ex = np.array([(x, y, z) for x in g for y in g for z in g])
    ex_r = np.full(len(ex), 2 * mm)
    f = Factory(box, dist, 1000.0, total_count=10, seed=4, max_attempts=40, patience=3)
    rounds = []
    sample = box.sample
    box.sample = lambda rng, radii: rounds.append(len(radii)) or sample(rng, radii)
    with pytest.warns(InsertionWarning):
        assert len(f.place(f.due(0.0, 1e-4), ex, ex_r)[0]) == 0
    assert len(rounds) == 40  # a fresh batch: every round of max_attempts
    rounds.clear()
    assert len(f.place(f.due(1e-4, 1e-4), ex, ex_r)[0]) == 0
    assert len(rounds) == 3  # already waiting for room: stops after `patience` rounds that place nothing
    assert f.deferred_count == 10 and f.deferral_events == 2
    rounds.clear()
    p, r = f.place(f.due(2e-4, 1e-4))  # room again (the lattice has gone): all placed
    assert len(p) == 10 and f.deferred_count == 0 and min_surface_gap(p, r) >= 0.0


def test_total_count_without_rate_is_due_at_start_time():
    f = Factory(BoxRegion((0, 0, 0), (0.1, 0.1, 0.1)), paper_size_distribution(), 1500.0, total_count=500,
                start_time=0.5, seed=1)
    assert f.due(0.0, 0.1) == 0
    assert f.due(0.45, 0.1) == 500
    p, r = f.place(500)
    assert len(p) == 500 and f.done and f.due(0.6, 0.1) == 0


def test_cylinder_region_keeps_spheres_inside_tilted_cylinder():
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    cyl = CylinderRegion((0.1, 0, 0), axis, 0.03, 0.08)
    assert cyl.volume == pytest.approx(math.pi * 0.03**2 * 0.08)
    f = Factory(cyl, paper_size_distribution(), 1500.0, total_count=800, seed=5)
    p, r = f.place(f.due(0, 1e-4))
    rel = p - cyl.base
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    assert len(p) == 800
    assert np.all(radial + r <= 0.03 + 1e-12) and np.all(along - r >= -1e-12) and np.all(along + r <= 0.08 + 1e-12)
    assert min_surface_gap(p, r) >= 0.0


def test_mesh_region_places_inside_a_closed_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    region = MeshRegion(sphere)
    assert region.volume == pytest.approx(sphere.volume)
    inside, clearance = region.query(np.array([[0, 0, 0], [0.02, 0, 0], [0.06, 0, 0]]))
    np.testing.assert_array_equal(inside, [True, True, False])
    assert clearance[0] == pytest.approx(0.04, rel=0.01) and clearance[1] == pytest.approx(0.02, rel=0.02)
    f = Factory(region, paper_size_distribution(), 1500.0, total_count=300, seed=6)
    p, r = f.place(f.due(0, 1e-4))
    assert len(p) == 300
    assert np.all(np.linalg.norm(p, axis=1) + r <= 0.04 + 1e-6)
    assert min_surface_gap(p, r) >= 0.0


def test_bad_regions_are_refused():
    with pytest.raises(ParameterError, match="zero volume"):
        BoxRegion((0, 0, 0), (1, 0, 1))
    with pytest.raises(ParameterError, match="region.radius"):
        CylinderRegion((0, 0, 0), (0, 0, 1), 0.0, 1.0)
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    open_mesh = trimesh.Trimesh(box.vertices, box.faces[:-2])
    with pytest.raises(ParameterError, match="closed"):
        MeshRegion(open_mesh)
    inverted = box.copy()
    inverted.invert()
    with pytest.raises(ParameterError, match="inverted normals"):
        MeshRegion(inverted)
    with pytest.raises(ParameterError, match="region"):
        Factory(BoxRegion((0, 0, 0), (3 * mm, 1, 1)), paper_size_distribution(), 1500.0, total_count=1)


def test_bad_factory_parameters_are_refused():
    box = BoxRegion((0, 0, 0), (0.1, 0.1, 0.1))
    dist = paper_size_distribution()
    with pytest.raises(ParameterError, match="factory.rate"):
        Factory(box, dist, 1500.0, rate=-1.0)
    with pytest.raises(ParameterError, match="factory.density"):
        Factory(box, dist, 0.0, rate=1.0)
    with pytest.raises(ParameterError, match="total_mass"):
        Factory(box, dist, 1500.0)
    with pytest.raises(ParameterError, match="factory.patience"):
        Factory(box, dist, 1500.0, rate=1.0, patience=0)
    f = Factory(box, dist, 1500.0, rate=1.0)
    with pytest.raises(ParameterError, match="existing_radii"):
        f.place(1, np.zeros((2, 3)), np.zeros(1))
