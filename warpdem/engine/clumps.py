"""Multi-sphere clumps on the host: rigid clusters of spheres, their mass properties, and mesh filling.

Mass, centre of mass and inertia come from the **union** of the spheres (overlaps counted once), integrated
by rays: along every ray parallel to z the union of the sphere chords is merged exactly, so its length and
its first and second moments in z are exact; the rays sit at the midpoints of an N x N grid over the x-y
footprint. The quadrature is deterministic (no random seed is needed to reproduce it) and converges as the
grid is refined (error well below 1e-3 at the default N = 256 for smooth unions).

The body frame has its origin at the centre of mass and its axes along the principal axes of inertia;
``body_offsets`` are the sphere centres in that frame, ``orientation`` the rotation body -> input frame.
"""

from __future__ import annotations

import numpy as np

from warpdem.errors import ParameterError, check_range


def union_moments(centres, radii, resolution: int = 256) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume [m³], first moments ∫x dV [3] (m⁴) and second moments ∫x_i x_j dV [3, 3] (m⁵) of a union of
    spheres (centres [k, 3] m, radii [k] m), by exact chord merging along z on a ``resolution``² ray grid."""
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    r = np.asarray(radii, dtype=float).reshape(-1)
    res = int(check_range("resolution", resolution, 8))
    origin = c.mean(axis=0)  # moments are taken about a nearby point for round-off, then shifted back
    c = c - origin
    lo = (c[:, :2] - r[:, None]).min(axis=0)
    hi = (c[:, :2] + r[:, None]).max(axis=0)
    h = (hi - lo) / res
    xs = lo[0] + h[0] * (np.arange(res) + 0.5)
    ys = lo[1] + h[1] * (np.arange(res) + 0.5)
    gx, gy = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
    area = h[0] * h[1]
    m0 = 0.0
    m1 = np.zeros(3)
    m2 = np.zeros((3, 3))
    chunk = max(1, 200_000 // max(1, len(r)))
    for s in range(0, gx.size, chunk):
        x, y = gx[s : s + chunk], gy[s : s + chunk]
        half2 = r[None, :] ** 2 - (x[:, None] - c[None, :, 0]) ** 2 - (y[:, None] - c[None, :, 1]) ** 2
        half = np.sqrt(np.clip(half2, 0.0, None))  # a missed sphere is a zero-length chord at its centre
        z0 = c[None, :, 2] - half
        z1 = c[None, :, 2] + half
        order = np.argsort(z0, axis=1)
        z0 = np.take_along_axis(z0, order, axis=1)
        z1 = np.take_along_axis(z1, order, axis=1)
        # with chords sorted by start, the part of chord i not covered by chords before it is
        # [max(z0_i, M), max(z1_i, M)] where M is the running maximum of the earlier ends
        run = np.maximum.accumulate(z1, axis=1)
        prev = np.concatenate([np.full((len(x), 1), -np.inf), run[:, :-1]], axis=1)
        a = np.maximum(z0, prev)
        b = np.maximum(z1, prev)
        length = (b - a).sum(axis=1)
        zm1 = ((b * b - a * a) / 2.0).sum(axis=1)
        zm2 = ((b**3 - a**3) / 3.0).sum(axis=1)
        m0 += area * length.sum()
        m1 += area * np.array([(x * length).sum(), (y * length).sum(), zm1.sum()])
        m2 += area * np.array(
            [
                [(x * x * length).sum(), (x * y * length).sum(), (x * zm1).sum()],
                [(x * y * length).sum(), (y * y * length).sum(), (y * zm1).sum()],
                [(x * zm1).sum(), (y * zm1).sum(), zm2.sum()],
            ]
        )
    # shift back to the input origin: ∫(x+o)(x+o)^T = m2 + o m1^T + m1 o^T + m0 o o^T
    m2 = m2 + np.outer(origin, m1) + np.outer(m1, origin) + m0 * np.outer(origin, origin)
    m1 = m1 + m0 * origin
    return float(m0), m1, m2


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix, shape (3, 3), of the quaternion ``q`` = (x, y, z, w), shape (4,); ``q`` is normalised.

    R = I + 2 w [v]x + 2 [v]x² with v = (x, y, z) (unit quaternion).
    """
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(norm) or norm == 0.0:
        raise ParameterError("quaternion", q.tolist(), "a finite non-zero (x, y, z, w)")
    x, y, z, w = q / norm
    vx = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + 2.0 * w * vx + 2.0 * vx @ vx


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), Warp's order, of a proper rotation matrix [3, 3]; inverse of
    :func:`quaternion_to_matrix`. Shepperd's method: start from the largest of 4w², 4x², 4y², 4z²
    so that no division by a small number occurs (180° rotations included)."""
    m = np.asarray(rot, dtype=float)
    t = np.trace(m)
    big = int(np.argmax([m[0, 0], m[1, 1], m[2, 2], t]))
    if big == 3:
        w = 0.5 * np.sqrt(1.0 + t)
        q = [(m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w), w]
    else:
        i, j, k = big, (big + 1) % 3, (big + 2) % 3
        v = np.zeros(3)
        v[i] = 0.5 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v[j] = (m[j, i] + m[i, j]) / (4 * v[i])
        v[k] = (m[k, i] + m[i, k]) / (4 * v[i])
        q = [*v, (m[k, j] - m[j, k]) / (4 * v[i])]
    q = np.array(q)
    return q / np.linalg.norm(q)


class Clump:
    """A rigid cluster of spheres of one material.

    centres [k, 3] m and radii [k] m in any frame (the "input frame"); density [kg/m³].
    Attributes (SI): volume [m³] and mass [kg] of the union; centre_of_mass [3] m (input frame);
    inertia [3, 3] kg m² about the centre of mass (input frame axes); principal_moments [3] kg m²
    (ascending); principal_axes [3, 3] (columns, right-handed: the body axes in the input frame);
    orientation (x, y, z, w): rotation body -> input frame; body_offsets [k, 3] m: sphere centres in the body
    frame; bounding_radius [m]: largest |offset| + radius.
    """

    def __init__(self, centres, radii, density: float, resolution: int = 256):
        c = np.asarray(centres, dtype=float)
        r = np.asarray(radii, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
            raise ParameterError("clump.centres", c.shape, "an array of shape [k, 3] with k >= 1")
        if r.shape != (len(c),):
            raise ParameterError("clump.radii", r.shape, f"shape [{len(c)}] (one radius per centre)")
        if not np.all(np.isfinite(c)):
            raise ParameterError("clump.centres", "non-finite", "finite coordinates")
        bad = np.nonzero(~(r > 0.0))[0]
        if bad.size:
            raise ParameterError(f"clump.radii[{bad[0]}]", float(r[bad[0]]), "a radius > 0 m")
        self.density = check_range("clump.density", density, 0.0, None, lo_open=True)
        self.sphere_centres = c
        self.sphere_radii = r
        volume, m1, m2 = union_moments(c, r, resolution)
        self.volume = volume
        self.mass = self.density * volume
        com = m1 / volume
        self.centre_of_mass = com
        second = m2 - volume * np.outer(com, com)  # ∫ d d^T dV about the centre of mass
        self.inertia = self.density * (np.trace(second) * np.eye(3) - second)
        moments, axes = np.linalg.eigh(self.inertia)
        if np.linalg.det(axes) < 0.0:
            axes[:, 2] = -axes[:, 2]
        self.principal_moments = moments
        self.principal_axes = axes
        self.orientation = rotation_to_quaternion(axes)
        self.body_offsets = (c - com) @ axes
        self.bounding_radius = float(np.max(np.linalg.norm(self.body_offsets, axis=1) + r))

    @property
    def sphere_count(self) -> int:
        return len(self.sphere_radii)

    def sphere_positions(self, position, orientation) -> np.ndarray:
        """World centres [k, 3] m of the spheres of a clump whose centre of mass is at ``position`` [3] m
        and whose body frame has ``orientation`` (quaternion x, y, z, w, body -> world)."""
        return np.asarray(position, float) + self.body_offsets @ quaternion_to_matrix(orientation).T


def fill_mesh(
    mesh, density: float, sphere_count: int = 20, grid: int = 40, min_radius_fraction: float = 0.05,
    max_overlap: float = 1.0, seed: int = 0, resolution: int = 256,
) -> Clump:
    """A clump that fills a closed trimesh (m) with spheres, greedily, largest first (EDEM-style).

    Candidate centres are the interior points of a ``grid``³ lattice over the mesh bounding box (each jittered
    by up to half a cell with a seeded RNG); the radius of a candidate is its clearance to the surface, so
    every sphere is the maximal inscribed sphere at its centre. Repeatedly the largest candidate not yet
    covered by a chosen sphere is taken, moved uphill in clearance (towards the medial axis) by a
    shrinking pattern search, and added, until ``sphere_count`` spheres, no uncovered candidate, or a radius
    below ``min_radius_fraction`` x the first radius. ``max_overlap`` in [0, 1] caps the overlap depth of two
    spheres, r_i + r_j - |c_i - c_j|, as a fraction of the smaller radius (1 = no cap).
    """
    from warpdem.engine.particles import MeshRegion

    count = int(check_range("fill.sphere_count", sphere_count, 1))
    n = int(check_range("fill.grid", grid, 4))
    min_fraction = check_range("fill.min_radius_fraction", min_radius_fraction, 0.0, 1.0)
    overlap = check_range("fill.max_overlap", max_overlap, 0.0, 1.0)
    region = MeshRegion(mesh)  # refuses open meshes and inverted normals
    lo, hi = region.bounds
    cell = (hi - lo) / n
    rng = np.random.default_rng(seed)
    axes = [lo[i] + cell[i] * (np.arange(n) + 0.5) for i in range(3)]
    pts = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    pts = pts + (rng.random(pts.shape) - 0.5) * cell
    inside, clearance = region.query(pts)
    pts, rad = pts[inside], clearance[inside]
    if pts.size == 0:
        raise ParameterError("fill.grid", grid, "a grid fine enough to put points inside the mesh")
    free = np.ones(len(pts), dtype=bool)
    centres, radii = [], []
    while len(radii) < count and free.any():
        j = int(np.argmax(np.where(free, rad, -1.0)))
        if radii and rad[j] < min_fraction * radii[0]:
            break
        centre, radius = _climb_clearance(region, pts[j], rad[j], 0.5 * float(cell.min()))
        centres.append(centre)
        radii.append(radius)
        d = np.linalg.norm(pts - centre, axis=1)
        free &= d >= radius
        free &= radius + rad - d <= overlap * np.minimum(rad, radius) + 1e-15
    return Clump(np.array(centres), np.array(radii), density, resolution)


_DIRECTIONS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], float
)
_DIRECTIONS /= np.linalg.norm(_DIRECTIONS, axis=1)[:, None]


def _climb_clearance(region, centre, radius, step, levels: int = 8, moves: int = 32):
    """Local maximum of the clearance near ``centre`` (pattern search over 26 directions, step halved per
    level); returns (centre [3] m, clearance there [m])."""
    p, r = np.asarray(centre, float), float(radius)
    for _ in range(levels):
        for _ in range(moves):
            trial = p + step * _DIRECTIONS
            inside, clearance = region.query(trial)
            clearance = np.where(inside, clearance, -1.0)
            best = int(np.argmax(clearance))
            if clearance[best] <= r:
                break
            p, r = trial[best], float(clearance[best])
        step *= 0.5
    return p, r
