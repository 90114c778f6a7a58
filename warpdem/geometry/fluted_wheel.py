"""The parametric fluted wheel (helical grooves) of the metering device, and measurement of a wheel mesh.

Definitions (chosen from the study's Fig. 2 and Tables 14-15; the paper draws but does not
define them, so they are fixed here and the measuring functions use the same ones):

* **Inscribed-circle diameter D**: the diameter of the largest circle inside the wheel's cross-section, i.e. the
  circle touching the bottoms of all grooves (root circle). It is not the 70 mm "mounting-hole diameter" of the
  study's Fig. 1, which cannot be a bore of the wheel (a 70 mm bore would not fit inside D = 34-42 mm); we read
  it as the housing opening the wheel and the blocking wheel slide through, and so take the default outer
  diameter 68 mm (1 mm radial running clearance in that opening). D must be smaller than the outer diameter.
* **Number of grooves Z**: grooves equally spaced in angle.
* **Lead angle theta**: the screw-thread convention (the study's grooves are "helical" with theta = 60-70 deg):
  the angle between the groove's helix and the wheel's end face (the plane normal to the axis), taken on the
  inscribed circle: tan(theta) = lead / (pi D), where the lead is the axial advance of one full turn. So
  theta = 90 deg is a straight (axial) groove, and the twist along the wheel is
  dphi/dx = 2 / (D tan(theta)) [rad/m]. With D = 38 mm, theta = 65 deg, L = 30 mm a groove turns by 42 deg,
  about one groove pitch (60 deg at Z = 6), which is the purpose of helical grooves: a continuous flow.
  Reading theta from the axis instead would give a 194 deg twist over 30 mm, a screw rather than a fluted wheel.
* **Effective working length L**: the mesh spans x in [0, L] only; the part of a real wheel that slid into the
  blocking wheel touches no fertilizer.
* **Groove profile**: the paper gives none. ``"arc"`` (default): a circular arc through the groove bottom on the
  inscribed circle, opening on the outer circle over ``groove_fraction`` of the groove pitch (0.6 by default,
  so 40 % of the tip circle is land); or ``"rectangular"``: a flat bottom tangent to the inscribed circle and
  parallel side walls, of the same opening width at the bottom corners' chord.

Frame: axis along +x through the origin; cross-section in the (y, z) plane; grooves advance by a right-handed
twist about +x (``handedness="left"`` mirrors it); groove k is centred at angle 2 pi k / Z from +y towards +z at
x = 0. The mesh is a closed solid with outward normals (particles outside).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ParameterError, check_range
from .loft import loft_rings, polygon_signed_area, to_trimesh
from .primitives import count, positive

GROOVE_PROFILES = ("arc", "rectangular")


@dataclass(frozen=True)
class FlutedWheelParams:
    """Fluted-wheel geometry. Lengths [m], angles [deg]. Defaults: the study's centre point (Tables 14, 15)."""

    inscribed_diameter: float = 0.038
    """Diameter D of the circle touching the groove bottoms [m] (Table 14: 34 / 38 / 42 mm)."""
    grooves: int = 6
    """Number of grooves Z (Table 14: 5 / 6 / 7)."""
    lead_angle_deg: float = 65.0
    """Lead angle theta between groove helix and end face, on the inscribed circle [deg] (60 / 65 / 70)."""
    working_length: float = 0.030
    """Effective working length L, the axial length of the mesh [m] (Table 15: 20 / 30 / 40 mm)."""
    outer_diameter: float = 0.068
    """Tip-circle diameter [m]; not given by the paper (see module docstring for the 68 mm default)."""
    groove_profile: str = "arc"
    """``"arc"`` or ``"rectangular"``."""
    groove_fraction: float = 0.6
    """Fraction of the groove pitch 2 pi / Z that the groove opening takes on the tip circle (arc profile)
    or at the bottom corners (rectangular profile)."""
    groove_radius: float | None = None
    """Arc profile only: radius of the groove arc [m]; None derives it from ``groove_fraction``."""
    handedness: str = "right"
    """``"right"``: the grooves advance by a positive rotation about +x along +x; ``"left"``: negative."""
    resolution: int = 17
    """Points on each groove arc (odd, so the groove bottom is a vertex); lands and steps scale with it."""
    max_twist_step_deg: float = 3.0
    """Largest twist between consecutive cross-sections along the axis [deg]."""

    @classmethod
    def from_dict(cls, values: dict) -> "FlutedWheelParams":
        """Build from a mapping, refusing unknown keys with the list of accepted ones."""
        names = {f.name for f in fields(cls)}
        for key in values:
            if key not in names:
                raise ParameterError(key, values[key], "a key of FlutedWheelParams: " + ", ".join(sorted(names)))
        return cls(**values)

    @property
    def groove_depth(self) -> float:
        """Radial depth of the grooves [m]: (outer diameter - D) / 2."""
        return 0.5 * (self.outer_diameter - self.inscribed_diameter)

    @property
    def twist_rate(self) -> float:
        """Signed twist of the grooves along the axis [rad/m]: 2 / (D tan theta), sign from ``handedness``."""
        theta = np.radians(self.lead_angle_deg)
        rate = 0.0 if self.lead_angle_deg == 90.0 else 2.0 / (self.inscribed_diameter * np.tan(theta))
        return rate if self.handedness == "right" else -rate


