"""Sensors: bin and gate totals equal a NumPy hand count of the particles in their volumes, per world; CVFU."""

import numpy as np
import pytest
import warp as wp

from warpdem.errors import ParameterError
from warpdem.scenes.measure import cvfu
from warpdem.engine.sensors import BinGrid, BoxGate, CylinderGate, ParticleProbe, PlaneGate

WORLDS = 3


def random_state(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.2, 1.2, (n, 3)).astype(np.float32)
    mass = rng.uniform(1e-5, 1e-4, n).astype(np.float32)
    world = rng.integers(0, WORLDS, n).astype(np.int32)
    active = (rng.random(n) < 0.9).astype(np.int32)
    return pos, mass, world, active


def test_bin_grid_equals_hand_count_in_each_world():
    pos, mass, world, active = random_state()
    lo, hi, shape = np.array([0.0, 0.1, 0.2]), np.array([1.0, 0.9, 0.8]), (5, 2, 3)
    bins = BinGrid(lo, hi, shape, world_count=WORLDS)
    got = bins.sample(0.5, pos, mass, world, active)
    expect = np.zeros((WORLDS, *shape))
    count = np.zeros((WORLDS, *shape), int)
    size = (hi - lo) / shape
    for i in range(len(pos)):
        c = np.floor((pos[i].astype(float) - lo) / size).astype(int)
        if active[i] and np.all(c >= 0) and np.all(c < shape):
            expect[world[i], c[0], c[1], c[2]] += mass[i]
            count[world[i], c[0], c[1], c[2]] += 1
    np.testing.assert_allclose(got, expect, rtol=1e-12)
    np.testing.assert_array_equal(bins.count[0], count)
    # inverse mass gives the same cells; a second sample is a second history row
    bins.sample(0.6, wp.array(pos, dtype=wp.vec3), particle_world=world, particle_active=active, particle_inv_mass=1.0 / mass)
    assert bins.mass.shape == (2, WORLDS, *shape) and bins.times == [0.5, 0.6]
    np.testing.assert_allclose(bins.mass[1], expect, rtol=1e-6)
    # CVFU of the five cells along x in each world (paper eqs. 9-11: sample SD / mean)
    along_x = got.sum(axis=(2, 3))
    np.testing.assert_allclose(cvfu(along_x), along_x.std(axis=1, ddof=1) / along_x.mean(axis=1) * 100)


def test_plane_gate_counts_crossings_inside_its_rectangle():
    prev, mass, world, active = random_state(seed=1)
    now, _, _, active_now = random_state(seed=2)
    active_now = active_now * active  # a particle must be active at both samples
    point, normal = np.array([0.5, 0.5, 0.5]), np.array([0.0, 0.0, 2.0])
    gate = PlaneGate(point, normal, half_extents=(0.3, 0.2), u_axis=(1, 0, 0), world_count=WORLDS)
    mass_in, mass_out = gate.sample(1.0, now, mass, world, active_now, particle_position_prev=prev, particle_active_prev=active)
    p0, p1 = prev.astype(float), now.astype(float)
    s0, s1 = p0[:, 2] - 0.5, p1[:, 2] - 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p0 + (p1 - p0) * (s0 / (s0 - s1))[:, None]
    inside = (np.abs(x[:, 0] - 0.5) <= 0.3) & (np.abs(x[:, 1] - 0.5) <= 0.2)
    ok = (active_now == 1) & inside
    up, down = ok & (s0 < 0) & (s1 >= 0), ok & (s0 >= 0) & (s1 < 0)
    for w in range(WORLDS):
        assert mass_in[w] == pytest.approx(mass[up & (world == w)].sum(), rel=1e-6)
        assert mass_out[w] == pytest.approx(mass[down & (world == w)].sum(), rel=1e-6)
        assert gate.count_in[0, w] == np.sum(up & (world == w))
    assert up.sum() > 10 and down.sum() > 10


def test_plane_gate_over_time_delivers_the_mass_that_fell_through():
    # particles falling at different speeds through z = 0; the gate keeps its own previous state
    n = 200
    rng = np.random.default_rng(5)
    z0 = rng.uniform(0.01, 0.5, n)
    v = rng.uniform(0.5, 2.0, n)
    mass = rng.uniform(1.0, 2.0, n).astype(np.float32)
    world = (np.arange(n) % 2).astype(np.int32)
    active = np.ones(n, np.int32)
    gate = PlaneGate((0, 0, 0), (0, 0, -1), world_count=2)  # positive direction = downwards
    for k in range(11):
        t = 0.05 * k
        pos = np.zeros((n, 3), np.float32)
        pos[:, 2] = z0 - v * t
        gate.sample(t, pos, mass, world, active)
    assert gate.mass_in.shape == (10, 2)
    fell = z0 - v * 0.5 < 0
    for w in range(2):
        assert gate.mass_in[:, w].sum() == pytest.approx(mass[fell & (world == w)].sum(), rel=1e-6)
    # per interval: those whose crossing time lies in ((k-1) dt, k dt]
    t_cross = z0 / v
    k = 4
    sel = (t_cross > 0.05 * k) & (t_cross <= 0.05 * (k + 1)) & (world == 0)
    assert gate.mass_in[k, 0] == pytest.approx(mass[sel].sum(), rel=1e-6)
    np.testing.assert_allclose(gate.flow_rate()[k], gate.mass_in[k] / 0.05)


