"""Output files: VTK XML PolyData frames (.vtp) with their .pvd series index, npz frames and CSV tables.

NumPy only: this module never imports vtk or pyvista (the GPU machine has no vtk), so a run can always write
its frames; :mod:`warpdem.io.render` reads them back with :func:`read_vtp`.

Run-directory layout (what every scene writes and ``warpdem render DIR`` reads)::

    DIR/summary.json                 headline numbers of the run (written by the scene)
    DIR/frames/particles.pvd         series index of the particle frames: one entry per frame, timestep = t [s]
    DIR/frames/particles_000000.vtp  particles of frame 0 (points = centres [m], one vertex cell each)
    DIR/frames/bodies.pvd            series index of the body frames (same times as the particles)
    DIR/frames/bodies_000000.vtp     all rigid bodies of frame 0 as one triangle mesh in world coordinates
    DIR/renders/                     PNG/MP4/GIF/CSV written by warpdem.io.render
    DIR/paraview_state.py            opens the frames in ParaView (spheres by radius, coloured by speed)
    DIR/run.log                      what the run did: command line, versions, device, dt, phases, files

Particle file (``particles_NNNNNN.vtp``), point data, one row per particle:
    ``velocity`` [m/s] (n, 3); ``speed`` [m/s] (n,) = |velocity|; ``radius`` [m] (n,); ``material_id`` (n,) int32;
    ``world_id`` (n,) int32; ``particle_id`` (n,) int64, a persistent id that follows a particle through the
    frames (used for trajectories); any extra fields given by the caller (first axis n).
    Field data: ``TimeValue`` [s] (1,) (ParaView reads it as the frame time).

Body file (``bodies_NNNNNN.vtp``): the triangles of every body, vertices moved by the body pose into the world
frame. Cell data, one row per triangle: ``body_id`` (m,) int32 (index into the field-data rows below),
``world_id`` (m,) int32. Field data, one row per body (k bodies):
    ``body_name`` (k,) strings; ``body_world_id`` (k,) int32; ``body_position`` [m] (k, 3) (origin of the body
    frame in world coordinates); ``body_quaternion`` (k, 4) rotation body → world as (x, y, z, w), Warp's order;
    ``body_axis`` (k, 3) unit rotation axis in world coordinates where the body has one (zeros otherwise);
    any extra per-body fields (first axis k, name prefixed ``body_``; NaN for a body without it); ``TimeValue``
    [s] (1,). Analytic planes (plates, the ground) are drawn as ``plane_<i>`` bodies: a square patch of the plane
    around the particles, cut where another plane of the same world closes the particles' space.

Binary arrays are little-endian with a UInt64 byte-count header, either appended raw after the XML
(``encoding="appended"``, the default, compact) or base64 inline in each DataArray (``encoding="inline"``,
pure text). Strings are always ASCII (a sequence of character codes each string ended by 0).
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import os
import re
import shutil
import sys
import tempfile
import time as _time
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from warpdem.engine.checkpoint import CHECKPOINT_DIR
from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.errors import OutputError, ParameterError, WarpDEMError

PARTICLES_PREFIX = "particles"
BODIES_PREFIX = "bodies"
FRAMES_DIR = "frames"
RENDERS_DIR = "renders"
ENCODINGS = ("appended", "inline")

# numpy dtype -> VTK XML type name (little-endian is forced at write time).
_VTK_TYPES = {
    np.dtype(np.int8): "Int8",
    np.dtype(np.uint8): "UInt8",
    np.dtype(np.int16): "Int16",
    np.dtype(np.uint16): "UInt16",
    np.dtype(np.int32): "Int32",
    np.dtype(np.uint32): "UInt32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.uint64): "UInt64",
    np.dtype(np.float32): "Float32",
    np.dtype(np.float64): "Float64",
}
_NUMPY_TYPES = {name: dtype for dtype, name in _VTK_TYPES.items()}
_HEADER = np.dtype("<u8")


# --------------------------------------------------------------------------------------------------------------
# Output paths: checked before a run starts, a fallback when writing still fails at the end
# --------------------------------------------------------------------------------------------------------------

MIN_FREE_BYTES = 20 * 2**20
"""Free space an output folder must have before a run starts [bytes] (a summary, a log and a few frames)."""


def _first_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output_dir(path, field: str = "--out", min_free_bytes: int = MIN_FREE_BYTES, create: bool = True) -> Path:
    """Check that a run can write into the folder ``path``: not a file, nothing in its way, writable, at least
    ``min_free_bytes`` free; with ``create`` (default) the folder and its parents are made. Raises
    :class:`OutputError` naming ``field``, the path and the problem, so a command fails before its first step
    instead of after the work. ``create=False`` checks the nearest existing folder instead and makes nothing, so
    a command can check its outputs first and write only once every other check has passed. Returns ``path``."""
    path = Path(path)
    base = _first_existing(path)
    if not base.is_dir():
        what = "exists and is a file, not a folder" if base == path else f"cannot be made: {base} is a file"
        raise OutputError(f"{field} {path}: {what}")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{field} {path}: cannot create the folder ({err.strerror or err})") from None
    where = path if create else base
    try:
        with tempfile.NamedTemporaryFile(dir=where, prefix=".warpdem-write-test-"):
            pass
    except OSError as err:
        what = "the folder is not writable" if where == path else f"cannot be made: {where} is not writable"
        raise OutputError(f"{field} {path}: {what} ({err.strerror or err})") from None
    free = shutil.disk_usage(where).free
    if free < min_free_bytes:
        raise OutputError(f"{field} {path}: no space: {free / 2**20:.1f} MiB free, at least "
                          f"{min_free_bytes / 2**20:.0f} MiB needed")
    return path


def check_output_file(path, field: str, min_free_bytes: int = MIN_FREE_BYTES, create: bool = True) -> Path:
    """Check that the file ``path`` can be written (its folder checked, and made with ``create``, by
    :func:`check_output_dir`; not a folder itself; writable if it exists). Raises :class:`OutputError`; returns
    ``path``."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{field} {path}: is a folder, not a file")
    base = _first_existing(path.parent)
    if not base.is_dir():
        raise OutputError(f"{field} {path}: cannot be made: {base} is a file")
    check_output_dir(path.parent, field, min_free_bytes, create)
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{field} {path}: the file exists and is not writable")
    return path


