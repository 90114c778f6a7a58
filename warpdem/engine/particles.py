"""Particle creation on the host: size distributions, insertion regions and rate-controlled factories.

Everything here works on plain NumPy arrays (SI units, float64) so the engine can copy the result into its
pre-allocated particle slots: a :class:`Factory` says how many particles are due at a time and where they go,
never overlapping the particles that exist already nor each other.

Size distributions follow EDEM's "generation proportion": the class fractions are **mass** fractions. Inside a
class the diameter is drawn from a number distribution (uniform, truncated normal, truncated log-normal or
fixed). The number probability of class k is therefore ``p_k ∝ f_k / E_k[d³]``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from warpdem.engine.checkpoint_state import HostArray, Rng
from warpdem.errors import ParameterError, check_range

_CDF_POINTS = 1025  # tabulation of the in-class cumulative distribution (truncated normal / log-normal)
_SIZE_LAWS = ("uniform", "normal", "lognormal", "fixed")


class InsertionWarning(RuntimeWarning):
    """A factory could not place all the particles that were due (its rate cannot be met in its region)."""


# ---------------------------------------------------------------------------------------------------------
# Size distributions
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SizeClass:
    """One size class of a distribution.

    name: label ("large", "medium", "small").
    fraction: mass fraction of the class in (0, 1]; the fractions of a distribution sum to 1.
    law: in-class number distribution of the diameter: "uniform" on [diameter_min, diameter_max],
        "normal" (``mean`` and ``sd`` in m, truncated to the bounds), "lognormal" (``mean`` is the median
        diameter in m, ``sd`` the standard deviation of ln d, truncated to the bounds) or "fixed"
        (every diameter equals diameter_min == diameter_max).
    diameter_min, diameter_max: class bounds [m].
    """

    name: str
    fraction: float
    law: str
    diameter_min: float
    diameter_max: float
    mean: float | None = None
    sd: float | None = None

    @classmethod
    def fixed(cls, name: str, fraction: float, diameter: float) -> "SizeClass":
        return cls(name, fraction, "fixed", diameter, diameter)

    @classmethod
    def uniform(cls, name: str, fraction: float, diameter_min: float, diameter_max: float) -> "SizeClass":
        return cls(name, fraction, "uniform", diameter_min, diameter_max)

    @classmethod
    def normal(cls, name, fraction, mean, sd, diameter_min, diameter_max) -> "SizeClass":
        return cls(name, fraction, "normal", diameter_min, diameter_max, mean, sd)

    @classmethod
    def lognormal(cls, name, fraction, median, sigma_log, diameter_min, diameter_max) -> "SizeClass":
        return cls(name, fraction, "lognormal", diameter_min, diameter_max, median, sigma_log)


class SizeDistribution:
    """A particle size distribution made of classes with mass fractions (EDEM "generation proportion").

    ``classes``: a non-empty sequence of :class:`SizeClass` whose fractions sum to 1 (within 1e-6).
    Each class is tabulated as a piecewise-uniform number density of the diameter, so the moments reported
    here are exactly those of the diameters :meth:`sample` draws.
    """

    def __init__(self, classes):
        classes = list(classes)
        if not classes:
            raise ParameterError("size_classes", classes, "at least one size class")
        for i, c in enumerate(classes):
            _validate_class(i, c)
        total = sum(float(c.fraction) for c in classes)
        if abs(total - 1.0) > 1e-6:
            raise ParameterError(
                "size_classes[*].fraction (sum)", round(total, 9), "mass fractions summing to 1",
                hint=", ".join(f"{c.name}={c.fraction:g}" for c in classes),
            )
        self.classes = tuple(classes)
        self._tables = [_tabulate(c) for c in classes]
        mass_fraction = np.array([c.fraction for c in classes]) / total
        third = np.array([_moment(t, 3) for t in self._tables])
        number = mass_fraction / third
        self.mass_fractions = mass_fraction
        """Mass fraction of each class, shape [class_count]."""
        self.number_fractions = number / number.sum()
        """Number probability of each class, shape [class_count]: p_k ∝ f_k / E_k[d³]."""

    @property
    def class_count(self) -> int:
        return len(self.classes)

    @property
    def diameter_max(self) -> float:
        """Largest diameter any class can draw [m]."""
        return max(c.diameter_max for c in self.classes)

    @property
    def diameter_min(self) -> float:
        """Smallest diameter any class can draw [m]."""
        return min(c.diameter_min for c in self.classes)

    def moment(self, k: int) -> float:
        """Number-weighted moment E[d^k] of the whole distribution [m^k]."""
        return float(sum(p * _moment(t, k) for p, t in zip(self.number_fractions, self._tables)))

    def mass_weighted_mean_diameter(self) -> float:
        """Mass-weighted mean diameter D_m = Σ m_i d_i / Σ m_i = E[d⁴] / E[d³] [m]."""
        return self.moment(4) / self.moment(3)

    def number_mean_diameter(self) -> float:
        """Number-weighted mean diameter E[d] [m]."""
        return self.moment(1)

    def mean_particle_volume(self) -> float:
        """Expected volume of one particle, π/6 E[d³] [m³]."""
        return math.pi / 6.0 * self.moment(3)

    def sample(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``count`` diameters.

        Returns (diameter [count] in m, class index [count] int32). Classes are drawn with
        :attr:`number_fractions`, then the diameter from the class's in-class distribution.
        """
        count = int(check_range("count", count, 0))
        cls = rng.choice(self.class_count, size=count, p=self.number_fractions).astype(np.int32)
        diameter = np.empty(count)
        for k, (edges, cdf) in enumerate(self._tables):
            sel = np.nonzero(cls == k)[0]
            if sel.size == 0:
                continue
            if edges.size == 1:
                diameter[sel] = edges[0]
            else:
                diameter[sel] = np.interp(rng.random(sel.size), cdf, edges)
        return diameter, cls


