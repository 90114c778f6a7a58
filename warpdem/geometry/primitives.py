"""Builders of the simple walls shared by the scenes: plate, box container, tube, hopper, funnel, chute.

All lengths in metres, angles in degrees (names end in ``_deg``); every builder returns a ``trimesh.Trimesh``.
The docstring of each builder says on which side of its faces the particles are. Contact with a triangle is
two-sided in the particle-mesh stage, but the side matters for closed solids (inside/outside tests, insertion
regions), so every mesh here is oriented on purpose.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError, check_range
from .loft import loft_rings, to_trimesh


def positive(field: str, value) -> float:
    """``value`` as float if strictly positive, else :class:`ParameterError` naming ``field``."""
    return check_range(field, value, 0.0, None, lo_open=True)


def vector3(field: str, value) -> np.ndarray:
    """``value`` as a finite float64 array of shape [3], else :class:`ParameterError` naming ``field``."""
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ParameterError(field, value, "three finite numbers (x, y, z)") from None
    if not np.all(np.isfinite(v)):
        raise ParameterError(field, value, "three finite numbers (x, y, z)")
    return v


def unit_vector(field: str, value) -> np.ndarray:
    """``value`` normalised to length 1; a zero or non-finite vector is a :class:`ParameterError`."""
    v = vector3(field, value)
    n = float(np.linalg.norm(v))
    if n <= 0.0:
        raise ParameterError(field, value, "a non-zero direction")
    return v / n


def count(field: str, value, lo: int = 1) -> int:
    """``value`` as an int >= ``lo``; a float with a fraction or a bool is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) and not (
        isinstance(value, float) and value.is_integer()
    ):
        raise ParameterError(field, value, f"an integer >= {lo}")
    if int(value) < lo:
        raise ParameterError(field, value, f"an integer >= {lo}")
    return int(value)


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] of the smallest rotation taking +z onto the unit vector ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    d = np.asarray(direction, dtype=np.float64)
    c = float(np.dot(z, d))
    axis = np.cross(z, d)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def plate(size_x, size_y, center=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), divisions=(1, 1)):
    """Finite flat rectangle as a two-sided, single-layer quad grid (open surface, zero thickness).

    ``size_x``, ``size_y``: side lengths [m] along the plate's local x and y axes.
    ``center``: centre of the plate [m], shape [3]. ``normal``: the side the particles are on, shape [3]; the
    plate is rotated from the +z normal by the smallest rotation, so a normal tilted in the x-z plane tilts the
    local x axis and keeps the local y axis horizontal (the 30 deg incline: ``normal=(sin 30, 0, cos 30)``).
    ``divisions``: (nx, ny) cells, giving 2 nx ny triangles (the 2 000-triangle plane of the mesh tests).
    A quad rather than a thin box: a sphere resting on it touches one face, not a face and the box's far side,
    and the two-triangle plane is the reference case of the particle-mesh tests.
    """
    sx, sy = positive("size_x", size_x), positive("size_y", size_y)
    c, n = vector3("center", center), unit_vector("normal", normal)
    try:
        nx, ny = divisions
    except (TypeError, ValueError):
        raise ParameterError("divisions", divisions, "a pair of integers (nx, ny) >= 1") from None
    nx, ny = count("divisions[0]", nx), count("divisions[1]", ny)
    gx, gy = np.meshgrid(np.linspace(-sx / 2, sx / 2, nx + 1), np.linspace(-sy / 2, sy / 2, ny + 1), indexing="ij")
    local = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    vid = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = vid[:-1, :-1].ravel(), vid[1:, :-1].ravel()
    c2, d = vid[:-1, 1:].ravel(), vid[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c2], 1)])
    return to_trimesh(local @ rotation_z_to(n).T + c, faces)


