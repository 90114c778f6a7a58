"""Geometry of the fluted-wheel fertilizer metering device (study Fig. 1, Table 1): hopper, housing (PC) with its
brush, fluted wheel (PLA), blocking wheel, discharge flap and baffle (PA), and the outlet.

The paper gives the wheel's parameters (D, Z, theta, L, the flap angle alpha) but no drawing dimensions of the
rest, so the layout below is a documented, parametric default. Frame: wheel axis along +x through the origin,
gravity along -z, cross-sections in the (y, z) plane. The wheel turns by positive rotation about +x (the top
of the wheel moves towards -y), which is the direction this layout is built for. The particle path:

* fertilizer falls from the hopper slot (``inlet_width`` in y, ``housing_width`` in x, ``inlet_height`` above
  the tip circle) onto the wheel top and is dragged towards -y into the **chamber**, an open space between the
  tip circle and the -y housing wall ``chamber_gap`` away: here the grooves fill (the forcing layer of the
  study's Fig. 14) and the fertilizer around them moves slower (the driving layer);
* at ``brush_angle_deg`` (150 deg from +y, 30 deg above the axis) the **brush** (Fig. 1 item 6; not in Table 1,
  modelled as a rigid plate of the housing) runs radially from the -y wall to ``wheel_clearance`` from the tip
  circle, its top sloping down to the wheel more steeply than the 22.6 deg angle of repose, and from it the
  housing hugs the tip circle at that clearance (1.5 mm, below the 3.6 mm smallest particle: a **seal**,
  fertilizer passes only inside the grooves) down to the radial line through the flap hinge, 260 deg from +y
  by default, just before the lowest point (the study's Fig. 14 groove discharges about 0.7 s = 150 deg of
  rotation after it starts filling under the inlet);
* the flap starts at the hinge (y = ``hinge_y``, ``flap_gap`` below the wheel's lowest point) and runs towards
  +y, tilted by alpha (alpha > 0 lowers its tip and opens the discharge, alpha < 0 raises it); the groove
  contents fall on it and the layer dragged between flap and wheel is pushed over the flap tip and falls through
  the outlet, the opening between the flap tip and the +y wall (``right_gap`` from the tip circle);
* on the +y side, where the wheel turns upwards, the **baffle** stands radially under the inlet's +y edge, its
  edge ``baffle_clearance`` from the tip circle (a second seal): fertilizer cannot bypass the wheel;
* the housing is ``housing_width`` wide in x: the fluted wheel fills x in [0, L] and the blocking wheel (same
  diameter, smooth, turning with the shaft) the rest, x in [L, housing_width], which is how L is set in the
  study (Table 15 up to 40 mm, so 50 mm by default);
* the hopper is a rectangular frustum (200 x 200 mm top, 150 mm high, 50 mm vertical rim): 4.4 L, room for the
  study's 2 kg of fertilizer (about 2.5 L at a bulk density near 800 kg/m^3). Its material is not in Table 1;
  it is PC like the housing it belongs to.

No pinch: every gap on the path is at least 2.5 times the largest particle diameter (inlet, chamber, outlet,
the housing top, the +y wall), except the seals, which are narrower than the smallest particle, and the
clearance between the flap and the wheel below it, which stays above 1.5 times the largest (10 mm at alpha =
0, 9.1 mm at -5 deg): the flap and its short 28 mm run keep little fertilizer parked under the wheel. Both
seals meet the wheel with a radial wall, so a particle riding a land is pushed against a face square to its
motion and slides, never wedged between the wall and the land; the old layout (a vertical inlet wall running
into a 1.5 mm arc at 56 deg) wedged particles there. :func:`flow_passages` gives the narrowest gaps; the
particle sizes they are checked against are fields (``particle_diameter_min`` / ``_max``, the study's size
classes by default), and a layout that breaks the rules is refused with a :class:`ParameterError` naming the
field and its accepted range.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError, check_range
from .fluted_wheel import FlutedWheelParams, fluted_wheel, validate_fluted_wheel
from .loft import loft_rings, to_trimesh, triangulate_polygon
from .primitives import hopper, positive


class Part(NamedTuple):
    """One body of the device: mesh [m], material name (Table 1) and role ("fixed" or "rotating")."""

    mesh: object
    material: str
    role: str


class Axis(NamedTuple):
    """Rotation axis: a point on it [m], shape [3], and its unit direction, shape [3]."""

    point: np.ndarray
    direction: np.ndarray


class Outlet(NamedTuple):
    """Discharge opening: centre [m], shape [3]; outward normal, shape [3]; extents (x, y) [m]."""

    center: np.ndarray
    normal: np.ndarray
    size: tuple


@dataclass(frozen=True)
class MeteringDeviceParams:
    """Layout of the metering device; lengths [m], angles [deg]. See the module docstring for the defaults."""

    wheel: FlutedWheelParams = field(default_factory=FlutedWheelParams)
    """The fluted wheel (D, Z, theta, L, profile)."""
    flap_angle_deg: float = 0.0
    """Discharge-flap angle alpha [deg], positive lowers the tip (Table 15: -5 / 0 / 5)."""
    housing_width: float = 0.050
    """Inner width of the housing along the axis [m]; the blocking wheel fills what L leaves."""
    inlet_width: float = 0.040
    """Width of the inlet slot (the hopper outlet) across the axis [m], centred over the axis."""
    inlet_height: float = 0.015
    """Height of the housing top above the wheel's tip circle [m]."""
    chamber_gap: float = 0.015
    """Gap between the tip circle and the -y housing wall above the brush [m] (the filling chamber)."""
    brush_angle_deg: float = 150.0
    """Angle of the radial brush from +y towards +z [deg], where the seal starts (150: 30 deg above the axis, so
    its upper face slopes 30 deg down to the wheel, steeper than the 22.6 deg angle of repose)."""
    wheel_clearance: float = 0.0015
    """Radial gap between the tip circle and the brush edge and housing arc below it [m] (the seal)."""
    hinge_y: float = -0.008
    """y of the flap hinge [m]; the seal ends on the radial line through the hinge (260 deg by default)."""
    flap_gap: float = 0.010
    """Vertical distance from the wheel's lowest point down to the flap hinge [m]: the clearance below the
    wheel, 1.85 x the largest particle at alpha = 0 (9.1 mm at alpha = -5 deg, 10.5 mm at +5 deg)."""
    flap_length: float = 0.028
    """Length of the flap from its hinge [m]."""
    right_gap: float = 0.015
    """Gap between the tip circle and the +y wall [m]."""
    baffle_clearance: float = 0.0015
    """Gap between the baffle's edge and the tip circle [m] (the +y seal)."""
    particle_diameter_min: float = 0.0036
    """Smallest particle diameter [m] the gaps are checked against (the study's small class, from 3.6 mm)."""
    particle_diameter_max: float = 0.0054
    """Largest particle diameter [m] the gaps are checked against (the study's large class, up to 5.4 mm)."""
    hopper_top: float = 0.200
    """Side of the hopper's square top opening [m]."""
    hopper_height: float = 0.150
    """Height of the hopper's sloped part [m]."""
    hopper_rim: float = 0.050
    """Height of the hopper's vertical rim above the sloped part [m]."""
    blocking_segments: int = 64
    """Segments of the blocking wheel's circle."""

    @classmethod
    def from_dict(cls, values: dict) -> "MeteringDeviceParams":
        """Build from a flat mapping: keys of this class or of :class:`FlutedWheelParams` (the wheel's)."""
        own = {f.name for f in fields(cls)} - {"wheel"}
        wheel_keys = {f.name for f in fields(FlutedWheelParams)}
        mine, wheel = {}, {}
        for key, value in values.items():
            if key in own:
                mine[key] = value
            elif key in wheel_keys:
                wheel[key] = value
            elif key == "wheel" and isinstance(value, FlutedWheelParams):
                wheel = {f.name: getattr(value, f.name) for f in fields(FlutedWheelParams)} | wheel
            else:
                raise ParameterError(key, value, "a key of MeteringDeviceParams or FlutedWheelParams: "
                                     + ", ".join(sorted(own | wheel_keys)))
        return cls(wheel=FlutedWheelParams.from_dict(wheel), **mine)