def test_histories_kept_on_the_device_equal_the_samples_read_one_by_one():
    """With read=False nothing is read per sample: the bins' and the gate's histories, read once at the end, hold
    exactly the totals that samples read one by one return (also past the first 64 rows, when the device history
    grows)."""
    rng = np.random.default_rng(9)
    n, samples = 400, 150
    mass = rng.uniform(1.0, 2.0, n).astype(np.float32)
    world = (np.arange(n) % WORLDS).astype(np.int32)
    active = np.ones(n, np.int32)
    z0, v = rng.uniform(0.01, 1.0, n), rng.uniform(0.5, 2.0, n)
    lazy_bins, eager_bins = (BinGrid((-1, -1, -1), (1, 1, 1), (1, 1, 4), world_count=WORLDS) for _ in range(2))
    lazy_gate, eager_gate = (PlaneGate((0, 0, 0), (0, 0, -1), world_count=WORLDS) for _ in range(2))
    eager_rows, eager_in = [], []
    for k in range(samples):
        t = 0.004 * k
        pos = np.zeros((n, 3), np.float32)
        pos[:, 2] = z0 - v * t
        assert lazy_bins.sample(t, pos, mass, world, active, read=False) is None
        eager_rows.append(eager_bins.sample(t, pos, mass, world, active))
        assert lazy_gate.sample(t, pos, mass, world, active, read=False) is None
        got = eager_gate.sample(t, pos, mass, world, active)
        if got is not None:
            eager_in.append(got[0])
    np.testing.assert_array_equal(lazy_bins.mass, np.array(eager_rows))
    np.testing.assert_array_equal(lazy_bins.count, eager_bins.count)
    assert lazy_gate.mass_in.shape == (samples - 1, WORLDS)
    np.testing.assert_array_equal(lazy_gate.mass_in, np.array(eager_in))
    np.testing.assert_array_equal(lazy_gate.count_out, eager_gate.count_out)
    assert lazy_gate.mass_in.sum() > 0.5 * mass.sum()  # most of it fell through


