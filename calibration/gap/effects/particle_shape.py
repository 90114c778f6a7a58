"""Effect: granules are two-sphere clumps of the sphere's volume, seated on their support as the sphere was."""

from __future__ import annotations

import math

import numpy as np

from warpdem.calibration.gap.effects.base import Effect, EffectParam


def _axis_to_quaternion(axis: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of the shortest rotation taking +x to the unit vector ``axis``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, axis))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])
    v = np.cross(x, axis)
    q = np.array([v[0], v[1], v[2], 1.0 + c])
    return q / np.linalg.norm(q)


def two_sphere_clump(radius: float, aspect_ratio: float, density: float):
    """Two equal spheres on the body x axis, centres 2a(λ − 1) apart, scaled so that the union has the volume of
    a sphere of ``radius`` [m] (length / width = λ = ``aspect_ratio``)."""
    from warpdem.clumps import Clump

    a, lam = radius, aspect_ratio
    trial = Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=density, resolution=96)
    a *= ((4.0 / 3.0) * math.pi * radius**3 * density / trial.mass) ** (1.0 / 3.0)
    return Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=density, resolution=96)


class ParticleShape(Effect):
    """Granules are not spheres: each sphere becomes a two-sphere clump of the same volume.

    Physics: the study's granules have sphericity 0.97 but are irregular; an elongated clump resists rolling by
    its shape (it must lift its centre to roll) instead of by a rolling-friction coefficient. Aspect ratio
    λ = length / width of the clump, λ ∈ [1.05, 1.6] (3-D scans of organic fertilizer granules); the two
    spheres keep the volume of the original sphere (warpdem.clumps.Clump, exact union volume). Applies to the
    spheres a scene places at build time (a single granule on the incline). A sphere resting on a plate
    becomes a clump lying on it (its long axis in the plate, at an azimuth drawn per world) with the sphere's
    gap to it, so it starts neither overlapping nor hovering (ModelBuilder.replace_sphere_with_clump); a free
    sphere gets a random orientation. Factory-made fills (repose, metering) are not offered: their factories
    insert spheres. Moves: rolling distance down (an elongated body tumbles or rolls on a smaller radius).
    """

    name = "particle_shape"
    title = "particle shape (two-sphere clumps)"
    order = 10
    params = (EffectParam("aspect_ratio", "-", 1.05, 1.6, "clump length / width"),)
    scenes = ("incline",)
    observables = ("rolling_distance_mm",)

    def before_finalize(self, builder, world, values):
        rng = np.random.default_rng(1000 + world)
        spheres = builder.spheres(world)
        cache = {}
        for index, r, material in zip(spheres.index, spheres.radius, spheres.material):
            key = (round(float(r), 9), material)
            if key not in cache:
                density = builder.materials.materials[builder.materials.index(material)].density
                cache[key] = two_sphere_clump(float(r), values["aspect_ratio"], density)
            support = builder.sphere_support(index)
            if support is None:
                q = rng.normal(size=4)
            else:  # long axis in the support plane, at a random azimuth about its normal
                n = support[0].normal
                t = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
                t /= np.linalg.norm(t)
                phi = rng.uniform(0.0, 2.0 * math.pi)
                q = _axis_to_quaternion(math.cos(phi) * t + math.sin(phi) * np.cross(n, t))
            builder.replace_sphere_with_clump(index, cache[key], orientation=q / np.linalg.norm(q))