def _extrude_polyline(points_yz: np.ndarray, x0: float, x1: float, flip: bool = False):
    """Open strip: the 2-D polyline (y, z) [n, 2] swept along x from x0 to x1 [m]; returns (vertices, faces).
    Normals are the polyline's right-hand side (looking along the polyline, seen from +x), or left if ``flip``."""
    pts = np.asarray(points_yz, dtype=np.float64)
    rings = np.stack([np.column_stack([np.full(len(pts), x), pts]) for x in (x0, x1)])
    return loft_rings(rings, closed_rings=False, flip=flip)


def _wall_plate(polygon_yz: np.ndarray, x: float, normal_plus_x: bool):
    """Flat end wall: the counter-clockwise (y, z) polygon [n, 2] triangulated in the plane at x [m]."""
    tri = triangulate_polygon(polygon_yz)
    v = np.column_stack([np.full(len(polygon_yz), x), polygon_yz])
    return v, (tri if normal_plus_x else tri[:, ::-1])


def _join(parts):
    """Concatenate several (vertices, faces) pairs into one mesh, welding shared vertices."""
    verts, faces, offset = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    return to_trimesh(np.concatenate(verts), np.concatenate(faces))


PASSAGE_FACTOR = 2.5
"""Every gap on the particle path is at least this many largest particle diameters (wide enough not to arch)."""
CLEARANCE_FACTOR = 1.5
"""A clearance to the wheel that is not a seal (narrower than the smallest particle) is at least this many
largest particle diameters, so the particles it passes are never wedged between the wall and the wheel."""


