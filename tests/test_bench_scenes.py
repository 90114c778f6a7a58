"""Scene benchmarks (``warpdem bench drum|metering|batch``): each writes the fields of ``settle`` with sane values,
the batch is the 17-row operating Box–Behnken design, the drum's lattice fits inside its walls, bad flags are
errors naming the flag. Tiny sizes: these check the plumbing, speed is never asserted."""

import argparse
import json
import math

import numpy as np
import pytest

from warpdem.errors import ParameterError

SHARED_KEYS = ("benchmark", "device", "device_name", "n", "steps", "wall_s", "sphere_steps_per_s",
               "contacts_per_particle", "array_bytes_per_particle", "peak_device_memory_bytes", "warp_version")


def _bench(tmp_path, *argv) -> dict:
    from warpdem.cli import main

    path = tmp_path / f"{argv[0]}.json"
    assert main(["bench", *argv, "--device", "cpu", "--json", str(path)]) == 0
    with open(path) as f:
        return json.load(f)


def _check_shared(result: dict, benchmark: str) -> None:
    for key in SHARED_KEYS:
        assert key in result, key
    assert result["benchmark"] == benchmark
    assert result["device"] == "cpu" and result["device_name"]
    assert result["n"] >= 1 and result["steps"] >= 1
    assert result["wall_s"] > 0 and math.isfinite(result["sphere_steps_per_s"]) and result["sphere_steps_per_s"] > 0
    assert 0.0 <= result["contacts_per_particle"] < 20.0
    assert result["array_bytes_per_particle"] > 100  # positions, velocities, contact slots: far above 100 B
    assert result["peak_device_memory_bytes"] is None  # a CUDA mempool figure only


def test_drum_writes_settle_fields(tmp_path):
    r = _bench(tmp_path, "drum", "--n", "80", "--steps", "20", "--settle-time", "0.002", "--rpm", "45")
    _check_shared(r, "drum")
    assert r["n"] == 80 and r["steps"] == 20 and r["rpm"] == 45.0
    # the timed rate counts every sphere on every step
    assert r["sphere_steps_per_s"] == pytest.approx(80 * 20 / r["wall_s"])
    assert r["drum_length_m"] == pytest.approx(0.5 * r["drum_diameter_m"])


@pytest.mark.parametrize("n", [1, 50, 800])
def test_drum_lattice_inside_walls(n):
    """Every start site is 0.1 R clear of the bore, the end caps and every other sphere (no initial overlap);
    the drum is the size that the bed fills to DRUM_FILL, larger only when the walls' clearance leaves too few
    sites (a few spheres)."""
    from warpdem.scenes.drum import DRUM_RADIUS, drum_layout, drum_size

    d, length, pos = drum_layout(n)
    assert pos.shape == (n, 3)
    assert d >= drum_size(n)[0] and length == pytest.approx(0.5 * d)
    if n >= 50:
        assert d == drum_size(n)[0]
    r = DRUM_RADIUS
    assert np.all(np.hypot(pos[:, 1], pos[:, 2]) <= 0.5 * d - 1.1 * r + 1e-12)
    assert np.all((pos[:, 0] >= 1.1 * r - 1e-12) & (pos[:, 0] <= length - 1.1 * r + 1e-12))
    if n > 1:
        gap = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(n)
        assert gap.min() >= 2.2 * r - 1e-9
    assert pos[:, 2].mean() <= 0.0  # the bed starts in the lower half


def test_drum_mesh_closes_the_bore():
    """The bore is the tube builder's circumscribed polygon (facets tangent to the inner circle), from x = 0 to L,
    and each end cap covers it."""
    from warpdem.geometry import drum as drum_mesh

    d, length, segments = 0.1, 0.05, 32
    v, f = drum_mesh(d, length, segments)
    r_in = 0.5 * d / math.cos(math.pi / segments)
    rho = np.hypot(v[:, 1], v[:, 2])
    ring = np.isclose(rho, r_in, rtol=1e-9)
    assert ring.sum() == 2 * segments
    assert np.allclose(np.sort(np.unique(np.round(v[ring, 0], 12))), [0.0, length])
    for x in (0.0, length):
        cap = ~ring & np.isclose(v[:, 0], x)
        assert np.abs(v[cap, 1]).max() >= r_in and np.abs(v[cap, 2]).max() >= r_in
    assert f.min() == 0 and f.max() == len(v) - 1


def test_metering_counts_active_particles(tmp_path):
    r = _bench(tmp_path, "metering", "--preset", "tiny", "--settle-time", "0.004", "--sim-time", "0.004")
    _check_shared(r, "metering")
    assert r["preset"] == "tiny" and r["worlds"] == 1
    assert 1 <= r["n"] <= r["particle_capacity"]  # active particles, not the reserved slots
    assert r["settle_wall_s"] > 0 and r["build_wall_s"] > 0
    assert r["steps"] == round(0.004 / r["dt"])


