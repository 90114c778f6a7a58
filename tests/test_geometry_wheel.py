"""Fluted wheel: watertight over the study's parameter space, measured geometry equals the parameters."""

import itertools

import numpy as np
import pytest

from warpdem.errors import ParameterError
from warpdem.geometry.fluted_wheel import (
    FlutedWheelParams,
    flute_area,
    fluted_wheel,
    measure_fluted_wheel,
    wheel_profile,
)
from warpdem.geometry.loft import polygon_signed_area, triangulate_polygon

# Table 14 (D [mm], Z, theta [deg]) corners and centre, with Table 15 working lengths [mm]
TABLE14 = list(itertools.product((34, 42), (5, 7), (60, 70))) + [(38, 6, 65), (37, 7, 63)]


@pytest.mark.parametrize("d_mm,z,theta", TABLE14)
def test_wheel_measures_back_its_parameters(d_mm, z, theta):
    for length_mm in (20, 40):
        p = FlutedWheelParams(inscribed_diameter=d_mm / 1000, grooves=z, lead_angle_deg=theta,
                              working_length=length_mm / 1000)
        mesh = fluted_wheel(p)
        m = measure_fluted_wheel(mesh)
        assert m["watertight"] and m["volume"] > 0  # closed solid with outward normals
        assert m["grooves"] == z
        assert m["inscribed_diameter"] == pytest.approx(p.inscribed_diameter, rel=1e-9)
        assert m["outer_diameter"] == pytest.approx(p.outer_diameter, rel=1e-9)
        assert m["working_length"] == pytest.approx(p.working_length, rel=1e-9)
        assert abs(m["lead_angle_deg"] - theta) < 0.5
        assert m["handedness"] == "right"
        assert 1000 < len(mesh.faces) < 12000  # modest meshes at default resolution


def test_twist_follows_lead_angle_definition():
    # tan(theta) = lead / (pi D): over one lead the grooves make exactly one turn
    p = FlutedWheelParams(lead_angle_deg=65.0)
    lead = np.pi * p.inscribed_diameter * np.tan(np.radians(65.0))
    assert p.twist_rate * lead == pytest.approx(2 * np.pi, rel=1e-12)
    assert FlutedWheelParams(lead_angle_deg=90.0).twist_rate == 0.0


def test_straight_left_and_rectangular_wheels():
    m = measure_fluted_wheel(fluted_wheel(lead_angle_deg=90.0))
    assert m["handedness"] == "straight" and m["lead_angle_deg"] > 89.9
    m = measure_fluted_wheel(fluted_wheel(handedness="left", lead_angle_deg=62.0))
    assert m["handedness"] == "left" and abs(m["lead_angle_deg"] - 62.0) < 0.5
    mesh = fluted_wheel(groove_profile="rectangular", grooves=5)
    m = measure_fluted_wheel(mesh)
    assert m["watertight"] and m["grooves"] == 5 and abs(m["lead_angle_deg"] - 65.0) < 0.5
    assert m["inscribed_diameter"] == pytest.approx(0.038, rel=1e-9)


def test_volume_equals_section_area_times_length():
    # an extrusion keeps its section area: V = A L (Cavalieri), A from the shoelace formula; exact for straight
    # grooves, and for helical ones the flat facets between sections differ from the helicoid by O(twist step)
    straight = FlutedWheelParams(lead_angle_deg=90.0)
    area = polygon_signed_area(wheel_profile(straight))
    assert fluted_wheel(straight).volume == pytest.approx(area * straight.working_length, rel=1e-9)
    errors = []
    for step in (3.0, 1.0):
        p = FlutedWheelParams(max_twist_step_deg=step)
        errors.append(abs(fluted_wheel(p).volume / (area * p.working_length) - 1))
    assert errors[0] < 2e-3 and errors[1] < errors[0]


