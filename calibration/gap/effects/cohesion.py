"""Effect: cohesion between granules and against walls (simplified JKR, kernels/cohesion_sjkr.py)."""

from __future__ import annotations

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.errors import ParameterError


class Cohesion(Effect):
    """Cohesion between granules and against walls (moisture bridges, fines): simplified JKR.

    Physics: an attractive normal force F_c = k A with A the contact area and k the cohesion energy density
    (EDEM "JKR cohesion" simplified; kernels/cohesion_sjkr.py). It adds to every pair of a particle material
    with any material. A granule at rest on a flat wall has A ≈ 2 R δ ≈ 1e-7 m², so k ≈ 2.5 kJ/m³ makes F_c
    equal to its weight; damp organic fertilizer reaches a few such weights. Prior: k ∈ [0, 12] kJ/m³.
    Moves: repose angle up (granules hold steeper flanks), restitution down at low impact speed (adhesion
    energy is a larger share of a small kinetic energy), mass flow down and CVFU up in the metering device.
    """

    name = "cohesion"
    title = "cohesion (simplified JKR)"
    order = 20
    params = (EffectParam("cohesion_energy_density", "J/m^3", 0.0, 12000.0, "cohesion energy density k"),)
    observables = ("repose_angle_deg", "restitution", "mass_flow_g_per_s", "cvfu_pct")

    def before_finalize(self, builder, world, values):
        k = values["cohesion_energy_density"]
        others = [m.name for m in builder.materials.materials]
        for a in builder.particle_material_names(world):
            for b in others:
                try:
                    p = builder.pair(a, b, world)
                except ParameterError:  # a pair the scene never meets: nothing to make cohesive
                    continue
                builder.set_pair(a, b, p.restitution, p.sliding_friction, p.rolling_friction,
                                 cohesion_energy_density=k, world=world)
