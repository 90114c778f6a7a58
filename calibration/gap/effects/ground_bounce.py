"""Effect: the ground is soil (its own material and fertilizer–soil contact), not the simulation's rigid plane."""

from __future__ import annotations

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.errors import ParameterError


class GroundBounce(Effect):
    """The ground the granules land on is soil, not the rigid surface of the simulation.

    Physics: the lowest upward-facing plane of each world (the ground under the outlet, the plate of the drop
    test) gets its own material "soil" (E = 20 MPa, ν = 0.3, ρ = 1500 kg/m³: a loose tilled loam) and a
    fertilizer–soil contact with restitution e_s and sliding friction μ_s. Soil impacts of granules measure
    e ≈ 0.1–0.4 (plastic deformation of the surface) and μ ≈ 0.4–0.8. Prior: e_s ∈ [0.1, 0.4], μ_s ∈ [0.3, 0.8].
    Moves: rebound height and restitution on the ground (down), scatter of granules along the strip (down), so
    the cell masses and CVFU in the metering scene (bouncing granules leave their cell).
    """

    name = "ground_bounce"
    title = "ground bounce (soil contact)"
    order = 70
    params = (EffectParam("soil_restitution", "-", 0.1, 0.4, "restitution of fertilizer on soil"),
              EffectParam("soil_friction", "-", 0.3, 0.8, "sliding friction of fertilizer on soil"))
    needs = ("ground_impact",)
    observables = ("restitution", "rebound_height_mm", "cell_masses_g", "cvfu_pct")
    SOIL = dict(poisson_ratio=0.3, density=1500.0, youngs_modulus=2.0e7)

    def check(self, values):
        return super().check({"soil_friction": 0.5, **values})

    def before_finalize(self, builder, world, values):
        from warpdem.engine.materials import Material

        if "soil" not in [m.name for m in builder.materials.materials]:
            builder.add_material(Material("soil", **self.SOIL))
        ups = [p for p in builder.world_planes(world) if p.normal[2] > 0.99]
        if not ups:
            raise ParameterError("ground_bounce", f"world {world}", "a scene with an upward-facing ground plane")
        ground = min(ups, key=lambda p: p.point[2])
        builder.set_plane_material(ground.index, "soil")
        for mat in builder.particle_material_names(world):
            builder.set_pair(mat, "soil", restitution=values["soil_restitution"],
                             sliding_friction=values["soil_friction"], rolling_friction=0.3, world=world)