def _seal_or_clearance(field: str, value, d_min: float, d_max: float) -> float:
    """A wheel-to-wall gap [m]: a seal below the smallest particle ``d_min`` or a clearance of at least
    ``CLEARANCE_FACTOR`` times the largest ``d_max``; anything between wedges particles and is refused."""
    v = positive(field, value)
    if d_min <= v < CLEARANCE_FACTOR * d_max:
        raise ParameterError(field, value, f"a seal in (0, {d_min:g}) m (below the smallest particle) or a "
                             f"clearance >= {CLEARANCE_FACTOR * d_max:g} m ({CLEARANCE_FACTOR:g} x the largest)",
                             "a gap between the particle sizes wedges particles against the wheel")
    return v


def _segment_clearance(a: np.ndarray, b: np.ndarray, r: float) -> float:
    """Gap [m] between the segment from ``a`` to ``b`` (y, z) and the circle of radius ``r`` about the axis."""
    d = b - a
    s = np.clip(-np.dot(a, d) / np.dot(d, d), 0.0, 1.0)
    return float(np.linalg.norm(a + s * d)) - r


def _flap_tip(hinge: np.ndarray, length: float, angle_deg: float) -> np.ndarray:
    a = np.radians(angle_deg)
    return hinge + length * np.array([np.cos(a), -np.sin(a)])