def validate_fluted_wheel(p: FlutedWheelParams) -> FlutedWheelParams:
    """Check every field and the geometry (grooves that open, do not intersect, D < outer diameter).

    Returns ``p`` with integral counts as ``int``; raises :class:`ParameterError` naming the offending field.
    """
    d = positive("inscribed_diameter", p.inscribed_diameter)
    do = positive("outer_diameter", p.outer_diameter)
    if d >= do:
        raise ParameterError("inscribed_diameter", d, f"a diameter below outer_diameter = {do:g} m")
    z = count("grooves", p.grooves, 1)
    check_range("lead_angle_deg", p.lead_angle_deg, 0.0, 90.0, lo_open=True)
    positive("working_length", p.working_length)
    if p.groove_profile not in GROOVE_PROFILES:
        raise ParameterError("groove_profile", p.groove_profile, " or ".join(GROOVE_PROFILES))
    if p.handedness not in ("right", "left"):
        raise ParameterError("handedness", p.handedness, '"right" or "left"')
    check_range("groove_fraction", p.groove_fraction, 0.0, 1.0, lo_open=True, hi_open=True)
    res = count("resolution", p.resolution, 5)
    if res % 2 == 0:
        raise ParameterError("resolution", res, "an odd integer >= 5 (the groove bottom must be a vertex)")
    check_range("max_twist_step_deg", p.max_twist_step_deg, 0.0, 30.0, lo_open=True)
    r_in, r_out = d / 2, do / 2
    half_pitch = np.pi / z
    if p.groove_profile == "arc":
        c, rg = arc_groove_circle(p)
        # adjacent groove circles meet on the bisector at distance t = c cos(pi/Z) - sqrt(rg^2 - c^2 sin^2(pi/Z))
        disc = rg * rg - (c * np.sin(half_pitch)) ** 2
        if z > 1 and disc >= 0 and c * np.cos(half_pitch) - np.sqrt(disc) < r_out:
            raise ParameterError(
                "groove_radius" if p.groove_radius is not None else "grooves", p.groove_radius or z,
                "grooves that do not intersect their neighbours inside the tip circle",
                f"Z = {z}, D = {d:g} m, outer diameter {do:g} m leave no land between grooves",
            )
    else:
        # the bottom corners take groove_fraction of the pitch, so neighbours never meet; the walls must reach the rim
        a = p.groove_fraction * half_pitch
        if a >= np.pi / 2 or r_in * np.tan(a) >= r_out:
            raise ParameterError("groove_fraction", p.groove_fraction,
                                 "a rectangular groove narrower than the tip circle (half-angle below 90 deg)")
    return replace(p, grooves=z, resolution=res)


