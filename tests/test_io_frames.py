"""warpdem.io.frames, vtk, geometry and tables: VTP/PVD frames, npz and CSV. Checks exact round trips, the pose
transform of body meshes against the axis-angle rotation formula, and that pyvista (VTK's own XML reader) opens
the frames with every field."""

import math

import numpy as np
import pytest

from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.io import frames as io, geometry, tables, vtk
from warpdem.errors import ParameterError, WarpDEMError


def _cube():
    """Unit cube [0, 1]^3 as 8 vertices [m] and 12 outward triangles."""
    v = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=np.float64)
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


def _particles(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return dict(
        position=rng.uniform(-0.05, 0.05, (n, 3)).astype(np.float32),
        velocity=rng.normal(0.0, 1.0, (n, 3)).astype(np.float32),
        radius=rng.uniform(1e-3, 2e-3, n).astype(np.float32),
        material_id=rng.integers(0, 3, n),
        world_id=rng.integers(0, 2, n),
        particle_id=np.arange(100, 100 + n),
    )


@pytest.mark.parametrize("encoding", vtk.ENCODINGS)
def test_particles_round_trip_exact(tmp_path, encoding):
    p = _particles()
    omega = np.random.default_rng(1).normal(size=(40, 3))
    path = io.write_particles_vtp(tmp_path / "p.vtp", time=0.125, extra={"angular_velocity": omega},
                                  encoding=encoding, **p)
    back = vtk.read_vtp(path)
    np.testing.assert_array_equal(back.points, p["position"])
    assert back.points.dtype == np.float32
    np.testing.assert_array_equal(back.point_data["velocity"], p["velocity"])
    np.testing.assert_array_equal(back.point_data["radius"], p["radius"])
    np.testing.assert_array_equal(back.point_data["material_id"], p["material_id"])
    np.testing.assert_array_equal(back.point_data["world_id"], p["world_id"])
    np.testing.assert_array_equal(back.point_data["particle_id"], p["particle_id"])
    np.testing.assert_array_equal(back.point_data["angular_velocity"], omega)
    # speed = |v| (Euclidean norm), to float32 rounding
    np.testing.assert_allclose(back.point_data["speed"], np.linalg.norm(p["velocity"], axis=1), rtol=1e-6)
    assert back.time == 0.125


def test_speed_is_norm_of_velocity(tmp_path):
    # 3-4-5 triangle: |(3, 4, 0)| = 5, |(0, 0, -2)| = 2
    path = io.write_particles_vtp(tmp_path / "p.vtp", [[0, 0, 0], [1, 0, 0]], [[3.0, 4.0, 0.0], [0, 0, -2.0]],
                                  [1e-3, 1e-3])
    np.testing.assert_array_equal(vtk.read_vtp(path).point_data["speed"], [5.0, 2.0])


def test_quaternion_matches_axis_angle_formula():
    # Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2 for unit axis k; quaternion (k sin(a/2), cos(a/2))
    rng = np.random.default_rng(2)
    for _ in range(5):
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        a = rng.uniform(-math.pi, math.pi)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        expected = np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx
        q = np.r_[k * math.sin(a / 2), math.cos(a / 2)] * 3.0  # not normalised on purpose
        np.testing.assert_allclose(quaternion_to_matrix(q), expected, atol=1e-12)
    with pytest.raises(ParameterError, match="quaternion"):
        quaternion_to_matrix([0, 0, 0, 0])


@pytest.mark.parametrize("encoding", vtk.ENCODINGS)
def test_bodies_posed_into_world(tmp_path, encoding):
    v, t = _cube()
    s = math.sqrt(0.5)
    wheel = geometry.BodyMesh("fluted_wheel", v, t, position=[0.1, 0.2, 0.3], quaternion=[0, 0, s, s], world_id=1,
                        axis=[0, 0, 1], fields={"torque": [0.0, 0.0, 0.5], "angle": 1.5})
    plate = geometry.BodyMesh("plate", v * 2.0, t, fields={"torque": [0.0, 0.0, 0.0], "angle": 0.0})
    back = vtk.read_vtp(geometry.write_bodies_vtp(tmp_path / "b.vtp", [wheel, plate], time=2.0, encoding=encoding))
    # 90 deg about z: (x, y, z) -> (-y, x, z), then translated
    expected = np.c_[-v[:, 1], v[:, 0], v[:, 2]] + [0.1, 0.2, 0.3]
    np.testing.assert_allclose(back.points[:8], expected, atol=1e-12)
    np.testing.assert_allclose(back.points[8:], v * 2.0)
    np.testing.assert_array_equal(back.triangles, np.r_[t, t + 8])
    np.testing.assert_array_equal(back.cell_data["body_id"], [0] * 12 + [1] * 12)
    np.testing.assert_array_equal(back.cell_data["world_id"], [1] * 12 + [0] * 12)
    assert back.field_data["body_name"] == ["fluted_wheel", "plate"]
    np.testing.assert_array_equal(back.field_data["body_world_id"], [1, 0])
    np.testing.assert_array_equal(back.field_data["body_axis"], [[0, 0, 1], [0, 0, 0]])
    np.testing.assert_array_equal(back.field_data["body_torque"], [[0, 0, 0.5], [0, 0, 0]])
    np.testing.assert_array_equal(back.field_data["body_angle"], [1.5, 0.0])
    assert back.time == 2.0


def test_frame_writer_series(tmp_path):
    writer = io.FrameWriter(tmp_path)
    v, t = _cube()
    for i in range(3):
        p = _particles(seed=i)
        writer.write(0.1 * i, bodies=[geometry.BodyMesh("box", v, t)], **p)
    frames = io.open_frames(tmp_path)
    assert len(frames) == 3
    assert [round(e[0], 12) for e in frames.particles] == [0.0, 0.1, 0.2]
    assert frames.index("last") == 2 and frames.index(-3) == 0 and frames.index("1") == 1
    np.testing.assert_array_equal(frames.read_particles(1).points, _particles(seed=1)["position"])
    assert frames.read_bodies("last").triangles.shape == (12, 3)
    with pytest.raises(ParameterError, match="frame"):
        frames.index(3)
    with pytest.raises(ParameterError, match="frame"):
        frames.index("first")
    with pytest.raises(ParameterError, match="time"):
        writer.write(0.05, **_particles())


def test_bad_input_names_the_field(tmp_path):
    p = _particles()
    with pytest.raises(ParameterError, match="velocity"):
        io.write_particles_vtp(tmp_path / "x.vtp", p["position"], p["velocity"][:5], p["radius"])
    with pytest.raises(ParameterError, match="encoding"):
        io.write_particles_vtp(tmp_path / "x.vtp", p["position"], p["velocity"], p["radius"], encoding="zip")
    with pytest.raises(ParameterError, match="triangles"):
        vtk.write_vtp(tmp_path / "x.vtp", np.zeros((3, 3)), triangles=[[0, 1, 5]])
    with pytest.raises(ParameterError, match="extra.speed"):
        io.write_particles_vtp(tmp_path / "x.vtp", p["position"], p["velocity"], p["radius"],
                               extra={"speed": p["radius"]})
    with pytest.raises(WarpDEMError, match="particles.pvd"):
        io.open_frames(tmp_path)


def test_csv_and_npz_round_trip(tmp_path):
    time = np.linspace(0.0, 1.0, 7) / 3.0
    mass = np.arange(7) * 0.1
    back = tables.read_csv(tables.write_csv(tmp_path / "t.csv", {"time_s": time, "mass_g": mass, "cell": list("abcdefg")}))
    np.testing.assert_array_equal(back["time_s"], time)  # repr precision: exact
    np.testing.assert_array_equal(back["mass_g"], mass)
    assert list(back["cell"]) == list("abcdefg")
    with pytest.raises(ParameterError, match="columns"):
        tables.write_csv(tmp_path / "u.csv", {"a": [1, 2], "b": [1]})
    p = _particles()
    arrays = io.read_frame_npz(io.write_frame_npz(tmp_path / "f.npz", 0.5, **p))
    assert float(arrays["time"]) == 0.5
    np.testing.assert_array_equal(arrays["velocity"], p["velocity"])


@pytest.mark.parametrize("encoding", vtk.ENCODINGS)
def test_pyvista_opens_frames_with_all_fields(tmp_path, encoding):
    pv = pytest.importorskip("pyvista")
    writer = io.FrameWriter(tmp_path, encoding=encoding)
    v, t = _cube()
    p = _particles()
    for i in range(2):
        writer.write(0.5 * i, bodies=[geometry.BodyMesh("fluted_wheel", v, t, axis=[1, 0, 0], fields={"torque": [1, 2, 3]})],
                     extra={"temperature": np.full(40, 293.0)}, **p)
    mesh = pv.read(tmp_path / "frames" / "particles_000001.vtp")
    assert mesh.n_points == 40 and mesh.n_cells == 40  # one vertex cell per particle
    for name in ("velocity", "speed", "radius", "material_id", "world_id", "particle_id", "temperature"):
        assert name in mesh.point_data, name
    np.testing.assert_array_equal(mesh.points, p["position"])
    np.testing.assert_array_equal(mesh.point_data["particle_id"], p["particle_id"])
    np.testing.assert_allclose(mesh.point_data["speed"], np.linalg.norm(p["velocity"], axis=1), rtol=1e-6)
    assert float(mesh.field_data["TimeValue"][0]) == 0.5
    bodies = pv.read(tmp_path / "frames" / "bodies_000000.vtp")
    assert bodies.n_cells == 12 and bodies.is_all_triangles
    assert list(bodies.field_data["body_name"]) == ["fluted_wheel"]
    np.testing.assert_array_equal(bodies.field_data["body_torque"], [[1, 2, 3]])
    np.testing.assert_array_equal(bodies.cell_data["body_id"], np.zeros(12))
    reader = pv.get_reader(tmp_path / "frames" / "particles.pvd")
    assert list(reader.time_values) == [0.0, 0.5]
