"""The Scene protocol: what a scene implements, what it returns, and the registry of scenes.

A scene is a :class:`Scene` subclass in its own module (``scenes/<name>.py``, its object ``SCENE``, its name in
:data:`SCENES`). It declares

- ``name``, ``description``, its parameters ``params`` (a :class:`~warpdem.scenes.params.ParamSet`) and its
  ``presets`` (``tiny`` for tests, ``small`` for minutes on a CPU, ``paper`` for the full study on a GPU) as
  overrides of the parameter defaults;
- ``build(worlds, seeds, device)``, returning a :class:`Simulation` with one world per entry of ``worlds``
  (each a :class:`~warpdem.scenes.params.ResolvedParams`, so every DOE row may differ) and what it publishes in
  :class:`SceneOutputs`;
- ``measure(sim)``, returning one dict of result name -> :class:`Measurement` per world.

Optional: ``headline``, ``conventions``, ``force_dt``, :meth:`Scene.auto_values` and :meth:`Scene.write_outputs`;
``diagnosis`` (a :class:`warpdem.scenes.diagnosis.Diagnosis`): what the calibration and the gap diagnosis need
of the scene (its observables, hypotheses, test set-up, selftest case, the mechanisms it offers effects).
Running a scene (the loop, its progress, frames and the run folder) is :mod:`warpdem.scenes.run`.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from warpdem.engine.checkpoint_state import ListOf, Maybe, Part
from warpdem.errors import ParameterError
from warpdem.scenes.params import ParamSet, ResolvedParams, did_you_mean

PRESETS = ("tiny", "small", "paper")


def jsonable(v):
    """``v`` with NumPy arrays and scalars turned into lists and Python numbers, inside lists, tuples and dicts."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: jsonable(x) for k, x in v.items()}
    return v


@dataclass
class Measurement:
    """A headline number of a scene: value and unit (and optionally its spread)."""

    value: Any
    unit: str = ""
    sd: float | None = None

    def as_dict(self) -> dict:
        out = {"value": jsonable(self.value), "unit": self.unit}
        if self.sd is not None:
            out["sd"] = float(self.sd)
        return out


