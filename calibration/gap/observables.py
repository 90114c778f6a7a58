"""Which results of a scene the gap diagnosis compares (names, units, meaning), and the ones it derives.

Each scene declares its observables on itself (:attr:`warpdem.scenes.diagnosis.Diagnosis.observables`: name,
unit, meaning, vector length, path stage, bounds, measurement CV); this module reads those declarations.
:func:`scene_observables` is what a real-data CSV may name per scene, with the unit the scene reports it in
(``warpdem gap observables SCENE`` prints it; :func:`check_observable` checks a CSV row against it, and
:func:`selected` checks every simulated result against it, so the list cannot drift from the scenes). A vector
result is compared entry by entry, ``name[k]`` with k from 1.

A scene reports its own results (:meth:`warpdem.scenes.scene.Scene.measure`); an observable it declares with a
``derive`` function is computed from them (:func:`derived`) without running anything else — e.g. the metering
scene's ``flow_harmonics_g_per_s[k]``, the amplitude of its outlet mass flow at k · Z n/60
(:func:`warpdem.scenes.metering.flow_harmonics_of`).
"""

from __future__ import annotations

import re

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.diagnosis import Diagnosis, Observable
from warpdem.scenes.measure import MIN_PERIODS, flow_harmonics
from warpdem.scenes.params import did_you_mean
from warpdem.scenes.scene import SCENES, Measurement, get_scene

__all__ = ["MIN_PERIODS", "Observable", "check_observable", "declaration", "declared_scenes", "derived", "describe",
           "find_observable", "flow_harmonics", "same_unit", "scene_observables", "selected", "unit_text"]


def declared_scenes() -> list[str]:
    """The registered scenes that declare what the diagnosis needs (:attr:`Scene.diagnosis`), in registry order."""
    return [name for name in SCENES if get_scene(name).diagnosis is not None]


def declaration(scene_name: str) -> Diagnosis:
    """The :class:`~warpdem.scenes.diagnosis.Diagnosis` of ``scene_name`` (an error naming the scenes that have
    one if it has none)."""
    scene = get_scene(scene_name)
    if scene.diagnosis is None:
        names = declared_scenes()
        raise ParameterError("scene", scene_name, "a scene the gap diagnosis knows: " + " | ".join(names),
                             did_you_mean(scene_name, names))
    return scene.diagnosis


def scene_observables(scene_name: str) -> dict[str, Observable]:
    """The observables of ``scene_name`` by name (an error naming the scenes if it has none)."""
    return {o.name: o for o in declaration(scene_name).observables}


def find_observable(name: str, scene_name: str | None = None) -> Observable | None:
    """The declared observable ``name`` (``name[k]`` allowed) of ``scene_name``, or of the first declared scene
    that has it when None; None where no scene declares it."""
    for s in ([scene_name] if scene_name is not None else declared_scenes()):
        o = declaration(s).observable(name)
        if o is not None:
            return o
    return None


def __getattr__(name):
    # the per-scene view older code read as a table, built from the declarations on first use
    if name == "OBSERVABLES":
        return {s: declaration(s).observables for s in declared_scenes()}
    if name in ("HARMONICS", "groove_frequency"):
        from warpdem.scenes import metering

        return getattr(metering, name)
    raise AttributeError(name)


def same_unit(a: str, b: str) -> bool:
    """Whether two unit texts are the same unit ('', '-' and '1' all mean dimensionless)."""
    def norm(u):
        u = u.strip()
        return "" if u in ("-", "1") else u
    return norm(a) == norm(b)


def unit_text(unit: str) -> str:
    return unit or "-"


def _vector_length(o: Observable, params) -> int:
    return o.count if isinstance(o.count, int) else int(params[o.count])


def check_observable(scene_name: str, observable: str, unit: str, params, where: str) -> None:
    """Raise a ParameterError (naming ``where``) unless ``observable`` in ``unit`` is one the scene reports.

    ``params``: the condition's resolved scene parameters (the length of a vector result, e.g. cell_count)."""
    known = scene_observables(scene_name)
    m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", observable)
    base, index = (m.group(1), m.group(2)) if m else (observable, None)
    o = known.get(base)
    if o is None:
        names = [f"{k.label()} [{unit_text(k.unit)}]" for k in known.values()]
        guesses = [k.name + (f"[{index or 1}]" if k.count is not None else "") for k in known.values()]
        raise ParameterError(f"{where} observable", observable, f"an observable of scene {scene_name!r}: "
                             + ", ".join(names), did_you_mean(observable, guesses)
                             or f"see `warpdem gap observables {scene_name}`")
    if o.count is None and index is not None:
        raise ParameterError(f"{where} observable", observable, f"{base} without [k] (a single number)")
    if o.count is not None:
        n = _vector_length(o, params)
        if index is None or not 1 <= int(index) <= n:
            size = f" ({o.count} = {n})" if isinstance(o.count, str) else ""
            raise ParameterError(f"{where} observable", observable, f"{base}[k] with k in [1, {n}]{size}")
    if not same_unit(unit, o.unit):
        raise ParameterError(f"{where} unit", unit, f"{unit_text(o.unit)!r}, the unit scene {scene_name!r} "
                             f"reports {base} in")


def describe(scene_name: str) -> list[str]:
    """Lines naming every observable of the scene: name, unit, meaning (``warpdem gap observables``)."""
    observables = scene_observables(scene_name).values()
    defaults = get_scene(scene_name).params.defaults()
    lines = []
    for o in observables:
        meaning = o.description
        if isinstance(o.count, str):
            meaning += f"; k = 1 … {o.count} (default {defaults[o.count]})"
        elif o.count is not None:
            meaning += f"; k = 1 … {o.count}"
        if o.only_with:
            meaning += f" (only with {o.only_with})"
        lines.append(f"{o.label():28s} {unit_text(o.unit):5s} {meaning}")
    return lines


def derived(scene_name: str, params, result: dict) -> dict:
    """Observables derived from one world's ``result`` (name → Measurement) with its ``params``: those the scene
    declares with a ``derive`` function, where it gives a value."""
    out = {}
    for o in declaration(scene_name).observables:
        value = o.derive(params, result) if o.derive is not None else None
        if value is not None and (not isinstance(value, list) or value):
            out[o.name] = Measurement(value, o.unit)
    return out


def selected(scene_name: str, flat: dict) -> dict:
    """The entries of a flattened result (``name[k]`` → (value, unit)) the diagnosis compares for the scene.

    A compared entry whose unit is not the one the scene declares is an error (the declaration is stale)."""
    known = scene_observables(scene_name)
    out = {}
    for k, (value, unit) in flat.items():
        o = known.get(k.split("[")[0])
        if o is None:
            continue
        if not same_unit(unit, o.unit):
            raise WarpDEMError(f"scene {scene_name!r} reports {k} in {unit!r} but the gap diagnosis lists "
                               f"{unit_text(o.unit)!r} (its Diagnosis.observables)")
        out[k] = (value, unit)
    return out
