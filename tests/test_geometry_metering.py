"""Assembly of the metering device: parts, materials (Table 1), clearances and the side walls face; no pinch on
the particle path (every gap measured on the section is a seal below the smallest particle or wide enough for
the largest), and layouts that break a rule are refused by field and range."""

import numpy as np
import pytest

from warpdem.errors import ParameterError
from warpdem.geometry.metering import (
    CLEARANCE_FACTOR,
    PASSAGE_FACTOR,
    Axis,
    MeteringDeviceParams,
    Outlet,
    Part,
    flow_passages,
    housing_outline,
    mesh_parts,
    metering_device_geometry,
)
from warpdem.engine.particles import paper_size_distribution

SIZES = paper_size_distribution()
D_MIN, D_MAX = SIZES.diameter_min, SIZES.diameter_max  # 3.6 and 5.4 mm


def test_parts_and_materials():
    g = metering_device_geometry()
    parts = mesh_parts(g)
    materials = {k: v.material for k, v in parts.items()}
    # Table 1: blocking wheel PA, housing PC, fluted wheel PLA, flap PA, baffle PA
    assert materials == {"hopper": "PC", "housing": "PC", "wheel": "PLA", "blocking_wheel": "PA", "flap": "PA", "baffle": "PA"}
    assert parts["wheel"].role == parts["blocking_wheel"].role == "rotating"
    assert isinstance(g["wheel_axis"], Axis) and np.allclose(g["wheel_axis"].direction, [1, 0, 0])
    assert isinstance(g["outlet"], Outlet) and g["outlet"].size[1] > 0
    for name in ("wheel", "blocking_wheel"):
        assert parts[name].mesh.is_watertight and parts[name].mesh.volume > 0
    # the blocking wheel fills the housing width the working length leaves
    assert parts["blocking_wheel"].mesh.bounds[:, 0] == pytest.approx([0.030, 0.050])
    assert parts["wheel"].mesh.bounds[:, 0] == pytest.approx([0.0, 0.030])


def test_flat_dict_input_and_flap_angle():
    g = metering_device_geometry({"working_length": 0.040, "grooves": 7, "flap_angle_deg": 5.0})
    flap = g["flap"].mesh
    # tip lowered by flap_length sin(alpha) below the hinge
    length = MeteringDeviceParams().flap_length
    assert np.ptp(flap.vertices[:, 2]) == pytest.approx(length * np.sin(np.radians(5.0)))
    assert flap.face_normals[:, 2].min() > 0.99  # top side faces the wheel
    assert g["wheel"].mesh.bounds[1, 0] == pytest.approx(0.040)
    with pytest.raises(ParameterError) as err:
        metering_device_geometry({"flap_angle": 5.0})
    assert err.value.field == "flap_angle"


def test_clearances_and_wall_sides():
    p = MeteringDeviceParams()
    g = metering_device_geometry(p)
    r = p.wheel.outer_diameter / 2
    housing = g["housing"].mesh
    yz = housing.vertices[:, 1:]
    # nothing of the housing, flap or baffle inside the tip circle (plus clearance where given)
    assert np.linalg.norm(yz, axis=1)[np.abs(housing.vertices[:, 0] - 0.025) > 0.02].min() >= r + p.wheel_clearance - 1e-12
    for name in ("flap", "baffle"):
        assert np.linalg.norm(g[name].mesh.vertices[:, 1:], axis=1).min() > r
    # the -y arc faces the wheel axis; the end walls face into the housing
    c = housing.triangles_center
    n = housing.face_normals
    rc = np.linalg.norm(c[:, 1:], axis=1)
    arc = (np.abs(rc - (r + p.wheel_clearance)) < 1e-3) & (np.abs(n[:, 0]) < 1e-9) & (c[:, 1] < -0.021)
    assert arc.sum() > 10 and np.all(np.einsum("ij,ij->i", n[arc][:, 1:], -c[arc][:, 1:]) > 0)
    ends = np.abs(n[:, 0]) > 0.999
    assert np.all(n[ends][:, 0] * (c[ends][:, 0] - 0.025) < 0)
    # hopper outlet sits on the housing inlet
    o = housing_outline(p)
    assert g["hopper"].mesh.bounds[0, 2] == pytest.approx(o["z_top"])


@pytest.mark.parametrize("values,field", [
    ({"flap_angle_deg": -30.0}, "flap_angle_deg"),        # tip raised into the wheel
    ({"flap_angle_deg": 45.0}, "flap_angle_deg"),
    ({"housing_width": 0.03}, "housing_width"),           # no room for L = 30 mm
    ({"inlet_width": 0.2}, "inlet_width"),
    ({"flap_length": 0.2}, "flap_length"),
    ({"wheel_clearance": 0.0}, "wheel_clearance"),
    ({"inscribed_diameter": 0.08}, "inscribed_diameter"),
    ({"baffle_clearance": 0.02}, "baffle_clearance"),
])
def test_bad_layouts_are_refused(values, field):
    with pytest.raises(ParameterError) as err:
        metering_device_geometry(values)
    assert err.value.field == field


