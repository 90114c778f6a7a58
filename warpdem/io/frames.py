"""Frames of a run: the particle series (VTK XML PolyData ``.vtp`` with its ``.pvd`` index), written while the
run goes and read back, and npz frames.

The run folder's layout is in :mod:`warpdem.io.run_folder`, the file format in :mod:`warpdem.io.vtk`, the body
files beside the particles' in :mod:`warpdem.io.geometry`.

Particle file (``frames/particles_NNNNNN.vtp``): points = centres [m], one vertex cell each; point data, one row
per particle:
    ``velocity`` [m/s] (n, 3); ``speed`` [m/s] (n,) = |velocity|; ``radius`` [m] (n,); ``material_id`` (n,) int32;
    ``world_id`` (n,) int32; ``particle_id`` (n,) int64, a persistent id that follows a particle through the
    frames (used for trajectories); any extra fields given by the caller (first axis n).
    Field data: ``TimeValue`` [s] (1,) (ParaView reads it as the frame time).
"""

from __future__ import annotations

import dataclasses
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.io.geometry import BodyMesh, write_bodies_vtp
from warpdem.io.run_folder import BODIES_PREFIX, FRAMES_DIR, PARTICLES_PREFIX, check_output_dir
from warpdem.io.vtk import ENCODINGS, PolyData, read_pvd, read_vtp, write_pvd, write_vtp

# Moved out of this module (the format to io.vtk, the bodies to io.geometry, the run folder to io.run_folder,
# CSV to io.tables); re-exported so that ``from warpdem.io.frames import ...`` written before keeps working.
from warpdem.io.run_folder import (MIN_FREE_BYTES, PARAVIEW_SCRIPT, RENDERS_DIR, RUN_FOLDERS, RunLog,
                                   check_output_file, clear_previous_run, fallback_path, write_text_safely)
from warpdem.io.tables import read_csv, write_csv


def _require_rows(field: str, value, rows: int, components: int | None = None, dtype=None) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    shape = (rows,) if components is None else (rows, components)
    if arr.shape != shape:
        raise ParameterError(field, f"array of shape {arr.shape}", f"shape {shape}")
    return arr


def write_particles_vtp(
    path,
    position,
    velocity,
    radius,
    material_id=None,
    world_id=None,
    particle_id=None,
    time: float = 0.0,
    extra: Mapping | None = None,
    encoding: str = "appended",
) -> Path:
    """Write the particles of one frame (layout in the module docstring).

    Args:
        position: particle centres [m], shape (n, 3).
        velocity: particle velocities [m/s], shape (n, 3); ``speed`` = |velocity| is added.
        radius: particle radii [m], shape (n,).
        material_id: material index, shape (n,); zeros when None.
        world_id: world index, shape (n,); zeros when None.
        particle_id: persistent particle id, shape (n,); 0..n-1 when None.
        time: simulation time of the frame [s].
        extra: further point fields, name → array with first axis n (e.g. ``angular_velocity`` [rad/s] (n, 3)).
    """
    pos = np.asarray(position)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ParameterError("position", f"array of shape {pos.shape}", "shape (n, 3)")
    n = pos.shape[0]
    vel = _require_rows("velocity", velocity, n, 3)
    point_data = {
        "velocity": vel,
        "speed": np.linalg.norm(vel.astype(np.float64), axis=1).astype(vel.dtype if vel.dtype.kind == "f" else None),
        "radius": _require_rows("radius", radius, n),
        "material_id": _require_rows("material_id", np.zeros(n) if material_id is None else material_id, n,
                                     dtype=np.int32),
        "world_id": _require_rows("world_id", np.zeros(n) if world_id is None else world_id, n, dtype=np.int32),
        "particle_id": _require_rows("particle_id", np.arange(n) if particle_id is None else particle_id, n,
                                     dtype=np.int64),
    }
    for name, value in (extra or {}).items():
        if name in point_data:
            raise ParameterError(f"extra.{name}", name, f"a name other than {sorted(point_data)}")
        point_data[name] = value
    return write_vtp(path, pos, point_data=point_data, field_data={"TimeValue": np.array([time], dtype=np.float64)},
                     vertex_cells=True, encoding=encoding)


