"""warpdem.io.render and ``warpdem render``: on synthetic frames (random particles in a box housing around a
cylinder named fluted_wheel) check the section geometry against closed forms, the trajectory against the known
motion, and that the headless renders are non-blank, coloured by the speed colour map, carry the colour bar,
and that the movie has one picture per frame."""

import argparse
import math

import numpy as np
import pytest

from warpdem.cli import render as render_cli
from warpdem.io import frames as io, geometry, render, tables, vtk
from warpdem.errors import ParameterError, WarpDEMError

FRAME_COUNT = 4
PARTICLE_COUNT = 600
STEP = np.array([0.0, 0.0, -0.01])  # displacement of every particle per frame [m]
FRAME_DT = 0.1  # [s]


def _cylinder(radius, length, segments=24, grooves=0):
    """Closed prism along x centred at 0 [m]; with ``grooves`` the rim is fluted (every other vertex pulled in)."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    r = np.full(segments, radius)
    if grooves:
        r = radius * (1.0 - 0.3 * (np.cos(grooves * a) > 0.5))
    ring = np.c_[np.cos(a) * r, np.sin(a) * r]
    v = np.r_[np.c_[np.full(segments, -length / 2), ring], np.c_[np.full(segments, length / 2), ring],
              [[-length / 2, 0, 0], [length / 2, 0, 0]]]
    t = []
    for i in range(segments):
        j = (i + 1) % segments
        t += [[i, j, segments + i], [j, segments + j, segments + i], [2 * segments, j, i],
              [2 * segments + 1, segments + i, segments + j]]
    return v, np.array(t)


def _box(half):
    v = np.array([[x, y, z] for z in (-half, half) for y in (-half, half) for x in (-half, half)])
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


def _rotation_x(angle):
    return [math.sin(angle / 2), 0.0, 0.0, math.cos(angle / 2)]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """Synthetic run: particles fall by STEP per frame; speed grows linearly with height (0 .. 1.2 m/s)."""
    d = tmp_path_factory.mktemp("run")
    rng = np.random.default_rng(0)
    start = rng.uniform(-0.05, 0.05, (PARTICLE_COUNT, 3))
    radius = rng.uniform(1e-3, 2e-3, PARTICLE_COUNT)
    writer = io.FrameWriter(d)
    box_v, box_t = _box(0.06)
    wheel_v, wheel_t = _cylinder(0.019, 0.03)
    for f in range(FRAME_COUNT):
        pos = start + f * STEP
        speed = (start[:, 2] + 0.05) * 12.0
        vel = np.c_[np.zeros(PARTICLE_COUNT), np.zeros(PARTICLE_COUNT), -speed]
        writer.write(FRAME_DT * f, pos.astype(np.float32), vel.astype(np.float32), radius.astype(np.float32),
                     particle_id=np.arange(PARTICLE_COUNT) + 1000,
                     bodies=[geometry.BodyMesh("housing", box_v, box_t),
                             geometry.BodyMesh("fluted_wheel", wheel_v, wheel_t, quaternion=_rotation_x(0.4 * f))])
    return d


# ---------------------------------------------------------------------------------------------------- geometry


def _random_rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("grooves", [0, 6])
def test_symmetry_axis_of_rotated_wheel(grooves):
    # Inscribed D = 38 mm, L = 30 mm (the study's centre point): nearly isotropic, yet the axis is recovered.
    v, t = _cylinder(0.019, 0.030, segments=72, grooves=grooves)
    for seed in range(3):
        rot = _random_rotation(seed)
        axis = render.symmetry_axis(v @ rot.T + [0.1, -0.2, 0.3], t)
        assert abs(axis @ rot[:, 0]) > 1.0 - 1e-9


def test_wheel_section_plane(run_dir):
    frames = io.open_frames(run_dir)
    origin, normal = render.wheel_section_plane(frames.read_bodies(2))
    # Rotating the cylinder about its own axis (x) keeps its centre at 0 and its axis along x.
    np.testing.assert_allclose(origin, 0.0, atol=1e-12)
    np.testing.assert_allclose(abs(normal @ [1.0, 0.0, 0.0]), 1.0, atol=1e-9)
    with pytest.raises(ParameterError, match="section body"):
        render.wheel_section_plane(frames.read_bodies(0), name="hopper")


def test_wheel_section_plane_uses_body_axis(tmp_path):
    v, t = _cylinder(0.02, 0.03)
    axis = np.array([0.0, 0.6, 0.8])
    # Named as the metering geometry names it ("wheel"), next to a blocking wheel that must not be chosen.
    bodies = [geometry.BodyMesh("blocking_wheel", v, t, axis=[1, 0, 0]),
              geometry.BodyMesh("wheel", v, t, position=[1, 2, 3], axis=axis)]
    frame = vtk.read_vtp(geometry.write_bodies_vtp(tmp_path / "b.vtp", bodies))
    origin, normal = render.wheel_section_plane(frame)
    np.testing.assert_allclose(origin, [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(normal, axis)
    origin, normal = render.wheel_section_plane(frame, name="blocking")
    np.testing.assert_allclose(origin, 0.0, atol=1e-12)
    np.testing.assert_allclose(normal, [1, 0, 0])


def test_behind_plane():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [-1, 5, 5], [0.5, 0, 0]])
    np.testing.assert_array_equal(render.behind_plane(pts, [0.5, 0, 0], [2, 0, 0]), [True, False, True, True])
    with pytest.raises(ParameterError, match="section normal"):
        render.behind_plane(pts, [0, 0, 0], [0, 0, 0])


def test_trajectory_follows_known_motion(run_dir):
    traj = render.particle_trajectory(run_dir, 1007)
    start = io.open_frames(run_dir).read_particles(0).points[7].astype(np.float64)
    np.testing.assert_allclose(traj.time, FRAME_DT * np.arange(FRAME_COUNT))
    np.testing.assert_allclose(traj.position, start + np.outer(np.arange(FRAME_COUNT), STEP), atol=1e-7)
    assert traj.path_length == pytest.approx((FRAME_COUNT - 1) * np.linalg.norm(STEP), rel=1e-5)
    with pytest.raises(ParameterError, match="particle_id"):
        render.particle_trajectory(run_dir, 7)  # ids start at 1000


def test_trajectory_skips_frames_without_the_particle(tmp_path):
    writer = io.FrameWriter(tmp_path)
    for f in range(4):
        ids = [1, 2] if f >= 2 else [1]  # particle 2 is generated at frame 2
        n = len(ids)
        writer.write(f * 0.5, np.full((n, 3), float(f)), np.full((n, 3), 1.0), np.full(n, 1e-3), particle_id=ids)
    traj = render.particle_trajectory(tmp_path, 2)
    np.testing.assert_array_equal(traj.time, [1.0, 1.5])
    np.testing.assert_allclose(traj.speed, math.sqrt(3.0), rtol=1e-6)


def test_parse_section():
    assert render_cli.parse_section(None) is None
    assert render_cli.parse_section([]) == "wheel"
    assert render_cli.parse_section(["blocking_wheel"]) == "blocking_wheel"
    assert render_cli.parse_section(["0,0,0.1", "1,0,0"]) == ([0, 0, 0.1], [1, 0, 0])
    assert render_cli.parse_section("-0.1 0 0 0 1 0".split()) == ([-0.1, 0, 0], [0, 1, 0])
    with pytest.raises(ParameterError, match="section ORIGIN"):
        render_cli.parse_section(["0,0", "1,0,0"])


# ---------------------------------------------------------------------------------------------------- images


def _image(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255.0


def _hue_classes(img):
    """Pixel counts of saturated colours by hue band: blue, cyan, green-yellow, orange-red (jet's range)."""
    from matplotlib.colors import rgb_to_hsv

    hsv = rgb_to_hsv(img.reshape(-1, 3))
    vivid = (hsv[:, 1] > 0.5) & (hsv[:, 2] > 0.3)
    h = hsv[vivid, 0]
    return {"blue": int(((h > 0.58) & (h < 0.72)).sum()), "cyan": int(((h > 0.45) & (h < 0.55)).sum()),
            "green-yellow": int(((h > 0.14) & (h < 0.36)).sum()), "red": int(((h < 0.08) | (h > 0.95)).sum())}


def test_frame_render_coloured_by_speed_with_bar(run_dir):
    pytest.importorskip("pyvista")
    path = render.render_frame(run_dir, frame="last")
    assert path == run_dir / "renders" / f"frame_{FRAME_COUNT - 1:06d}.png"
    img = _image(path)
    assert img.shape == (render.WINDOW_SIZE[1], render.WINDOW_SIZE[0], 3)
    assert img.std() > 0.05  # not blank
    classes = _hue_classes(img)
    assert all(count > 200 for count in classes.values()), classes
    # The colour bar: a column through it runs blue (bottom) to red (top); without the bar it does not.
    no_bar = _image(render.render_frame(run_dir, frame="last", out=run_dir / "no_bar.png", scalar_bar=False))
    from matplotlib.colors import rgb_to_hsv

    h, w = img.shape[:2]
    x = int((render.SCALAR_BAR_ARGS["position_x"] + 0.02) * w)
    y_top = int((1.0 - render.SCALAR_BAR_ARGS["position_y"] - render.SCALAR_BAR_ARGS["height"] + 0.05) * h)
    y_bottom = int((1.0 - render.SCALAR_BAR_ARGS["position_y"] - 0.05) * h)
    bar = rgb_to_hsv(img[y_top:y_bottom, x])
    assert np.all(bar[:, 1] > 0.5), "colour bar column not saturated"
    assert bar[-1, 0] == pytest.approx(0.667, abs=0.05) and (bar[0, 0] < 0.05 or bar[0, 0] > 0.95)
    assert np.mean(rgb_to_hsv(no_bar[y_top:y_bottom, x])[:, 1] > 0.5) < 0.1


def test_section_render(run_dir):
    pytest.importorskip("pyvista")
    path = render.render_frame(run_dir, frame=1, section="wheel")
    assert path.name == "section_000001.png"
    img = _image(path)
    assert img.std() > 0.05
    assert sum(c > 100 for c in _hue_classes(img).values()) >= 3
    assert (img.max(axis=2) < 0.15).sum() > 500  # the black outline of the cut bodies
    custom = _image(render.render_frame(run_dir, frame=1, section=([0, 0, 0], [0, 0, 1]), out=run_dir / "z.png"))
    assert np.abs(custom - img).mean() > 0.01  # another plane, another picture


def test_trajectory_render(run_dir):
    pytest.importorskip("pyvista")
    pytest.importorskip("matplotlib")
    paths = render.render_trajectory(run_dir, 1010)
    for key in ("path", "speed", "csv"):
        assert paths[key].is_file(), key
    assert _image(paths["path"]).std() > 0.05
    assert _image(paths["speed"]).std() > 0.05
    table = tables.read_csv(paths["csv"])
    np.testing.assert_allclose(table["time_s"], FRAME_DT * np.arange(FRAME_COUNT))


@pytest.mark.parametrize("fmt", ["gif", "mp4"])
def test_movie_has_a_picture_per_frame(run_dir, fmt):
    pytest.importorskip("pyvista")
    if fmt == "mp4":
        pytest.importorskip("imageio_ffmpeg")
        import imageio.v3 as iio

        path = render.render_movie(run_dir, fmt="mp4", out=run_dir / "renders" / "m.mp4")
        pictures = iio.imread(path)
    else:
        from PIL import Image, ImageSequence

        path = render.render_movie(run_dir, fmt="gif", out=run_dir / "renders" / "m.gif")
        pictures = np.array([np.asarray(p.convert("RGB")) for p in ImageSequence.Iterator(Image.open(path))])
    assert pictures.shape[0] == FRAME_COUNT
    assert pictures.std() > 10
    assert np.abs(pictures[0].astype(float) - pictures[-1]).mean() > 0.5  # the particles moved


def test_cli_writes_renders(run_dir, capsys):
    pytest.importorskip("pyvista")
    parser = argparse.ArgumentParser()
    render_cli.register(parser)
    args = parser.parse_args([str(run_dir), "--frame", "0", "--section", "--trajectory", "1003", "--movie",
                              "--movie-format", "gif", "--every", "2"])
    assert render_cli.run(args) == 0
    printed = capsys.readouterr().out.split()
    names = {p.rsplit("/", 1)[-1] for p in printed}
    assert {"frame_000000.png", "section_000000.png", "trajectory_1003.png", "trajectory_1003_speed.png",
            "trajectory_1003.csv", "movie.gif"} <= names
    for p in printed:
        assert (run_dir / "renders" / p.rsplit("/", 1)[-1]).is_file()
    with pytest.raises(ParameterError, match="frame"):
        render_cli.run(parser.parse_args([str(run_dir), "--frame", "9"]))
    with pytest.raises(WarpDEMError, match="frames"):
        render_cli.run(parser.parse_args([str(run_dir / "renders")]))


def test_bad_movie_arguments(run_dir):
    with pytest.raises(ParameterError, match="fmt"):
        render.render_movie(run_dir, fmt="avi")
    with pytest.raises(ParameterError, match="fps"):
        render.render_movie(run_dir, fps=0)
    with pytest.raises(ParameterError, match="every"):
        render.render_movie(run_dir, every=0)


def test_headless_window_probe(monkeypatch):
    pytest.importorskip("pyvista")
    assert render.headless_window().endswith("RenderWindow")
    # A probe that fails names the packages to install instead of crashing the process.
    monkeypatch.setattr(render, "_window_class", None)
    monkeypatch.setattr(render, "_PROBE", "raise SystemExit(3)")
    with pytest.raises(WarpDEMError, match="apt-get install"):
        render.headless_window()


def test_particles_drawn_at_their_radius():
    # Parallel projection, view height 2 * parallel_scale = 0.1 m over 400 px: a sphere of radius 10 mm spans
    # 0.02 / 0.1 * 400 = 80 px, one of 5 mm spans 40 px.
    pytest.importorskip("pyvista")
    pv = render._pyvista()
    particles = vtk.PolyData(np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]]),
                            {"radius": np.array([0.01, 0.005]), "speed": np.array([0.0, 1.0])}, {}, {},
                            np.zeros((0, 3)))
    plotter = render._plotter(pv, (400, 400))
    try:
        render._draw(plotter, pv, particles, None, (0.0, 1.0), None, False)
        plotter.enable_parallel_projection()
        plotter.camera_position = [(0, 0, 1), (0, 0, 0), (0, 1, 0)]
        plotter.camera.parallel_scale = 0.05
        img = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    drawn = img.min(axis=2) < 200
    for columns, diameter in ((slice(0, 200), 80), (slice(200, 400), 40)):
        rows = np.flatnonzero(drawn[:, columns].any(axis=1))
        assert rows.max() - rows.min() + 1 == pytest.approx(diameter, abs=2)