RUN_FOLDERS = (FRAMES_DIR, RENDERS_DIR, CHECKPOINT_DIR)
"""The sub-folders of a run folder that hold one run's series (frames, renders and movie, checkpoints)."""


def clear_previous_run(out) -> list[str]:
    """Remove an earlier run's series from the run folder ``out`` before a new run (not a resumed one) writes
    there, so ParaView's series and the renders never mix two runs: :data:`RUN_FOLDERS`, the earlier
    ``summary.json`` and the files it lists as outputs inside ``out``. Only a warpdem run folder (it holds a
    ``summary.json``, ``run.log`` or ``frames/particles.pvd``) is touched; ``run.log`` is kept (it appends).
    Returns the names removed (for the console)."""
    import json

    out = Path(out)
    if not any((out / name).exists() for name in ("summary.json", "run.log", f"{FRAMES_DIR}/{PARTICLES_PREFIX}.pvd")):
        return []
    removed = []
    summary = out / "summary.json"
    listed = []
    if summary.is_file():
        try:
            listed = [Path(p) for p in json.loads(summary.read_text()).get("outputs", {}).values()]
        except (OSError, ValueError, AttributeError):
            listed = []
        listed.append(summary)
    for name in RUN_FOLDERS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)
            removed.append(name + "/")
    root = out.resolve()
    for path in listed:
        path = path if path.is_absolute() else Path.cwd() / path
        if path.is_file() and path.resolve().parent == root:
            path.unlink()
            removed.append(path.name)
    return removed


def fallback_path(path) -> Path:
    """Where :func:`write_text_safely` puts a file it could not write at ``path``: the system's temporary folder,
    the name prefixed ``warpdem-`` and stamped with the time, so no earlier fallback is overwritten."""
    path = Path(path)
    stamp = _time.strftime("%Y%m%d-%H%M%S")
    return Path(tempfile.gettempdir()) / f"warpdem-{path.stem}-{stamp}-{os.getpid()}{path.suffix}"


