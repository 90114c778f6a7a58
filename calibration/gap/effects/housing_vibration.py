"""Effect: the housing and hopper of the device shake vertically (an oscillating kinematics of its fixed bodies)."""

from __future__ import annotations

from warpdem.calibration.gap.effects.base import Effect, EffectParam, rotating
from warpdem.errors import ParameterError


class HousingVibration(Effect):
    """The housing and hopper shake (tractor engine, soil-bin carriage): a vertical sinusoidal vibration.

    Physics: every mesh body that does not rotate is given x(t) += A (sin 2π f t) ẑ (warpdem.engine.bodies.Kinematics
    oscillate). Measured frame vibration on tractor-mounted seeders: A ≈ 0.05–0.5 mm at f ≈ 10–40 Hz
    (peak accelerations up to ~2 g). Prior A ∈ [0, 0.5] mm, f ∈ [10, 40] Hz. Moves: the outlet mass-flow
    spectrum at f (a line of its own), the packing in the grooves (cell masses).
    """

    name = "housing_vibration"
    title = "housing vibration"
    order = 50
    params = (EffectParam("amplitude_m", "m", 0.0, 5e-4, "vertical vibration amplitude A"),
              EffectParam("frequency_hz", "Hz", 10.0, 40.0, "vibration frequency f"))
    needs = ("housing",)
    observables = ("flow_harmonics", "cell_masses_g")

    def before_finalize(self, builder, world, values):
        from warpdem.engine.bodies import Kinematics

        bodies = builder.mesh_bodies(world)
        if not bodies:
            raise ParameterError("housing_vibration", "a scene without mesh bodies", "a scene with a housing mesh")
        shake = Kinematics.oscillate(values["amplitude_m"], values["frequency_hz"], (0.0, 0.0, 1.0))
        for body in bodies:
            if not (rotating(body.kinematics) or body.kinematics.oscillation_frequency > 0.0):
                builder.set_mesh_kinematics(body.name, world, body.kinematics + shake)