def test_flute_area_of_rectangular_groove():
    # rectangular groove: tip-circle segment beyond the wall chord is not removed; check S against a
    # closed form: S = (circular sector area between the rims - kite of the walls) computed independently
    p = FlutedWheelParams(groove_profile="rectangular", resolution=5)
    r_in, r_out = p.inscribed_diameter / 2, p.outer_diameter / 2
    hw = r_in * np.tan(p.groove_fraction * np.pi / p.grooves)
    y_rim = np.sqrt(r_out**2 - hw**2)
    a_rim = np.arcsin(hw / r_out)
    # groove = rectangle (y from r_in to y_rim, width 2 hw) + circular segment beyond the chord at y_rim
    exact = 2 * hw * (y_rim - r_in) + 0.5 * r_out**2 * (2 * a_rim - np.sin(2 * a_rim))
    # the polygon replaces the circular segment by its chord and the lands by polygons: allow their error
    assert flute_area(p) == pytest.approx(exact, rel=2e-2)
    assert flute_area(p) > 0


def test_flute_area_measured_on_the_mesh_matches_the_profile():
    # measure_fluted_wheel reads S off the mesh, (pi r_tip^2 L - V) / (Z L): the profile's own S to within the
    # facets' volume error (above: < 2e-3 at the default twist step; a coarse mesh a little more)
    for p in (FlutedWheelParams(), FlutedWheelParams(inscribed_diameter=0.037, grooves=7, lead_angle_deg=63.0),
              FlutedWheelParams(groove_profile="rectangular", grooves=5),
              FlutedWheelParams(resolution=9, max_twist_step_deg=6.0)):
        assert measure_fluted_wheel(fluted_wheel(p))["flute_area"] == pytest.approx(flute_area(p), rel=6e-3)
    straight = FlutedWheelParams(lead_angle_deg=90.0)  # an extrusion: exact
    assert measure_fluted_wheel(fluted_wheel(straight))["flute_area"] == pytest.approx(flute_area(straight),
                                                                                     rel=1e-9)


def test_ear_clipping_of_concave_polygon():
    # an L-shaped polygon of area 3 and a star: triangles cover the area, all counter-clockwise
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    tri = triangulate_polygon(ell)
    assert len(tri) == 4
    areas = [polygon_signed_area(ell[t]) for t in tri]
    assert min(areas) > 0 and sum(areas) == pytest.approx(3.0)
    t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    star = np.column_stack([np.cos(t), np.sin(t)]) * np.where(np.arange(20) % 2, 0.4, 1.0)[:, None]
    tri = triangulate_polygon(star)
    assert sum(polygon_signed_area(star[k]) for k in tri) == pytest.approx(polygon_signed_area(star))
    with pytest.raises(ParameterError, match="polygon"):
        triangulate_polygon(ell[::-1])


@pytest.mark.parametrize("kwargs,field", [
    (dict(inscribed_diameter=0.07), "inscribed_diameter"),       # D larger than the outer diameter
    (dict(inscribed_diameter=0.068), "inscribed_diameter"),      # D equal to it
    (dict(inscribed_diameter=-0.01), "inscribed_diameter"),
    (dict(outer_diameter=0.0), "outer_diameter"),
    (dict(working_length=0.0), "working_length"),
    (dict(grooves=0), "grooves"),
    (dict(grooves=2.5), "grooves"),
    (dict(lead_angle_deg=0.0), "lead_angle_deg"),
    (dict(lead_angle_deg=95.0), "lead_angle_deg"),
    (dict(grooves=7, groove_radius=0.016), "groove_radius"),     # arcs that cut into each other
    (dict(groove_radius=0.004), "groove_radius"),                 # arc too small to open at the rim
    (dict(grooves=16, groove_fraction=0.95), "grooves"),         # neighbouring grooves intersect
    (dict(groove_profile="vee"), "groove_profile"),
    (dict(handedness="up"), "handedness"),
    (dict(resolution=8), "resolution"),
    (dict(groove_profile="rectangular", grooves=1, groove_fraction=0.6), "groove_fraction"),
    (dict(diameter=0.04), "diameter"),                            # unknown key
])
def test_invalid_wheels_are_refused(kwargs, field):
    with pytest.raises(ParameterError) as err:
        fluted_wheel(**kwargs)
    assert err.value.field == field
    assert field in str(err.value)


def test_resolution_scales_mesh():
    coarse = fluted_wheel(resolution=9)
    fine = fluted_wheel(resolution=33)
    assert len(fine.faces) > 2 * len(coarse.faces)
    assert coarse.is_watertight and fine.is_watertight