def paper_size_distribution() -> SizeDistribution:
    """The fluted-wheel study's fertilizer: large (d >= 5 mm) 15 %, medium (4-5 mm) 80 %, small (< 4 mm) 5 %
    by mass, equivalent diameter 4.29 mm.

    The paper gives only the class fractions and the equivalent diameter, so the in-class laws are our
    choice: large uniform on [5.0, 5.4] mm, medium normal (mean 4.05 mm, SD 0.15 mm) truncated to
    [4.0, 5.0] mm, small uniform on [3.6, 4.0] mm. With these the mass-weighted mean diameter
    (:meth:`SizeDistribution.mass_weighted_mean_diameter`) is 4.29 mm.
    """
    mm = 1e-3
    return SizeDistribution(
        [
            SizeClass.uniform("large", 0.15, 5.0 * mm, 5.4 * mm),
            SizeClass.normal("medium", 0.80, 4.05 * mm, 0.15 * mm, 4.0 * mm, 5.0 * mm),
            SizeClass.uniform("small", 0.05, 3.6 * mm, 4.0 * mm),
        ]
    )


def _validate_class(i: int, c: SizeClass) -> None:
    f = f"size_classes[{i}]"
    if not isinstance(c, SizeClass):
        raise ParameterError(f, c, "a SizeClass")
    check_range(f"{f}.fraction", c.fraction, 0.0, 1.0, lo_open=True)
    if c.law not in _SIZE_LAWS:
        raise ParameterError(f"{f}.law", c.law, "one of " + ", ".join(_SIZE_LAWS))
    check_range(f"{f}.diameter_min", c.diameter_min, 0.0, None, lo_open=True)
    check_range(f"{f}.diameter_max", c.diameter_max, 0.0, None, lo_open=True)
    if c.law == "fixed":
        if c.diameter_max != c.diameter_min:
            raise ParameterError(f"{f}.diameter_max", c.diameter_max, f"equal to diameter_min ({c.diameter_min:g} m) for a fixed class")
        return
    if not c.diameter_max > c.diameter_min:
        raise ParameterError(f"{f}.diameter_max", c.diameter_max, f"a value > diameter_min = {c.diameter_min:g} m (empty class)")
    if c.law in ("normal", "lognormal"):
        if c.mean is None or c.sd is None:
            raise ParameterError(f"{f}.mean", c.mean, f"mean and sd both given for a {c.law} class")
        check_range(f"{f}.mean", c.mean, 0.0, None, lo_open=True)
        check_range(f"{f}.sd", c.sd, 0.0, None, lo_open=True)