def housing_outline(p: MeteringDeviceParams) -> dict:
    """Key points of the housing section (y, z) [m] and the validated layout; raises :class:`ParameterError`
    naming the field and its accepted range when the parts would intersect the wheel or each other, or leave a
    gap on the particle path that is neither a seal nor wide enough (see the module docstring).

    Returns a dict with ``left`` (polyline [n, 2] from the inlet's -y edge along the housing top, down the -y
    wall, along the brush and the seal arc to the hinge), ``right`` (the +y wall from its foot up to the top and
    along it to the inlet's +y edge), ``chamber`` (counter-clockwise polygon of the end walls: ``left``, the
    flap tip, ``right``), ``hinge``, ``flap_tip``, ``right_wall_foot``, ``brush`` and ``baffle`` (2 points
    each, the wall end first, the edge by the wheel last), ``seal_deg`` (the seal arc's start and end, from +y
    towards +z), ``z_top`` and ``passages`` (:func:`flow_passages`).
    """
    validate_fluted_wheel(p.wheel)
    d_min = positive("particle_diameter_min", p.particle_diameter_min)
    d_max = check_range("particle_diameter_max", p.particle_diameter_max, d_min, None)
    r = p.wheel.outer_diameter / 2
    walls = _housing_walls(p, r, d_min, d_max)
    hinge, tip, phi1, lf = _flap_layout(p, r, walls, d_max)
    baffle, cb = _baffle_layout(p, r, walls, d_min, d_max)
    w, z_top, rho = walls.inlet_width, walls.z_top, r + walls.seal
    n_arc = max(4, int(np.ceil((phi1 - walls.brush_angle) / np.radians(5.0))))
    phi = np.linspace(walls.brush_angle, phi1, n_arc + 1)
    left = np.concatenate([[[-w / 2, z_top], [walls.wall_minus_y, z_top], walls.brush_out],
                           np.column_stack([rho * np.cos(phi), rho * np.sin(phi)]), [hinge]])
    z_foot = min(hinge[1] - lf / 2, tip[1] - 0.005)
    y_r = walls.wall_plus_y
    right = np.array([[y_r, z_foot], [y_r, z_top], [w / 2, z_top]])
    passages = {
        "inlet": w,
        "chamber": _segment_clearance(left[1], left[2], r),
        "top": min(_segment_clearance(left[0], left[1], r), _segment_clearance(right[1], right[2], r)),
        "right": _segment_clearance(right[0], right[1], r),
        "flap": _segment_clearance(hinge, tip, r),
        "outlet": float(y_r - tip[0]),
        "seal": walls.seal,
        "baffle": cb,
    }
    return {
        "left": left, "right": right, "chamber": np.concatenate([left, [tip], right]), "hinge": hinge,
        "flap_tip": tip, "right_wall_foot": right[0], "brush": np.stack([walls.brush_out, left[3]]),
        "baffle": baffle, "seal_deg": (float(np.degrees(walls.brush_angle)), float(np.degrees(phi1))),
        "z_top": z_top, "passages": passages,
    }


class _HousingWalls(NamedTuple):
    """The checked layout of the housing's walls around the tip circle (section (y, z), lengths [m])."""

    passage: float
    """Narrowest gap allowed on the particle path, ``PASSAGE_FACTOR`` largest diameters."""
    seal: float
    """Gap from the tip circle to the brush edge and the housing arc below it (``wheel_clearance``)."""
    brush_angle: float
    """Angle of the brush from +y towards +z [rad]."""
    brush_out: np.ndarray
    """The brush's wall end (y, z), on the -y wall ``chamber_gap`` from the tip circle."""
    wall_minus_y: float
    """y of the -y wall above the brush."""
    wall_plus_y: float
    """y of the +y wall, ``right_gap`` from the tip circle."""
    z_top: float
    """Height of the housing top, ``inlet_height`` above the tip circle."""
    inlet_width: float
    """Width of the inlet slot across the axis."""


def _housing_walls(p: MeteringDeviceParams, r: float, d_min: float, d_max: float) -> _HousingWalls:
    """The seal, the chamber, the brush, the two side walls, the top and the inlet around the tip circle of radius
    ``r`` [m], each gap checked against the particle diameters ``d_min`` and ``d_max`` [m]."""
    passage = PASSAGE_FACTOR * d_max
    c = _seal_or_clearance("wheel_clearance", p.wheel_clearance, d_min, d_max)
    g_chamber = check_range("chamber_gap", p.chamber_gap, max(passage, c), None, lo_open=c >= passage)
    g_right = check_range("right_gap", p.right_gap, passage, None)
    phi0 = np.radians(check_range("brush_angle_deg", p.brush_angle_deg, 90.0, 180.0, lo_open=True))
    brush_out = (r + g_chamber) * np.array([np.cos(phi0), np.sin(phi0)])
    y_w, y_r = float(brush_out[0]), r + g_right
    z_top = r + check_range("inlet_height", p.inlet_height, passage, None)
    if brush_out[1] >= z_top:  # the -y wall runs down from the housing top to the brush
        lowest = 180.0 - np.degrees(np.arcsin(z_top / (r + g_chamber)))
        raise ParameterError("brush_angle_deg", p.brush_angle_deg, f"a value in ({lowest:g}, 180] deg",
                             "the brush's wall end must lie below the housing top")
    w = check_range("inlet_width", p.inlet_width, passage, 2 * min(-y_w, y_r), hi_open=True)
    return _HousingWalls(passage, c, phi0, brush_out, y_w, y_r, z_top, w)