def write_text_safely(path, text: str) -> Path:
    """Write ``text`` to ``path``; if that fails (the disk filled up, the folder was removed or made read-only
    during the run), write it to :func:`fallback_path` instead and say so on stderr, so a run's results are never
    lost. Returns the path written."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    except OSError as err:
        spare = fallback_path(path)
        spare.write_text(text)
        print(f"warpdem: could not write {path} ({err.strerror or err}); wrote {spare} instead", file=sys.stderr)
        return spare


class RunLog:
    """``run.log`` of a run folder: one line per event, stamped with the UTC time, appended (a re-run in the same
    folder keeps the earlier runs' lines). A line that cannot be written is dropped after one warning."""

    def __init__(self, path):
        self.path = Path(path)
        self.broken = False

    def line(self, text: str) -> None:
        if self.broken:
            return
        stamp = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
        try:
            with open(self.path, "a") as f:
                f.write(f"{stamp}  {text}\n")
        except OSError as err:
            self.broken = True
            print(f"warpdem: {self.path}: {err.strerror or err}; the run log stops here", file=sys.stderr)


# --------------------------------------------------------------------------------------------------------------
# Writing .vtp
# --------------------------------------------------------------------------------------------------------------


def _as_vtk_array(field: str, value) -> np.ndarray:
    """Return ``value`` as a C-contiguous little-endian array of a VTK type (bool → uint8, other ints kept)."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8)
    if arr.dtype.kind not in "iuf" or np.dtype(arr.dtype.newbyteorder("=")) not in _VTK_TYPES:
        raise ParameterError(field, f"array of dtype {arr.dtype}", "a numeric array (int8..int64, float32, float64)")
    if arr.ndim > 2:
        raise ParameterError(field, f"array of shape {arr.shape}", "shape (n,) or (n, components)")
    return np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))


class _Blocks:
    """Collects DataArray elements; binary payloads go inline (base64) or into the appended section."""

    def __init__(self, encoding: str):
        if encoding not in ENCODINGS:
            raise ParameterError("encoding", encoding, " or ".join(ENCODINGS))
        self.encoding = encoding
        self.appended: list[bytes] = []
        self.offset = 0

    def data_array(self, parent: ET.Element, name: str | None, arr: np.ndarray) -> None:
        components = 1 if arr.ndim == 1 else arr.shape[1]
        attrs = {"type": _VTK_TYPES[np.dtype(arr.dtype.newbyteorder("="))]}
        if name is not None:
            attrs["Name"] = name
        attrs["NumberOfComponents"] = str(components)
        attrs["NumberOfTuples"] = str(arr.shape[0])
        payload = np.array([arr.nbytes], dtype=_HEADER).tobytes() + arr.tobytes()
        el = ET.SubElement(parent, "DataArray", attrs)
        if self.encoding == "inline":
            el.set("format", "binary")
            el.text = base64.b64encode(payload).decode("ascii")
        else:
            el.set("format", "appended")
            el.set("offset", str(self.offset))
            self.appended.append(payload)
            self.offset += len(payload)

    @staticmethod
    def string_array(parent: ET.Element, name: str, values: Sequence[str]) -> None:
        codes = []
        for s in values:
            codes.extend(str(b) for b in str(s).encode("ascii", "replace"))
            codes.append("0")
        el = ET.SubElement(
            parent, "DataArray", {"type": "String", "Name": name, "NumberOfTuples": str(len(values)), "format": "ascii"}
        )
        el.text = " ".join(codes)


def _add_data(blocks: _Blocks, parent: ET.Element, tag: str, data: Mapping | None, rows: int | None) -> None:
    if not data:
        return
    group = ET.SubElement(parent, tag)
    for name, value in data.items():
        if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
            _Blocks.string_array(group, name, list(value))
            continue
        arr = _as_vtk_array(f"{tag}.{name}", value)
        if arr.ndim == 0:
            arr = arr.reshape(1)
        if rows is not None and arr.shape[0] != rows:
            raise ParameterError(f"{tag}.{name}", f"{arr.shape[0]} rows", f"{rows} rows (one per point/cell)")
        blocks.data_array(group, name, arr)


def write_vtp(
    path,
    points,
    point_data: Mapping | None = None,
    cell_data: Mapping | None = None,
    field_data: Mapping | None = None,
    vertex_cells: bool = False,
    triangles=None,
    encoding: str = "appended",
) -> Path:
    """Write one VTK XML PolyData file.

    Args:
        path: output file (``.vtp``); parent folders are created.
        points: point coordinates [m], shape (n, 3).
        point_data: name → array with first axis n (shape (n,) or (n, c)).
        cell_data: name → array with first axis = number of cells (n vertex cells if ``vertex_cells``, else the
            number of triangles).
        field_data: name → array of any length (or a list of strings), not tied to points or cells.
        vertex_cells: add one vertex cell per point (how ParaView draws a point cloud).
        triangles: vertex indices of triangles, shape (m, 3), or None.
        encoding: ``"appended"`` (raw binary after the XML) or ``"inline"`` (base64 in each DataArray).

    Returns:
        The path written.
    """
    pts = _as_vtk_array("points", points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ParameterError("points", f"array of shape {pts.shape}", "shape (n, 3)")
    n = pts.shape[0]
    if vertex_cells and triangles is not None:
        raise ParameterError("triangles", "given with vertex_cells=True", "either vertex cells or triangles")
    tri = None
    if triangles is not None:
        tri = np.asarray(triangles)
        if tri.ndim != 2 or tri.shape[1] != 3 or tri.dtype.kind not in "iu":
            raise ParameterError("triangles", f"array of shape {tri.shape}, dtype {tri.dtype}", "integer shape (m, 3)")
        if tri.size and (tri.min() < 0 or tri.max() >= n):
            raise ParameterError("triangles", f"indices in [{tri.min()}, {tri.max()}]", f"indices in [0, {n - 1}]")
    cell_count = n if vertex_cells else (0 if tri is None else tri.shape[0])

    blocks = _Blocks(encoding)
    root = ET.Element("VTKFile", {"type": "PolyData", "version": "1.0", "byte_order": "LittleEndian",
                                  "header_type": "UInt64"})
    poly = ET.SubElement(root, "PolyData")
    _add_data(blocks, poly, "FieldData", field_data, None)
    piece = ET.SubElement(poly, "Piece", {
        "NumberOfPoints": str(n),
        "NumberOfVerts": str(n if vertex_cells else 0),
        "NumberOfLines": "0",
        "NumberOfStrips": "0",
        "NumberOfPolys": str(0 if tri is None else tri.shape[0]),
    })
    _add_data(blocks, piece, "PointData", point_data, n)
    _add_data(blocks, piece, "CellData", cell_data, cell_count)
    blocks.data_array(ET.SubElement(piece, "Points"), "Points", pts)
    if vertex_cells:
        verts = ET.SubElement(piece, "Verts")
        blocks.data_array(verts, "connectivity", np.arange(n, dtype="<i8"))
        blocks.data_array(verts, "offsets", np.arange(1, n + 1, dtype="<i8"))
    if tri is not None:
        polys = ET.SubElement(piece, "Polys")
        blocks.data_array(polys, "connectivity", tri.astype("<i8").reshape(-1))
        blocks.data_array(polys, "offsets", np.arange(3, 3 * tri.shape[0] + 1, 3, dtype="<i8"))

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    xml = ET.tostring(root, encoding="unicode")
    with open(path, "wb") as f:
        f.write(b'<?xml version="1.0"?>\n')
        if encoding == "appended":
            # The appended section must follow the XML tree: split the closing tag and insert it.
            head, tail = xml.rsplit("</VTKFile>", 1)
            f.write(head.encode("ascii"))
            f.write(b'<AppendedData encoding="raw">\n_')
            for payload in blocks.appended:
                f.write(payload)
            f.write(b"\n</AppendedData>\n</VTKFile>" + tail.encode("ascii") + b"\n")
        else:
            f.write(xml.encode("ascii") + b"\n")
    return path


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


@dataclasses.dataclass
class BodyMesh:
    """One rigid body of a frame: its triangle mesh in the body frame and its pose.

    Attributes:
        name: body name, e.g. ``"fluted_wheel"`` (ASCII).
        vertices: mesh vertices in the body frame [m], shape (v, 3).
        triangles: vertex indices, shape (m, 3).
        position: origin of the body frame in world coordinates [m], shape (3,).
        quaternion: rotation body → world as (x, y, z, w), shape (4,), normalised on use.
        world_id: world the body belongs to.
        axis: rotation axis in world coordinates, shape (3,), or None when the body has none.
        fields: extra per-body values, name → scalar or shape (c,) array (e.g. ``torque`` [N m] (3,)).
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    position: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    world_id: int = 0
    axis: np.ndarray | None = None
    fields: dict = dataclasses.field(default_factory=dict)


def write_bodies_vtp(path, bodies: Sequence[BodyMesh], time: float = 0.0, encoding: str = "appended") -> Path:
    """Write all rigid bodies of one frame as one triangle mesh in world coordinates (layout in the module
    docstring). Vertex x_world = R(q) x_body + position."""
    points, tris, body_id, tri_world = [], [], [], []
    start = 0
    for k, body in enumerate(bodies):
        v = np.asarray(body.vertices, dtype=np.float64)
        t = np.asarray(body.triangles)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ParameterError(f"bodies[{k}].vertices", f"array of shape {v.shape}", "shape (v, 3)")
        if t.ndim != 2 or t.shape[1] != 3:
            raise ParameterError(f"bodies[{k}].triangles", f"array of shape {t.shape}", "shape (m, 3)")
        rot = quaternion_to_matrix(body.quaternion)
        points.append(v @ rot.T + np.asarray(body.position, dtype=np.float64))
        tris.append(t.astype(np.int64) + start)
        body_id.append(np.full(t.shape[0], k, dtype=np.int32))
        tri_world.append(np.full(t.shape[0], body.world_id, dtype=np.int32))
        start += v.shape[0]
    k = len(bodies)
    field_data = {
        "TimeValue": np.array([time], dtype=np.float64),
        "body_world_id": np.array([b.world_id for b in bodies], dtype=np.int32),
        "body_position": np.array([b.position for b in bodies], dtype=np.float64).reshape(k, 3),
        "body_quaternion": np.array([b.quaternion for b in bodies], dtype=np.float64).reshape(k, 4),
        "body_axis": np.array([np.zeros(3) if b.axis is None else b.axis for b in bodies],
                              dtype=np.float64).reshape(k, 3),
    }
    if k:
        field_data["body_name"] = [b.name for b in bodies]
    names = sorted({name for b in bodies for name in b.fields})
    for name in names:
        # a body without the field (a plate among reaction-measuring wheels) gets NaN of the same shape
        shapes = {np.shape(b.fields[name]) for b in bodies if name in b.fields}
        if len(shapes) > 1:
            raise ParameterError(f"bodies.fields.{name}", f"shapes {sorted(shapes)}", "one shape on every body")
        blank = np.full(shapes.pop(), np.nan)
        field_data[f"body_{name}"] = np.array([np.asarray(b.fields.get(name, blank), dtype=np.float64)
                                               for b in bodies])
    return write_vtp(
        path,
        np.concatenate(points) if points else np.zeros((0, 3)),
        cell_data={"body_id": np.concatenate(body_id), "world_id": np.concatenate(tri_world)} if k else None,
        field_data=field_data,
        triangles=np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64),
        encoding=encoding,
    )


