"""The effect library: unmodelled physics that may explain a sim-to-real gap, each added to a scene unedited.

One effect per module of this package, beside the solver stage it needs (its kernel in ``kernels/``); every
:class:`~warpdem.calibration.gap.effects.base.Effect` subclass a module defines is registered in :data:`EFFECTS`
(so a new effect is one new file). Each class docstring states the physics and where the prior comes from;
``needs`` names the mechanisms it needs of a scene (:data:`warpdem.scenes.diagnosis.MECHANISMS`), so it supports
every scene that declares them (``warpdem gap effects`` prints them), and asking for it on another scene is
refused naming both.

:func:`build_with_effects` builds any Scene with a per-world choice of effects and magnitudes: the effects edit
the scene's :class:`warpdem.engine.builder.ModelBuilder` through its public editing API as ``finalize`` starts
(:func:`warpdem.calibration.gap.hook.builder_hook`), and may add a stage that needs the built scene's typed
outputs (:class:`warpdem.scenes.scene.SceneOutputs`).
"""

from __future__ import annotations

import importlib
import pkgutil

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.errors import ParameterError
from warpdem.scenes.params import did_you_mean


def _discover() -> dict[str, Effect]:
    found = []
    for info in pkgutil.iter_modules(__path__):
        if info.name == "base":
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        found += [cls() for cls in vars(module).values()
                  if isinstance(cls, type) and issubclass(cls, Effect) and cls.__module__ == module.__name__ and cls.name]
    return {e.name: e for e in sorted(found, key=lambda e: (e.order, e.name))}


EFFECTS: dict[str, Effect] = _discover()
"""Every effect of the library by name, in the library's order."""


def get_effect(name: str) -> Effect:
    if name not in EFFECTS:
        raise ParameterError("effect", name, " | ".join(EFFECTS), did_you_mean(name, EFFECTS))
    return EFFECTS[name]


def effects_for_scene(scene_name: str) -> list[str]:
    """Names of the effects whose mechanism the scene ``scene_name`` offers."""
    return [n for n, e in EFFECTS.items() if e.supports(scene_name)]


def check_supported(effect: Effect, scene_name: str) -> None:
    """Refuse ``effect`` on a scene it does not support, naming both and what each offers."""
    if not effect.supports(scene_name):
        raise ParameterError(
            f"effect {effect.name!r} on scene {scene_name!r}", effect.name,
            f"an effect of scene {scene_name!r}: " + (", ".join(effects_for_scene(scene_name)) or "none"),
            f"{effect.name} supports the scenes: {', '.join(effect.scenes)} (it needs: "
            f"{', '.join(effect.needs) or 'nothing'})")


def build_with_effects(scene, worlds, seeds, device=None, settings=None):
    """``scene.build(worlds, seeds, device)`` with effects switched on per world.

    ``settings``: one entry per world, each None (no effect) or a dict {effect name: {parameter: value}}.
    Returns the Simulation (``sim.outputs.effects`` holds the settings); the scene's own code is not touched.
    """
    from warpdem.calibration.gap.hook import builder_hook

    settings = [None] * len(worlds) if settings is None else list(settings)
    if len(settings) != len(worlds):
        raise ParameterError("settings", len(settings), f"one entry per world ({len(worlds)})")
    by_effect: dict[str, dict[int, dict]] = {}
    for w, s in enumerate(settings):
        for name, values in (s or {}).items():
            effect = get_effect(name)
            check_supported(effect, scene.name)
            by_effect.setdefault(name, {})[w] = effect.check(values)
    order = [n for n in EFFECTS if n in by_effect]

    def before(builder):
        for name in order:
            for w, values in by_effect[name].items():
                EFFECTS[name].before_finalize(builder, w, values)

    with builder_hook(before):
        sim = scene.build(list(worlds), list(seeds), device)
    for name in order:
        EFFECTS[name].after_build(sim, by_effect[name])
    sim.outputs.effects = settings
    return sim


def mesh_stage(model):
    """The model's :class:`warpdem.engine.bodies.MeshBodiesStage` (the scene's own, the first), or None."""
    from warpdem.engine.bodies import MeshBodiesStage

    return next((e for e in model.extensions if isinstance(e, MeshBodiesStage)), None)


__all__ = ["EFFECTS", "Effect", "EffectParam", "build_with_effects", "check_supported", "effects_for_scene",
           "get_effect", "mesh_stage"]