def arc_groove_circle(p: FlutedWheelParams) -> tuple[float, float]:
    """Centre distance from the axis and radius [m] of the arc groove's circle, (c, r_g).

    The circle passes through the groove bottom at r = D/2 (so c - r_g = D/2) and, unless ``groove_radius``
    is given, through the tip circle at +-a with a = groove_fraction * pi / Z:
    c = (R^2 - r^2) / (2 (R cos a - r)) from |P(a) - C| = c - r (R tip radius, r = D/2).
    """
    r_in, r_out = p.inscribed_diameter / 2, p.outer_diameter / 2
    if p.groove_radius is not None:
        rg = positive("groove_radius", p.groove_radius)
        if r_in + 2 * rg <= r_out:
            raise ParameterError("groove_radius", rg, f"a radius above half the groove depth, {(r_out - r_in) / 2:g} m",
                                 "a smaller arc would be a closed hole, not a groove")
        return r_in + rg, rg
    a = p.groove_fraction * np.pi / p.grooves
    denom = r_out * np.cos(a) - r_in
    if denom <= 0:
        raise ParameterError("groove_fraction", p.groove_fraction,
                             f"a groove opening with R cos(a) > D/2 (here a = {np.degrees(a):.1f} deg)")
    c = (r_out**2 - r_in**2) / (2 * denom)
    return c, c - r_in


def groove_outline(p: FlutedWheelParams) -> np.ndarray:
    """One groove's boundary in the frame of a groove centred on +y, from its -angle rim to its +angle rim
    (counter-clockwise along the wheel outline), shape [resolution, 2], (y, z) [m]."""
    r_in, r_out = p.inscribed_diameter / 2, p.outer_diameter / 2
    n = p.resolution
    if p.groove_profile == "arc":
        c, rg = arc_groove_circle(p)
        # rim point at +angle, as seen from the groove circle's centre; the bottom is at angle pi from +y
        a = np.arctan2(*_circle_intersection(r_out, c, rg)[::-1])
        rim = np.array([r_out * np.cos(a), r_out * np.sin(a)])
        beta = np.arctan2(rim[1], rim[0] - c)  # in (0, pi]: angle of the rim on the groove circle
        # from the lower rim (circle angle 2 pi - beta) down through the bottom (pi) to the upper rim (beta)
        t = np.linspace(2 * np.pi - beta, beta, n)
        return np.column_stack([c + rg * np.cos(t), rg * np.sin(t)])
    half_w = r_in * np.tan(p.groove_fraction * np.pi / p.grooves)
    y_rim = np.sqrt(r_out**2 - half_w**2)
    k = (n - 1) // 4 + 1  # points per side wall, its bottom corner included
    m = n - 2 * k  # odd: the bottom's middle, on the inscribed circle, is a vertex
    side = np.linspace(y_rim, r_in, k)
    bottom = np.linspace(-half_w, half_w, m + 2)[1:-1]
    lower = np.column_stack([side, np.full(k, -half_w)])
    upper = np.column_stack([side[::-1], np.full(k, half_w)])
    return np.concatenate([lower, np.column_stack([np.full(m, r_in), bottom]), upper])


def _circle_intersection(r_out: float, c: float, rg: float) -> np.ndarray:
    """Upper intersection point (y, z) of the circle |P| = r_out with the circle |P - (c, 0)| = rg."""
    y = (r_out**2 - rg**2 + c**2) / (2 * c)
    return np.array([y, np.sqrt(max(r_out**2 - y * y, 0.0))])