def write_pvd(path, entries: Sequence[tuple[float, str]]) -> Path:
    """Write a ParaView series index: ``entries`` are (time [s], file name relative to the .pvd's folder)."""
    root = ET.Element("VTKFile", {"type": "Collection", "version": "0.1", "byte_order": "LittleEndian"})
    coll = ET.SubElement(root, "Collection")
    for time, name in entries:
        ET.SubElement(coll, "DataSet", {"timestep": repr(float(time)), "group": "", "part": "0", "file": str(name)})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n")
    return path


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
# Reading back our own .vtp / .pvd (NumPy only)
# --------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class PolyData:
    """A .vtp read back with :func:`read_vtp`.

    Attributes:
        points: point coordinates [m], shape (n, 3).
        point_data, cell_data, field_data: name → array (strings as a list of str).
        triangles: shape (m, 3) vertex indices (empty when the file has no polygons).
    """

    points: np.ndarray
    point_data: dict
    cell_data: dict
    field_data: dict
    triangles: np.ndarray

    @property
    def time(self) -> float:
        """Frame time [s] from the ``TimeValue`` field (0 when absent)."""
        value = self.field_data.get("TimeValue")
        return 0.0 if value is None else float(np.asarray(value).reshape(-1)[0])


def _decode_array(el: ET.Element, appended: bytes | None, path) -> np.ndarray | list[str]:
    vtk_type = el.get("type")
    fmt = el.get("format")
    if vtk_type == "String":
        if fmt != "ascii":
            raise WarpDEMError(f"{path}: string array {el.get('Name')!r} in format {fmt!r}; only ascii is read")
        codes = bytes(int(c) for c in (el.text or "").split())
        return [s.decode("ascii") for s in codes.split(b"\0")[:-1]]
    if vtk_type not in _NUMPY_TYPES:
        raise WarpDEMError(f"{path}: DataArray type {vtk_type!r} not supported")
    dtype = _NUMPY_TYPES[vtk_type].newbyteorder("<")
    if fmt == "binary":
        raw = base64.b64decode("".join((el.text or "").split()))
    elif fmt == "appended":
        raw = appended[int(el.get("offset")):]
    elif fmt == "ascii":
        raw = None
    else:
        raise WarpDEMError(f"{path}: DataArray format {fmt!r} not supported")
    if raw is None:
        arr = np.array((el.text or "").split(), dtype=dtype)
    else:
        nbytes = int(np.frombuffer(raw[:8], dtype=_HEADER)[0])
        arr = np.frombuffer(raw[8:8 + nbytes], dtype=dtype).copy()
    components = int(el.get("NumberOfComponents", "1"))
    return arr.reshape(-1, components) if components > 1 else arr