def _flap_layout(p: MeteringDeviceParams, r: float, walls: _HousingWalls, d_max: float):
    """The flap's hinge and tip (y, z) [m], the end of the seal arc [rad, from +y, past 2 pi] and the flap's
    length [m]. The flap keeps ``CLEARANCE_FACTOR`` largest diameters from the wheel (else the accepted range of
    ``flap_angle_deg`` is searched in 0.1 deg steps and named) and leaves an outlet of at least the passage to the
    +y wall."""
    c = walls.seal
    g_flap = check_range("flap_gap", p.flap_gap, max(CLEARANCE_FACTOR * d_max, c), None,
                         lo_open=c >= CLEARANCE_FACTOR * d_max)
    y_h = check_range("hinge_y", p.hinge_y, walls.wall_minus_y, 0.0, lo_open=True, hi_open=True)
    hinge = np.array([y_h, -(r + g_flap)])
    phi1 = np.arctan2(hinge[1], hinge[0]) + 2 * np.pi  # the seal's end, on the radial line through the hinge
    lf = positive("flap_length", p.flap_length)
    alpha = check_range("flap_angle_deg", p.flap_angle_deg, -30.0, 30.0)
    tip = _flap_tip(hinge, lf, alpha)
    flap_gap_min = CLEARANCE_FACTOR * d_max
    if _segment_clearance(hinge, tip, r) < flap_gap_min:
        def allowed(a):
            return _segment_clearance(hinge, _flap_tip(hinge, lf, a), r) >= flap_gap_min

        lo = hi = 0.0  # flap_gap keeps alpha = 0 allowed; widen in 0.1 deg steps
        while lo > -30.0 and allowed(lo - 0.1):
            lo = round(lo - 0.1, 1)
        while hi < 30.0 and allowed(hi + 0.1):
            hi = round(hi + 0.1, 1)
        raise ParameterError("flap_angle_deg", p.flap_angle_deg, f"a value in [{lo:g}, {hi:g}] deg",
                             f"the flap must stay {flap_gap_min:g} m ({CLEARANCE_FACTOR:g} x the largest particle) "
                             f"from the wheel with flap_gap = {g_flap:g} m, hinge_y = {y_h:g} m, "
                             f"flap_length = {lf:g} m")
    if walls.wall_plus_y - tip[0] < walls.passage:
        longest = (walls.wall_plus_y - walls.passage - y_h) / np.cos(np.radians(alpha))
        raise ParameterError("flap_length", lf, f"a value in (0, {longest:g}] m",
                             f"the outlet between the flap tip and the +y wall must stay >= {walls.passage:g} m")
    return hinge, tip, phi1, lf


def _baffle_layout(p: MeteringDeviceParams, r: float, walls: _HousingWalls, d_min: float, d_max: float):
    """The baffle (its wall end, then its edge by the wheel; (y, z) [m]) and its clearance [m]: radial, under the
    inlet's +y edge, its edge ``baffle_clearance`` from the tip circle (a second seal)."""
    top_edge = np.array([walls.inlet_width / 2, walls.z_top])
    cb = _seal_or_clearance("baffle_clearance", p.baffle_clearance, d_min, d_max)
    if r + cb >= np.linalg.norm(top_edge):
        raise ParameterError("baffle_clearance", cb, f"a value below {np.linalg.norm(top_edge) - r:g} m",
                             "the baffle runs from the inlet's +y edge towards the wheel")
    return np.stack([top_edge, (r + cb) * top_edge / np.linalg.norm(top_edge)]), cb


def flow_passages(params: MeteringDeviceParams | dict | None = None) -> dict:
    """The narrowest gap [m] of each passage of the particle path, by name: ``inlet`` (slot width), ``top``
    (housing top to the tip circle), ``chamber`` (-y wall to the tip circle), ``flap`` (flap to the tip circle,
    the clearance below the wheel), ``outlet`` (flap tip to the +y wall), ``right`` (+y wall to the tip circle),
    and the two seals, ``seal`` (brush edge and housing arc) and ``baffle`` (baffle edge)."""
    return housing_outline(_as_device_params(params))["passages"]


