"""VTK XML PolyData (.vtp) and its ParaView series index (.pvd), written and read with NumPy alone.

This module never imports vtk or pyvista (the GPU machine has no vtk), so a run can always write its frames;
:mod:`warpdem.io.render` reads them back with :func:`read_vtp`. What the frames hold is in
:mod:`warpdem.io.frames` (particles) and :mod:`warpdem.io.geometry` (bodies).

Binary arrays are little-endian with a UInt64 byte-count header, either appended raw after the XML
(``encoding="appended"``, the default, compact) or base64 inline in each DataArray (``encoding="inline"``,
pure text). Strings are always ASCII (a sequence of character codes each string ended by 0).
"""

from __future__ import annotations

import base64
import dataclasses
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from warpdem.errors import ParameterError, WarpDEMError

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


def _checked_points(points) -> np.ndarray:
    pts = _as_vtk_array("points", points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ParameterError("points", f"array of shape {pts.shape}", "shape (n, 3)")
    return pts


def _checked_triangles(triangles, vertex_cells: bool, point_count: int) -> np.ndarray | None:
    """``triangles`` as an integer (m, 3) array of vertex indices below ``point_count``, or None."""
    if vertex_cells and triangles is not None:
        raise ParameterError("triangles", "given with vertex_cells=True", "either vertex cells or triangles")
    if triangles is None:
        return None
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or tri.dtype.kind not in "iu":
        raise ParameterError("triangles", f"array of shape {tri.shape}, dtype {tri.dtype}", "integer shape (m, 3)")
    if tri.size and (tri.min() < 0 or tri.max() >= point_count):
        raise ParameterError("triangles", f"indices in [{tri.min()}, {tri.max()}]", f"indices in [0, {point_count - 1}]")
    return tri


def _poly_tree(blocks: _Blocks, pts: np.ndarray, tri: np.ndarray | None, vertex_cells: bool, point_data,
               cell_data, field_data) -> ET.Element:
    """The XML tree of one PolyData piece; binary payloads go to ``blocks``."""
    n = pts.shape[0]
    cell_count = n if vertex_cells else (0 if tri is None else tri.shape[0])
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
    return root


def _write_file(path, root: ET.Element, blocks: _Blocks) -> Path:
    """Write the tree, then (appended encoding) the raw section that must follow it inside ``VTKFile``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    xml = ET.tostring(root, encoding="unicode")
    with open(path, "wb") as f:
        f.write(b'<?xml version="1.0"?>\n')
        if blocks.encoding == "appended":
            head, tail = xml.rsplit("</VTKFile>", 1)
            f.write(head.encode("ascii"))
            f.write(b'<AppendedData encoding="raw">\n_')
            for payload in blocks.appended:
                f.write(payload)
            f.write(b"\n</AppendedData>\n</VTKFile>" + tail.encode("ascii") + b"\n")
        else:
            f.write(xml.encode("ascii") + b"\n")
    return path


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
    pts = _checked_points(points)
    tri = _checked_triangles(triangles, vertex_cells, pts.shape[0])
    blocks = _Blocks(encoding)
    root = _poly_tree(blocks, pts, tri, vertex_cells, point_data, cell_data, field_data)
    return _write_file(path, root, blocks)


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
        raise WarpDEMError(f"{path}: not an uncompressed UInt64-header PolyData file written by warpdem.io.vtk")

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