def read_vtp(path) -> PolyData:
    """Read a .vtp written by :func:`write_vtp` (uncompressed, raw-appended, base64-inline or ascii)."""
    path = Path(path)
    if not path.is_file():
        raise WarpDEMError(f"frame file {path} does not exist")
    data = path.read_bytes()
    appended = None
    marker = data.find(b"<AppendedData")
    if marker >= 0:
        start = data.index(b"_", data.index(b">", marker)) + 1
        appended = data[start:]
        data = data[:marker] + b"</VTKFile>"
    root = ET.fromstring(data)
    if root.get("type") != "PolyData" or root.get("header_type", "UInt32") != "UInt64" or root.get("compressor"):
        raise WarpDEMError(f"{path}: not an uncompressed UInt64-header PolyData file written by warpdem.io.frames")

    def group(parent, tag):
        node = parent.find(tag) if parent is not None else None
        return {} if node is None else {a.get("Name"): _decode_array(a, appended, path) for a in node}

    poly = root.find("PolyData")
    piece = poly.find("Piece")
    points = _decode_array(piece.find("Points/DataArray"), appended, path).reshape(-1, 3)
    polys = piece.find("Polys")
    if polys is not None:
        arrays = {a.get("Name"): _decode_array(a, appended, path) for a in polys}
        triangles = arrays["connectivity"].reshape(-1, 3)
    else:
        triangles = np.zeros((0, 3), dtype=np.int64)
    return PolyData(points, group(piece, "PointData"), group(piece, "CellData"), group(poly, "FieldData"), triangles)


