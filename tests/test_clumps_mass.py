"""Multi-sphere clumps: mass properties of the union against closed forms, and mesh filling."""

import math

import numpy as np
import pytest
import trimesh
from numpy.polynomial import polynomial as P

from warpdem.engine.clumps import Clump, fill_mesh, rotation_to_quaternion, union_moments
from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.errors import ParameterError

mm = 1e-3


def slab(a, zc, z0, z1):
    """Exact ∫ over the part z0 <= z <= z1 of a sphere (radius a, centre on the z axis at zc) of
    1, z, z^2 and x^2 (disc: ∫x² dA = π ρ⁴ / 4), by polynomial antiderivatives."""
    rho2 = P.polysub([a * a], P.polypow([-zc, 1.0], 2))  # a² - (z - zc)²
    area = np.pi * rho2
    def integ(p):
        q = P.polyint(p)
        return P.polyval(z1, q) - P.polyval(z0, q)
    return np.array([integ(area), integ(P.polymul(area, [0, 1])), integ(P.polymul(area, [0, 0, 1])),
                     integ(np.pi / 4 * P.polypow(rho2, 2))])


def two_sphere_reference(R, r, d):
    """Union of a sphere (R) at z = 0 and one (r) at z = d: volume, z of the centre of mass, axial and
    transverse moments of inertia per unit density about the centre of mass."""
    h0 = (d * d + R * R - r * r) / (2 * d)  # plane of the intersection circle
    m = slab(R, 0, -R, R) + slab(r, d, h0, d + r) - slab(R, 0, h0, R)
    vol, mz, mzz, mxx = m
    # lens volume, closed form: π (R + r - d)² (d² + 2dr - 3r² + 2dR + 6rR - 3R²) / (12 d)
    lens = math.pi * (R + r - d) ** 2 * (d * d + 2 * d * r - 3 * r * r + 2 * d * R + 6 * r * R - 3 * R * R) / (12 * d)
    assert vol == pytest.approx(4 / 3 * math.pi * (R**3 + r**3) - lens, rel=1e-12)
    zc = mz / vol
    axial = 2 * mxx  # ∫(x² + y²)
    transverse = mxx + mzz - vol * zc * zc  # ∫(y² + (z - zc)²)
    return vol, zc, axial, transverse


def test_two_sphere_clump_matches_analytic_union():
    R, r, d = 1.0 * mm, 0.7 * mm, 1.2 * mm
    vol, zc, axial, transverse = two_sphere_reference(R, r, d)
    direction = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    origin = np.array([0.01, 0.02, -0.03])
    rho = 1500.0
    c = Clump([origin, origin + d * direction], [R, r], rho)
    assert c.volume == pytest.approx(vol, rel=2e-4)
    assert c.mass == pytest.approx(rho * vol, rel=2e-4)
    np.testing.assert_allclose(c.centre_of_mass, origin + zc * direction, atol=1e-4 * R)
    np.testing.assert_allclose(c.principal_moments, rho * np.array([axial, transverse, transverse]), rtol=5e-4)
    # the smallest principal axis is the line of centres
    assert abs(c.principal_axes[:, 0] @ direction) == pytest.approx(1.0, abs=1e-6)


def test_union_quadrature_converges():
    R, r, d = 1.0, 0.8, 1.0
    vol = two_sphere_reference(R, r, d)[0]
    errors = [abs(union_moments([[0, 0, 0], [d, 0, 0]], [R, r], n)[0] - vol) / vol for n in (32, 128, 512)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-4


def test_single_sphere_and_disjoint_spheres():
    one = Clump([[0, 0, 0]], [2 * mm], 1000.0)
    np.testing.assert_allclose(one.principal_moments, 0.4 * one.mass * (2 * mm) ** 2, rtol=1e-4)
    # two disjoint equal spheres at ±a: I_axial = 2 (2/5 m R²), I_transverse = 2 (2/5 m R² + m a²)
    a, R = 3 * mm, 1 * mm
    two = Clump([[-a, 0, 0], [a, 0, 0]], [R, R], 1000.0)
    m = 1000.0 * 4 / 3 * math.pi * R**3
    np.testing.assert_allclose(two.principal_moments, [0.8 * m * R * R, 0.8 * m * R * R + 2 * m * a * a,
                                                       0.8 * m * R * R + 2 * m * a * a], rtol=1e-3)


def test_body_frame_reproduces_sphere_centres():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(5, 3)) * mm
    c = Clump(centres, rng.uniform(0.5, 1.0, 5) * mm, 1200.0)
    np.testing.assert_allclose(c.sphere_positions(c.centre_of_mass, c.orientation), centres, atol=1e-12)
    rot = quaternion_to_matrix(c.orientation)
    np.testing.assert_allclose(rot.T @ c.inertia @ rot, np.diag(c.principal_moments), atol=1e-9 * c.principal_moments.max())
    np.testing.assert_allclose(quaternion_to_matrix(rotation_to_quaternion(rot)), rot, atol=1e-12)
    # round trip through half turns (w = 0) and random rotations
    for q in [(1, -1, 0, 0), (0, 0, 1, 0), (0.3, -0.2, 0.9, 0.1), *rng.normal(size=(20, 4))]:
        q = np.array(q, float) / np.linalg.norm(q)
        back = rotation_to_quaternion(quaternion_to_matrix(q))
        assert abs(back @ q) == pytest.approx(1.0, abs=1e-12)  # q and -q are the same rotation


def test_filled_sphere_mesh_has_the_mesh_volume():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=2.5 * mm)
    c = fill_mesh(mesh, 1500.0, sphere_count=10, grid=24)
    assert c.volume == pytest.approx(mesh.volume, rel=0.03)
    assert np.all(np.linalg.norm(c.sphere_centres, axis=1) + c.sphere_radii <= 2.5 * mm * (1 + 1e-6))


def test_filled_box_stays_inside_and_grows_with_sphere_count():
    box = trimesh.creation.box((8 * mm, 4 * mm, 3 * mm))
    few = fill_mesh(box, 1000.0, sphere_count=3, grid=24)
    many = fill_mesh(box, 1000.0, sphere_count=30, grid=24)
    assert few.sphere_count == 3 and many.sphere_count > 3
    half = np.array([4, 2, 1.5]) * mm
    for c in (few, many):
        assert np.all(np.abs(c.sphere_centres) + c.sphere_radii[:, None] <= half * (1 + 1e-5))
    assert few.volume < many.volume < box.volume
    # largest first: the first sphere is the inscribed one of the 3 mm thickness
    assert few.sphere_radii[0] == pytest.approx(1.5 * mm, rel=1e-3)


def test_bad_clump_input():
    with pytest.raises(ParameterError, match=r"clump.radii\[1\]"):
        Clump([[0, 0, 0], [1, 0, 0]], [1.0, -1.0], 1.0)
    with pytest.raises(ParameterError, match="clump.radii"):
        Clump([[0, 0, 0]], [1.0, 2.0], 1.0)
    with pytest.raises(ParameterError, match="clump.density"):
        Clump([[0, 0, 0]], [1.0], 0.0)
    box = trimesh.creation.box((1, 1, 1))
    with pytest.raises(ParameterError, match="closed"):
        fill_mesh(trimesh.Trimesh(box.vertices, box.faces[:-1]), 1000.0)