def wheel_profile(p: FlutedWheelParams) -> np.ndarray:
    """Counter-clockwise cross-section outline of the wheel at x = 0, shape [n, 2], (y, z) [m]."""
    p = validate_fluted_wheel(p)
    r_out = p.outer_diameter / 2
    groove = groove_outline(p)
    a_rim = np.arctan2(groove[-1, 1], groove[-1, 0])
    pitch = 2 * np.pi / p.grooves
    land = pitch - 2 * a_rim
    land_points = max(2, int(np.ceil(land / (2 * a_rim / (p.resolution - 1)))))
    outline = []
    for k in range(p.grooves):
        phi = k * pitch
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        outline.append(groove @ rot.T)
        # land: tip-circle arc to the next groove's first rim point, both ends excluded
        t = phi + a_rim + land * np.arange(1, land_points) / land_points
        outline.append(np.column_stack([r_out * np.cos(t), r_out * np.sin(t)]))
    prof = np.concatenate(outline)
    if polygon_signed_area(prof) <= 0:
        raise ParameterError("groove_profile", p.groove_profile, "a profile giving a counter-clockwise outline")
    return prof


def flute_area(p: FlutedWheelParams) -> float:
    """Cross-sectional area S of one flute [m^2] (eq. 1 of the study): the part of the tip circle's disc that the
    groove removes, from the polygon outline (the tip circle taken as the same polygon's land arcs)."""
    prof = wheel_profile(p)
    r_out = p.outer_diameter / 2
    return float((np.pi * r_out**2 - polygon_signed_area(prof)) / p.grooves)


def fluted_wheel(params: FlutedWheelParams | dict | None = None, **overrides):
    """Watertight mesh of the fluted wheel: the profile extruded along +x over the working length and twisted
    at :attr:`FlutedWheelParams.twist_rate`, with both end faces capped.

    ``params``: a :class:`FlutedWheelParams`, a dict of its fields, or None for the defaults; ``overrides``
    replace single fields. Returns ``trimesh.Trimesh`` [m], outward normals, x in [0, L]. At the defaults it has
    about 5 000 triangles; ``resolution`` scales it.
    """
    p = validate_fluted_wheel(_as_params(params, overrides))
    prof = wheel_profile(p)
    twist = p.twist_rate * p.working_length
    steps = max(1, int(np.ceil(abs(np.degrees(twist)) / p.max_twist_step_deg)))
    xs = np.linspace(0.0, p.working_length, steps + 1)
    rings = []
    for x in xs:
        phi = p.twist_rate * x
        c, s = np.cos(phi), np.sin(phi)
        y = c * prof[:, 0] - s * prof[:, 1]
        z = s * prof[:, 0] + c * prof[:, 1]
        rings.append(np.column_stack([np.full(len(prof), x), y, z]))
    v, f = loft_rings(np.stack(rings), cap_profile=prof)
    return to_trimesh(v, f)


def _as_params(params, overrides) -> FlutedWheelParams:
    if params is None:
        params = FlutedWheelParams()
    elif isinstance(params, dict):
        params = FlutedWheelParams.from_dict(params)
    elif not isinstance(params, FlutedWheelParams):
        raise ParameterError("params", type(params).__name__, "FlutedWheelParams, a dict of its fields, or None")
    if overrides:
        merged = {f.name: getattr(params, f.name) for f in fields(FlutedWheelParams)}
        merged.update(overrides)
        params = FlutedWheelParams.from_dict(merged)
    return params