def read_pvd(path) -> list[tuple[float, Path]]:
    """Entries (time [s], absolute path of the frame file) of a .pvd series index, sorted by time."""
    path = Path(path)
    if not path.is_file():
        raise WarpDEMError(f"series index {path} does not exist")
    root = ET.parse(path).getroot()
    entries = [(float(d.get("timestep")), path.parent / d.get("file")) for d in root.iter("DataSet")]
    return sorted(entries, key=lambda e: e[0])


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


# --------------------------------------------------------------------------------------------------------------
# ParaView state script
# --------------------------------------------------------------------------------------------------------------

PARAVIEW_SCRIPT = "paraview_state.py"

_PARAVIEW_TEMPLATE = '''"""ParaView state of a warpdem run: the particles as spheres of their radius coloured by speed, the geometry
(plates, wheel, housing) translucent grey, both following the time slider.

Open with:  paraview --script={name}   (or in ParaView: View > Python Shell > Run Script)
Written by warpdem {version}; speed colour range 0 to {top:.6g} m/s (the top speed of the whole series).
"""
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene, GetColorTransferFunction, Glyph,
                             Hide, PVDReader, Render, Show)

HERE = os.path.dirname(os.path.abspath(__file__)) if "__file__" in globals() else {run_dir!r}
FRAMES = os.path.join(HERE, {frames!r})
TOP_SPEED = {top!r}

view = GetActiveViewOrCreate("RenderView")
particles = PVDReader(registrationName="particles", FileName=os.path.join(FRAMES, {particles!r}))
spheres = Glyph(registrationName="spheres (radius, speed)", Input=particles, GlyphType="Sphere")
spheres.ScaleArray = ["POINTS", "radius"]
spheres.ScaleFactor = 2.0  # ParaView's sphere glyph has radius 0.5: scaled by 2 r it has the particle's radius
spheres.OrientationArray = ["POINTS", "No orientation array"]
spheres.GlyphMode = "All Points"
spheres.GlyphType.ThetaResolution = 16
spheres.GlyphType.PhiResolution = 16
Hide(particles, view)
shown = Show(spheres, view)
ColorBy(shown, ("POINTS", "speed"))
speed = GetColorTransferFunction("speed")
speed.ApplyPreset("Jet", True)
speed.RescaleTransferFunction(0.0, TOP_SPEED)
speed.AutomaticRescaleRangeMode = "Never"
shown.SetScalarBarVisibility(view, True)

geometry_file = os.path.join(FRAMES, {bodies!r})
if os.path.exists(geometry_file):
    geometry = PVDReader(registrationName="geometry", FileName=geometry_file)
    surface = Show(geometry, view)
    ColorBy(surface, None)
    surface.DiffuseColor = [0.75, 0.75, 0.75]
    surface.Opacity = 0.3

GetAnimationScene().UpdateAnimationUsingDataTimeSteps()
view.ResetCamera()
Render()
'''


