"""Effect: the real size distribution is wider (or narrower) than the simulated one, in the fills of factories."""

from __future__ import annotations

import numpy as np

from warpdem.calibration.gap.effects.base import Effect, EffectParam

QUADRATURE = 20000
"""Diameters drawn once (fixed seed) from the scene's distribution to fix the widened law's scale."""


class WidenedSizes:
    """A size distribution whose diameters are those of ``base`` moved away from its mass-weighted mean diameter
    d̄ by the factor s, d' = clip(c (d̄ + s (d − d̄)), d_lo, d_hi), with [d_lo, d_hi] = [0.7 d_min, d_max] of
    ``base`` (so the scene's time step, chosen for its smallest particle, and its slots, reserved for its largest,
    stay valid) and c chosen so that the mean particle volume E[d'³] equals E[d³]: the same mass is the same
    expected particle count, so the slots the scene reserved suffice. Samples like
    :meth:`warpdem.engine.particles.SizeDistribution.sample`."""

    def __init__(self, base, width_factor: float):
        self.base = base
        self.width_factor = float(width_factor)
        self.diameter_min = 0.7 * base.diameter_min
        self.diameter_max = base.diameter_max
        d, _ = base.sample(QUADRATURE, np.random.default_rng(12345))
        self.mean_diameter = float((d**4).sum() / (d**3).sum())
        target = float(np.mean(d**3))
        lo, hi = 0.2, 5.0
        for _ in range(60):  # E[clip(c u)³] rises with c: bisection
            c = 0.5 * (lo + hi)
            lo, hi = (c, hi) if np.mean(self._map(d, c) ** 3) < target else (lo, c)
        self.scale = 0.5 * (lo + hi)

    def _map(self, d, scale):
        u = self.mean_diameter + self.width_factor * (np.asarray(d, float) - self.mean_diameter)
        return np.clip(scale * u, self.diameter_min, self.diameter_max)

    def sample(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        d, k = self.base.sample(count, rng)
        return self._map(d, self.scale), k


class SizeWidth(Effect):
    """The real size distribution is wider (or narrower) than the simulated one.

    Physics: the diameters a factory of the world draws are moved away from the distribution's mass-weighted
    mean diameter d̄ by the factor s: d' = d̄ + s (d − d̄), rescaled so the mean particle mass (so the mass per
    particle count) is kept and clipped to [0.7 d_min, d_max] of the scene's law (:class:`WidenedSizes`).
    Sieve analyses of granular organic fertilizer give a coefficient of variation of d of 10–25 %, against the
    study's three classes. Prior s ∈ [0.5, 2.0]. Moves: packing and flank of piles (repose angle), the
    variability of cell masses (a CVFU contribution).
    """

    name = "size_width"
    title = "size-distribution width"
    order = 30
    params = (EffectParam("width_factor", "-", 0.5, 2.0, "spread factor s of the diameters about the mean"),)
    needs = ("factory_fill",)
    observables = ("repose_angle_deg", "cvfu_pct")

    def before_finalize(self, builder, world, values):
        for factory in builder.world_factories(world):
            factory.size_distribution = WidenedSizes(factory.size_distribution, values["width_factor"])
