"""Sensors accumulated on the device: the metering scene's landing recorder, flow gate and shaft-torque
record keep their histories on the device and are read once, when measured. At the ``tiny`` preset, every hook's
state is also copied to the host and the same quantities are recomputed there with NumPy (the host versions
these replaced): the landings (which particles, where, when), the gate's mass per interval and the torque series
agree, so the cell masses agree."""

import numpy as np
import pytest

from warpdem.scenes import metering
from warpdem.scenes.run import advance

def _published(sim, key):
    """An object the scene publishes for its hooks and measure (its typed outputs: ``mesh_stage``,
    ``ground_height``, ``landing``, ``gate``)."""
    return getattr(sim.outputs, {"stage": "mesh_stage", "ground_z": "ground_height"}.get(key, key))


DURATION = 0.7  # s: the tiny preset's first fertilizer reaches the ground at about 0.45 s


@pytest.fixture(scope="module")
def recorded():
    scene = metering.SCENE
    sim = scene.build([scene.resolve(preset="tiny")], [7], "cpu")
    samples = []
    stage = _published(sim, "stage")

    def keep(s):  # after the scene's own hooks: the state they saw
        samples.append((s.state.time, s.state.particle_q.numpy().astype(np.float64).copy(),
                        s.state.particle_active.numpy().astype(bool).copy(),
                        stage.body_angular_impulse.numpy().astype(np.float64).copy()))

    sim.hooks.append(keep)
    advance(sim, DURATION)
    return sim, samples


def _host_landings(sim, samples):
    """The host recorder's algorithm: first sample within the tolerance, touch interpolated on the chord."""
    radius = sim.model.particle_radius.numpy().astype(np.float64)
    z_g = _published(sim, "ground_z")[0]
    v = sim.worlds[0]["forward_speed_m_per_s"]
    n = radius.size
    landed = np.zeros(n, bool)
    s_land = np.full(n, np.nan)
    prev = None
    for t, q, active, _ in samples:
        gap = q[:, 2] - radius - z_g
        hit = np.flatnonzero(active & ~landed & (gap <= metering.LANDING_TOLERANCE))
        for i in hit:
            t_land, y_land = t, q[i, 1]
            if prev is not None and prev[2][i]:
                t0, q0 = prev[0], prev[1]
                g0 = q0[i, 2] - radius[i] - z_g
                f = np.clip(g0 / (g0 - gap[i]), 0.0, 2.0) if g0 > gap[i] else 1.0
                t_land = t0 + f * (t - t0)
                y_land = q0[i, 1] + f * (q[i, 1] - q0[i, 1])
            landed[i] = True
            s_land[i] = y_land + v * t_land
        prev = (t, q, active)
    return landed, s_land


def test_landings_on_the_device_match_the_host_recorder(recorded):
    sim, samples = recorded
    rec = _published(sim, "landing")
    landed, s_land = _host_landings(sim, samples)
    assert landed.sum() > 20  # the test sees real landings
    np.testing.assert_array_equal(rec.landed, landed)
    np.testing.assert_allclose(rec.landing_s[landed], s_land[landed], atol=1e-6)
    mass = sim.model.particle_mass.numpy().astype(np.float64)
    np.testing.assert_allclose(rec.landing_mass[landed], mass[landed], rtol=1e-7)
    ever = np.any([s[2] for s in samples], axis=0)
    np.testing.assert_array_equal(rec.ever_active, ever)


def test_gate_history_on_the_device_matches_host_crossings(recorded):
    """Mass through the gate rectangle per hook interval: positive crossings of the plane's normal (downwards)
    inside the rectangle, counted from the hook samples."""
    sim, samples = recorded
    gate = _published(sim, "gate")
    mass = sim.model.particle_mass.numpy().astype(np.float64)
    expected = []
    for (t0, q0, a0, _), (t1, q1, a1, _) in zip(samples[:-1], samples[1:]):
        both = a0 & a1
        s0 = (q0 - gate.point) @ gate.normal
        s1 = (q1 - gate.point) @ gate.normal
        cross = both & (s0 < 0) & (s1 >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = q0 + (q1 - q0) * (s0 / (s0 - s1))[:, None] - gate.point
            inside = (np.abs(x @ gate.u) <= gate.half_extents[0]) & (np.abs(x @ gate.v) <= gate.half_extents[1])
        expected.append(mass[cross & inside].sum())
    got = gate.mass_in[:, 0]
    assert got.shape[0] == len(expected)  # the first hook only sets the gate's previous state
    assert np.sum(expected) > 0.005  # grams of fertilizer went through
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-12)


def test_torque_record_on_the_device_matches_host_reads(recorded):
    sim, samples = recorded
    stage = _published(sim, "stage")
    b = stage.index("wheel", 0)
    hist = stage.history(b)
    t = np.array([s[0] for s in samples])
    ang = np.array([s[3][b] for s in samples])
    # the record's last samples are those the reference hook saw (both run at every hook)
    k = len(samples) - 1
    np.testing.assert_allclose(hist["time"][-k:], t[1:])
    np.testing.assert_allclose(hist["torque_mean"][-k:], np.diff(ang, axis=0) / np.diff(t)[:, None], rtol=1e-9,
                               atol=1e-12)


def test_measured_cells_and_generated_mass_match_the_host_sums(recorded):
    sim, samples = recorded
    result = metering.SCENE.measure(sim)[0]
    mass = sim.model.particle_mass.numpy().astype(np.float64)
    ever = np.any([s[2] for s in samples], axis=0)
    assert result["generated_g"].value == pytest.approx(1e3 * mass[ever].sum(), rel=1e-6)
    landed, s_land = _host_landings(sim, samples)
    p = sim.worlds[0]
    s0 = float(_published(sim, "outlets")[0].center[1]) + p["forward_speed_m_per_s"] * p["sampling_start_s"]
    edges = s0 + 1e-3 * p["cell_length_mm"] * np.arange(p["cell_count"] + 1)
    cells, _ = np.histogram(s_land[landed], bins=edges, weights=mass[landed])
    np.testing.assert_allclose(result["cell_masses_g"].value, 1e3 * cells, rtol=1e-6, atol=1e-9)
