"""The ``settle`` benchmark scene, described once for every code that runs it (warpdem, LIGGGHTS, Yade).

N monodisperse spheres with the fertilizer properties of the paper's Table 13 (R 2.145 mm, E 9.8e7 Pa,
nu 0.314, 1580 kg/m^3; restitution 0.421, sliding friction 0.413, rolling friction 0.181, EPSD rolling), placed
on a simple-cubic lattice of spacing 2.2 R, about 14 layers high, in a square open-top box of planes of the same
material; gravity -z, dt 1e-5 s; settled for 0.3 s (untimed), then timed over S steps in the dense bed.

Geometry (chosen here, the issue fixes only "about 14 layers"): ``k = ceil(sqrt(N / 14))`` lattice sites per
side, so ``k^2`` spheres per layer and ``ceil(N / k^2) <= 14`` layers; layers are filled from the floor, row by
row, the last layer partly. Sphere centres sit at ``(i + 1/2) a`` with ``a = 2.2 R``, so the box side is
``k a`` and every sphere starts ``0.1 R`` clear of its neighbours and of the walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.errors import ParameterError, check_range
from warpdem.scenes.materials import FERTILIZER, MATERIALS, PAIRS

# Table 13 (scenes/materials.py, the one place it is written): the fertilizer and its pair with itself
_FERTILIZER = MATERIALS[FERTILIZER]
_RESTITUTION, _SLIDING, _ROLLING = PAIRS[(FERTILIZER, FERTILIZER)]

SETTLE_LAYERS = 14
"""Target number of lattice layers [-]."""
LATTICE_SPACING_FACTOR = 2.2
"""Lattice spacing over particle radius [-]."""


@dataclass(frozen=True)
class SettleScene:
    """Parameters of the settle benchmark (SI units). Build one with :func:`settle_scene`."""

    particle_count: int
    """Number of spheres N [-]."""
    steps: int
    """Timed steps S [-]."""
    radius: float = 2.145e-3
    """Sphere radius [m]."""
    youngs_modulus: float = _FERTILIZER.E
    """Young's modulus of spheres and walls [Pa]."""
    poisson_ratio: float = _FERTILIZER.poisson_ratio
    """Poisson ratio of spheres and walls [-]."""
    density: float = _FERTILIZER.density
    """Particle density [kg/m^3]."""
    restitution: float = _RESTITUTION
    """Coefficient of restitution, sphere-sphere and sphere-wall [-]."""
    sliding_friction: float = _SLIDING
    """Coefficient of sliding friction [-]."""
    rolling_friction: float = _ROLLING
    """Coefficient of rolling friction (EPSD) [-]."""
    gravity: float = 9.81
    """Gravitational acceleration, pointing to -z [m/s^2]."""
    dt: float = 1e-5
    """Time step [s]."""
    settle_time: float = 0.3
    """Untimed settling before the timed part [s]."""
    jitter: float = 0.0
    """Random offset of every lattice site, uniform in [-jitter R, jitter R] per axis [-]; below 0.1 so no two
    spheres (and no sphere and wall) touch at start. 0 is the literal lattice, whose columns settle straight
    down into stacks (about 2 contacts per sphere); a jitter lets them collapse into a dense random bed."""
    seed: int = 0
    """Seed of the jitter's random generator (NumPy PCG64) [-]."""

    @property
    def lattice_spacing(self) -> float:
        """Lattice spacing a = 2.2 R [m]."""
        return LATTICE_SPACING_FACTOR * self.radius

    @property
    def sites_per_side(self) -> int:
        """Lattice sites along x and along y, k = ceil(sqrt(N / 14)) [-]."""
        return max(1, math.ceil(math.sqrt(self.particle_count / SETTLE_LAYERS)))

    @property
    def layer_count(self) -> int:
        """Lattice layers actually used, ceil(N / k^2) <= 14 [-]."""
        return math.ceil(self.particle_count / self.sites_per_side**2)

    @property
    def box_side(self) -> float:
        """Inner side of the square box, k a [m]; walls at x = 0, x = side, y = 0, y = side, floor z = 0."""
        return self.sites_per_side * self.lattice_spacing

    @property
    def lattice_height(self) -> float:
        """Height of the lattice's bounding layers, layers * a [m] (top of the highest lattice cell)."""
        return self.layer_count * self.lattice_spacing

    @property
    def settle_steps(self) -> int:
        """Untimed steps, round(settle_time / dt) [-]."""
        return int(round(self.settle_time / self.dt))

    @property
    def particle_mass(self) -> float:
        """Mass of one sphere, 4/3 pi R^3 rho [kg]."""
        return 4.0 / 3.0 * math.pi * self.radius**3 * self.density

    def positions(self) -> np.ndarray:
        """Initial sphere centres [m], shape [particle_count, 3]: layers from the floor, rows along x first."""
        k = self.sites_per_side
        idx = np.arange(self.particle_count)
        ix = idx % k
        iy = (idx // k) % k
        iz = idx // (k * k)
        sites = (np.stack([ix, iy, iz], axis=1) + 0.5) * self.lattice_spacing
        if self.jitter > 0.0:
            rng = np.random.default_rng(self.seed)
            sites += rng.uniform(-self.jitter, self.jitter, size=sites.shape) * self.radius
        return sites


def settle_scene(n: int, steps: int, settle_time: float = 0.3, jitter: float = 0.0, seed: int = 0) -> SettleScene:
    """The settle scene for ``n`` spheres timed over ``steps`` steps after ``settle_time`` seconds [s], lattice
    sites moved by up to ``jitter`` radii (see :class:`SettleScene`)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ParameterError("n", n, "an integer >= 1")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ParameterError("steps", steps, "an integer >= 1")
    check_range("settle_time", settle_time, 0.0, None)
    check_range("jitter", jitter, 0.0, 0.1, hi_open=True)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError("seed", seed, "an integer >= 0")
    return SettleScene(
        particle_count=int(n), steps=int(steps), settle_time=float(settle_time), jitter=float(jitter), seed=int(seed)
    )