class FrameWriter:
    """Writes the frames of a run into ``run_dir/frames`` (layout in the module docstring).

    The .pvd indexes are rewritten after every frame, so an interrupted run still leaves a readable series.
    A frame that cannot be written (disk full mid-run) stops the frame series with one warning on stderr
    (:attr:`failure`) instead of ending the run, whose results matter more than its pictures.
    """

    def __init__(self, run_dir, encoding: str = "appended"):
        if encoding not in ENCODINGS:
            raise ParameterError("encoding", encoding, " or ".join(ENCODINGS))
        self.frames_dir = check_output_dir(Path(run_dir) / FRAMES_DIR, "frames folder")
        self.encoding = encoding
        self.particle_entries: list[tuple[float, str]] = []
        self.body_entries: list[tuple[float, str]] = []
        self.failure: str | None = None
        """Why frames stopped being written (None while they are written)."""

    @property
    def frame_count(self) -> int:
        return len(self.particle_entries)

    def restore(self, particle_entries, body_entries) -> None:
        """Continue the series of a resumed run: the entries (time [s], file name) written before its checkpoint,
        kept when their files are in this run's folder (a run resumed into a new folder starts its series
        afresh instead of indexing files it does not hold)."""
        particles = [tuple(e) for e in particle_entries]
        bodies = [tuple(e) for e in body_entries]
        held = all((self.frames_dir / name).is_file() for _t, name in particles + bodies)
        self.particle_entries = particles if held else []
        self.body_entries = bodies if held else []

    def write(self, time: float, position, velocity, radius, material_id=None, world_id=None, particle_id=None,
              extra: Mapping | None = None, bodies: Sequence[BodyMesh] | None = None) -> int:
        """Write frame number :attr:`frame_count` at ``time`` [s]; arguments as in :func:`write_particles_vtp`
        and :func:`write_bodies_vtp`. Returns the frame index written (-1 once writing has failed)."""
        index = self.frame_count
        if self.particle_entries and time < self.particle_entries[-1][0]:
            raise ParameterError("time", time, f"a time >= the previous frame's {self.particle_entries[-1][0]} s")
        if self.failure is not None:
            return -1
        try:
            return self._write(index, time, position, velocity, radius, material_id, world_id, particle_id, extra,
                               bodies)
        except OSError as err:
            self.failure = f"{err.filename or self.frames_dir}: {err.strerror or err}"
            print(f"warpdem: frames stopped at frame {index} (t = {time:.4g} s): {self.failure}; the run goes on",
                  file=sys.stderr)
            return -1

    def _write(self, index, time, position, velocity, radius, material_id, world_id, particle_id, extra,
               bodies) -> int:
        name = f"{PARTICLES_PREFIX}_{index:06d}.vtp"
        write_particles_vtp(self.frames_dir / name, position, velocity, radius, material_id, world_id,
                            particle_id, time, extra, self.encoding)
        self.particle_entries.append((time, name))
        write_pvd(self.frames_dir / f"{PARTICLES_PREFIX}.pvd", self.particle_entries)
        if bodies is not None:
            name = f"{BODIES_PREFIX}_{index:06d}.vtp"
            write_bodies_vtp(self.frames_dir / name, bodies, time, self.encoding)
            self.body_entries.append((time, name))
            write_pvd(self.frames_dir / f"{BODIES_PREFIX}.pvd", self.body_entries)
        return index