def _cylinder_hand_count(prev, now, point, axis, u, radius, axial, angles):
    """(outward, inward) masks of the crossings of a cylinder sector, by the kernel's rule in float64."""
    axis = axis / np.linalg.norm(axis)
    u = u - (u @ axis) * axis
    u = u / np.linalg.norm(u)
    v = np.cross(axis, u)
    d0, d1 = prev.astype(float) - point, now.astype(float) - point
    r0 = np.linalg.norm(d0 - np.outer(d0 @ axis, axis), axis=1)
    r1 = np.linalg.norm(d1 - np.outer(d1 @ axis, axis), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = d0 + (d1 - d0) * ((radius - r0) / (r1 - r0))[:, None]
    a = x @ axis
    phi = np.degrees(np.arctan2(x @ v, x @ u)) - angles[0]
    phi = np.mod(phi, 360.0)
    ok = (a >= axial[0]) & (a <= axial[1]) & (phi <= angles[1] - angles[0])
    return ok & (r0 < radius) & (r1 >= radius), ok & (r0 >= radius) & (r1 < radius)


@pytest.mark.parametrize("angles", [(0.0, 360.0), (150.0, 427.8), (-40.0, 75.0)])
def test_cylinder_gate_counts_crossings_of_its_sector(angles):
    # a tilted axis, a sector that wraps through 360 deg and one that starts below 0: every outward and inward
    # crossing of the sector between two samples, against the hand count of the same rule
    prev, mass, world, active = random_state(seed=5)
    now, _, _, active_now = random_state(seed=6)
    active_now = active_now * active
    point, axis, u = np.array([0.5, 0.5, 0.4]), np.array([1.0, 0.2, -0.1]), np.array([0.0, 1.0, 0.0])
    gate = CylinderGate(point, axis, 0.35, (-0.3, 0.45), angles, u_axis=u, world_count=WORLDS)
    mass_in, mass_out = gate.sample(1.0, now, mass, world, active_now, particle_position_prev=prev,
                                    particle_active_prev=active)
    out, into = _cylinder_hand_count(prev, now, point, axis, u, 0.35, (-0.3, 0.45), angles)
    out, into = out & (active_now == 1), into & (active_now == 1)
    for w in range(WORLDS):
        assert mass_in[w] == pytest.approx(mass[out & (world == w)].sum(), rel=1e-5)
        assert mass_out[w] == pytest.approx(mass[into & (world == w)].sum(), rel=1e-5)
        assert gate.count_in[0, w] == np.sum(out & (world == w))
    assert out.sum() > 10 and into.sum() > 10


def test_cylinder_gate_sees_radial_motion_only_inside_its_sector():
    # 36 granules 10 deg apart on a ring about +x move radially from r = 9 to 11 mm across R = 10 mm: the
    # sector from 90 to 180 deg (from +y towards +z) counts the 10 at 90, 100, ..., 180 deg; moving back in
    # they count as inward; sliding along the surface (r constant) never counts
    phi = np.radians(np.arange(0, 360, 10))
    ring = np.column_stack([np.full(phi.size, 0.01), np.cos(phi), np.sin(phi)])
    mass = np.full(phi.size, 2e-5, np.float32)
    world = np.zeros(phi.size, np.int32)
    active = np.ones(phi.size, np.int32)
    gate = CylinderGate((0, 0, 0), (1, 0, 0), 0.010, (0.0, 0.02), (90.0, 180.0), u_axis=(0, 1, 0))
    inner = ring * [1.0, 0.009, 0.009]
    outer = ring * [1.0, 0.011, 0.011]
    gate.sample(0.0, inner, mass, world, active)
    assert gate.sample(0.1, outer, mass, world, active)[0][0] == pytest.approx(10 * 2e-5, rel=1e-6)
    assert gate.sample(0.2, inner, mass, world, active)[1][0] == pytest.approx(10 * 2e-5, rel=1e-6)
    rolled = np.column_stack([np.full(phi.size, 0.01), 0.0101 * np.cos(phi + 0.1), 0.0101 * np.sin(phi + 0.1)])
    gate.sample(0.3, ring * [1.0, 0.0101, 0.0101], mass, world, active)
    assert gate.sample(0.4, rolled, mass, world, active) == (pytest.approx([0.0]), pytest.approx([0.0]))
    assert gate.count_in[:, 0].tolist() == [10, 0, 10, 0] and gate.count_out[:, 0].tolist() == [0, 10, 0, 0]
    # outside the axial span nothing counts
    off = CylinderGate((0, 0, 0), (1, 0, 0), 0.010, (0.015, 0.02), (0.0, 360.0), u_axis=(0, 1, 0))
    off.sample(0.0, inner, mass, world, active)
    assert off.sample(0.1, outer, mass, world, active)[0][0] == 0.0


def test_box_gate_counts_entering_and_leaving():
    prev, mass, world, active = random_state(seed=3)
    now, _, _, active_now = random_state(seed=4)
    lo, hi = np.array([0.2, 0.2, 0.2]), np.array([0.7, 0.9, 0.6])
    gate = BoxGate(lo, hi, world_count=WORLDS)
    gate.sample(0.0, prev, mass, world, active)
    mass_in, mass_out = gate.sample(0.1, now, mass, world, active_now)
    was = np.all((prev >= lo) & (prev < hi), axis=1) & (active == 1)
    isn = np.all((now >= lo) & (now < hi), axis=1)
    enter = isn & ~was & (active_now == 1)
    leave = was & ~isn & (active_now == 1)
    for w in range(WORLDS):
        assert mass_in[w] == pytest.approx(mass[enter & (world == w)].sum(), rel=1e-6)
        assert mass_out[w] == pytest.approx(mass[leave & (world == w)].sum(), rel=1e-6)
    assert gate.interval_start == [0.0] and gate.times == [0.1]


def test_probe_records_chosen_particles():
    pos, _, _, active = random_state(n=50)
    vel = -2.0 * pos
    probe = ParticleProbe([3, 17, 40])
    for t in (0.0, 0.1):
        probe.sample(t, pos + t, vel, active)
    np.testing.assert_allclose(probe.position[1], pos[[3, 17, 40]] + 0.1, rtol=1e-6)
    np.testing.assert_allclose(probe.velocity[0], vel[[3, 17, 40]], rtol=1e-6)
    np.testing.assert_array_equal(probe.active[0], active[[3, 17, 40]])
    with pytest.raises(ParameterError, match="probe.particle_ids"):
        ParticleProbe([60]).sample(0.0, pos, vel, active)


def test_bad_sensor_input():
    with pytest.raises(ParameterError, match="bin_grid"):
        BinGrid((0, 0, 0), (1, 0, 1), (2, 2, 2))
    with pytest.raises(ParameterError, match="plane_gate.normal"):
        PlaneGate((0, 0, 0), (0, 0, 0))
    with pytest.raises(ParameterError, match="cylinder_gate.radius"):
        CylinderGate((0, 0, 0), (1, 0, 0), 0.0, (0, 1))
    with pytest.raises(ParameterError, match="cylinder_gate.angles"):
        CylinderGate((0, 0, 0), (1, 0, 0), 0.1, (0, 1), (10.0, 10.0))
    with pytest.raises(ParameterError, match="cylinder_gate.axial_range"):
        CylinderGate((0, 0, 0), (1, 0, 0), 0.1, (1, 0))
    pos, mass, world, active = random_state(n=10)
    with pytest.raises(ParameterError, match="particle_mass"):
        BinGrid((0, 0, 0), (1, 1, 1), (1, 1, 1)).sample(0, pos, mass, world, active, particle_inv_mass=mass)
    with pytest.raises(ParameterError, match="particle_world"):
        BinGrid((0, 0, 0), (1, 1, 1), (1, 1, 1)).sample(0, pos, mass, world[:5], active)