@dataclass
class SceneOutputs:
    """What a built scene publishes for its hooks, its ``measure``, sensors, effects and tools — typed fields
    in place of string keys. A scene with more to record subclasses it in its own module (a dataclass).

    Checkpoints carry what :meth:`checkpoint_state` declares (:mod:`warpdem.engine.checkpoint_state`); a subclass
    adds its records there and its build-time fields to ``checkpoint_static``. The particle accounting finds the
    factories in it."""

    factories: list = field(default_factory=list)
    """The factories (:class:`warpdem.engine.particles.Factory`) filling the worlds, any number per world."""
    feeder: Any = None
    """The :class:`warpdem.engine.insertion.FactoryFeeder` that runs them (a hook of the simulation), or None."""
    mesh_stage: Any = None
    """The scene's :class:`warpdem.engine.bodies.MeshBodiesStage` (its walls, wheels, cylinders), or None."""
    rotating_bodies: tuple[str, ...] = ()
    """Names of the mesh bodies the scene turns about an axis (the same in every world)."""
    outlets: list | None = None
    """Per world, the outlet opening granules leave the device through (``center`` [3] m, ``size``), or None."""
    ground_height: list[float] | None = None
    """Per world, the height z [m] of the ground the granules land on, or None."""
    advice: Any = None
    """The :class:`warpdem.engine.timestep.TimeStepAdvice` the time step was chosen from, or None (the solver's)."""
    effects: list | None = None
    """Per world, the gap effects it was built with (``build_with_effects``), or None."""
    accounting: Any = None
    """The particle ledger of :func:`warpdem.engine.accounting.start_accounting` (None before it starts)."""

    checkpoint_static = ("rotating_bodies", "outlets", "ground_height", "advice", "effects")
    """The fields the build fixes (a checkpoint does not save them)."""

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves: the factories, their feeder, the mesh stage (saved once, as a stage) and the
        particle ledger."""
        return {"factories": ListOf(Part()), "feeder": Maybe(Part()), "mesh_stage": Maybe(Part()),
                "accounting": Maybe(Part())}


@dataclass
class Simulation:
    """A built scene: model, state, solver and whatever the scene needs to drive and measure it."""

    model: Any
    state: Any
    solver: Any
    worlds: list[ResolvedParams]
    seeds: list[int]
    duration: float
    """Simulated time to run [s]."""
    outputs: SceneOutputs = field(default_factory=SceneOutputs)
    """What the scene publishes (factories, sensors, bodies, its records), typed."""
    hooks: list[Callable] = field(default_factory=list)
    """Called as hook(sim) every ``hook_interval`` of simulated time (factories, sensors, kinematics on host)."""
    hook_interval: float = 1e-3
    bodies: Callable | None = None
    """Returns the list of io.BodyMesh of the current pose for frames (None: no bodies)."""
    plane_reach: Any = None
    """Per analytic plane, the farthest in-plane distance [m] of a particle seen over it in the frames so far
    (the frames' plane patches grow with it), or None before the first frame."""


class Scene:
    """The contract of a scene (see the module docstring): declarations, ``build`` and ``measure``."""

    name: str = ""
    description: str = ""
    params: ParamSet
    presets: dict[str, dict[str, Any]] = {}
    headline: tuple[str, ...] = ()
    """Result names printed by ``warpdem run``."""
    force_dt: bool = False
    """Accept a user dt above the stability limit (``warpdem run --force-dt``)."""
    conventions: dict[str, str] = {}
    """Result name -> its sign convention or definition, copied into ``summary.json`` (e.g. a torque's sign)."""
    diagnosis: Any = None
    """What the gap diagnosis needs of the scene (a :class:`warpdem.scenes.diagnosis.Diagnosis`), or None: the
    scene cannot be diagnosed."""

    def auto_values(self, sim: "Simulation", params: ResolvedParams, world: int) -> dict[str, Any]:
        """Values the scene chose for parameters left ``auto`` (None) in ``params`` of ``world``, beyond those every scene
        resolves the same way (``dt``, ``duration_s``, the main pair's contact properties): see
        :func:`warpdem.scenes.summary.effective_params`. Default: none."""
        return {}

    def write_outputs(self, out: Path, results: list[dict[str, "Measurement"]], worlds: list[ResolvedParams],
                      seeds: list[int]) -> dict[str, Path]:
        """Scene-specific files written into the run folder ``out`` after a run (tables, plots); returns
        name -> path. Default: none."""
        return {}

    def resolve(self, values: dict | None = None, sets=(), preset: str = "small") -> ResolvedParams:
        """Defaults, then the preset's overrides, then ``values``, then ``--set`` strings."""
        if preset not in self.presets:
            raise ParameterError("preset", preset, " | ".join(self.presets), did_you_mean(preset, self.presets))
        merged = dict(self.presets[preset])
        merged.update(values or {})
        return self.params.resolve(merged, sets)

    def build(self, worlds: list[ResolvedParams], seeds: list[int], device=None) -> Simulation:
        raise NotImplementedError

    def measure(self, sim: Simulation) -> list[dict[str, Measurement]]:
        raise NotImplementedError


SCENES = {
    "drop": "warpdem.scenes.drop",
    "incline": "warpdem.scenes.incline",
    "repose": "warpdem.scenes.repose",
    "metering": "warpdem.scenes.metering",
}
"""Scene name -> the module holding its ``SCENE`` (imported on first use by :func:`get_scene`)."""


def batch_wide_parameters(scene: Scene) -> tuple[str, ...]:
    """Parameters every world of one build of ``scene`` must share: its module's ``SHARED`` (one material table,
    one run length), the rolling law and the time step. Worlds that differ in one of them are built apart (the
    gap runner and the DOE campaigns group them so)."""
    shared = getattr(sys.modules.get(type(scene).__module__), "SHARED", ())
    return tuple(dict.fromkeys((*shared, "rolling_model", "dt")))


def batch_key(values, keys: tuple[str, ...]) -> tuple:
    """The values of ``keys`` (:func:`batch_wide_parameters`) in a world's parameters ``values`` as one key:
    worlds with equal keys may share a build."""
    return tuple(str(values.get(k)) for k in keys)


def get_scene(name: str) -> Scene:
    """The scene object of ``name`` (its module's ``SCENE``)."""
    if name not in SCENES:
        raise ParameterError("scene", name, " | ".join(SCENES), did_you_mean(name, SCENES))
    try:
        module = importlib.import_module(SCENES[name])
    except ModuleNotFoundError as err:
        raise ParameterError("scene", name, "an installed scene (this one is not built yet)") from err
    return module.SCENE