def _as_device_params(params) -> MeteringDeviceParams:
    if params is None:
        return MeteringDeviceParams()
    if isinstance(params, dict):
        return MeteringDeviceParams.from_dict(params)
    if isinstance(params, MeteringDeviceParams):
        return params
    raise ParameterError("params", type(params).__name__, "MeteringDeviceParams, a dict, or None")


def metering_device_geometry(params: MeteringDeviceParams | dict | None = None) -> dict:
    """Assemble the metering device. ``params``: :class:`MeteringDeviceParams`, a flat dict of its and the
    wheel's fields, or None for the study's centre point.

    Returns a dict: ``hopper``, ``housing``, ``wheel``, ``blocking_wheel``, ``flap``, ``baffle`` -> :class:`Part`
    (mesh [m], material, role); ``wheel_axis`` -> :class:`Axis` (the wheel and the blocking wheel rotate about
    it; positive shaft speed is a right-handed rotation about ``direction``); ``outlet`` -> :class:`Outlet`
    (the opening between the flap tip and the +y wall, facing down). Particle sides: the wheel and blocking
    wheel are closed solids with outward normals; hopper, housing walls, flap and baffle are open surfaces
    whose normals face the fertilizer.
    """
    p = _as_device_params(params)
    o = housing_outline(p)
    length = p.wheel.working_length
    width = check_range("housing_width", p.housing_width, length, None, lo_open=True)
    r = p.wheel.outer_diameter / 2

    # walls: the chamber polyline's left-hand side faces the particles, hence flip=True
    end_polygon = o["chamber"]
    housing = _join([
        _extrude_polyline(o["left"], 0.0, width, flip=True),
        _extrude_polyline(o["right"], 0.0, width, flip=True),
        _wall_plate(end_polygon, 0.0, normal_plus_x=True),
        _wall_plate(end_polygon, width, normal_plus_x=False),
    ])
    # the flap runs towards +y: its left-hand side (flip) is the top, facing the wheel; the baffle is a plate
    # (contact is two-sided) from the inlet's +y edge to the wheel
    flap = _join([_extrude_polyline(np.stack([o["hinge"], o["flap_tip"]]), 0.0, width, flip=True)])
    baffle = _join([_extrude_polyline(o["baffle"], 0.0, width)])

    n = int(p.blocking_segments)
    if n < 8:
        raise ParameterError("blocking_segments", p.blocking_segments, "an integer >= 8")
    t = 2 * np.pi * np.arange(n) / n
    circle = np.column_stack([r * np.cos(t), r * np.sin(t)])
    rings = np.stack([np.column_stack([np.full(n, x), circle]) for x in (length, width)])
    blocking = to_trimesh(*loft_rings(rings, cap_profile=circle))

    slot = hopper(p.hopper_top, p.hopper_top, width, p.inlet_width, p.hopper_height, p.hopper_rim,
                  outlet_center=(width / 2, 0.0, o["z_top"]))
    tip_y, foot = o["flap_tip"][0], o["right_wall_foot"]
    return {
        "hopper": Part(slot, "PC", "fixed"),
        "housing": Part(housing, "PC", "fixed"),
        "wheel": Part(fluted_wheel(p.wheel), "PLA", "rotating"),
        "blocking_wheel": Part(blocking, "PA", "rotating"),
        "flap": Part(flap, "PA", "fixed"),
        "baffle": Part(baffle, "PA", "fixed"),
        "wheel_axis": Axis(np.zeros(3), np.array([1.0, 0.0, 0.0])),
        "outlet": Outlet(np.array([width / 2, 0.5 * (tip_y + foot[0]), foot[1]]), np.array([0.0, 0.0, -1.0]),
                         (width, float(foot[0] - tip_y))),
    }


def mesh_parts(geometry: dict) -> dict:
    """Only the :class:`Part` entries of :func:`metering_device_geometry`'s result."""
    return {k: v for k, v in geometry.items() if isinstance(v, Part)}
