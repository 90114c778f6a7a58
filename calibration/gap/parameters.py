"""The model's own calibrated parameters as hypotheses: "re-fit X" beside "add effect Y".

A mis-set restitution or friction is the commonest real cause of a sim-to-real gap, so the diagnosis tries
the model's calibrated parameters as candidates the same way as the unmodelled effects
(:mod:`warpdem.calibration.gap.effects`): each is swept over a prior around the value the runs use, recalibrated
on the training conditions and judged on the held-out ones. A parameter candidate is set through the scene's
existing parameters — ``pair.<a>.<b>.<property>`` for a contact pair, ``stiffness_scale`` for the softening —
so no scene is edited; its name *is* that key (``pair.fertilizer.PA.restitution``), as ``--set`` takes it.

Which parameters a scene offers (:data:`SCENE_PARAMETERS`): the pair properties its measurement depends on,
of the pairs it uses (fertilizer against the ``material`` of each condition; fertilizer against itself where
granules touch each other), and the stiffness scale where the scene has one. A straight drop of one granule
depends on the restitution only (no sliding, no rolling model), so it offers nothing else.

Prior: the value the runs use (Table 13 unless the preset, the conditions or ``--set`` change it) times
:data:`PRIOR_FACTOR` = [0.7, 1.3], clipped to the property's valid range; the stiffness scale over ×[0.5, 2]
(the softening changes contact times, not the calibrated frictions, so a wider factor). Simplicity
(:func:`complexity`): a parameter re-fit counts 1, an effect 1 + its parameter count — a re-fit is simpler
than new physics, and fewer parameters beat more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.calibration.gap.effects import EFFECTS, EffectParam
from warpdem.errors import ParameterError
from warpdem.scenes.params import did_you_mean

PRIOR_FACTOR = (0.7, 1.3)
"""Prior of a contact-pair parameter: this factor range × the value the runs use."""
STIFFNESS_FACTOR = (0.5, 2.0)
"""Prior of the stiffness scale: this factor range × the value the runs use."""
RANGES = {"restitution": (1e-3, 1.0), "sliding_friction": (0.0, 2.0), "rolling_friction": (0.0, 1.0),
          "stiffness_scale": (1e-4, 1.0)}
"""Valid range of each parameter (the scene's own limits; a prior is clipped to it)."""
MOVES = {"restitution": ("restitution", "rebound_height_mm", "foot_speed_m_per_s", "cvfu_pct"),
         "sliding_friction": ("repose_angle_deg", "foot_speed_m_per_s", "mean_mass_flow_g_per_s", "cell_masses_g"),
         "rolling_friction": ("rolling_distance_mm", "stop_time_s", "repose_angle_deg", "cell_masses_g"),
         "stiffness_scale": ("mean_mass_flow_g_per_s", "pile_height_mm", "restitution")}
"""Observables each parameter moves (documentation, and the separating measurement of an alias group)."""
SCENE_PARAMETERS = {
    "drop": {"self_contact": False, "properties": ("restitution",), "stiffness": False},
    "incline": {"self_contact": False, "properties": ("restitution", "sliding_friction", "rolling_friction"),
                "stiffness": False},
    "repose": {"self_contact": True, "properties": ("restitution", "sliding_friction", "rolling_friction"),
               "stiffness": True},
    "metering": {"self_contact": True, "properties": ("restitution", "sliding_friction", "rolling_friction"),
                 "stiffness": True},
}
"""Per scene: whether granules touch each other (fertilizer–fertilizer pair), the pair properties its results
depend on, and whether it has a ``stiffness_scale``."""


@dataclass(frozen=True)
class ParameterCandidate:
    """A calibrated parameter of the model, tried as the cause of the gap (re-fitted over its prior)."""

    name: str
    """The scene parameter key, e.g. ``pair.fertilizer.PA.restitution`` or ``stiffness_scale``."""
    value: float
    """The value the runs use (the centre of the prior)."""
    lo: float
    hi: float
    property: str
    """restitution | sliding_friction | rolling_friction | stiffness_scale."""
    kind = "parameter"

    @property
    def title(self) -> str:
        if self.name.startswith("pair."):
            _, a, b, prop = self.name.split(".")
            return f"re-fit {a}–{b} {prop.replace('_', ' ')}"
        return f"re-fit {self.name.replace('_', ' ')}"

    @property
    def params(self) -> tuple[EffectParam, ...]:
        return (EffectParam(self.name, "-", self.lo, self.hi, f"the model's value {self.value:.4g}"),)

    @property
    def description(self) -> str:
        return (f"The model's own {self.property.replace('_', ' ')} ({self.value:.4g}) is off: re-fitted over "
                f"[{self.lo:.4g}, {self.hi:.4g}].")

    @property
    def observables(self) -> tuple[str, ...]:
        return MOVES.get(self.property, ())

    @property
    def material(self) -> str | None:
        """The machine material of a fertilizer–material pair (None for other pairs and the stiffness)."""
        if not self.name.startswith("pair."):
            return None
        _, a, b, _ = self.name.split(".")
        others = [m for m in (a, b) if m != "fertilizer"]
        return others[0] if others else None

    def check(self, values: dict) -> dict:
        v = values.get(self.name)
        if v is None or not (math.isfinite(float(v)) and self.lo <= float(v) <= self.hi):
            raise ParameterError(self.name, v, f"a value in [{self.lo:g}, {self.hi:g}]")
        return {self.name: float(v)}

    def prior_grid(self, count: int) -> list[dict]:
        return [{self.name: float(v)} for v in np.linspace(self.lo, self.hi, count)]


def _prior(value: float, factor: tuple, valid: tuple) -> tuple[float, float]:
    return max(valid[0], factor[0] * value), min(valid[1], factor[1] * value)


def _used_value(params, a: str, b: str, prop: str) -> float:
    """The value of pair (a, b)'s ``prop`` in resolved ``params``: a pair key, else the scene's main-pair key
    (fertilizer against ``material``), else Table 13."""
    from warpdem.scenes.materials import pair_defaults

    value = pair_defaults(a, b)[prop]
    if b == params.values.get("material") and params.values.get(prop) is not None:
        value = params[prop]
    return float(params.pair(a, b, prop, value))


def parameter_candidates(scene, preset: str, conditions: list[dict], overrides: dict | None = None
                         ) -> dict[str, ParameterCandidate]:
    """The parameter candidates of ``scene`` at these conditions (see the module docstring), by name.

    A pair property that differs between the conditions (set per condition) is not offered: it has no one
    value to re-fit around."""
    if scene.name not in SCENE_PARAMETERS:
        return {}
    spec = SCENE_PARAMETERS[scene.name]
    resolved = [scene.resolve({**c, **(overrides or {})}, preset=preset) for c in conditions]
    pairs = [("fertilizer", "fertilizer")] if spec["self_contact"] else []
    pairs += list(dict.fromkeys(("fertilizer", str(p["material"])) for p in resolved if "material" in p.values))
    out = {}
    for a, b in pairs:
        for prop in spec["properties"]:
            values = {_used_value(p, a, b, prop) for p in resolved}
            if len(values) != 1 or not values.pop() > 0.0:
                continue
            value = _used_value(resolved[0], a, b, prop)
            lo, hi = _prior(value, PRIOR_FACTOR, RANGES[prop])
            name = f"pair.{a}.{b}.{prop}"
            out[name] = ParameterCandidate(name, value, lo, hi, prop)
    if spec["stiffness"] and len({p["stiffness_scale"] for p in resolved}) == 1:
        value = float(resolved[0]["stiffness_scale"])
        lo, hi = _prior(value, STIFFNESS_FACTOR, RANGES["stiffness_scale"])
        out["stiffness_scale"] = ParameterCandidate("stiffness_scale", value, lo, hi, "stiffness_scale")
    return out


def is_parameter(candidate) -> bool:
    return getattr(candidate, "kind", "effect") == "parameter"


def complexity(candidate) -> int:
    """How much a candidate assumes: 1 for a parameter re-fit, 1 + its parameter count for an effect."""
    return len(candidate.params) + (0 if is_parameter(candidate) else 1)


def catalogue(scene, preset: str, conditions: list[dict], effects: list[str], parameters: list[str] | None = None,
              overrides: dict | None = None) -> dict:
    """The candidates of a diagnosis by name: the named effects, then the parameter candidates (all the scene
    offers when ``parameters`` is None, none for an empty list)."""
    offered = parameter_candidates(scene, preset, conditions, overrides)
    chosen = list(offered) if parameters is None else list(parameters)
    for name in chosen:
        if name not in offered:
            raise ParameterError("--parameters", name, f"parameters of scene {scene.name!r} at these conditions: "
                                 + (", ".join(offered) or "none"), did_you_mean(name, offered))
    return {**{e: EFFECTS[e] for e in effects}, **{n: offered[n] for n in chosen}}
