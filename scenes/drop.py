"""Drop test: a fertilizer particle dropped on a plate; restitution from the rebound height (paper eq. 7).

    warpdem run drop --set material=PC --set drop_height_mm=200 --out runs/drop

e = sqrt(l₂ / l₁) with l₁ the drop height and l₂ the rebound height of the particle's lowest point above the
plate. The plate is an analytic plane of the chosen material; one particle per world.

Rig quantities and their source (paper, "Coefficient of restitution of the fertilizer", eq. 7, Fig. 8): a granule
falls freely onto an impact plate in front of a ruler and background plate; the rebound height is read from the
recording, 5 repeats; plates of PA, PC and PLA, and fertilizer against fertilizer (Table 13: 0.421, 0.422,
0.436, 0.426). Not given, our choices: the drop height (``drop_height_mm`` 200 mm; ``tiny`` 20 mm), what "height"
refers to (the granule's lowest point, for both l₁ and l₂), the plate for fertilizer–fertilizer (a plate of
fertilizer, ``material=fertilizer``), and a sphere for the granule (an irregular granule turns part of the
impact into spin and reads lower). Reading: the first rebound apex (:func:`first_rebound_peak`). The explicit
step loses a little of the impact's energy (first order in dt, about 100 steps per impact); the figures at
``small`` are in the README's "Calibration rigs".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint_state import HostArray, Rows
from warpdem.scenes.diagnosis import NON_NEGATIVE, ContactHypotheses, Diagnosis, Observable, SelftestCase
from warpdem.scenes.params import ParamSet, ParamSpec, contact_specs, register_params, time_step_spec
from warpdem.scenes.readings import world_lowest_point
from warpdem.scenes.scene import Measurement, Scene, SceneOutputs, Simulation
from warpdem.scenes.materials import EQUIVALENT_DIAMETER, FERTILIZER, MATERIAL_NAMES, add_paper_materials
from warpdem.engine.solver import Solver

NAME = "drop"
"""The scene's name (its key in :data:`warpdem.scenes.scene.SCENES`)."""
G = 9.81

PARAMS = register_params(ParamSet(NAME, (
    # main pair: fertilizer against the plate; unset (auto) = Table 13 for the chosen material
    *contact_specs(MATERIAL_NAMES, "PA", None, None, None),
    ParamSpec("drop_height_mm", 200.0, "mm", lo=1.0, hi=5000.0, help="height of the particle's lowest point above the plate"),
    ParamSpec("particle_diameter_mm", EQUIVALENT_DIAMETER * 1e3, "mm", lo=0.1, hi=100.0, help="particle diameter"),
    time_step_spec(),
), MATERIAL_NAMES))


@dataclass
class DropOutputs(SceneOutputs):
    """The drop test's records: ``drop_height`` [W] m, ``lowest_point`` one [W] array of the lowest point of each
    world's granule above the plate [m] per hook sample, and the plate height (``ground_height``)."""

    drop_height: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lowest_point: list = field(default_factory=list)

    checkpoint_static = SceneOutputs.checkpoint_static + ("drop_height",)

    def checkpoint_state(self) -> dict:
        return {**super().checkpoint_state(), "lowest_point": Rows(HostArray(np.float64, self.drop_height.shape))}


DIAGNOSIS = Diagnosis(
    observables=(
        Observable("restitution", "", "coefficient of restitution e = sqrt(rebound height / drop height)",
                   stage="ground", bounds=(0.0, 1.0, "a coefficient of restitution")),
        Observable("rebound_height_mm", "mm", "height of the first rebound of the particle's lowest point",
                   stage="ground", bounds=(0.0, NON_NEGATIVE, "a height")),
    ),
    # a straight drop of one granule depends on the restitution only (no sliding, no rolling model)
    contacts=ContactHypotheses(moves={"restitution": ("restitution", "rebound_height_mm")}),
    # one granule per world: a batch of every condition, candidate and seed builds once (seconds at tiny)
    selftest=SelftestCase(
        conditions=[{"drop_height_mm": 20.0, "material": "PA"}, {"drop_height_mm": 40.0, "material": "PA"},
                    {"drop_height_mm": 30.0, "material": "PA"}, {"drop_height_mm": 30.0, "material": "PLA"}],
        heldout=[2, 3], effects=["cohesion", "ground_bounce", "air_drag"],
        # no set-up case: the measured restitution is read as √(rebound / nominal height), so a mis-set drop
        # height moves it through the reading, which the scene's own e (from its own height) does not model
        hidden_parameters=["pair.fertilizer.PA.restitution"], pairs=[("ground_bounce", "air_drag")], dt=5e-6,
        observables=("restitution", "rebound_height_mm")),
    mechanisms=frozenset({"ground_impact"}),
)
"""What the gap diagnosis needs of the drop test (:mod:`warpdem.scenes.diagnosis`)."""


