"""What every effect of the library is: parameters with physical priors, the mechanisms it needs, two hooks.

An effect has one or two parameters with physical prior ranges (:class:`EffectParam`) and acts through two
hooks, both per world so a prior sweep is one batched simulation:

- ``before_finalize(builder, world, values)`` — edits the scene's :class:`warpdem.engine.builder.ModelBuilder` just
  before ``finalize``, only through the builder's public editing API (``spheres``, ``replace_sphere_with_clump``,
  ``world_planes`` / ``set_plane_material``, ``pair`` / ``set_pair``, ``mesh_bodies`` / ``set_mesh_kinematics``,
  ``world_factories``, ``find_stage`` / ``add_stage``);
- ``after_build(sim, values_by_world)`` — what needs the built scene: a stage placed by what the scene publishes
  in its typed outputs (:class:`warpdem.scenes.scene.SceneOutputs`: outlets, ground heights, the mesh stage), or
  a host hook of the run (the clump fill of a factory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.errors import ParameterError
from warpdem.scenes.params import did_you_mean


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: SI ``unit``, prior range [lo, hi]."""

    name: str
    unit: str
    lo: float
    hi: float
    help: str = ""


class Effect:
    """Base class; subclasses set ``name``, ``title``, ``params``, ``needs`` and override one or both hooks."""

    name = ""
    title = ""
    order = 100
    """Place in the library's listing (and the order in which the effects of one world are applied)."""
    params: tuple[EffectParam, ...] = ()
    needs: tuple[str, ...] = ()
    """The mechanisms its physics needs of a scene (:data:`warpdem.scenes.diagnosis.MECHANISMS`: a rotating
    body, a ground the granules fall onto, ...): it supports every scene that declares them all (none: every
    scene that can be diagnosed)."""
    observables: tuple[str, ...] = ()
    """Observables its physics says it moves (documentation, and the per-effect tests)."""

    @property
    def description(self) -> str:
        """One line: what the effect is (the first line of its class docstring)."""
        return (type(self).__doc__ or self.title).strip().splitlines()[0]

    def supports(self, scene_name: str) -> bool:
        """Whether ``scene_name`` offers every mechanism the effect needs (its :attr:`~warpdem.scenes.scene.
        Scene.diagnosis`)."""
        from warpdem.scenes.scene import SCENES, get_scene

        declared = get_scene(scene_name).diagnosis if scene_name in SCENES else None
        return declared is not None and set(self.needs) <= set(declared.mechanisms)

    @property
    def scenes(self) -> tuple[str, ...]:
        """The registered scenes it supports (:meth:`supports`), in the registry's order."""
        from warpdem.scenes.scene import SCENES

        return tuple(name for name in SCENES if self.supports(name))

    def check(self, values: dict) -> dict:
        """Every parameter present and inside its prior; returns the values as floats."""
        out = {}
        for p in self.params:
            if p.name not in values:
                raise ParameterError(f"{self.name}.{p.name}", "missing", f"a value in [{p.lo:g}, {p.hi:g}] {p.unit}")
            v = float(values[p.name])
            if not (math.isfinite(v) and p.lo <= v <= p.hi):
                raise ParameterError(f"{self.name}.{p.name}", values[p.name], f"a value in [{p.lo:g}, {p.hi:g}] {p.unit}")
            out[p.name] = v
        extra = set(values) - {p.name for p in self.params}
        if extra:
            name = sorted(extra)[0]
            raise ParameterError(f"{self.name}.{name}", values[name], "one of " + ", ".join(p.name for p in self.params),
                                 did_you_mean(name, [p.name for p in self.params]))
        return out

    def prior_grid(self, count: int) -> list[dict]:
        """``count`` points spread over the prior (a line for one parameter, a Halton-like lattice for two)."""
        if len(self.params) == 1:
            p = self.params[0]
            return [{p.name: float(v)} for v in np.linspace(p.lo, p.hi, count)]
        golden = (math.sqrt(5.0) - 1.0) / 2.0
        out = []
        for k in range(count):
            u = (k + 0.5) / count
            w = (k * golden) % 1.0
            out.append({p.name: p.lo + s * (p.hi - p.lo) for p, s in zip(self.params, (u, w))})
        return out

    def before_finalize(self, builder, world: int, values: dict) -> None:
        pass

    def after_build(self, sim, values_by_world: dict[int, dict]) -> None:
        pass


def rotating(kinematics) -> bool:
    """Whether a mesh body's :class:`warpdem.engine.bodies.Kinematics` turns it about an axis."""
    return float(np.linalg.norm(kinematics.axis_direction)) > 0.0 and kinematics.angular_speed != 0.0