def _inside_section(seg: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Whether points ``q`` [k, 2] lie inside the closed section made of segments ``seg`` [n, 2, 2] (even-odd
    rule with a ray along +y'; the segments need no order)."""
    a, b = seg[None, :, 0, :], seg[None, :, 1, :]
    qy, qz = q[:, None, 0], q[:, None, 1]
    straddle = (a[..., 1] > qz) != (b[..., 1] > qz)
    with np.errstate(divide="ignore", invalid="ignore"):
        y_cross = a[..., 0] + (qz - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    return (np.count_nonzero(straddle & (y_cross > qy), axis=1) % 2) == 1


def groove_centres(mesh, x: float) -> np.ndarray:
    """Angles [rad] of the groove centres on the section of ``mesh`` by the plane at ``x``, sorted, shape [Z].

    The section crosses the mid radius r_m = (r_min + r_max) / 2 twice per groove (a groove wall meets a circle
    once on each side, arc or rectangular); an interval between consecutive crossings is a groove when the
    middle of its r_m arc lies outside the material. The centre is the mean of the groove's two crossings,
    which are interpolated along the section's segments, so it does not depend on where the vertices fall.
    """
    from trimesh.intersections import mesh_plane

    seg = mesh_plane(mesh, plane_normal=[1.0, 0.0, 0.0], plane_origin=[x, 0.0, 0.0])[:, :, 1:]
    if len(seg) == 0:
        raise ParameterError("mesh", f"no section at x = {x:g} m", "a wheel mesh spanning this x")
    r = np.linalg.norm(seg, axis=2)
    r_mid = 0.5 * (r.min() + r.max())
    s0, s1 = r[:, 0] - r_mid, r[:, 1] - r_mid
    cross = np.nonzero(s0 * s1 < 0)[0]
    w = s0[cross] / (s0[cross] - s1[cross])
    pc = seg[cross, 0] * (1 - w[:, None]) + seg[cross, 1] * w[:, None]
    ang = np.sort(np.arctan2(pc[:, 1], pc[:, 0]))
    if len(ang) < 2:
        return np.array([])
    hi = np.append(ang[1:], ang[0] + 2 * np.pi)
    mid = 0.5 * (ang + hi)
    is_groove = ~_inside_section(seg, r_mid * np.column_stack([np.cos(mid), np.sin(mid)]))
    return np.sort(np.angle(np.exp(1j * mid[is_groove])))


def measure_fluted_wheel(mesh, slices: int = 9) -> dict:
    """Measure a fluted-wheel mesh whose axis is +x: the numbers :class:`FlutedWheelParams` describes.

    Returns a dict: ``grooves`` (groove count on the middle section), ``inscribed_diameter`` and
    ``outer_diameter`` [m] (2 min / 2 max of the vertices' distance from the axis), ``working_length`` [m]
    (x extent), ``lead_angle_deg`` (from the twist rate s of the groove centres, least-squares over
    ``slices`` sections: theta = atan(2 / (D |s|))), ``handedness`` ("right", "left" or "straight" above
    89.95 deg), ``watertight``, ``volume`` [m^3] and ``flute_area`` [m^2]: the cross-section S of one flute
    (eq. 1 of the study), the tip circle's cylinder less the wheel's volume per groove and unit length,
    (pi r_max^2 L - V) / (Z L) (a helical groove keeps its cross-section along the wheel).
    """
    v = np.asarray(mesh.vertices)
    r = np.linalg.norm(v[:, 1:], axis=1)
    x0, x1 = float(v[:, 0].min()), float(v[:, 0].max())
    length = x1 - x0
    d = 2 * float(r.min())
    xs = x0 + length * np.linspace(0.05, 0.95, slices)
    per_slice = [groove_centres(mesh, x) for x in xs]
    z = len(groove_centres(mesh, 0.5 * (x0 + x1)))
    # follow each groove of the first section through the others by the nearest centre, unwrapping angles
    tracks = [per_slice[0].copy()]
    for cs in per_slice[1:]:
        prev = tracks[-1]
        diff = np.angle(np.exp(1j * (cs[None, :] - prev[:, None])))
        step = diff[np.arange(len(prev)), np.argmin(np.abs(diff), axis=1)]
        tracks.append(prev + step)
    tracks = np.array(tracks)
    slopes = np.polyfit(xs, tracks, 1)[0]
    s = float(np.mean(slopes))
    theta = float(np.degrees(np.arctan2(2.0, d * abs(s))))
    return {
        "grooves": z,
        "inscribed_diameter": d,
        "outer_diameter": 2 * float(r.max()),
        "working_length": length,
        "lead_angle_deg": theta,
        "handedness": "straight" if theta > 89.95 else ("right" if s > 0 else "left"),
        "watertight": bool(mesh.is_watertight and mesh.is_winding_consistent),
        "volume": float(mesh.volume),
        "flute_area": float((np.pi * r.max() ** 2 * length - mesh.volume) / (z * length)) if z else float("nan"),
    }
