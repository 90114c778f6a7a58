"""Effect: the metering shaft's speed ripples, and the stage that modulates the rotating bodies (kernels/shaft_ripple.py)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from warpdem.calibration.gap.effects.base import Effect, EffectParam, rotating
from warpdem.errors import ParameterError
from warpdem.engine.solver import Stage
from warpdem.kernels.shaft_ripple import launch_apply_shaft_ripple


class ShaftRipple(Effect):
    """The metering shaft does not turn at a constant speed: ω(t) = ω₀ (1 + ε cos 2π f t).

    Physics: DC drive commutation, a chain or gear drive's polygon effect, or shaft eccentricity modulate the
    speed once (or a few times) per revolution; ε is the relative ripple. Prior ε ∈ [0, 0.3], the ripple
    frequency as a multiple of the shaft frequency, f = h n/60 with h ∈ [1, 3]. Applies to every rotating mesh
    body of the world (kernels/shaft_ripple.py). Moves: the outlet
    mass-flow spectrum at f = h n/60 and its sidebands around the groove-passing frequency Z n/60; the cell
    masses (uneven delivery along the strip), so CVFU.
    """

    name = "shaft_ripple"
    title = "shaft-speed ripple"
    order = 40
    params = (EffectParam("ripple_amplitude", "-", 0.0, 0.3, "relative speed ripple ε"),
              EffectParam("ripple_order", "-", 1.0, 3.0, "ripple frequency / shaft frequency"))
    needs = ("rotating_body",)
    observables = ("flow_harmonics", "cell_masses_g", "cvfu_pct")

    def check(self, values):
        return super().check({"ripple_order": 1.0, **values})

    def before_finalize(self, builder, world, values):
        if not any(rotating(b.kinematics) for b in builder.mesh_bodies(world)):
            raise ParameterError("shaft_ripple", f"world {world} without a rotating mesh body",
                                 "a scene with a rotating body (a shaft)")
        ripple = builder.find_stage(RippleStageBuilder)
        if ripple is None:
            ripple = RippleStageBuilder()
            builder.add_stage(ripple)
        ripple.values_by_world[world] = values


class RippleStageBuilder:
    """Per-world ripple values collected before ``finalize``; makes the :class:`RippleStage` on the model's
    mesh stage (registered after it, so it is built)."""

    def __init__(self):
        self.values_by_world: dict[int, dict] = {}

    def finalize(self, model, state) -> "RippleStage":
        from warpdem.engine.bodies import MeshBodiesStage

        bodies = next(e for e in model.extensions if isinstance(e, MeshBodiesStage))
        amp = np.zeros(max(bodies.body_count, 1), np.float32)
        freq = np.zeros_like(amp)
        for b in range(bodies.body_count):
            kin, w = bodies.kinematics[b], int(bodies.body_world[b])
            if w in self.values_by_world and rotating(kin):
                shaft_hz = abs(kin.angular_speed) / (2.0 * math.pi)
                amp[b] = self.values_by_world[w]["ripple_amplitude"]
                freq[b] = self.values_by_world[w]["ripple_order"] * shaft_hz
        return RippleStage(bodies, amp, freq)


class RippleStage(Stage):
    """Applies the shaft ripple to the poses of the mesh stage (runs after it every step)."""

    def __init__(self, bodies, amplitude: np.ndarray, frequency: np.ndarray):
        self.bodies = bodies
        self.amplitude = wp.array(amplitude, dtype=float, device=bodies.device)
        self.frequency = wp.array(frequency, dtype=float, device=bodies.device)

    def checkpoint_state(self) -> dict:
        """Nothing changes during a run (amplitudes and frequencies are the build's; the poses are the mesh
        stage's)."""
        return {}

    def before_contacts(self, solver):
        b = self.bodies
        if b.body_count == 0:
            return
        launch_apply_shaft_ripple(solver, "shaft_ripple", dt=solver.dt, body_axis_direction=b.body_axis_direction,
                                  body_angular_speed=b.body_angular_speed, body_ripple_amplitude=self.amplitude,
                                  body_ripple_frequency=self.frequency, step_counter_in=b.step_counter,
                                  body_center_in=b.body_center, body_transform_out=b.body_transform,
                                  body_angular_velocity_out=b.body_angular_velocity)
