"""Off-screen pictures of a run directory (layout in :mod:`warpdem.io.run_folder`): particles as spheres coloured by
speed with a colour bar, bodies translucent; a cut-away section through the fluted wheel (the study's Fig. 14); the
trajectory of one particle coloured by speed with its speed over time (Fig. 15); an MP4 (or GIF) of the series.

pyvista and matplotlib are imported inside the functions. Rendering is headless: with no X display VTK is asked
for its EGL window (Mesa's software driver works without a GPU), else its OSMesa window (:func:`headless_window`).
Every output goes to ``DIR/renders/``.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warpdem.errors import ParameterError, WarpDEMError, check_range
from warpdem.io.frames import Frames, open_frames, series_top_speed
from warpdem.io.run_folder import RENDERS_DIR
from warpdem.io.tables import write_csv
from warpdem.io.vtk import PolyData, read_vtp

SPEED_BAR_TITLE = "speed [m/s]"
COLORMAP = "jet"  # EDEM's default velocity scale runs blue (slow) to red (fast)
BODY_OPACITY = 0.3
BODY_COLOR = "lightgray"
WINDOW_SIZE = (1280, 960)
MOVIE_WINDOW_SIZE = (960, 720)  # multiples of 16, what H.264 encoders want
# Colour bar placement in normalised viewport coordinates (right edge, vertical).
SCALAR_BAR_ARGS = dict(vertical=True, position_x=0.86, position_y=0.1, width=0.1, height=0.8, color="black",
                       title_font_size=20, label_font_size=16, n_labels=5, fmt="%.3g")
# "%.3g": ticks read 0, 0.001, 0.002 ... on a slow series as well as 0, 0.5, 1 ... on a fast one
WHEEL_NAMES = ("fluted_wheel", "wheel")  # body names tried, in order, for the default section
# Debian bookworm packages for the vtk wheel's headless windows: EGL (libEGL + Mesa's EGL and software driver)
# and OSMesa as the fallback; checked on a machine with libX11/libGL/libEGL masked.
HEADLESS_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"


_PROBE = (
    "import pyvista as pv\n"
    "p = pv.Plotter(off_screen=True, window_size=[64, 48])\n"
    "p.add_mesh(pv.Sphere())\n"
    "img = p.screenshot(return_img=True)\n"
    "assert img.std() > 0, 'blank probe image'\n"
    "print(p.render_window.GetClassName())\n"
)
_window_class: str | None = None


def headless_window() -> str:
    """Name of the VTK render window that works here (e.g. ``vtkEGLRenderWindow``), found once per process.

    With no X display, VTK is pointed at EGL, else at OSMesa. The probe renders in a child process because
    VTK crashes the process (segmentation fault) instead of raising when no OpenGL library can be loaded.
    """
    global _window_class
    if _window_class is not None:
        return _window_class
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        candidates = [os.environ.get("VTK_DEFAULT_OPENGL_WINDOW")]  # VTK's own choice
    elif os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"):
        candidates = [os.environ["VTK_DEFAULT_OPENGL_WINDOW"]]
    else:
        candidates = ["vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow"]
    errors = []
    for window in candidates:
        env = dict(os.environ)
        if window:
            env["VTK_DEFAULT_OPENGL_WINDOW"] = window
        probe = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
        if probe.returncode == 0:
            if window:
                os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = window
            _window_class = probe.stdout.strip().splitlines()[-1]
            return _window_class
        errors.append(f"{window or 'default window'}: exit {probe.returncode}: {probe.stderr.strip()[-300:]}")
    raise WarpDEMError("no off-screen OpenGL context could be made (" + "; ".join(errors) + "); on Debian "
                       f"install: apt-get install -y --no-install-recommends {HEADLESS_PACKAGES}")


def _pyvista():
    """Import pyvista for off-screen rendering (after :func:`headless_window` chose a working window)."""
    try:
        import pyvista as pv
    except ImportError as err:
        raise WarpDEMError(f"rendering needs pyvista ({err}); install with: pip install 'warpdem[render]'") from None
    headless_window()
    pv.OFF_SCREEN = True
    return pv


def _plotter(pv, window_size):
    try:
        plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    except Exception as err:  # VTK raises plain RuntimeError when no OpenGL context can be made
        raise WarpDEMError(f"no off-screen OpenGL context ({err}); on Debian install: apt-get install -y "
                           f"{HEADLESS_PACKAGES}") from None
    plotter.set_background("white")
    return plotter


# --------------------------------------------------------------------------------------------------------------
# Geometry helpers (NumPy)
# --------------------------------------------------------------------------------------------------------------


def _unit(field: str, vector) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(v) if v.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm == 0.0:
        raise ParameterError(field, np.asarray(vector).tolist(), "a finite non-zero 3-vector")
    return v / norm


def symmetry_axis(vertices, triangles) -> np.ndarray:
    """Unit symmetry axis, shape (3,), of a closed triangle mesh with rotational symmetry (cylinder, fluted wheel).

    The area-weighted second moment of the surface about its centroid has two equal eigenvalues for any body
    with three-fold or higher rotational symmetry; the axis is the eigenvector whose eigenvalue stands apart
    from the other two. Vertices [m] shape (v, 3), triangles shape (m, 3).
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0.0:
        raise WarpDEMError("symmetry axis of a mesh with zero area")
    centre = (a + b + c) / 3.0
    mean = (area[:, None] * centre).sum(0) / area.sum()
    # Second moment of each triangle about the mean (exact for a linear triangle: vertices and centroid rule).
    moment = np.zeros((3, 3))
    for p in (a, b, c):
        d = p - mean
        moment += np.einsum("i,ij,ik->jk", area, d, d) / 12.0
    d = centre - mean
    moment += np.einsum("i,ij,ik->jk", area, d, d) * 0.75
    values, vectors = np.linalg.eigh(moment)
    # The odd one out: compare each eigenvalue with the mean of the other two.
    apart = [abs(values[i] - 0.5 * (values.sum() - values[i])) for i in range(3)]
    return vectors[:, int(np.argmax(apart))]