# --- no pinch on the particle path ------------------------------------------------------------------------------


def _section_walls(geometry, x):
    """The fixed walls' section by the plane at ``x``: (part name, segment [2, 2] (y, z) m, unit normal [2] on the
    particle side), collinear pieces of one wall merged (the section cuts each quad into two triangles)."""
    from trimesh.intersections import mesh_plane

    walls = []
    for name in ("housing", "flap", "baffle"):
        mesh = geometry[name].mesh
        seg, faces = mesh_plane(mesh, [1.0, 0.0, 0.0], [x, 0.0, 0.0], return_faces=True)
        pieces = [(s, n / np.linalg.norm(n)) for s, n in zip(seg[:, :, 1:], mesh.face_normals[faces][:, 1:])]
        merged = True
        while merged:
            merged = False
            for i, j in ((i, j) for i in range(len(pieces)) for j in range(i + 1, len(pieces))):
                (a, na), (b, nb) = pieces[i], pieces[j]
                shared = [(k, m) for k in (0, 1) for m in (0, 1) if np.linalg.norm(a[k] - b[m]) < 1e-9]
                if shared and na @ nb > 1 - 1e-9:
                    k, m = shared[0]
                    pieces[i] = (np.stack([a[1 - k], b[1 - m]]), na)
                    del pieces[j]
                    merged = True
                    break
        walls += [(name, s, n) for s, n in pieces]
    return walls


def _ray_gaps(walls, r, samples=25):
    """Width of the passage in front of each wall: from points along every wall, a ray along its particle-side
    normal (both sides of the flap and baffle plates) to the first thing it meets: the wheel's tip circle
    (radius ``r``), another wall, or a wall joined to this one (a fixed corner, no passage). Returns
    (part, point [2], gap m, "wheel" / "wall" / "corner") per ray."""
    segs = [s for _, s, _ in walls]
    rows = []
    for name, s, n in walls:
        joined = [min(np.linalg.norm(a - b) for a in s for b in t) < 1e-9 for t in segs]
        for f in (np.arange(samples) + 0.5) / samples:
            p = s[0] + f * (s[1] - s[0])
            for d in ((n, -n) if name in ("flap", "baffle") else (n,)):
                gap, hit = np.inf, None
                b, c = p @ d, p @ p - r * r  # |p + t d| = r
                if b * b >= c and -b - np.sqrt(b * b - c) > 0:
                    gap, hit = -b - np.sqrt(b * b - c), "wheel"
                for t, corner in zip(segs, joined):
                    e, q = t[1] - t[0], t[0] - p
                    den = d[1] * e[0] - d[0] * e[1]
                    if abs(den) < 1e-15:
                        continue
                    dist, u = (q[1] * e[0] - q[0] * e[1]) / den, (d[0] * q[1] - d[1] * q[0]) / den
                    if 1e-9 < dist < gap and 0 <= u <= 1:
                        gap, hit = dist, "corner" if corner else "wall"
                rows.append((name, p, gap, hit))
    return rows


def test_particle_sizes_are_the_study_classes():
    p = MeteringDeviceParams()
    assert (p.particle_diameter_min, p.particle_diameter_max) == pytest.approx((D_MIN, D_MAX))


