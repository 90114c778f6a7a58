"""Angle of repose measured from synthetic piles of known angle (cones of packed spheres)."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from warpdem.errors import ParameterError
from warpdem.scenes.measure import heap_repose_angle, repose_angle

R0 = 2.145e-3  # mean particle radius [m]: the study's 4.29 mm equivalent diameter


def synthetic_pile(angle_deg, seed, base_radius=0.08, top_fraction=0.12, toe=True, surface_kept=1.0,
                   wedge_length=None):
    """A pile of random spheres (radius 0.8-1.2 R0) with flank angle ``angle_deg`` on the floor z = 0: a cone
    about the z axis, or with ``wedge_length`` [m] a 2-D heap (wedge) with its crest on the y axis, y in
    [0, wedge_length], flanks towards +x and -x.

    With rho the distance from the axis (cone) or crest (wedge), the free surface is
    z_s(rho) = H - rho tan(angle), flattened for rho < top_fraction * base_radius (a flat top the measurement
    must ignore). Surface spheres touch it from inside (centre one radius along the inward normal), without
    overlapping each other; a jittered lattice of smaller spheres fills the interior; a single layer of loose
    spheres lies on the floor beyond the base (the toe); ``surface_kept`` < 1 removes that fraction of the
    surface layer at random, leaving holes. Returns (position [n, 3], radius [n]).
    """
    rng = np.random.default_rng(seed)
    tan_a = math.tan(math.radians(angle_deg))
    sin_a, cos_a = math.sin(math.radians(angle_deg)), math.cos(math.radians(angle_deg))
    height = base_radius * tan_a
    rho_top = top_fraction * base_radius
    wedge = wedge_length is not None

    def surface(rho):
        return height - np.maximum(rho, rho_top) * tan_a

    def rho_of(p):
        return np.abs(p[:, 0]) if wedge else np.hypot(p[:, 0], p[:, 1])

    def place(rho, u, z):
        """Points at distance rho, transverse coordinate u (wedge: y; cone: azimuth), height z."""
        if wedge:
            return np.stack([rho * np.sign(rng.uniform(-1, 1, rho.size)), u, z], axis=1)
        return np.stack([rho * np.cos(u), rho * np.sin(u), z], axis=1)

    # Surface layer: random sequential addition on the flank, area-uniform.
    plan_area = 2 * base_radius * wedge_length if wedge else math.pi * base_radius**2
    n_try = int(3.0 * plan_area / cos_a / (4 * R0**2))
    rho = base_radius * (rng.uniform(0.0, 1.0, n_try) if wedge else np.sqrt(rng.uniform(0.0, 1.0, n_try)))
    u = rng.uniform(0.0, wedge_length if wedge else 2.0 * math.pi, n_try)
    rad = R0 * rng.uniform(0.8, 1.2, n_try)
    flat = rho < rho_top
    rho_c = np.where(flat, rho, rho - rad * sin_a)
    z_c = surface(rho) - np.where(flat, rad, rad * cos_a)
    centres = place(rho_c, u, z_c)
    ok = (z_c >= rad) & (rho_c >= 0.0)
    kept, kept_r = [], []
    cell = {}
    size = 2.4 * R0 * 1.2
    for c, r in zip(centres[ok], rad[ok]):
        key = tuple((c // size).astype(int))
        clash = False
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for j in cell.get((key[0] + dx, key[1] + dy, key[2] + dz), ()):
                        if np.sum((kept[j] - c) ** 2) < (kept_r[j] + r) ** 2:
                            clash = True
                            break
        if not clash:
            cell.setdefault(key, []).append(len(kept))
            kept.append(c)
            kept_r.append(r)
    surf_x, surf_r = np.array(kept), np.array(kept_r)
    chosen = rng.uniform(size=surf_r.size) < surface_kept

    # Interior: jittered lattice of spheres entirely inside the pile, clear of the surface layer.
    spacing = 2.6 * R0
    g = np.arange(-base_radius, base_radius + spacing, spacing)
    gy = np.arange(0.0, wedge_length, spacing) if wedge else g
    zg = np.arange(R0, height, spacing)
    lat = np.stack(np.meshgrid(g, gy, zg, indexing="ij"), axis=-1).reshape(-1, 3)
    lat += rng.uniform(-0.15, 0.15, lat.shape) * R0
    lat_r = R0 * rng.uniform(0.8, 1.0, lat.shape[0])
    rho_l = rho_of(lat)
    inside = (height - rho_l * tan_a - lat[:, 2]) * cos_a >= lat_r  # distance to the flank plane
    inside &= surface(rho_l) - lat[:, 2] >= lat_r
    inside &= lat[:, 2] >= lat_r
    lat, lat_r = lat[inside], lat_r[inside]
    near = cKDTree(surf_x).query(lat, k=1)[0]
    clear = near >= lat_r + 1.2 * R0
    parts_x, parts_r = [surf_x[chosen], lat[clear]], [surf_r[chosen], lat_r[clear]]

    if toe:  # loose single layer on the floor beyond the base, a quarter covered
        toe_area = 2 * 0.2 * base_radius * wedge_length if wedge else math.pi * 0.44 * base_radius**2
        n_toe = int(0.25 * toe_area / (math.pi * R0**2))
        if wedge:
            rho_t = rng.uniform(base_radius, 1.2 * base_radius, n_toe)
        else:
            rho_t = np.sqrt(rng.uniform(base_radius**2, (1.2 * base_radius) ** 2, n_toe))
        u_t = rng.uniform(0.0, wedge_length if wedge else 2.0 * math.pi, n_toe)
        r_t = R0 * rng.uniform(0.8, 1.2, n_toe)
        parts_x.append(place(rho_t, u_t, r_t))
        parts_r.append(r_t)
    return np.concatenate(parts_x), np.concatenate(parts_r)


def test_the_cone_reading_is_the_chord_below_the_flank_of_a_flat_topped_pile():
    """The rig's two readings on a pile of flank 30° whose top is flat over 30 % of its radius: the flank fit
    gives the flank, the cone reading (apex height over base radius) the chord atan(0.7 tan 30°) = 22.0°."""
    from warpdem.scenes.measure import cone_reading_deg

    x, r = synthetic_pile(30.0, seed=7, top_fraction=0.3)
    result = repose_angle(x, r, centre=(0.0, 0.0, 0.0), floor_height=0.0)
    cone = cone_reading_deg(float((x[:, 2] + r).max()), float(np.nanmean(result.pile_radius)))
    assert abs(result.mean_deg - 30.0) <= 0.7
    assert cone == pytest.approx(math.degrees(math.atan(0.7 * math.tan(math.radians(30.0)))), abs=1.0)
    # a straight cone: the readings agree but for the apex, which granules round off within about a diameter
    x, r = synthetic_pile(30.0, seed=8, top_fraction=0.0)
    result = repose_angle(x, r, centre=(0.0, 0.0, 0.0), floor_height=0.0)
    chord = cone_reading_deg(float((x[:, 2] + r).max()), float(np.nanmean(result.pile_radius)))
    assert 0.0 < result.mean_deg - chord < 1.5


@pytest.mark.parametrize("angle_deg", [15.0, 22.57, 30.0, 40.0])
def test_cone_of_known_angle(angle_deg):
    x, r = synthetic_pile(angle_deg, seed=int(angle_deg * 100))
    result = repose_angle(x, r, centre=(0.0, 0.0, 0.0), floor_height=0.0)
    assert result.valid_sector_count == 8
    assert abs(result.mean_deg - angle_deg) <= 0.5
    assert np.all(np.abs(result.sector_deg - angle_deg) <= 1.5)
    assert result.sd_deg < 1.0
    # The base radius found is that of the cone, not of the loose toe around it.
    assert np.all(np.abs(result.pile_radius - 0.08) < 0.1 * 0.08)


def test_centre_and_floor_estimated():
    x, r = synthetic_pile(25.0, seed=7)
    shift = np.array([0.3, -0.2, 0.05])
    result = repose_angle(x + shift, r)  # centroid on the axis, floor from the lowest particle
    assert abs(result.mean_deg - 25.0) <= 0.5
    assert np.allclose(result.centre[:2], shift[:2], atol=2e-3)
    assert result.floor_height == pytest.approx(shift[2], abs=1e-12)  # the toe spheres rest on the floor


@pytest.mark.parametrize("angle_deg", [15.0, 30.0, 40.0])
def test_rough_surface_with_holes(angle_deg):
    """40 % of the surface layer removed: the highest top of a bin is then often an interior sphere, one
    layer lower; the robust flank fit still recovers the angle."""
    x, r = synthetic_pile(angle_deg, seed=5, surface_kept=0.6)
    result = repose_angle(x, r)
    assert result.valid_sector_count == 8
    assert abs(result.mean_deg - angle_deg) <= 0.5


def test_tilted_axis():
    """The same pile rotated 35 deg about x: measured along the rotated axis, the angle is unchanged."""
    x, r = synthetic_pile(30.0, seed=11)
    c, s = math.cos(math.radians(35.0)), math.sin(math.radians(35.0))
    rot = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    result = repose_angle(x @ rot.T, r, centre=(0.0, 0.0, 0.0), axis=rot @ [0.0, 0.0, 1.0], floor_height=0.0)
    assert abs(result.mean_deg - 30.0) <= 0.5


def test_asymmetric_pile_spread():
    """Half the pile at 20 deg, half at 30 deg: the sectors tell them apart and the SD shows it."""
    x20, r20 = synthetic_pile(20.0, seed=1, toe=False)
    x30, r30 = synthetic_pile(30.0, seed=2, toe=False)
    x = np.concatenate([x20[x20[:, 1] >= 0], x30[x30[:, 1] < 0]])
    r = np.concatenate([r20[x20[:, 1] >= 0], r30[x30[:, 1] < 0]])
    result = repose_angle(x, r, centre=(0.0, 0.0, 0.0), floor_height=0.0, sector_count=4)
    # sectors 0, 1 cover y >= 0 (azimuth 0-180 deg), sectors 2, 3 cover y < 0
    assert np.allclose(result.sector_deg[:2], 20.0, atol=0.75)
    assert np.allclose(result.sector_deg[2:], 30.0, atol=0.75)
    assert result.sd_deg == pytest.approx(np.std(result.sector_deg, ddof=1))
    assert result.sd_deg > 4.0


def test_bad_input():
    x, r = synthetic_pile(30.0, seed=3, base_radius=0.04, toe=False)
    with pytest.raises(ParameterError, match="particle_position = 'array of shape"):
        repose_angle(x[:, :2], r)
    with pytest.raises(ParameterError, match="one radius per particle"):
        repose_angle(x, r[:-1])
    with pytest.raises(ParameterError, match="radii > 0"):
        repose_angle(x, -r)
    with pytest.raises(ParameterError, match="non-finite entry at index 2"):
        bad = x.copy()
        bad[2, 1] = np.nan
        repose_angle(bad, r)
    with pytest.raises(ParameterError, match="fit_fraction"):
        repose_angle(x, r, fit_fraction=(0.8, 0.2))
    with pytest.raises(ParameterError, match="axis"):
        repose_angle(x, r, axis=(0.0, 0.0, 0.0))
    with pytest.raises(ParameterError, match="flank spans at least 3 radial bins"):
        repose_angle(x[:5], r[:5])


@pytest.mark.parametrize("angle_deg", [18.0, 35.0])
def test_wedge_heap(angle_deg):
    x, r = synthetic_pile(angle_deg, seed=21, wedge_length=0.05)
    result = heap_repose_angle(x, r, direction=(1.0, 0.0, 0.0))
    assert result.valid_sector_count == 2
    assert np.all(np.abs(result.sector_deg - angle_deg) <= 0.5)
    assert np.all(np.abs(result.pile_radius - 0.08) < 0.1 * 0.08)
    assert result.centre[0] == pytest.approx(0.0, abs=3e-3)


def test_wedge_sides_told_apart():
    """A heap at 20 deg on the +x side and 32 deg on the -x side: sector 0 is the +direction flank."""
    a, ra = synthetic_pile(20.0, seed=4, wedge_length=0.05, toe=False)
    b, rb = synthetic_pile(32.0, seed=5, wedge_length=0.05, toe=False)
    x = np.concatenate([a[a[:, 0] >= 0], b[b[:, 0] < 0]])
    r = np.concatenate([ra[a[:, 0] >= 0], rb[b[:, 0] < 0]])
    result = heap_repose_angle(x, r, crest=(0.0, 0.0, 0.0), floor_height=0.0)
    assert result.sector_deg == pytest.approx([20.0, 32.0], abs=0.5)
    with pytest.raises(ParameterError, match="not along up"):
        heap_repose_angle(x, r, direction=(0.0, 0.0, 2.0))
