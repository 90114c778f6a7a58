"""Effect: air drag on the granules, and the solver stage that adds it (kernels/drag.py)."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.engine.solver import Stage
from warpdem.kernels.drag import launch_add_air_drag


class AirDrag(Effect):
    """Air drag on the granules (the simulation runs in vacuum).

    Physics: F = −½ ρ_air C_d π R² |v| v (kernels/drag.py), ρ_air = 1.2 kg/m³. Granules of 4.3 mm at 1–3 m/s
    have Re ≈ 300–900, C_d ≈ 0.5 for a sphere and up to ≈ 1.2 for irregular shapes. Prior C_d ∈ [0.4, 1.2].
    Moves: free-fall time up and impact speed down (1–3 % over 0.1–0.5 m), so rebound height and the delay
    between outlet and ground; the free-fall stage of the metering device.
    """

    name = "air_drag"
    title = "air drag"
    order = 80
    params = (EffectParam("drag_coefficient", "-", 0.4, 1.2, "drag coefficient C_d of a granule"),)
    observables = ("rebound_height_mm", "fall_time_s")
    AIR_DENSITY = 1.2

    def before_finalize(self, builder, world, values):
        drag = builder.find_stage(DragStageBuilder)
        if drag is None:
            drag = DragStageBuilder(builder.world_count, self.AIR_DENSITY)
            builder.add_stage(drag)
        drag.drag_coefficient[world] = values["drag_coefficient"]


class DragStageBuilder:
    """Per-world drag coefficients [world_count] collected before ``finalize``; makes the :class:`DragStage`."""

    def __init__(self, world_count: int, air_density: float):
        self.drag_coefficient = np.zeros(world_count, np.float32)
        self.air_density = float(air_density)

    def finalize(self, model, state) -> "DragStage":
        return DragStage(model, self.drag_coefficient, self.air_density)


class DragStage(Stage):
    """Adds air drag (kernels/drag.py) to the particle forces, after the contacts."""

    def __init__(self, model, drag_coefficient: np.ndarray, air_density: float):
        self.world_drag_coefficient = wp.array(drag_coefficient, dtype=float, device=model.device)
        self.air_density = float(air_density)

    def checkpoint_state(self) -> dict:
        """Nothing changes during a run (the coefficients are the build's)."""
        return {}

    def contacts(self, solver):
        m, s = solver.model, solver.state
        launch_add_air_drag(solver, "air_drag", particle_radius=m.particle_radius, particle_world=m.particle_world,
                            world_drag_coefficient=self.world_drag_coefficient, air_density=self.air_density,
                            particle_qd_in=s.particle_qd, particle_active_in=s.particle_active,
                            particle_force_out=s.particle_force)
