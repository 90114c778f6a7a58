"""Effect: a delivery tube between the outlet and the ground (a mesh stage of its own, one tube per world)."""

from __future__ import annotations

import numpy as np

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.errors import ParameterError


class DeliveryTube(Effect):
    """A delivery tube between the outlet and the ground (the soil-bin rig has one; the simulation does not).

    Physics: granules leaving the outlet fall through a vertical tube of inner diameter D_t (open surface,
    material PC), hitting its wall; the wall contacts spread their arrival times and damp the groove-passing
    pulsation before the ground. The tube hangs below the outlet opening that the scene publishes
    (``sim.outputs.outlets`` and ``ground_height`` per world, as the metering scene does), down to 10 mm above
    the ground; its exit is a stage of the path (``tube_exit_mass_g`` / ``tube_exit_flow_g_per_s`` in the
    tube's worlds). Prior D_t ∈ [20, 40] mm (the study's rig: a corrugated tube of ~25–35 mm). Moves: the flow
    harmonics at Z n/60 (down), the cell-mass scatter (down), CVFU (down).
    """

    name = "delivery_tube"
    title = "delivery tube"
    order = 60
    params = (EffectParam("tube_diameter_m", "m", 0.02, 0.04, "inner diameter of the tube"),)
    needs = ("outlet", "ground_impact")
    observables = ("flow_harmonics", "cvfu_pct")

    def after_build(self, sim, values_by_world):
        from warpdem.engine.bodies import MeshBodies
        from warpdem.geometry.primitives import tube

        out = sim.outputs
        if out.outlets is None or out.ground_height is None:
            raise ParameterError("delivery_tube", "a scene without an outlet and a ground in its outputs",
                                 "a scene whose outputs give outlets and ground_height per world")
        bodies = MeshBodies()
        exits = {}  # world -> the tube's exit height [m]
        for w, values in values_by_world.items():
            top, bottom = np.asarray(out.outlets[w].center, float), float(out.ground_height[w]) + 0.01
            mesh = tube(inner_diameter=values["tube_diameter_m"], height=top[2] - bottom, wall_thickness=0.0,
                        segments=32, base_center=(top[0], top[1], bottom))
            bodies.add(mesh, "PC", world=w, name="delivery_tube")
            exits[w] = bottom
        sim.model.extensions.append(bodies.finalize(sim.model, sim.state))
        if getattr(out, "stage_gates", None) is not None:
            out.stage_gates["tube_exit"] = tube_exit_gate(exits, len(sim.worlds), sim.model.device)


def tube_exit_gate(exits: dict, world_count: int, device=None):
    """The stage gate at the tubes' exit height: ``exits`` {world: exit height z [m]}. One horizontal, unbounded
    :class:`~warpdem.engine.sensors.PlaneGate` (downwards positive) at the lowest exit (a tube ends 10 mm above
    its world's ground, and the grounds of a batch are level): the net mass that falls past the exit height,
    through the tube or beside it (the outlet, 50 x 29 mm, is wider than the bare tube, so part of its
    discharge falls outside), so that outlet − tube exit = what the tube region holds. The stage exists in the
    tubes' worlds only."""
    from warpdem.engine.sensors import PlaneGate
    from warpdem.scenes.metering import StageGate

    z = min(exits.values())
    gate = PlaneGate((0.0, 0.0, z), (0.0, 0.0, -1.0), None, world_count=world_count, device=device)
    return StageGate(gate, [z] * world_count, frozenset(exits))