def series_top_speed(frames: "Frames") -> float:
    """Top particle speed [m/s] over every frame of a series (0 when no frame holds a particle)."""
    top = 0.0
    for _time_s, path in frames.particles:
        speed = np.asarray(read_vtp(path).point_data.get("speed", np.zeros(0)), dtype=np.float64)
        if speed.size:
            top = max(top, float(speed.max()))
    return top


def write_paraview_script(run_dir) -> Path:
    """Write ``run_dir/paraview_state.py``: a ParaView Python script that opens ``frames/particles.pvd`` as
    spheres glyphed by ``radius`` and coloured by ``speed`` (0 to the series' top speed, "Jet" like the renders)
    and ``frames/bodies.pvd`` (the geometry) translucent. Paths are relative to the script's own folder, so the
    run folder can be moved. Returns the path."""
    import warpdem

    run_dir = Path(run_dir)
    top = series_top_speed(open_frames(run_dir))
    text = _PARAVIEW_TEMPLATE.format(name=PARAVIEW_SCRIPT, version=warpdem.__version__, top=top if top > 0 else 1.0,
                                     run_dir=str(run_dir.resolve()), frames=FRAMES_DIR,
                                     particles=f"{PARTICLES_PREFIX}.pvd", bodies=f"{BODIES_PREFIX}.pvd")
    return write_text_safely(run_dir / PARAVIEW_SCRIPT, text)


# --------------------------------------------------------------------------------------------------------------
# npz frames and CSV tables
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


def write_csv(path, columns: Mapping[str, Sequence]) -> Path:
    """Write a table, one column per entry (the name carries its unit, e.g. ``time_s``), all of equal length.

    Floats are written with ``repr`` precision so a read-back is exact."""
    names = list(columns)
    values = [np.asarray(columns[k]).reshape(-1) for k in names]
    lengths = {len(v) for v in values}
    if len(lengths) > 1:
        raise ParameterError("columns", {k: len(v) for k, v in zip(names, values)}, "columns of equal length")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for row in zip(*values):
            writer.writerow([repr(v.item()) if isinstance(v, np.floating) else v for v in row])
    return path


def read_csv(path) -> dict[str, np.ndarray]:
    """Columns of a CSV written by :func:`write_csv`, numeric where every entry parses as a number."""
    with open(Path(path), newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise WarpDEMError(f"{path} is empty")
    out = {}
    for j, name in enumerate(rows[0]):
        column = [r[j] for r in rows[1:]]
        try:
            out[name] = np.array([float(c) for c in column])
        except ValueError:
            out[name] = np.array(column)
    return out