# --------------------------------------------------------------------------------------------------------------
# Reading a run's series back
# --------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Frames:
    """The frame series of a run directory: entries (time [s], path), bodies aligned index by index or None."""

    particles: list[tuple[float, Path]]
    bodies: list[tuple[float, Path]] | None

    def __len__(self) -> int:
        return len(self.particles)

    def index(self, frame) -> int:
        """Frame number from an int (negative counts from the end) or ``"last"``."""
        count = len(self.particles)
        if isinstance(frame, str):
            if frame == "last":
                return count - 1
            if not re.fullmatch(r"-?\d+", frame):
                raise ParameterError("frame", frame, "an integer or 'last'")
            frame = int(frame)
        i = int(frame) + count if int(frame) < 0 else int(frame)
        if not 0 <= i < count:
            raise ParameterError("frame", frame, f"an integer in [{-count}, {count - 1}] or 'last'")
        return i

    def read_particles(self, frame) -> PolyData:
        return read_vtp(self.particles[self.index(frame)][1])

    def read_bodies(self, frame) -> PolyData | None:
        if self.bodies is None:
            return None
        return read_vtp(self.bodies[self.index(frame)][1])


def open_frames(run_dir) -> Frames:
    """The frames of ``run_dir`` (layout in the module docstring); an error names what is missing."""
    frames_dir = Path(run_dir) / FRAMES_DIR
    pvd = frames_dir / f"{PARTICLES_PREFIX}.pvd"
    if not pvd.is_file():
        raise WarpDEMError(f"{run_dir} has no {FRAMES_DIR}/{PARTICLES_PREFIX}.pvd: not a warpdem run directory "
                           "(run a scene with --out DIR first)")
    particles = read_pvd(pvd)
    if not particles:
        raise WarpDEMError(f"{pvd} lists no frames")
    bodies_pvd = frames_dir / f"{BODIES_PREFIX}.pvd"
    bodies = read_pvd(bodies_pvd) if bodies_pvd.is_file() else None
    if bodies is not None and len(bodies) != len(particles):
        raise WarpDEMError(f"{bodies_pvd} lists {len(bodies)} frames but {pvd} lists {len(particles)}")
    return Frames(particles, bodies)


def series_top_speed(frames: Frames) -> float:
    """Top particle speed [m/s] over every frame of a series (0 when no frame holds a particle)."""
    top = 0.0
    for _time_s, path in frames.particles:
        speed = np.asarray(read_vtp(path).point_data.get("speed", np.zeros(0)), dtype=np.float64)
        if speed.size:
            top = max(top, float(speed.max()))
    return top


# --------------------------------------------------------------------------------------------------------------
# npz frames
# --------------------------------------------------------------------------------------------------------------


def write_frame_npz(path, time: float, **arrays) -> Path:
    """Save one frame's arrays (name → array, units in the caller's docstring) and its ``time`` [s] to .npz."""
    if "time" in arrays:
        raise ParameterError("arrays.time", "time", "a name other than 'time' (it is the frame time)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, time=np.float64(time), **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def read_frame_npz(path) -> dict[str, np.ndarray]:
    """Arrays of a frame written by :func:`write_frame_npz`, including ``time`` [s] (0-d)."""
    with np.load(Path(path)) as data:
        return {k: data[k] for k in data.files}


__all__ = [
    # this module's own
    "FrameWriter", "Frames", "open_frames", "read_frame_npz", "series_top_speed", "write_frame_npz",
    "write_particles_vtp",
    # used here, from their homes
    "BODIES_PREFIX", "BodyMesh", "ENCODINGS", "FRAMES_DIR", "PARTICLES_PREFIX", "PolyData", "check_output_dir",
    "read_pvd", "read_vtp", "write_bodies_vtp", "write_pvd", "write_vtp",
    # re-exported for the old import path
    "MIN_FREE_BYTES", "PARAVIEW_SCRIPT", "RENDERS_DIR", "RUN_FOLDERS", "RunLog", "check_output_file",
    "clear_previous_run", "fallback_path", "read_csv", "write_csv", "write_text_safely",
]