def _tabulate(c: SizeClass) -> tuple[np.ndarray, np.ndarray]:
    """(edges [m], CDF at the edges) of the class's piecewise-uniform density; one edge for a fixed class."""
    if c.law == "fixed":
        return np.array([float(c.diameter_min)]), np.array([1.0])
    if c.law == "uniform":
        return np.array([c.diameter_min, c.diameter_max], float), np.array([0.0, 1.0])
    edges = np.linspace(c.diameter_min, c.diameter_max, _CDF_POINTS)
    mid = 0.5 * (edges[1:] + edges[:-1])
    if c.law == "normal":
        density = np.exp(-0.5 * ((mid - c.mean) / c.sd) ** 2)
    else:
        density = np.exp(-0.5 * (np.log(mid / c.mean) / c.sd) ** 2) / mid
    weight = density * np.diff(edges)
    if not weight.sum() > 0.0:
        raise ParameterError(f"size class {c.name!r}.mean", c.mean, "a distribution with weight inside [diameter_min, diameter_max]")
    cdf = np.concatenate([[0.0], np.cumsum(weight)])
    return edges, cdf / cdf[-1]


def _moment(table, k: int) -> float:
    """E[d^k] of a piecewise-uniform density given by its edges and CDF."""
    edges, cdf = table
    if edges.size == 1:
        return float(edges[0] ** k)
    a, b = edges[:-1], edges[1:]
    w = np.diff(cdf)
    return float(np.sum(w * (b ** (k + 1) - a ** (k + 1)) / ((k + 1) * (b - a))))


# ---------------------------------------------------------------------------------------------------------
# Insertion regions
# ---------------------------------------------------------------------------------------------------------


class BoxRegion:
    """Axis-aligned box [lo, hi] (each a 3-vector in m). A sphere is placed only entirely inside."""

    def __init__(self, lo, hi):
        self.lo = _vec3("region.lo", lo)
        self.hi = _vec3("region.hi", hi)
        extent = self.hi - self.lo
        if not np.all(extent > 0.0):
            raise ParameterError("region.hi - region.lo", extent.tolist(), "positive extent on every axis (a box of zero volume cannot hold particles)")
        self.volume = float(np.prod(extent))
        """Region volume [m³]."""
        self.bounds = (self.lo, self.hi)

    def fits(self, radius: float) -> bool:
        return bool(np.all(self.hi - self.lo >= 2.0 * radius))

    def sample(self, rng, radius):
        """Candidate centres [n, 3] for spheres of ``radius`` [n], and a mask [n] of valid candidates."""
        u = rng.random((radius.size, 3))
        r = radius[:, None]
        p = self.lo + r + u * (self.hi - self.lo - 2.0 * r)
        return p, np.all(self.hi - self.lo >= 2.0 * r, axis=1)