@pytest.mark.parametrize("values", [
    {},  # the centre point
    {"flap_angle_deg": -5.0}, {"flap_angle_deg": 5.0},  # Table 15's flap angles
    {"inscribed_diameter": 0.034, "grooves": 7, "working_length": 0.040},  # Tables 14-15 extremes
    {"inscribed_diameter": 0.042, "grooves": 5, "working_length": 0.020, "flap_angle_deg": -5.0},
])
def test_no_gap_on_the_particle_path_pinches_a_particle(values):
    """A gap between the smallest and 2.5 x the largest particle diameter wedges particles: a wheel-driven
    particle caught where a wall closes on the wheel, as in the old layout's 56 deg corner between the inlet wall
    and the 1.5 mm housing arc. Every gap on the section must be a seal narrower than the smallest particle
    (housing arc, brush edge, baffle edge: fertilizer passes there only inside the grooves) or at least
    2.5 x the largest, except the clearance between flap and wheel below it, at least 1.5 x the largest."""
    g = metering_device_geometry(values)
    p = MeteringDeviceParams.from_dict(values)
    r = p.wheel.outer_diameter / 2
    rows = _ray_gaps(_section_walls(g, 0.5 * p.wheel.working_length), r)
    rows = [row for row in rows if row[3] != "corner"]
    seals = [row for row in rows if row[2] < D_MIN]
    flap = [row[2] for row in rows if row[0] == "flap" and row[3] == "wheel"]
    others = [row[2] for row in rows if row[2] >= D_MIN and not (row[0] == "flap" and row[3] == "wheel")]
    assert min(others) >= PASSAGE_FACTOR * D_MAX - 1e-9  # inlet, chamber, housing top, outlet, +y wall
    assert min(flap) >= CLEARANCE_FACTOR * D_MAX
    # the seals: only the housing arc below the brush, at the set clearance, facing the wheel
    assert seals and {row[0] for row in seals} == {"housing"} and {row[3] for row in seals} == {"wheel"}
    assert min(row[2] for row in seals) == pytest.approx(p.wheel_clearance, abs=1e-4)  # 5 deg chords of the arc
    brush_z = housing_outline(p)["brush"][1, 1]
    assert max(row[1][1] for row in seals) <= brush_z + 1e-9
    # the narrowest passages as the geometry reports them are the ones measured here
    passages = flow_passages(values)
    assert passages["flap"] == pytest.approx(min(flap), abs=2e-4)
    assert passages["seal"] == p.wheel_clearance and passages["baffle"] == p.baffle_clearance
    assert min(v for k, v in passages.items() if k not in ("seal", "baffle", "flap")) >= PASSAGE_FACTOR * D_MAX
    if values.get("flap_angle_deg", 0.0) == 0.0:  # a horizontal flap: flap_gap below the wheel's lowest point
        assert min(flap) == pytest.approx(p.flap_gap, abs=1e-4)


def test_the_old_corner_was_a_pinch():
    """The measurement sees the defect it guards against: a vertical inlet wall 20 mm from the axis running
    into the housing arc (the previous layout's corner) leaves gaps of every width between the clearance and
    the inlet, here a ray gap near 4.7 mm, between the particle sizes, just above the corner."""
    r, rho = 0.034, 0.0355
    z0 = np.sqrt(rho**2 - 0.02**2)
    wall = ("housing", np.array([[-0.02, 0.049], [-0.02, z0]]), np.array([1.0, 0.0]))
    gaps = [row[2] for row in _ray_gaps([wall], r, samples=50)]
    between = [gap for gap in gaps if D_MIN <= gap < PASSAGE_FACTOR * D_MAX]
    assert between and min(between) < 1.5 * D_MAX


def test_passage_rules_are_refused_by_field_and_range():
    wide = f"{PASSAGE_FACTOR * D_MAX:g}"  # 0.0135 m
    cases = [
        ({"wheel_clearance": 0.005}, "wheel_clearance", [f"{D_MIN:g}", f"{CLEARANCE_FACTOR * D_MAX:g}"]),
        ({"baffle_clearance": 0.004}, "baffle_clearance", [f"{D_MIN:g}"]),
        ({"chamber_gap": 0.010}, "chamber_gap", [wide]),
        ({"right_gap": 0.012}, "right_gap", [wide]),
        ({"inlet_width": 0.012}, "inlet_width", [wide]),
        ({"inlet_height": 0.008}, "inlet_height", [wide]),
        ({"flap_gap": 0.006}, "flap_gap", [f"{CLEARANCE_FACTOR * D_MAX:g}"]),
        ({"flap_angle_deg": -20.0}, "flap_angle_deg", ["[-", "30] deg"]),
        ({"flap_length": 0.060}, "flap_length", ["(0, "]),
        ({"brush_angle_deg": 200.0}, "brush_angle_deg", ["(90, 180]"]),
        ({"brush_angle_deg": 100.0, "chamber_gap": 0.02}, "brush_angle_deg", ["180] deg"]),  # wall above the top
        ({"brush_angle_deg": 110.0}, "inlet_width", [wide]),  # the -y wall would cut the inlet
        ({"hinge_y": 0.01}, "hinge_y", [", 0)"]),
        ({"particle_diameter_max": 0.003}, "particle_diameter_max", ["0.0036"]),
    ]
    for values, field, texts in cases:
        with pytest.raises(ParameterError) as err:
            metering_device_geometry(values)
        assert err.value.field == field, values
        for text in texts:
            assert text in str(err.value), (values, str(err.value))
    # the accepted flap angles leave the flap 1.5 x the largest particle below the wheel at both ends
    with pytest.raises(ParameterError) as err:
        metering_device_geometry({"flap_angle_deg": -20.0})
    lo = float(str(err.value).split("[")[1].split(",")[0])
    assert flow_passages({"flap_angle_deg": lo})["flap"] >= CLEARANCE_FACTOR * D_MAX
    with pytest.raises(ParameterError):
        flow_passages({"flap_angle_deg": lo - 0.2})