def box_container(size, center=(0.0, 0.0, 0.0), open_top: bool = False):
    """Axis-aligned box whose six (or five, with ``open_top``) walls hold particles **inside**.

    ``size``: inner extents [m], shape [3]; ``center``: centre [m], shape [3].
    Normals point inward (towards the particles): closed, the mesh is watertight with negative volume -V.
    """
    s = vector3("size", size)
    for k, name in enumerate("xyz"):
        positive(f"size[{k}] ({name})", s[k])
    import trimesh

    mesh = trimesh.creation.box(extents=s)
    faces = mesh.faces[:, ::-1]
    if open_top:
        centroid_z = mesh.vertices[mesh.faces].mean(axis=1)[:, 2]
        faces = faces[centroid_z < s[2] / 2 - 1e-12 * s[2]]
    return to_trimesh(mesh.vertices + vector3("center", center), faces)


def circle_ring(radius: float, segments: int, z: float = 0.0, center=(0.0, 0.0)) -> np.ndarray:
    """Counter-clockwise ring (seen from +z) of ``segments`` points on a horizontal circle, shape [segments, 3]."""
    t = 2 * np.pi * np.arange(segments) / segments
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t), np.full(segments, z)], 1)


def tube(inner_diameter=0.1, height=0.2, wall_thickness=0.003, segments: int = 64, base_center=(0.0, 0.0, 0.0)):
    """Open-ended vertical cylinder (the bottomless cylinder of the repose test), axis +z.

    Defaults are the study's PA cylinder: 100 mm inner diameter, 200 mm high; the wall thickness is not given
    in the paper, 3 mm is a documented default (it only matters for particles outside the tube).
    ``base_center``: centre of the bottom rim [m]. Particles are inside the bore.
    With ``wall_thickness > 0`` the tube is a closed annular solid (inner wall, outer wall, two rims) with
    outward normals, so the inner wall's normals point at the axis, at the particles.
    With ``wall_thickness == 0`` it is only the inner wall, an open surface, normals pointing at the axis.
    The inner wall is the polygon **circumscribing** the circle of the inner diameter (vertices at
    r / cos(pi / segments)), so the flat facets are tangent to the true bore and do not narrow it.
    """
    d, h = positive("inner_diameter", inner_diameter), positive("height", height)
    t = check_range("wall_thickness", wall_thickness, 0.0, None)
    n = count("segments", segments, 3)
    b = vector3("base_center", base_center)
    r_in = d / 2 / np.cos(np.pi / n)
    inner = np.stack([circle_ring(r_in, n, 0.0), circle_ring(r_in, n, h)])
    if t == 0.0:
        v, f = loft_rings(inner, flip=True)
        return to_trimesh(v + b, f)
    r_out = r_in + t
    # one loft around the annular section: outer wall up, top rim in, inner wall down, bottom rim out
    rings = np.stack([circle_ring(r_out, n, 0.0), circle_ring(r_out, n, h), inner[1], inner[0], circle_ring(r_out, n, 0.0)])
    v, f = loft_rings(rings)
    return to_trimesh(v + b, f)


def rectangle_ring(size_x: float, size_y: float, z: float, center=(0.0, 0.0)) -> np.ndarray:
    """Counter-clockwise ring (seen from +z) of the 4 corners of an axis-aligned rectangle, shape [4, 3]."""
    hx, hy = size_x / 2, size_y / 2
    cx, cy = center
    return np.array([[cx - hx, cy - hy, z], [cx + hx, cy - hy, z], [cx + hx, cy + hy, z], [cx - hx, cy + hy, z]])


def hopper(top_size_x, top_size_y, outlet_size_x, outlet_size_y, height, straight_height=0.0,
           outlet_center=(0.0, 0.0, 0.0), top_offset=(0.0, 0.0)):
    """Rectangular hopper: a frustum of four sloped walls from a top opening down to an outlet slot, with an
    optional vertical section of ``straight_height`` [m] on top. Open at top and bottom.

    ``outlet_center``: centre of the outlet slot [m] (its lowest point); ``top_offset``: horizontal offset of the
    top opening's centre from the outlet's [m] (an asymmetric hopper). Particles are **inside**; normals point
    inward, towards them. The outlet must be no larger than the top opening.
    """
    tx, ty = positive("top_size_x", top_size_x), positive("top_size_y", top_size_y)
    ox = check_range("outlet_size_x", outlet_size_x, 0.0, tx, lo_open=True)
    oy = check_range("outlet_size_y", outlet_size_y, 0.0, ty, lo_open=True)
    h = positive("height", height)
    hs = check_range("straight_height", straight_height, 0.0, None)
    o = vector3("outlet_center", outlet_center)
    try:
        off = (float(top_offset[0]), float(top_offset[1]))
    except (TypeError, ValueError, IndexError):
        raise ParameterError("top_offset", top_offset, "two numbers (dx, dy) in m") from None
    rings = [rectangle_ring(ox, oy, 0.0), rectangle_ring(tx, ty, h, off)]
    if hs > 0:
        rings.append(rectangle_ring(tx, ty, h + hs, off))
    v, f = loft_rings(np.stack(rings), flip=True)
    return to_trimesh(v + o, f)