def wheel_section_plane(bodies: PolyData, name: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mid-plane of the wheel: (origin [m] shape (3,), unit normal shape (3,)) from a bodies frame.

    The body is ``name`` (else the first whose name contains it); by default the first of :data:`WHEEL_NAMES`
    present (so not the blocking wheel); the origin is the centre of
    its bounding box and the normal its rotation axis (``body_axis``, else :func:`symmetry_axis`), so the plane
    cuts the grooves across as in the study's Fig. 14.
    """
    names = list(bodies.field_data.get("body_name", []))
    if name is None:
        matches = [names.index(n) for n in WHEEL_NAMES if n in names]
    else:
        matches = [i for i, n in enumerate(names) if n == name] or [i for i, n in enumerate(names) if name in n]
    if not matches:
        raise ParameterError("section body", name or " or ".join(WHEEL_NAMES),
                             f"one of the bodies {names}" if names else
                             "a run with bodies (or give the section as ORIGIN NORMAL)")
    k = matches[0]
    cells = np.asarray(bodies.cell_data["body_id"]) == k
    tri = bodies.triangles[cells]
    used = np.unique(tri)
    pts = bodies.points[used].astype(np.float64)
    origin = 0.5 * (pts.min(0) + pts.max(0))
    axis = np.asarray(bodies.field_data.get("body_axis", np.zeros((len(names), 3))), dtype=np.float64)[k]
    if np.linalg.norm(axis) > 0.0:
        return origin, axis / np.linalg.norm(axis)
    remap = np.full(bodies.points.shape[0], -1)
    remap[used] = np.arange(used.size)
    return origin, symmetry_axis(pts, remap[tri])


def behind_plane(points, origin, normal) -> np.ndarray:
    """Mask, shape (n,), of the points [m] (n, 3) on the far side of the plane, (x - origin) . normal <= 0."""
    n = _unit("section normal", normal)
    return (np.asarray(points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) @ n <= 0.0


def _view_up(direction) -> np.ndarray:
    """A unit vector perpendicular to ``direction``, as close to +z (up) as possible."""
    d = _unit("view direction", direction)
    for up in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])):
        u = up - (up @ d) * d
        if np.linalg.norm(u) > 1e-6:
            return u / np.linalg.norm(u)
    raise AssertionError("unreachable: z and y cannot both be parallel to one direction")


# --------------------------------------------------------------------------------------------------------------
# Drawing
# --------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Section:
    """A cut-away: keep what lies behind the plane through ``origin`` [m] with unit ``normal`` (camera side)."""

    origin: np.ndarray
    normal: np.ndarray


def _particle_cloud(pv, particles: PolyData, keep=None):
    """Particle centres with ``radius`` [m] and ``speed`` [m/s] point arrays, or None when no particle is kept."""
    points = particles.points.astype(np.float64)
    radius = np.asarray(particles.point_data["radius"], dtype=np.float64)
    speed = np.asarray(particles.point_data["speed"], dtype=np.float64)
    if keep is not None:
        points, radius, speed = points[keep], radius[keep], speed[keep]
    if points.shape[0] == 0:
        return None
    cloud = pv.PolyData(points)
    cloud["radius"] = radius
    cloud["speed"] = speed
    return cloud


def _add_particles(plotter, cloud, clim, scalar_bar: bool) -> None:
    """Particles as shaded sphere impostors of their own radius (VTK's point-Gaussian mapper with the radius as
    scale array): one point per particle, so 10^5 particles render in seconds in software, where triangulated
    glyph spheres take tens of seconds."""
    actor = plotter.add_mesh(cloud, scalars="speed", cmap=COLORMAP, clim=clim, name="particles",
                             style="points_gaussian", render_points_as_spheres=True, emissive=False,
                             show_scalar_bar=scalar_bar,
                             scalar_bar_args=dict(title=SPEED_BAR_TITLE, **SCALAR_BAR_ARGS))
    actor.mapper.scale_array = "radius"
    actor.mapper.scale_factor = 1.0  # splat radius = particle radius [m]


def _body_mesh(pv, bodies: PolyData | None):
    if bodies is None or bodies.triangles.shape[0] == 0:
        return None
    return pv.PolyData.from_regular_faces(bodies.points.astype(np.float64), bodies.triangles)


def _draw(plotter, pv, particles, bodies, clim, section: Section | None, scalar_bar: bool) -> None:
    """Add (or replace, by actor name) the particles, bodies and colour bar of one frame."""
    keep = None if section is None else behind_plane(particles.points, section.origin, section.normal)
    cloud = _particle_cloud(pv, particles, keep)
    if cloud is not None:
        _add_particles(plotter, cloud, clim, scalar_bar)
    else:
        plotter.remove_actor("particles")
    mesh = _body_mesh(pv, bodies)
    if mesh is None:
        return
    if section is not None:
        outline = mesh.slice(normal=section.normal, origin=section.origin)
        mesh = mesh.clip(normal=section.normal, origin=section.origin, invert=True)
        if outline.n_points:
            plotter.add_mesh(outline, color="black", line_width=3, name="section_outline")
    if mesh.n_points:
        plotter.add_mesh(mesh, color=BODY_COLOR, opacity=BODY_OPACITY, name="bodies", smooth_shading=False)


def _set_camera(plotter, section: Section | None, bounds) -> None:
    if section is None:
        plotter.view_isometric()
        plotter.reset_camera(bounds=bounds)
        return
    lo, hi = np.asarray(bounds[0::2]), np.asarray(bounds[1::2])
    size = float(np.linalg.norm(hi - lo))
    plotter.camera_position = [tuple(section.origin + section.normal * 2.0 * size), tuple(section.origin),
                               tuple(_view_up(section.normal))]
    plotter.reset_camera(bounds=bounds)


def _bounds(frames: Sequence[PolyData]) -> list[float]:
    pts = np.concatenate([f.points.astype(np.float64) for f in frames if f is not None and f.points.size])
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.02 * float(np.linalg.norm(hi - lo) or 1.0)
    return [lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad, lo[2] - pad, hi[2] + pad]


def _speed_range(particle_frames: Sequence[PolyData]) -> tuple[float, float]:
    top = max((float(np.max(f.point_data["speed"])) for f in particle_frames if f.points.size), default=0.0)
    return (0.0, top if top > 0.0 else 1.0)


def _renders_dir(run_dir) -> Path:
    out = Path(run_dir) / RENDERS_DIR
    out.mkdir(parents=True, exist_ok=True)
    return out


def _resolve_section(frames: Frames, index: int, section) -> Section | None:
    """``section``: None (no cut), ``"wheel"`` (the wheel's mid-plane) or (origin, normal)."""
    if section is None:
        return None
    if isinstance(section, Section):
        return Section(np.asarray(section.origin, dtype=np.float64), _unit("section normal", section.normal))
    if isinstance(section, str):
        bodies = frames.read_bodies(index)
        if bodies is None:
            raise ParameterError("section", section, "ORIGIN NORMAL (this run has no bodies frames)")
        origin, normal = wheel_section_plane(bodies, None if section == "wheel" else section)
        return Section(origin, normal)
    origin, normal = section
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ParameterError("section origin", origin.tolist(), "a finite 3-vector [m]")
    return Section(origin, _unit("section normal", normal))


def render_frame(run_dir, frame="last", section=None, out=None, window_size=WINDOW_SIZE,
                 scalar_bar: bool = True) -> Path:
    """PNG of one frame: particles as spheres of their radius coloured by speed [m/s] with a colour bar, bodies
    (plates, wheel, housing) translucent. The colour scale runs from 0 to the top speed of the whole series, so
    the frames of a run compare and a particle come to rest reads as slow, not as the top of its own scale.
    ``section``: None, ``"wheel"`` (cut-away at the wheel's mid-plane, Fig. 14) or
    (origin [m], normal) — the half on the normal's side is removed and the camera looks along -normal.
    Writes ``DIR/renders/frame_NNNNNN.png`` (``section_NNNNNN.png`` for a cut-away) unless ``out`` is given."""
    pv = _pyvista()
    frames = open_frames(run_dir)
    index = frames.index(frame)
    particles, bodies = frames.read_particles(index), frames.read_bodies(index)
    cut = _resolve_section(frames, index, section)
    top = series_top_speed(frames)
    plotter = _plotter(pv, window_size)
    try:
        _draw(plotter, pv, particles, bodies, (0.0, top if top > 0.0 else 1.0), cut, scalar_bar)
        _set_camera(plotter, cut, _bounds([particles, bodies]))
        plotter.add_text(f"t = {frames.particles[index][0]:.3f} s", position="upper_left", font_size=12,
                         color="black", name="time")
        if out is None:
            out = _renders_dir(run_dir) / f"{'section' if cut is not None else 'frame'}_{index:06d}.png"
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        plotter.screenshot(str(out))
    finally:
        plotter.close()
    return Path(out)


def render_movie(run_dir, section=None, out=None, fps: float = 10.0, every: int = 1, fmt: str = "auto",
                 window_size=MOVIE_WINDOW_SIZE) -> Path:
    """Movie of the frame series with a fixed camera and a fixed speed scale (0 to the series' top speed).

    ``fmt``: ``"mp4"`` (H.264 through imageio-ffmpeg), ``"gif"`` (Pillow) or ``"auto"`` (MP4 when imageio-ffmpeg
    is installed, else GIF). ``every``: use every n-th frame. Writes ``DIR/renders/movie.mp4`` / ``movie.gif``."""
    if fmt not in ("auto", "mp4", "gif"):
        raise ParameterError("fmt", fmt, "'auto', 'mp4' or 'gif'")
    fps = check_range("fps", fps, lo=0.0, lo_open=True)
    if int(every) != every or every < 1:
        raise ParameterError("every", every, "an integer >= 1")
    if fmt == "auto":
        try:
            import imageio_ffmpeg  # noqa: F401

            fmt = "mp4"
        except ImportError:
            fmt = "gif"
    pv = _pyvista()
    frames = open_frames(run_dir)
    indices = list(range(0, len(frames), int(every)))
    particle_frames = [frames.read_particles(i) for i in indices]
    body_frames = [frames.read_bodies(i) for i in indices]
    cut = _resolve_section(frames, indices[0], section)
    clim = _speed_range(particle_frames)
    bounds = _bounds(particle_frames + body_frames)
    images = []
    plotter = _plotter(pv, window_size)
    tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
    quarter = max(1, len(indices) // 4)
    try:
        # a bar on a terminal (disable=None: none in a log file, which gets a line every quarter instead)
        for k, i in enumerate(tqdm(indices, desc="movie frames", unit="frame", disable=None, leave=False)):
            _draw(plotter, pv, particle_frames[k], body_frames[k], clim, cut, True)
            if k == 0:
                _set_camera(plotter, cut, bounds)
            plotter.add_text(f"t = {frames.particles[i][0]:.3f} s", position="upper_left", font_size=12,
                             color="black", name="time")
            images.append(plotter.screenshot(return_img=True))
            if not tty and ((k + 1) % quarter == 0 or k + 1 == len(indices)):
                print(f"movie frames: {k + 1} of {len(indices)}", file=sys.stderr, flush=True)
    finally:
        plotter.close()
    out = Path(out) if out is not None else _renders_dir(run_dir) / f"movie.{fmt}"
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "mp4":
        import imageio.v2 as imageio

        with imageio.get_writer(out, fps=fps, codec="libx264", quality=7, macro_block_size=16) as writer:
            for image in images:
                writer.append_data(image)
    else:
        from PIL import Image

        pictures = [Image.fromarray(image) for image in images]
        pictures[0].save(out, save_all=True, append_images=pictures[1:], duration=int(round(1000.0 / fps)), loop=0)
    return out


# --------------------------------------------------------------------------------------------------------------
# Trajectory of one particle (Fig. 15)
# --------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Trajectory:
    """Path of one particle through the frames where it exists.

    Attributes:
        particle_id: the persistent id followed.
        time: frame times [s], shape (k,).
        position: centres [m], shape (k, 3).
        speed: speeds [m/s], shape (k,).
    """

    particle_id: int
    time: np.ndarray
    position: np.ndarray
    speed: np.ndarray

    @property
    def path_length(self) -> float:
        """Length of the polyline through the sampled positions [m]."""
        return float(np.linalg.norm(np.diff(self.position, axis=0), axis=1).sum())


def particle_trajectory(run_dir, particle_id: int) -> Trajectory:
    """Follow ``particle_id`` (the ``particle_id`` field) through the frames of ``run_dir`` (NumPy only)."""
    frames = open_frames(run_dir)
    times, positions, speeds = [], [], []
    seen_ids = 0
    for time, path in frames.particles:
        p = read_vtp(path)
        ids = np.asarray(p.point_data["particle_id"])
        seen_ids = max(seen_ids, int(ids.max()) + 1 if ids.size else 0)
        hit = np.flatnonzero(ids == particle_id)
        if hit.size:
            times.append(time)
            positions.append(p.points[hit[0]].astype(np.float64))
            speeds.append(float(p.point_data["speed"][hit[0]]))
    if len(times) < 2:
        raise ParameterError("particle_id", particle_id,
                             f"an id present in at least 2 frames (ids seen: 0..{seen_ids - 1}; found in "
                             f"{len(times)} frames)")
    return Trajectory(int(particle_id), np.array(times), np.array(positions), np.array(speeds))


def render_trajectory(run_dir, particle_id: int, window_size=WINDOW_SIZE) -> dict[str, Path]:
    """The trajectory of one particle as a tube coloured by speed over the translucent bodies of the last frame
    (Fig. 15b), its speed over time (Fig. 15c, matplotlib) and the samples as CSV.

    Returns the paths: ``{"path": trajectory_<id>.png, "speed": trajectory_<id>_speed.png,
    "csv": trajectory_<id>.csv}`` in ``DIR/renders/``."""
    traj = particle_trajectory(run_dir, particle_id)
    out_dir = _renders_dir(run_dir)
    stem = f"trajectory_{traj.particle_id}"
    paths = {"csv": write_csv(out_dir / f"{stem}.csv", {
        "time_s": traj.time, "x_m": traj.position[:, 0], "y_m": traj.position[:, 1], "z_m": traj.position[:, 2],
        "speed_m_per_s": traj.speed})}

    pv = _pyvista()
    frames = open_frames(run_dir)
    bodies = frames.read_bodies("last")
    line = pv.lines_from_points(traj.position)
    line["speed"] = traj.speed
    bounds = _bounds([PolyData(traj.position, {}, {}, {}, np.zeros((0, 3))), bodies])
    scene_size = float(np.linalg.norm(np.subtract(bounds[1::2], bounds[0::2])))
    plotter = _plotter(pv, window_size)
    try:
        plotter.add_mesh(line.tube(radius=0.004 * scene_size), scalars="speed", cmap=COLORMAP,
                         clim=(0.0, max(float(traj.speed.max()), 1e-12)),
                         scalar_bar_args=dict(title=SPEED_BAR_TITLE, **SCALAR_BAR_ARGS))
        mesh = _body_mesh(pv, bodies)
        if mesh is not None:
            plotter.add_mesh(mesh, color=BODY_COLOR, opacity=BODY_OPACITY)
        plotter.add_text(f"particle {traj.particle_id}", position="upper_left", font_size=12, color="black")
        plotter.view_isometric()
        plotter.reset_camera(bounds=bounds)
        paths["path"] = out_dir / f"{stem}.png"
        plotter.screenshot(str(paths["path"]))
    finally:
        plotter.close()

    from matplotlib.figure import Figure  # no pyplot: no global figure state, no GUI backend

    fig = Figure(figsize=(6.4, 3.6), dpi=150)
    ax = fig.add_subplot()
    ax.plot(traj.time, traj.speed, color="tab:blue", lw=1.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(SPEED_BAR_TITLE)
    ax.set_title(f"speed of particle {traj.particle_id}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths["speed"] = out_dir / f"{stem}_speed.png"
    fig.savefig(paths["speed"])
    return paths