class CylinderRegion:
    """Solid cylinder: base centre ``base`` [m], unit-normalised ``axis``, ``radius`` and ``height`` [m].
    A sphere is placed only entirely inside."""

    def __init__(self, base, axis, radius: float, height: float):
        self.base = _vec3("region.base", base)
        axis = _vec3("region.axis", axis)
        n = np.linalg.norm(axis)
        if not n > 0.0:
            raise ParameterError("region.axis", axis.tolist(), "a non-zero direction")
        self.axis = axis / n
        self.radius = check_range("region.radius", radius, 0.0, None, lo_open=True)
        self.height = check_range("region.height", height, 0.0, None, lo_open=True)
        self.volume = math.pi * self.radius**2 * self.height
        # orthonormal frame (e1, e2, axis)
        helper = np.array([1.0, 0.0, 0.0]) if abs(self.axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        self._e1 = np.cross(self.axis, helper)
        self._e1 /= np.linalg.norm(self._e1)
        self._e2 = np.cross(self.axis, self._e1)
        corners = [self.base + s * self.height * self.axis for s in (0.0, 1.0)]
        pad = self.radius * np.sqrt(np.clip(1.0 - self.axis**2, 0.0, None))
        self.bounds = (np.minimum(*corners) - pad, np.maximum(*corners) + pad)

    def fits(self, radius: float) -> bool:
        return self.radius >= radius and self.height >= 2.0 * radius

    def sample(self, rng, radius):
        """Candidate centres [n, 3] for spheres of ``radius`` [n], and a mask [n] of valid candidates."""
        n = radius.size
        rho_max = np.clip(self.radius - radius, 0.0, None)
        rho = rho_max * np.sqrt(rng.random(n))  # uniform over the disc
        phi = 2.0 * np.pi * rng.random(n)
        h = radius + rng.random(n) * np.clip(self.height - 2.0 * radius, 0.0, None)
        p = (
            self.base
            + (rho * np.cos(phi))[:, None] * self._e1
            + (rho * np.sin(phi))[:, None] * self._e2
            + h[:, None] * self.axis
        )
        return p, (self.radius >= radius) & (self.height >= 2.0 * radius)


class MeshRegion:
    """The inside of a closed, outward-oriented triangle mesh (a ``trimesh.Trimesh`` in m).

    Inside tests and clearances use Warp's mesh queries (kernels/insertion.py). A sphere is placed only where
    its centre is inside and the clearance to the surface is at least its radius.
    """

    def __init__(self, mesh):
        import warp as wp

        vertices = np.asarray(getattr(mesh, "vertices", None), dtype=float)
        faces = np.asarray(getattr(mesh, "faces", None), dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1:] != (3,) or faces.ndim != 2 or faces.shape[1:] != (3,) or len(faces) == 0:
            raise ParameterError("region.mesh", type(mesh).__name__, "a triangle mesh with vertices [n, 3] and faces [m, 3]")
        if not mesh.is_watertight:
            raise ParameterError("region.mesh", "open mesh", "a closed (watertight) mesh", hint="an open mesh has no inside; close its holes first")
        volume = float(mesh.volume)
        if volume < 0.0:
            raise ParameterError("region.mesh.volume", volume, "a positive volume", hint="inverted normals: flip the faces (mesh.invert())")
        if not volume > 0.0:
            raise ParameterError("region.mesh.volume", volume, "a positive volume (the mesh encloses nothing)")
        self.volume = volume
        self.bounds = (vertices.min(axis=0), vertices.max(axis=0))
        self._max_distance = float(np.linalg.norm(self.bounds[1] - self.bounds[0])) + 1.0
        self._device = "cpu"
        self._wp_mesh = wp.Mesh(
            points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=self._device),
            indices=wp.array(faces.astype(np.int32).ravel(), dtype=wp.int32, device=self._device),
        )

    def query(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(inside [n] bool, clearance [n] in m) for points [n, 3] in m."""
        import warp as wp

        from warpdem.kernels.insertion import launch_mesh_point_clearance

        points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        n = len(points)
        inside = wp.zeros(n, dtype=wp.int32, device=self._device)
        clearance = wp.zeros(n, dtype=float, device=self._device)
        if n:
            launch_mesh_point_clearance(self._device, mesh_id=self._wp_mesh.id, max_distance=self._max_distance,
                                        point_in=wp.array(points, dtype=wp.vec3, device=self._device),
                                        inside_out=inside, clearance_out=clearance)
        return inside.numpy().astype(bool), clearance.numpy().astype(float)

    def fits(self, radius: float) -> bool:
        return bool(np.all(self.bounds[1] - self.bounds[0] >= 2.0 * radius))

    def sample(self, rng, radius):
        """Candidate centres [n, 3] for spheres of ``radius`` [n], and a mask [n] of valid candidates."""
        lo, hi = self.bounds
        r = radius[:, None]
        p = lo + r + rng.random((radius.size, 3)) * np.clip(hi - lo - 2.0 * r, 0.0, None)
        inside, clearance = self.query(p)
        return p, inside & (clearance >= radius)


def _vec3(field: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ParameterError(field, value, "a 3-vector of numbers") from None
    if not np.all(np.isfinite(v)):
        raise ParameterError(field, v.tolist(), "finite numbers")
    return v


# ---------------------------------------------------------------------------------------------------------
# Overlap test on a cell grid
# ---------------------------------------------------------------------------------------------------------

_HASH = np.array([73856093, 19349663, 83492791], dtype=np.int64)
_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.int64)


class CellGrid:
    """Spheres binned in a hashed cubic cell grid, for overlap queries.

    positions [n, 3] m, radii [n] m; ``cell_size`` [m] must be at least the largest (query + stored) sum of
    radii so that every overlap partner lies in the 27 neighbouring cells. Hash collisions only add
    candidates; the exact distance test decides.
    """

    def __init__(self, positions, radii, cell_size: float):
        self.positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.radii = np.asarray(radii, dtype=float).reshape(-1)
        self.cell_size = float(cell_size)
        keys = self._keys(self._cells(self.positions))
        self._order = np.argsort(keys, kind="stable")
        self._keys_unique, self._start, self._count = np.unique(keys[self._order], return_index=True, return_counts=True)
        self._count_max = int(self._count.max()) if self._count.size else 0

    def _cells(self, p):
        return np.floor(p / self.cell_size).astype(np.int64)

    @staticmethod
    def _keys(cells):
        return np.bitwise_xor.reduce(cells * _HASH, axis=1) if len(cells) else np.zeros(0, np.int64)

    def overlaps(self, positions, radii, self_index=None, gap: float = 0.0) -> np.ndarray:
        """Mask [m] of query spheres (positions [m, 3], radii [m]) that overlap a stored sphere, i.e. whose
        centre distance is below r_i + r_j + gap.

        With ``self_index`` [m] (the queries are the stored spheres themselves), sphere i is tested only
        against stored spheres j < self_index[i], so that of each overlapping pair only the later one is hit.
        """
        q = np.asarray(positions, dtype=float).reshape(-1, 3)
        qr = np.asarray(radii, dtype=float).reshape(-1)
        hit = np.zeros(len(q), dtype=bool)
        if len(q) == 0 or self._keys_unique.size == 0:
            return hit
        # every (query, neighbouring cell) pair at once: rows of [m · 27]
        keys = self._keys((self._cells(q)[:, None, :] + _OFFSETS[None, :, :]).reshape(-1, 3))
        query = np.repeat(np.arange(len(q)), len(_OFFSETS))
        slot = np.minimum(np.searchsorted(self._keys_unique, keys), self._keys_unique.size - 1)
        found = self._keys_unique[slot] == keys
        query, start, count = query[found], self._start[slot[found]], self._count[slot[found]]
        limit = None if self_index is None else np.asarray(self_index)[query]
        for k in range(self._count_max):  # the k-th stored sphere of each cell
            valid = np.nonzero((count > k) & ~hit[query])[0]
            if valid.size == 0:
                break
            rows = query[valid]
            j = self._order[start[valid] + k]
            d = q[rows] - self.positions[j]
            reach = qr[rows] + self.radii[j] + gap
            close = np.einsum("ij,ij->i", d, d) < reach * reach
            if limit is not None:
                close &= j < limit[valid]
            hit[rows[close]] = True
        return hit


# ---------------------------------------------------------------------------------------------------------
# Factory
# ---------------------------------------------------------------------------------------------------------


class Factory:
    """Inserts particles into a region at a mass rate, without overlaps.

    region: :class:`BoxRegion`, :class:`CylinderRegion` or :class:`MeshRegion`.
    size_distribution: :class:`SizeDistribution`.
    density: particle material density [kg/m³].
    rate: mass rate [kg/s]; ``None`` makes everything due at ``start_time``.
    total_mass [kg] and/or total_count: when to stop (at least one, unless a rate is given: then the factory
        runs forever). With a total mass the factory stops at the last particle that does not exceed it.
    start_time: [s]. velocity: initial velocity of every inserted particle [m/s], 3-vector.
    seed: seed of the factory's own ``numpy.random.Generator`` (sizes and positions).
    world: world id the inserted particles belong to (the caller passes only that world's particles).
    max_attempts: placement rounds per :meth:`place` call before the rest is deferred to the next call.
    patience: when the previous call already deferred particles (the region is full, waiting for room), a call
        stops after this many rounds in a row that place nothing and defers the rest again; otherwise it has
        ``max_attempts`` rounds. (A scene hook calls ``place`` every millisecond: with ``max_attempts`` rounds
        each time a full region made insertion dominate the metering scene's run time.)
    gap: minimum surface gap between inserted and other particles [m].

    Counters: ``delivered_mass`` [kg], ``delivered_count``, ``deferred_count`` (due but not yet placed),
    ``deferral_events`` (calls of :meth:`place` that could not place everything; the first one warns with
    :class:`InsertionWarning`).
    """

    def __init__(
        self, region, size_distribution: SizeDistribution, density: float, rate: float | None = None,
        total_mass: float | None = None, total_count: int | None = None, start_time: float = 0.0,
        velocity=(0.0, 0.0, 0.0), seed: int = 0, world: int = 0, max_attempts: int = 100, gap: float = 0.0,
        patience: int = 5,
    ):
        if not hasattr(region, "sample") or not hasattr(region, "volume"):
            raise ParameterError("factory.region", type(region).__name__, "BoxRegion, CylinderRegion or MeshRegion")
        if not isinstance(size_distribution, SizeDistribution):
            raise ParameterError("factory.size_distribution", type(size_distribution).__name__, "a SizeDistribution")
        self.region = region
        self.size_distribution = size_distribution
        self.density = check_range("factory.density", density, 0.0, None, lo_open=True)
        self.rate = None if rate is None else check_range("factory.rate", rate, 0.0, None, lo_open=True)
        self.total_mass = None if total_mass is None else check_range("factory.total_mass", total_mass, 0.0, None, lo_open=True)
        self.total_count = None if total_count is None else int(check_range("factory.total_count", total_count, 1))
        if self.rate is None and self.total_mass is None and self.total_count is None:
            raise ParameterError("factory.total_mass", None, "total_mass or total_count when no rate is given")
        self.start_time = check_range("factory.start_time", start_time, 0.0)
        self.velocity = _vec3("factory.velocity", velocity)
        self.world = int(check_range("factory.world", world, 0))
        self.max_attempts = int(check_range("factory.max_attempts", max_attempts, 1))
        self.patience = int(check_range("factory.patience", patience, 1))
        self.gap = check_range("factory.gap", gap, 0.0)
        r_max = 0.5 * size_distribution.diameter_max
        if not region.fits(r_max):
            raise ParameterError("factory.region", "too small", f"a region that holds a sphere of diameter {2 * r_max:g} m")
        self.rng = np.random.default_rng(seed)
        self.delivered_mass = 0.0
        self.delivered_count = 0
        self.deferred_count = 0
        self.deferral_events = 0
        self._queue = np.zeros(0)  # diameters [m] drawn, not yet placed, in draw order
        self._due = 0

    def particle_mass(self, radius) -> np.ndarray:
        """Mass [kg] of spheres of ``radius`` [m] (any shape)."""
        return self.density * (4.0 / 3.0) * np.pi * np.asarray(radius, dtype=float) ** 3

    def target_mass(self, t: float) -> float:
        """Mass [kg] that should have been delivered by time ``t`` [s] (inf when unlimited and no rate)."""
        if t < self.start_time:
            return 0.0
        m = math.inf if self.rate is None else self.rate * (t - self.start_time)
        return m if self.total_mass is None else min(m, self.total_mass)

    @property
    def done(self) -> bool:
        """True when the total mass or count has been delivered (never for an unlimited rate)."""
        if self.total_count is not None and self.delivered_count >= self.total_count:
            return True
        if self.total_mass is not None:
            self._fill_queue(1)
            return self.delivered_mass + self.particle_mass(0.5 * self._queue[0]) > self.total_mass * (1 + 1e-12)
        return False

    def _fill_queue(self, count: int) -> None:
        if self._queue.size < count:
            d, _ = self.size_distribution.sample(max(1024, 2 * (count - self._queue.size)), self.rng)
            self._queue = np.concatenate([self._queue, d])

    def due(self, t: float, dt: float) -> int:
        """How many particles to insert in the step [t, t + dt] [s] (including earlier deferred ones).

        Particles are due, in draw order, as long as the delivered mass plus their cumulative mass does not
        exceed the target mass at t + dt; the delivered mass thus lags the rate by less than one particle.
        """
        check_range("dt", dt, 0.0)
        target = self.target_mass(float(t) + float(dt))
        remaining = math.inf if self.total_count is None else self.total_count - self.delivered_count
        if target <= self.delivered_mass or remaining <= 0:
            self._due = 0
            return 0
        n = 0
        while True:
            self._fill_queue(n + 1024)
            cum = self.delivered_mass + np.cumsum(self.particle_mass(0.5 * self._queue))
            n = int(np.searchsorted(cum, target * (1 + 1e-12), side="right"))
            if n < self._queue.size or n >= remaining:
                break
        self._due = int(min(n, remaining))
        return self._due

    def place(self, n: int, existing_positions=None, existing_radii=None) -> tuple[np.ndarray, np.ndarray]:
        """Place up to ``n`` due particles; returns (positions [m, 3] in m, radii [m] in m), m <= n.

        existing_positions [k, 3] m and existing_radii [k] m are the particles already in this world; no new
        particle overlaps them or another new one. What cannot be placed within ``max_attempts`` rounds stays
        due (``deferred_count``) and is tried first at the next call.
        """
        n = int(check_range("n", n, 0))
        self._fill_queue(n)
        radius = 0.5 * self._queue[:n]
        ex_p = np.zeros((0, 3)) if existing_positions is None else np.asarray(existing_positions, float).reshape(-1, 3)
        ex_r = np.zeros(0) if existing_radii is None else np.asarray(existing_radii, float).reshape(-1)
        if len(ex_p) != len(ex_r):
            raise ParameterError("existing_radii", f"length {len(ex_r)}", f"length {len(ex_p)} (one radius per existing position)")
        lo, hi = self.region.bounds
        r_new = float(radius.max()) if n else 0.0
        r_ex = float(ex_r.max()) if ex_r.size else 0.0
        near = np.all((ex_p >= lo - r_new - r_ex - self.gap) & (ex_p <= hi + r_new + r_ex + self.gap), axis=1)
        cell = 2.0 * max(r_new, r_ex) + self.gap
        existing = CellGrid(ex_p[near], ex_r[near], cell) if n else None

        placed = np.zeros(n, dtype=bool)
        pos = np.zeros((n, 3))
        idle = 0  # rounds in a row that placed nothing
        patience = self.patience if self.deferred_count else self.max_attempts
        for _ in range(self.max_attempts if n else 0):
            todo = np.nonzero(~placed)[0]
            if todo.size == 0 or idle >= patience:
                break
            cand, ok = self.region.sample(self.rng, radius[todo])
            ok &= ~existing.overlaps(cand, radius[todo], gap=self.gap)
            done = np.nonzero(placed)[0]
            if done.size:
                ok &= ~CellGrid(pos[done], radius[done], cell).overlaps(cand, radius[todo], gap=self.gap)
            idx = np.nonzero(ok)[0]
            if idx.size > 1:  # candidates of this round against each other: keep the first of each pair
                mutual = CellGrid(cand[idx], radius[todo][idx], cell)
                ok[idx[mutual.overlaps(cand[idx], radius[todo][idx], self_index=np.arange(idx.size), gap=self.gap)]] = False
            pos[todo[ok]] = cand[ok]
            placed[todo[ok]] = True
            idle = 0 if ok.any() else idle + 1

        keep = np.nonzero(placed)[0]
        out_p, out_r = pos[keep], radius[keep]
        self._queue = np.concatenate([self._queue[:n][~placed], self._queue[n:]])
        self.delivered_mass += float(self.particle_mass(out_r).sum())
        self.delivered_count += int(keep.size)
        self.deferred_count = max(0, self._due - int(keep.size))
        self._due = self.deferred_count
        if keep.size < n:
            self.deferral_events += 1
            if self.deferral_events == 1:
                warnings.warn(
                    f"factory (world {self.world}): placed {keep.size} of {n} due particles; "
                    f"{n - keep.size} deferred - the region is too full for rate {self.rate} kg/s",
                    InsertionWarning, stacklevel=2,
                )
        return out_p, out_r

    def initial_velocities(self, count: int) -> np.ndarray:
        """Initial velocities [count, 3] in m/s for ``count`` inserted particles."""
        return np.tile(self.velocity, (int(count), 1))

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the generator, the counters and the
        queue of drawn diameters [m]; region, sizes and rate are the build's."""
        return {"rng": Rng(), "delivered_mass": float, "delivered_count": int, "deferred_count": int,
                "deferral_events": int, "_queue": HostArray(np.float64, (None,)), "_due": int}
