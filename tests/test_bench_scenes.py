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
    from warpdem.bench_scenes import DRUM_RADIUS, drum_layout, drum_size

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
    from warpdem.bench_scenes import drum_mesh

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
    from warpdem import bench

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
    from warpdem import bench

    with pytest.raises(ParameterError) as err:
        bench.run(_args(*argv))
    assert err.value.field == flag