class DropScene(Scene):
    name = NAME
    description = "drop test: restitution from rebound height"
    params = PARAMS
    presets = {"tiny": {"drop_height_mm": 20.0}, "small": {}, "paper": {}}
    headline = ("restitution", "rebound_height_mm")
    diagnosis = DIAGNOSIS

    def build(self, worlds, seeds, device=None) -> Simulation:
        b = ModelBuilder(len(worlds))
        b.gravity = (0.0, 0.0, -G)
        heights = []
        for w, p in enumerate(worlds):
            add_paper_materials(b, p, w, main=p["material"])
            r = 0.5e-3 * p["particle_diameter_mm"]
            h = 1e-3 * p["drop_height_mm"]
            b.add_plane((0, 0, 0), (0, 0, 1), p["material"], world=w)
            b.add_particle((0.0, 0.0, h + r), r, FERTILIZER, world=w)
            heights.append(h)
        model, state = b.finalize(device, rolling_model="none")
        dts = {p["dt"] for p in worlds}
        dt = dts.pop() if len(dts) == 1 else None
        if dt is None:
            # one particle is cheap: resolve the impact with >= 100 steps. The restitution error of the explicit
            # step is first order in dt: the generic 1/10 of the Hertz time leaves ~12 steps for this soft
            # fertilizer and loses ~3 % of e; 50 steps lose ~1 %; 100 steps ~0.2 %.
            v = math.sqrt(2 * G * max(heights))
            dt = Solver(model, state, impact_speed=v).advice.hertz_time / 100.0
        solver = Solver(model, state, dt=dt, impact_speed=math.sqrt(2 * G * max(heights)), force_dt=self.force_dt)
        e_max = max(model.materials.pair(model.materials.index(FERTILIZER), model.materials.index(p["material"]), w)
                    .restitution for w, p in enumerate(worlds))
        fall = math.sqrt(2 * max(heights) / G)
        sim = Simulation(model, state, solver, list(worlds), list(seeds), duration=fall * (1.0 + 1.1 * max(e_max, 0.05)) + 0.01,
                         hook_interval=2e-4)
        sim.outputs = DropOutputs(drop_height=np.array(heights), ground_height=[0.0] * len(worlds))
        sim.hooks.append(lambda s: s.outputs.lowest_point.append(world_lowest_point(s.model, s.state)))
        return sim

    def measure(self, sim):
        out = []
        z = np.array(sim.outputs.lowest_point)  # [samples, worlds]
        for w in range(len(sim.worlds)):
            h1 = sim.outputs.drop_height[w]
            h2 = max(first_rebound_peak(z[:, w]), 0.0)
            out.append({"restitution": Measurement(math.sqrt(h2 / h1)), "rebound_height_mm": Measurement(1e3 * h2, "mm"),
                        "drop_height_mm": Measurement(1e3 * h1, "mm")})
        return out


def first_rebound_peak(z: np.ndarray) -> float:
    """Height of the first rebound: the first local maximum after the first impact (first local minimum) of
    the sampled height series; a world of a batch keeps bouncing while a higher drop of another world finishes,
    so later, lower peaks and the final rest must not count."""
    rising = np.flatnonzero(np.diff(z) > 0.0)
    if rising.size == 0:
        return float(z[-1])
    impact = int(rising[0])
    falling = np.flatnonzero(np.diff(z[impact:]) < 0.0)
    apex = impact + (int(falling[0]) if falling.size else len(z) - 1 - impact)
    return float(z[apex])


SCENE = DropScene()