def test_metering_reports_mesh_contacts_and_a_profile(tmp_path):
    """The metering benchmark (its CPU run at tiny; the GPU run is the same command with --preset paper --device
    cuda:0) reports sphere-steps/s with the device's mesh bodies in contact, and with --profile the time of every
    hook, of a frame write and of every stage of the step."""
    r = _bench(tmp_path, "metering", "--preset", "tiny", "--settle-time", "0.05", "--sim-time", "0.005",
               "--profile", "3")
    _check_shared(r, "metering")
    assert r["mesh_bodies"] >= 4 and r["mesh_triangles"] > 100  # hopper, housing, wheels, flap, baffle
    assert 0.0 < r["mesh_contacts_per_particle"] < 10.0  # fertilizer rests on the wheel and the housing
    prof = r["profile"]
    assert set(prof["hooks"]) >= {"DeviceFeeder", "LandingRecorder", "sample_gate", "record_torque"}
    for hook in prof["hooks"].values():
        assert hook["calls"] == 1 + round(0.005 / 1e-3) and hook["s"] >= 0.0  # at the start, after each interval
    assert 0.0 < prof["hooks_s"] < r["wall_s"] and prof["steps_s"] > 0.0
    assert prof["frame_write_ms"] > 0.0 and prof["frame_interval_s"] > 0.0
    stages = prof["stages"]
    assert stages["search"]["steps"] == 3 and stages["integrate"]["launches"] == 3
    for name in ("mesh_poses", "mesh_work", "mesh_rebuild", "mesh_contacts", "mesh_finish"):  # timed too
        assert stages[name]["launches"] == 3, sorted(stages)
    timed = [v for k, v in stages.items() if k != "search"]
    assert sum(v["share"] for v in timed) == pytest.approx(1.0)  # exclusive entries: the shares add up
    assert all(v["median_ms_per_launch"] >= 0.0 for v in timed)
    # the triangle lists: a few per particle near the walls, rebuilt for a few particles a step
    assert 0.0 < r["mesh_candidates_per_particle"] <= r["mesh_candidates_max"] <= 64
    assert 0.0 < r["mesh_rebuilds_per_particle_step"] < 1.0 and 0.0 < r["mesh_listed_share"] <= 1.0


def test_active_counter_sums_active_particles_over_steps_on_the_device():
    """Closed form: 3 active particles for 10 steps, then 5 for 4 steps: 50 sphere-steps over 14 steps."""
    from types import SimpleNamespace

    import warp as wp

    from warpdem.tools.bench_scenes import ActiveCounter

    active = wp.zeros(8, dtype=wp.int32, device="cpu")
    sim = SimpleNamespace(state=SimpleNamespace(step_count=100, particle_active=active),
                          model=SimpleNamespace(particle_count=8))
    counter = ActiveCounter("cpu")
    for step, on in ((100, 3), (110, 5), (114, 2)):
        sim.state.step_count = step
        active.assign(np.array([1] * on + [0] * (8 - on), np.int32))
        counter(sim)
    assert counter.sphere_steps() == 3 * 10 + 5 * 4 and counter.steps() == 14 and counter.active_end == 2


def test_softening_table_compares_each_scale_with_the_stiffest_within_seed_noise():
    """Closed form: three seeds a scale; the difference of means against twice the standard error of the
    difference, 2 √(SD²/3 + SD_ref²/3)."""
    from warpdem.tools.bench_scenes import SOFTENING_SCALARS, softening_table

    def summary(flows):
        worlds = [{"seed": seed, "results": {**{k: {"value": 1.0} for k in SOFTENING_SCALARS},
                               "mean_mass_flow_g_per_s": {"value": f}, "cell_masses_g": {"value": [f] * 5}}}
                  for seed, f in enumerate(flows)]
        return {"worlds": worlds, "dt": 1e-5, "simulated_time_s": 1.0, "wall_time_s": 2.0, "device": "cpu",
                "preset": "paper"}

    table = softening_table({1.0: summary([20.0, 22.0, 24.0]), 0.3: summary([21.0, 23.0, 25.0]),
                             0.1: summary([30.0, 31.0, 32.0])})
    assert table["reference_stiffness_scale"] == 1.0
    rows = {r["stiffness_scale"]: r for r in table["rows"]}
    noise = 2 * math.sqrt(4 / 3 + 4 / 3)  # SD 2 in both
    flow = rows[0.3]["against_reference"]["mean_mass_flow_g_per_s"]
    assert flow["difference"] == pytest.approx(1.0) and flow["noise"] == pytest.approx(noise)
    assert flow["within_noise"] and rows[0.3]["agrees"]
    assert not rows[0.1]["agrees"]  # 9 g/s off, noise 2 √(4/3 + 1/3) = 2.58
    assert rows[1.0]["mean_mass_flow_g_per_s"] == {"mean": 22.0, "sd": 2.0, "n": 3}
    assert rows[0.1]["cell_masses_g"]["mean"] == [31.0] * 5
    assert [s["mean_mass_flow_g_per_s"] for s in rows[0.3]["per_seed"]] == [21.0, 23.0, 25.0]
    assert [s["seed"] for s in rows[0.3]["per_seed"]] == [0, 1, 2] and rows[0.3]["failed_seeds"] == []


