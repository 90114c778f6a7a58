"""The model's own calibrated parameters as hypotheses: "re-fit X" beside "add effect Y".

A mis-set restitution or friction is the commonest real cause of a sim-to-real gap, so the diagnosis tries
the model's calibrated parameters as candidates the same way as the unmodelled effects
(:mod:`warpdem.calibration.gap.effects`): each is swept over a prior around the value the runs use, recalibrated
on the training conditions and judged on the held-out ones. A parameter candidate is set through the scene's
existing parameters — ``pair.<a>.<b>.<property>`` for a contact pair, ``stiffness_scale`` for the softening —
so no scene is edited; its name *is* that key (``pair.fertilizer.PA.restitution``), as ``--set`` takes it.

Which parameters a scene offers it declares on itself (:attr:`warpdem.scenes.diagnosis.Diagnosis.contacts`): the
pair properties its measurement depends on and the observables each moves, of the pairs it uses (fertilizer
against the ``material`` of each condition; fertilizer against itself where granules touch each other), and
the stiffness scale where the scene has one. A straight drop of one granule depends on the restitution only (no
sliding, no rolling model), so it offers nothing else.

**Set-up hypotheses** (:class:`SetupCandidate`, ``setup.<parameter>``): the test's own set-up, mis-set or
mis-read — a factor on a set-up value of every condition (the shaft speed, a release height), an offset (the
incline angle) or another reading (the release reading); each scene declares its own with their priors and the
direct measurement that checks each (:attr:`warpdem.scenes.diagnosis.Diagnosis.setup`). **Shared factors** (:class:`SharedFactorCandidate`,
``shared.<class>.<property>``): one factor on a whole class of calibrated parameters — every fertilizer–wall
pair's restitution, sliding or rolling friction (``wall``), or every fertilizer pair's, fertilizer–fertilizer
included (``all``) — the way a mis-read camera or a mis-set rig acts on every material at once; offered where
the class holds at least two pairs the data exercise (else it is the single re-fit).

Prior: the value the runs use (Table 13 unless the preset, the conditions or ``--set`` change it) times
:data:`PRIOR_FACTOR` = [0.7, 1.3], clipped to the property's valid range; the stiffness scale over ×[0.5, 2]
(the softening changes contact times, not the calibrated frictions, so a wider factor); a shared factor over
:data:`PRIOR_FACTOR` too; a set-up value over its declared prior, clipped so every condition's value stays
in the scene's range. Simplicity (:func:`complexity`): a re-fit, a shared factor and a set-up value count 1, an
effect 1 + its parameter count — a re-fit is simpler than new physics, and fewer parameters beat more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.calibration.gap.effects import EFFECTS, EffectParam
from warpdem.errors import ParameterError
from warpdem.scenes.diagnosis import Setup
from warpdem.scenes.materials import MACHINE_MATERIALS
from warpdem.scenes.params import did_you_mean

__all__ = ["HypothesisParam", "ParameterCandidate", "Setup", "SetupCandidate", "SharedFactorCandidate", "catalogue",
           "coded", "complexity", "decoded", "is_parameter", "offered_hypotheses", "parameter_candidates",
           "scene_values", "setup_candidates", "shared_candidates"]

PRIOR_FACTOR = (0.7, 1.3)
"""Prior of a contact-pair parameter: this factor range × the value the runs use."""
STIFFNESS_FACTOR = (0.5, 2.0)
"""Prior of the stiffness scale: this factor range × the value the runs use."""
RANGES = {"restitution": (1e-3, 1.0), "sliding_friction": (0.0, 2.0), "rolling_friction": (0.0, 1.0),
          "stiffness_scale": (1e-4, 1.0)}
"""Valid range of each parameter (the scene's own limits; a prior is clipped to it)."""
@dataclass(frozen=True)
class HypothesisParam(EffectParam):
    """A hypothesis' parameter: ``log`` — its prior is uniform in log (a factor over a wide range); ``choices`` —
    a discrete set-up (the readings; lo / hi unused)."""

    log: bool = False
    choices: tuple = ()


def coded(param, value) -> float:
    """``value`` of ``param`` in coded units (prior = [−1, 1]; in log where the prior is; a choice: its index)."""
    if getattr(param, "choices", ()):
        return 2.0 * param.choices.index(value) / max(1, len(param.choices) - 1) - 1.0
    if getattr(param, "log", False):
        return 2.0 * math.log(value / param.lo) / math.log(param.hi / param.lo) - 1.0
    return 2.0 * (value - param.lo) / (param.hi - param.lo) - 1.0


def decoded(param, x: float):
    """The value of ``param`` at coded ``x`` (inverse of :func:`coded`)."""
    if getattr(param, "choices", ()):
        return param.choices[int(round((x + 1.0) / 2.0 * max(1, len(param.choices) - 1)))]
    if getattr(param, "log", False):
        return float(param.lo * (param.hi / param.lo) ** ((x + 1.0) / 2.0))
    return float(param.lo + (x + 1.0) / 2.0 * (param.hi - param.lo))


def _checked(name: str, key: str, values: dict, lo: float, hi: float) -> dict:
    """``{key: value}`` of a one-value hypothesis ``name``, the value inside its prior [lo, hi]."""
    v = values.get(key)
    if v is None or not (math.isfinite(float(v)) and lo <= float(v) <= hi):
        raise ParameterError(name, v, f"a value in [{lo:g}, {hi:g}]")
    return {key: float(v)}


def _grid(key: str, lo: float, hi: float, count: int, log: bool = False) -> list[dict]:
    """``count`` points of a one-value prior (evenly spaced, in log where ``log``)."""
    return [{key: float(v)} for v in (np.geomspace if log else np.linspace)(lo, hi, count)]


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
    moves: tuple = ()
    """The scene's observables it moves (its declaration; the separating measurement of an alias group)."""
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
        return self.moves

    @property
    def material(self) -> str | None:
        """The machine material of a fertilizer–material pair (None for other pairs and the stiffness)."""
        if not self.name.startswith("pair."):
            return None
        _, a, b, _ = self.name.split(".")
        others = [m for m in (a, b) if m != "fertilizer"]
        return others[0] if others else None

    def check(self, values: dict) -> dict:
        return _checked(self.name, self.name, values, self.lo, self.hi)

    def prior_grid(self, count: int) -> list[dict]:
        return _grid(self.name, self.lo, self.hi, count)


SHARED_CLASSES = {"wall": "every fertilizer–wall pair", "all": "every fertilizer pair (fertilizer–fertilizer too)"}
"""The classes of pair parameters a shared factor acts on."""
WALL_MATERIALS = MACHINE_MATERIALS
"""The materials of a fertilizer–wall pair (the machine's)."""


def _contacts(scene):
    """The scene's declared contact hypotheses (:class:`~warpdem.scenes.diagnosis.ContactHypotheses`), or None."""
    return scene.diagnosis.contacts if scene.diagnosis is not None else None


def _setups(scene) -> tuple:
    return scene.diagnosis.setup if scene.diagnosis is not None else ()


def _moves(contacts, prop: str) -> tuple:
    """The scene's observables that ``prop`` (a pair property or ``stiffness_scale``) moves."""
    return tuple(contacts.stiffness or ()) if prop == "stiffness_scale" else tuple(contacts.moves.get(prop, ()))


@dataclass(frozen=True)
class SetupCandidate:
    """A set-up value of the test, mis-set or mis-read: the same factor / offset / reading at every condition."""

    name: str
    """``setup.<parameter>``."""
    setup: Setup
    unit: str
    lo: float
    hi: float
    values: tuple
    """The conditions' values of the parameter (in file order)."""
    choices: tuple = ()
    kind = "setup"

    @property
    def key(self) -> str:
        return {"factor": f"{self.setup.parameter}_factor", "offset": f"{self.setup.parameter}_offset",
                "choice": self.setup.parameter}[self.setup.mode]

    @property
    def discrete(self) -> bool:
        return self.setup.mode == "choice"

    @property
    def title(self) -> str:
        how = {"factor": "× a factor", "offset": "+ an offset", "choice": "another reading"}[self.setup.mode]
        return f"set-up: {self.setup.parameter} ({how})"

    @property
    def params(self) -> tuple:
        u = "-" if self.setup.mode == "factor" else self.unit
        nominal = ", ".join(str(v) for v in dict.fromkeys(self.values))
        return (HypothesisParam(self.key, u, self.lo, self.hi, f"on the conditions' {self.setup.parameter} = "
                                f"{nominal}", self.setup.log, self.choices),)

    @property
    def description(self) -> str:
        return (f"The test's {self.setup.parameter} was not what the data say ({self.setup.mode}): "
                f"{self.setup.check_by} to check.")

    @property
    def observables(self) -> tuple:
        return self.setup.moves

    material = None

    def check(self, values: dict) -> dict:
        if self.discrete:
            if values.get(self.key) not in self.choices:
                raise ParameterError(self.name, values.get(self.key), "one of " + ", ".join(self.choices))
            return {self.key: values[self.key]}
        return _checked(self.name, self.key, values, self.lo, self.hi)

    def prior_grid(self, count: int) -> list[dict]:
        if self.discrete:
            return [{self.key: c} for c in self.choices]
        return _grid(self.key, self.lo, self.hi, count, self.setup.log)

    def scene_values(self, values: dict, resolved) -> dict:
        """The scene parameter at one condition (``resolved``: its parameters as the data give them)."""
        v, nominal = values[self.key], resolved[self.setup.parameter]
        if self.setup.mode == "choice":
            return {self.setup.parameter: v}
        return {self.setup.parameter: float(nominal) * v if self.setup.mode == "factor" else float(nominal) + v}

    def setting_text(self, values: dict) -> str:
        """``values`` in words, e.g. ``release_height_mm × 0.72 (= 72 mm)``."""
        v = values[self.key]
        if self.discrete:
            return f"{self.setup.parameter} = {v}"
        got = sorted({round(float(n) * v if self.setup.mode == "factor" else float(n) + v, 6) for n in self.values})
        op = f"× {v:.3g}" if self.setup.mode == "factor" else f"{v:+.3g} {self.unit}"
        return f"{self.setup.parameter} {op} (= {', '.join(f'{g:.4g}' for g in got)} {self.unit})"


@dataclass(frozen=True)
class SharedFactorCandidate:
    """One factor on a property of a whole class of contact pairs (every fertilizer–wall rolling friction, …)."""

    name: str
    """``shared.<class>.<property>``."""
    cls: str
    property: str
    pairs: tuple
    """The pairs (a, b) the data exercise in the class."""
    lo: float
    hi: float
    moves: tuple = ()
    """The scene's observables the property moves."""
    kind = "shared"
    material = None

    @property
    def key(self) -> str:
        return f"{self.property}_factor"

    @property
    def title(self) -> str:
        return f"shared factor on {SHARED_CLASSES[self.cls]}'s {self.property.replace('_', ' ')}"

    @property
    def params(self) -> tuple:
        pairs = ", ".join(f"{a}–{b}" for a, b in self.pairs)
        return (HypothesisParam(self.key, "-", self.lo, self.hi, f"× the model's {self.property} of {pairs}"),)

    @property
    def description(self) -> str:
        return (f"A systematic calibration error: every {self.property.replace('_', ' ')} of "
                f"{SHARED_CLASSES[self.cls]} is off by one factor (a mis-read camera or a mis-set rig acts on all "
                "materials at once).")

    @property
    def observables(self) -> tuple:
        return self.moves

    def check(self, values: dict) -> dict:
        return _checked(self.name, self.key, values, self.lo, self.hi)

    def prior_grid(self, count: int) -> list[dict]:
        return _grid(self.key, self.lo, self.hi, count)

    def scene_values(self, values: dict, resolved) -> dict:
        k = values[self.key]
        return {f"pair.{a}.{b}.{self.property}": k * _used_value(resolved, a, b, self.property) for a, b in self.pairs}

    def setting_text(self, values: dict) -> str:
        return f"{self.property} of {', '.join(f'{a}–{b}' for a, b in self.pairs)} × {values[self.key]:.3g}"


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
    spec = _contacts(scene)
    if spec is None:
        return {}
    resolved = [scene.resolve({**c, **(overrides or {})}, preset=preset) for c in conditions]
    pairs = [("fertilizer", "fertilizer")] if spec.self_contact else []
    pairs += list(dict.fromkeys(("fertilizer", str(p["material"])) for p in resolved if "material" in p.values))
    out = {}
    for a, b in pairs:
        for prop in spec.properties:
            values = {_used_value(p, a, b, prop) for p in resolved}
            if len(values) != 1 or not values.pop() > 0.0:
                continue
            value = _used_value(resolved[0], a, b, prop)
            lo, hi = _prior(value, PRIOR_FACTOR, RANGES[prop])
            name = f"pair.{a}.{b}.{prop}"
            out[name] = ParameterCandidate(name, value, lo, hi, prop, _moves(spec, prop))
    if spec.stiffness is not None and len({p["stiffness_scale"] for p in resolved}) == 1:
        value = float(resolved[0]["stiffness_scale"])
        lo, hi = _prior(value, STIFFNESS_FACTOR, RANGES["stiffness_scale"])
        out["stiffness_scale"] = ParameterCandidate("stiffness_scale", value, lo, hi, "stiffness_scale",
                                                    _moves(spec, "stiffness_scale"))
    return out


def _factor_range(spec, values, lo: float, hi: float, mode: str) -> tuple[float, float]:
    """[lo, hi] of a factor or offset narrowed so every condition's value stays inside the scene's range."""
    for v in values:
        v = float(v)
        for bound, is_lo in ((spec.lo, True), (spec.hi, False)):
            if bound is None:
                continue
            margin = 1e-6 * max(abs(bound), 1.0)
            edge = bound + margin if is_lo else bound - margin
            if mode == "factor" and v > 0:
                lo, hi = (max(lo, edge / v), hi) if is_lo else (lo, min(hi, edge / v))
            elif mode == "offset":
                lo, hi = (max(lo, edge - v), hi) if is_lo else (lo, min(hi, edge - v))
    return lo, hi


def setup_candidates(scene, preset: str, conditions: list[dict], overrides: dict | None = None
                     ) -> dict[str, SetupCandidate]:
    """The set-up hypotheses ``scene`` declares, at these conditions, by name. A choice (a reading)
    is offered where every condition uses the same one; a factor where every condition's value is > 0."""
    resolved = [scene.resolve({**c, **(overrides or {})}, preset=preset) for c in conditions]
    out = {}
    for setup in _setups(scene):
        spec = scene.params.specs[setup.parameter]
        values = tuple(p[setup.parameter] for p in resolved)
        if any(v is None for v in values):
            continue
        name = f"setup.{setup.parameter}"
        if setup.mode == "choice":
            if len(set(values)) != 1:
                continue
            others = tuple(c for c in spec.choices if c != values[0])
            out[name] = SetupCandidate(name, setup, spec.unit, 0.0, 0.0, values, others)
            continue
        if setup.mode == "factor" and not all(float(v) > 0 for v in values):
            continue
        lo, hi = _factor_range(spec, values, setup.lo, setup.hi, setup.mode)
        if not lo < hi:
            continue
        out[name] = SetupCandidate(name, setup, spec.unit, lo, hi, values)
    return out


def shared_candidates(scene, preset: str, conditions: list[dict], overrides: dict | None = None
                      ) -> dict[str, SharedFactorCandidate]:
    """Shared factors over the pair classes of :data:`SHARED_CLASSES` that hold ≥ 2 pairs the data exercise."""
    spec = _contacts(scene)
    if spec is None:
        return {}
    resolved = [scene.resolve({**c, **(overrides or {})}, preset=preset) for c in conditions]
    walls = list(dict.fromkeys(spec.walls or [str(p["material"]) for p in resolved if "material" in p.values]))
    walls = [m for m in walls if m in WALL_MATERIALS]
    classes = {"wall": [("fertilizer", m) for m in walls]}
    if spec.self_contact:
        classes["all"] = [("fertilizer", "fertilizer")] + classes["wall"]
    out = {}
    for cls, pairs in classes.items():
        if len(pairs) < 2:
            continue
        for prop in spec.properties:
            top = max(_used_value(p, a, b, prop) for p in resolved for a, b in pairs)
            if not top > 0.0:
                continue
            lo, hi = PRIOR_FACTOR[0], min(PRIOR_FACTOR[1], RANGES[prop][1] / top)
            name = f"shared.{cls}.{prop}"
            out[name] = SharedFactorCandidate(name, cls, prop, tuple(pairs), lo, hi, _moves(spec, prop))
    return out


def scene_values(scene, preset: str, base: dict, hypotheses: dict, catalogue: dict | None = None) -> dict:
    """The scene parameters that the non-effect ``hypotheses`` ({name: values}) set at one condition (``base``:
    its parameters with the run's overrides): a re-fit's key as it is; a set-up value or a shared factor applied
    to the condition's own values. ``catalogue``: the candidates by name (default: rebuilt from the names)."""
    out, resolved = {}, None
    for name, values in hypotheses.items():
        if not name.startswith(("setup.", "shared.")):
            out.update(values)
            continue
        if resolved is None:
            resolved = scene.resolve(base, preset=preset)
        cand = (catalogue or {}).get(name) or _rebuild(scene, preset, base, name)
        out.update(cand.scene_values(values, resolved))
    return out


def _rebuild(scene, preset: str, base: dict, name: str):
    """The set-up or shared-factor candidate ``name`` as offered at the condition ``base``."""
    offered = {**setup_candidates(scene, preset, [base]), **_shared_any(scene, preset, base)}
    if name not in offered:
        raise ParameterError("hypothesis", name, ", ".join(offered) or "none at this condition")
    return offered[name]


def _shared_any(scene, preset: str, base: dict) -> dict:
    """Every shared factor's class at one condition, even where it holds one pair (a run of the hypothesis
    acts on the pairs the condition uses)."""
    spec = _contacts(scene)
    if spec is None:
        return {}
    walls = list(spec.walls or WALL_MATERIALS)
    out = {}
    for cls in ("wall", "all") if spec.self_contact else ("wall",):
        pairs = [("fertilizer", m) for m in walls] + ([("fertilizer", "fertilizer")] if cls == "all" else [])
        for prop in spec.properties:
            out[f"shared.{cls}.{prop}"] = SharedFactorCandidate(f"shared.{cls}.{prop}", cls, prop, tuple(pairs),
                                                                0.0, math.inf, _moves(spec, prop))
    return out


def is_parameter(candidate) -> bool:
    """A calibration hypothesis rather than new physics: a re-fit, a shared factor or a set-up value."""
    return getattr(candidate, "kind", "effect") in ("parameter", "shared", "setup")


def complexity(candidate) -> int:
    """How much a candidate assumes: 1 for a re-fit, a shared factor or a set-up value; 1 + its parameter count
    for an effect."""
    return len(candidate.params) + (0 if is_parameter(candidate) else 1)


def offered_hypotheses(scene, preset: str, conditions: list[dict], overrides: dict | None = None) -> dict:
    """Every non-effect hypothesis the scene offers at these conditions: re-fits, shared factors, set-up values."""
    return {**parameter_candidates(scene, preset, conditions, overrides),
            **shared_candidates(scene, preset, conditions, overrides),
            **setup_candidates(scene, preset, conditions, overrides)}


def catalogue(scene, preset: str, conditions: list[dict], effects: list[str], parameters: list[str] | None = None,
              overrides: dict | None = None) -> dict:
    """The candidates of a diagnosis by name: the named effects, then the parameter hypotheses — re-fits,
    shared factors and set-up values (all the scene offers when ``parameters`` is None, none for an empty
    list)."""
    offered = offered_hypotheses(scene, preset, conditions, overrides)
    chosen = list(offered) if parameters is None else list(parameters)
    for name in chosen:
        if name not in offered:
            raise ParameterError("--parameters", name, f"parameters of scene {scene.name!r} at these conditions: "
                                 + (", ".join(offered) or "none"), did_you_mean(name, offered))
    return {**{e: EFFECTS[e] for e in effects}, **{n: offered[n] for n in chosen}}