def funnel(top_diameter, outlet_diameter, height, segments: int = 48, outlet_center=(0.0, 0.0, 0.0)):
    """Conical funnel (frustum surface, open at both ends), axis +z, outlet at the bottom.

    Particles are **inside**; normals point inward. Vertices lie on the circles of the given diameters [m].
    """
    dt, h = positive("top_diameter", top_diameter), positive("height", height)
    do = check_range("outlet_diameter", outlet_diameter, 0.0, dt, lo_open=True)
    n = count("segments", segments, 3)
    rings = np.stack([circle_ring(do / 2, n, 0.0), circle_ring(dt / 2, n, h)])
    v, f = loft_rings(rings, flip=True)
    return to_trimesh(v + vector3("outlet_center", outlet_center), f)


def chute(length, width, wall_height, incline_deg, start=(0.0, 0.0, 0.0), divisions: int = 1):
    """Inclined open trough: a floor and two side walls running down along +x at ``incline_deg`` below horizontal.

    ``start``: middle of the floor's upper end [m]; ``length`` is measured along the slope [m]; ``width`` between
    the side walls [m]. Particles are inside the trough; normals point into it (floor up, walls inward).
    ``divisions``: segments along the length (more triangles for long chutes).
    """
    l, w, hw = positive("length", length), positive("width", width), positive("wall_height", wall_height)
    a = np.radians(check_range("incline_deg", incline_deg, 0.0, 90.0, hi_open=True))
    nd = count("divisions", divisions)
    # cross-section (y, z) from the top of the left wall down, across the floor, up the right wall
    section = np.array([[w / 2, hw], [w / 2, 0.0], [-w / 2, 0.0], [-w / 2, hw]])
    along = np.array([np.cos(a), 0.0, -np.sin(a)])
    up = np.array([np.sin(a), 0.0, np.cos(a)])  # floor normal; the walls stand perpendicular to the floor
    s = np.linspace(0.0, l, nd + 1)
    rings = np.stack([si * along + np.outer(section[:, 0], [0.0, 1.0, 0.0]) + np.outer(section[:, 1], up) for si in s])
    v, f = loft_rings(rings, closed_rings=False)
    return to_trimesh(v + vector3("start", start), f)


def drum(inner_diameter: float, length: float, segments: int = 64):
    """A closed drum, axis +x from x = 0 to ``length`` [m] through y = z = 0, particles inside: the :func:`tube`
    builder's bore (inner wall only) turned from +z onto +x, closed by two square end plates that cover it.
    Returns (vertices [V, 3] m, faces [T, 3])."""
    bore = tube(inner_diameter, length, 0.0, segments)
    z_to_x = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # +90° about y: +z -> +x
    side = inner_diameter / math.cos(math.pi / segments) + 1e-3  # covers the bore's circumscribed polygon
    parts = [(np.asarray(bore.vertices) @ z_to_x.T, np.asarray(bore.faces))]
    for x, normal in ((0.0, (1.0, 0.0, 0.0)), (length, (-1.0, 0.0, 0.0))):
        cap = plate(side, side, center=(x, 0.0, 0.0), normal=normal)
        parts.append((np.asarray(cap.vertices), np.asarray(cap.faces)))
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
    return vertices.astype(np.float64), faces.astype(np.int64)