def test_softening_runs_each_scale_as_a_batch_and_resumes(tmp_path):
    """The command at tiny on the CPU (the GPU run is --preset paper): one batch of seeds per scale, a table and a
    CSV; run again, the finished scales are read back, not run again."""
    work = tmp_path / "work"
    argv = ("softening", "--preset", "tiny", "--stiffness", "0.02", "0.01", "--seeds", "2", "--work", str(work),
            "--set", "sampling_start_s=0.1", "--set", "cell_length_mm=10", "--csv", str(tmp_path / "soft.csv"))
    r = _bench(tmp_path, *argv)
    assert r["benchmark"] == "softening" and r["reference_stiffness_scale"] == 0.02
    assert [row["stiffness_scale"] for row in r["rows"]] == [0.02, 0.01]
    for row in r["rows"]:
        assert row["seeds"] == 2 and row["mean_mass_flow_g_per_s"]["n"] == 2 and len(row["cell_masses_g"]["mean"]) == 5
        assert isinstance(row["agrees"], bool) and row["wall_time_s"] > 0
    assert r["rows"][1]["dt_s"] > r["rows"][0]["dt_s"]  # softer: longer step
    lines = (tmp_path / "soft.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("stiffness_scale,seeds,dt_s,wall_time_s")
    stamp = (work / "stiffness_0.01" / "summary.json").stat().st_mtime_ns
    again = _bench(tmp_path, *argv)
    assert (work / "stiffness_0.01" / "summary.json").stat().st_mtime_ns == stamp
    assert again["rows"] == r["rows"]


def test_batch_is_the_17_row_operating_design(tmp_path):
    r = _bench(tmp_path, "batch", "--preset", "tiny", "--settle-time", "0.002", "--sim-time", "0.002")
    _check_shared(r, "batch")
    assert r["worlds"] == 17 and len(r["rows"]) == 17
    assert r["factors"] == ["working_length_mm", "shaft_speed_rpm", "flap_angle_deg"]
    rows = np.array(r["rows"])
    assert sum(np.allclose(row, rows[r["single_row"]]) for row in rows) == 5  # five centre points
    # tiny turns the shaft at 90 r/min: Table 15's 25/35/45 scaled by 90/35
    assert sorted(set(np.round(rows[:, 1], 6))) == pytest.approx([90 * 25 / 35, 90.0, 90 * 45 / 35])
    assert sorted(set(rows[:, 0])) == [20.0, 30.0, 40.0] and sorted(set(rows[:, 2])) == [-5.0, 0.0, 5.0]
    assert r["batch_wall_s"] == r["wall_s"] and r["single_wall_s"] > 0 and r["single_settle_wall_s"] > 0
    assert r["batch_over_single"] == pytest.approx(r["wall_s"] / r["single_wall_s"])
    assert r["n"] > r["single_n"]  # 17 worlds hold more active particles than one


def _args(*argv):
    from warpdem.cli import bench

    parser = argparse.ArgumentParser()
    bench.register(parser)
    return parser.parse_args(list(argv) + ["--device", "cpu"])


@pytest.mark.parametrize("argv, flag", [
    (("drum", "--rpm", "-1"), "--rpm"),
    (("drum", "--rpm", "1000"), "--rpm"),
    (("drum", "--n", "10", "20"), "--n"),
    (("drum", "--settle-time", "-0.1"), "--settle-time"),
    (("metering", "--sim-time", "0"), "--sim-time"),
    (("metering", "--preset", "huge"), "--preset"),
    (("batch", "--sim-time", "nan"), "--sim-time"),
])
def test_bad_flags_name_the_flag(argv, flag):
    from warpdem.cli import bench

    with pytest.raises(ParameterError) as err:
        bench.run(_args(*argv))
    assert err.value.field == flag


def test_settle_counts_sphere_contacts_like_the_peers_and_times_cpu_seconds(tmp_path):
    """``bench settle`` reports the sphere–sphere contacts per sphere the way LIGGGHTS' contact/atom counts
    them (each contact at both spheres, walls left out: the brute-force count over all pairs) and, on the CPU,
    the process CPU time of the timed steps (the per-CPU-second rate the peers report)."""
    from warpdem.engine.solver import Solver
    from warpdem.tools.bench import build_settle, sphere_contacts_per_particle

    model, state = build_settle(300, "cpu", jitter=0.05)
    Solver(model, state, dt=1e-5, impact_speed=2.0).step(2500)
    q, r = state.particle_q.numpy(), model.particle_radius.numpy()
    d = np.linalg.norm(q[:, None] - q[None, :], axis=-1)
    touching = (d < r[:, None] + r[None, :]) & ~np.eye(len(q), dtype=bool)
    assert touching.sum() > 100  # the lowest layers have landed
    assert sphere_contacts_per_particle(model, state) == pytest.approx(touching.sum() / len(q))
    r = _bench(tmp_path, "settle", "--n", "64", "--steps", "20", "--settle-time", "0.002")
    assert 0 < r["cpu_s"] and r["sphere_steps_per_cpu_s"] == pytest.approx(64 * 20 / r["cpu_s"])
    assert 0.0 <= r["sphere_contacts_per_particle"] <= r["contacts_per_particle"]
