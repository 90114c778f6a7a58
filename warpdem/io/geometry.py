"""Geometry export of a frame: the rigid bodies' triangle meshes in world coordinates (``bodies_NNNNNN.vtp``) and
the analytic planes drawn as patches.

Body file (``bodies_NNNNNN.vtp``): the triangles of every body, vertices moved by the body pose into the world
frame. Cell data, one row per triangle: ``body_id`` (m,) int32 (index into the field-data rows below),
``world_id`` (m,) int32. Field data, one row per body (k bodies):
    ``body_name`` (k,) strings; ``body_world_id`` (k,) int32; ``body_position`` [m] (k, 3) (origin of the body
    frame in world coordinates); ``body_quaternion`` (k, 4) rotation body → world as (x, y, z, w), Warp's order;
    ``body_axis`` (k, 3) unit rotation axis in world coordinates where the body has one (zeros otherwise);
    any extra per-body fields (first axis k, name prefixed ``body_``; NaN for a body without it); ``TimeValue``
    [s] (1,). Analytic planes (plates, the ground) are drawn as ``plane_<i>`` bodies (:func:`plane_patches`): a
    square patch of the plane around the particles, cut where another plane of the same world closes the
    particles' space.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.errors import ParameterError
from warpdem.io.vtk import write_vtp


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


def _body_field_data(bodies: Sequence[BodyMesh], time: float) -> dict:
    """The field data of a body file: one row per body (poses, names, extra fields), and ``TimeValue``."""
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
    return field_data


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
    return write_vtp(
        path,
        np.concatenate(points) if points else np.zeros((0, 3)),
        cell_data={"body_id": np.concatenate(body_id), "world_id": np.concatenate(tri_world)} if len(bodies) else None,
        field_data=_body_field_data(bodies, time),
        triangles=np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64),
        encoding=encoding,
    )


def _clip_polygon(polygon: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The part of a convex polygon (k, 3) on the side (x - point) . normal >= 0 (Sutherland-Hodgman)."""
    d = (polygon - point) @ normal
    out = []
    for k in range(len(polygon)):
        a, b, da, db = polygon[k], polygon[(k + 1) % len(polygon)], d[k], d[(k + 1) % len(polygon)]
        if da >= 0.0:
            out.append(a)
        if (da >= 0.0) != (db >= 0.0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.array(out).reshape(-1, 3)


def plane_patches(plane_point: np.ndarray, plane_normal: np.ndarray, world_plane_start: np.ndarray,
                  position: np.ndarray, world_id: np.ndarray, reach: np.ndarray, margin: float) -> list[BodyMesh]:
    """The analytic planes of every world as :class:`BodyMesh` patches (``plane_<k>``, k counted per world).

    Plane i (``plane_point`` [P, 3] m, unit ``plane_normal`` [P, 3]; world w holds planes ``world_plane_start[w]``
    to ``world_plane_start[w + 1]``) is drawn as a square about its point, reaching ``margin`` [m] beyond
    ``reach[i]`` [m], the farthest in-plane distance of a particle seen over it so far; ``reach`` [P] is
    updated in place from the frame's active particles ``position`` [n, 3] m of ``world_id`` [n] (it grows,
    never shrinks). The square is cut where the world's other planes close the particles' space (an incline
    meeting the floor, the walls of a box)."""
    out = []
    for w in range(len(world_plane_start) - 1):
        planes = range(int(world_plane_start[w]), int(world_plane_start[w + 1]))
        q = position[world_id == w].astype(np.float64)
        for i in planes:
            n = plane_normal[i]
            u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            if q.size:
                d = q - plane_point[i]
                reach[i] = max(reach[i], float(np.abs(d @ u).max()), float(np.abs(d @ v).max()))
            half = reach[i] + margin
            polygon = plane_point[i] + half * np.array([u + v, -u + v, -u - v, u - v])
            for j in planes:
                if j != i and len(polygon):
                    polygon = _clip_polygon(polygon, plane_point[j], plane_normal[j])
            if len(polygon) < 3:
                continue
            fan = np.array([[0, k, k + 1] for k in range(1, len(polygon) - 1)])
            out.append(BodyMesh(f"plane_{i - planes.start}", polygon, fan, world_id=w))
    return out
