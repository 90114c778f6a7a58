"""Scene parameters: typed, unit-carrying, range-checked, settable from ``--set key=value`` and TOML.

A scene declares its parameters as :class:`ParamSpec` objects collected in a :class:`ParamSet`. The set
turns user input (strings from the command line, native values from a TOML table) into a
:class:`ResolvedParams`: every value converted to its kind, checked against its range, unknown names refused
with a "did you mean". Contact properties of any material pair are set with dotted keys
``pair.<a>.<b>.<property>``; the pair is unordered (``pair.PA.fertilizer`` is ``pair.fertilizer.PA``).

Names carry their unit where it is not an SI base unit (``inscribed_diameter_mm``, ``shaft_speed_rpm``,
``lead_angle_deg``); the scene converts to SI when it builds the model. Every error is a
:class:`warpdem.errors.ParameterError` naming the field, the value and what is accepted.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field, replace
from typing import Any, Iterable, Mapping

from warpdem.errors import ParameterError
from warpdem.engine.materials import PAIR_PROPERTIES

KINDS = ("float", "int", "str", "bool", "choice")

_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")

# A number followed by letters, e.g. "35rpm" or "38 mm": the user typed a unit the name already carries.
_NUMBER_WITH_UNIT = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*([A-Za-z/%°]+)\s*$")


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """The hint ``did you mean 'x'?`` for the closest candidates of ``name`` (difflib), or ``""``."""
    candidates = list(candidates)
    close = difflib.get_close_matches(name, candidates, n=3, cutoff=0.6)
    if not close:
        # A case slip ("pa" for "PA") is below difflib's cutoff for short names.
        close = [c for c in candidates if c.lower() == name.lower()]
    if not close:
        return ""
    return "did you mean " + " or ".join(repr(c) for c in close) + "?"


def _interval_text(lo, hi, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


@dataclass(frozen=True)
class ParamSpec:
    """One scene parameter.

    ``lo``/``hi`` bound ``float`` and ``int`` parameters (``None``: unbounded), ``lo_open``/``hi_open``
    exclude the bound. ``choices`` lists the accepted values of a ``choice`` parameter. ``unit`` is the unit
    the value is given in (``"mm"``, ``"rpm"``, ``"deg"``, ``"s"``, ``"-"`` for dimensionless, ``""`` for
    none); the name carries it too where it is not an SI base unit.
    """

    name: str
    default: Any
    unit: str = ""
    kind: str = "float"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    help: str = ""

    def __post_init__(self):
        # Programming errors in a scene's declaration, caught when the scene module is imported.
        if self.kind not in KINDS:
            raise ValueError(f"ParamSpec {self.name!r}: kind {self.kind!r} not in {KINDS}")
        if self.kind == "choice" and not self.choices:
            raise ValueError(f"ParamSpec {self.name!r}: a choice parameter needs choices")
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.name):
            raise ValueError(f"ParamSpec {self.name!r}: a name is an identifier")
        if self.default is not None:
            self.coerce(self.default)  # the default must itself be valid

    def range_text(self) -> str:
        """The accepted values in words: an interval, a choice list, or the kind."""
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "bool":
            return "true or false"
        if self.kind == "str":
            return "a string"
        base = "an integer" if self.kind == "int" else "a number"
        if self.lo is None and self.hi is None:
            return base
        return f"{base} in {_interval_text(self.lo, self.hi, self.lo_open, self.hi_open)}"

    def _accepted(self) -> str:
        unit = f" {self.unit}" if self.unit and self.unit != "-" else ""
        return self.range_text() + unit

    def coerce(self, value, field_name: str | None = None):
        """Return ``value`` converted to this parameter's kind and checked, else raise ParameterError.

        ``value`` is either a string (from ``--set``) or a native value (from TOML or Python).
        """
        name = field_name or self.name
        kind = self.kind
        if kind == "bool":
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
                return value.strip().lower() in _TRUE
            raise ParameterError(name, value, "true or false")
        if kind == "str":
            if isinstance(value, str):
                return value
            raise ParameterError(name, value, "a string")
        if kind == "choice":
            if isinstance(value, str):
                text = value.strip()
                if text in self.choices:
                    return text
                folded = [c for c in self.choices if str(c).lower() == text.lower()]
                if len(folded) == 1:
                    return folded[0]
            raise ParameterError(name, value, self._accepted(), did_you_mean(str(value), map(str, self.choices)))
        number = self._to_number(value, name)
        if kind == "int":
            if number != math.floor(number):
                raise ParameterError(name, value, self._accepted(), "not an integer")
            number = int(number)
        self._check_bounds(number, value, name)
        return number

    def _to_number(self, value, name: str) -> float:
        if isinstance(value, bool):  # bool is an int subclass; true is not a number of grooves
            raise ParameterError(name, value, self._accepted())
        if isinstance(value, (int, float)):
            number = float(value)
        elif isinstance(value, str):
            try:
                number = float(value.strip())
            except ValueError:
                hint = ""
                if _NUMBER_WITH_UNIT.match(value):
                    hint = f"give a plain number: the unit ({self.unit or 'SI'}) is fixed by the name"
                raise ParameterError(name, value, self._accepted(), hint) from None
        else:
            raise ParameterError(name, value, self._accepted())
        if not math.isfinite(number):
            raise ParameterError(name, value, self._accepted(), "not a finite number")
        return number

    def _check_bounds(self, number: float, value, name: str) -> None:
        if self._inside(number):
            return
        hint = ""
        if self.unit == "mm" and self._inside(number * 1000.0):
            hint = "the value is in millimetres; was it given in metres?"
        elif self.unit == "deg" and self._inside(math.degrees(number)):
            hint = "the value is in degrees; was it given in radians?"
        raise ParameterError(name, value, self._accepted(), hint)

    def _inside(self, number: float) -> bool:
        lo_ok = self.lo is None or (number > self.lo if self.lo_open else number >= self.lo)
        hi_ok = self.hi is None or (number < self.hi if self.hi_open else number <= self.hi)
        return lo_ok and hi_ok


# Contact properties settable per material pair, each with its accepted range. The property names are those
# of warpdem.engine.materials.PAIR_PROPERTIES (the pair table the solver reads); a name added there needs a spec here.
_PAIR_SPECS = {
    spec.name: spec
    for spec in (
        ParamSpec("restitution", None, "-", lo=0.0, hi=1.0, lo_open=True,
                  help="coefficient of restitution e of the pair"),
        ParamSpec("sliding_friction", None, "-", lo=0.0, help="coefficient of static (sliding) friction"),
        ParamSpec("rolling_friction", None, "-", lo=0.0, help="coefficient of rolling friction"),
        ParamSpec("cohesion_energy_density", None, "J/m^3", lo=0.0,
                  help="cohesion energy density of the JKR law (0: no cohesion)"),
    )
}
PAIR_PROPERTY_SPECS: dict[str, ParamSpec] = {name: _PAIR_SPECS[name] for name in PAIR_PROPERTIES}


def pair_key(a: str, b: str) -> tuple[str, str]:
    """The canonical (unordered) key of a material pair: the two names sorted."""
    return (a, b) if a <= b else (b, a)


@dataclass
class ResolvedParams:
    """Checked parameter values of one scene run.

    ``values`` maps every declared parameter name to its value (defaults filled in); ``pairs`` maps a
    canonical material pair (see :func:`pair_key`) to the contact properties set for it.
    """

    values: dict[str, Any]
    pairs: dict[tuple[str, str], dict[str, float]] = field(default_factory=dict)

    def __getitem__(self, name: str):
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def pair(self, a: str, b: str, prop: str, default=None):
        """The property ``prop`` set for the pair (a, b), or ``default`` if none was set."""
        return self.pairs.get(pair_key(a, b), {}).get(prop, default)

    def as_dict(self) -> dict[str, Any]:
        """Flat dictionary: parameter names and ``pair.<a>.<b>.<property>`` keys (JSON-friendly)."""
        out = dict(self.values)
        for (a, b), props in sorted(self.pairs.items()):
            for prop, v in sorted(props.items()):
                out[f"pair.{a}.{b}.{prop}"] = v
        return out


def check_shared(worlds, keys) -> None:
    """Every world of a batch has one value of each parameter in ``keys`` (one material table, one time step,
    one rolling law): else a ParameterError naming the parameter and the values met."""
    for key in keys:
        values = {w[key] for w in worlds}
        if len(values) > 1:
            raise ParameterError(key, sorted(values, key=str), "one value for every world of a batch")


def parse_assignment(text: str, flag: str = "--set") -> tuple[str, str]:
    """Split one ``key=value`` argument of ``flag`` (``--set``, ``--predict``) into its key and its string value."""
    if "=" not in text:
        raise ParameterError(flag, text, "key=value (e.g. grooves=6)")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ParameterError(flag, text, "key=value with a non-empty key")
    return key, value.strip()


class ParamSet:
    """The parameters of one scene.

    ``materials`` names the materials that may appear in ``pair.<a>.<b>.<property>`` keys; ``None`` accepts
    any identifier, an empty tuple refuses pair keys.
    """

    def __init__(self, scene: str, specs: Iterable[ParamSpec], materials: Iterable[str] | None = None):
        self.scene = scene
        self.specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self.specs:
                raise ValueError(f"scene {scene!r}: parameter {spec.name!r} declared twice")
            self.specs[spec.name] = spec
        self.materials = None if materials is None else tuple(materials)

    def __contains__(self, name: str) -> bool:
        return name in self.specs

    def __iter__(self):
        return iter(self.specs.values())

    def defaults(self) -> dict[str, Any]:
        """Every parameter's default value."""
        return {name: spec.default for name, spec in self.specs.items()}

    def resolve(self, values: Mapping[str, Any] | None = None, sets: Iterable[str] = ()) -> ResolvedParams:
        """Defaults, then ``values`` (a dict, e.g. a TOML ``[params]`` table, pair keys allowed), then the
        ``--set key=value`` strings ``sets`` (later wins). Returns the checked :class:`ResolvedParams`."""
        out = ResolvedParams(self.defaults(), {})
        for key, value in (values or {}).items():
            self._assign(out, str(key), value)
        for text in sets:
            key, value = parse_assignment(text)
            self._assign(out, key, value)
        return out

    def _assign(self, out: ResolvedParams, key: str, value) -> None:
        if key.startswith("pair.") or key == "pair":
            a, b, prop = self._split_pair_key(key)
            spec = PAIR_PROPERTY_SPECS[prop]
            out.pairs.setdefault(pair_key(a, b), {})[prop] = spec.coerce(value, key)
            return
        spec = self.specs.get(key)
        if spec is None:
            names = list(self.specs) + ["pair.<a>.<b>.<property>"]
            hint = did_you_mean(key, self.specs) or f"see `warpdem run {self.scene} --list-params`"
            raise ParameterError("parameter", key, f"a parameter of scene {self.scene!r}: " + ", ".join(names),
                                 hint)
        out.values[key] = spec.coerce(value, key)

    def _split_pair_key(self, key: str) -> tuple[str, str, str]:
        parts = key.split(".")
        if len(parts) != 4 or not all(parts[1:]):
            raise ParameterError("parameter", key, "pair.<material a>.<material b>.<property>, e.g. "
                                 "pair.fertilizer.PA.restitution")
        _, a, b, prop = parts
        if prop not in PAIR_PROPERTY_SPECS:
            raise ParameterError(key, prop, "a pair property: " + ", ".join(PAIR_PROPERTY_SPECS),
                                 did_you_mean(prop, PAIR_PROPERTY_SPECS))
        for m in (a, b):
            if self.materials is None:
                if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", m):
                    raise ParameterError(key, m, "a material name (letters, digits, underscore)")
            elif m not in self.materials:
                accepted = ("a material of scene " + repr(self.scene) + ": " + ", ".join(self.materials)
                            if self.materials else f"no pair keys (scene {self.scene!r} has no material table)")
                raise ParameterError(key, m, accepted, did_you_mean(m, self.materials))
        return a, b, prop

    def format_table(self, values: Mapping[str, Any] | None = None, title: str = "value") -> str:
        """The parameter table printed by ``--list-params``: name, value, unit, accepted range, help. The value
        column shows ``values`` (a :meth:`ResolvedParams.as_dict`, e.g. a preset's effective values, headed
        ``title``) where given, else the defaults; a changed value gets its default in the help column."""
        rows = [("name", title if values is not None else "default", "unit", "accepted", "help")]
        for spec in self.specs.values():
            value = spec.default if values is None else values.get(spec.name, spec.default)
            note = spec.help
            if values is not None and value != spec.default:
                note = f"(default {_format_value(spec.default)}) {note}".rstrip()
            rows.append((spec.name, _format_value(value), spec.unit or "", spec.range_text(), note))
        for key, value in (values or {}).items():
            if key.startswith("pair."):
                spec = PAIR_PROPERTY_SPECS[key.rsplit(".", 1)[1]]
                rows.append((key, _format_value(value), spec.unit, spec.range_text(), spec.help))
        for spec in PAIR_PROPERTY_SPECS.values():
            if self.materials == ():
                break
            rows.append((f"pair.<a>.<b>.{spec.name}", "(scene)", spec.unit, spec.range_text(), spec.help))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = []
        for i, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
            if i == 0:
                lines.append("  ".join("-" * w for w in widths) + "  " + "-" * 4)
        if self.materials:
            lines.append("")
            lines.append("materials for pair keys: " + ", ".join(self.materials))
        return "\n".join(line.rstrip() for line in lines)


def _format_value(value) -> str:
    if value is None:
        return "auto"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


_REGISTRY: dict[str, ParamSet] = {}


def register_params(param_set: ParamSet) -> ParamSet:
    """Register a scene's :class:`ParamSet` under its scene name (called by the scene module)."""
    _REGISTRY[param_set.scene] = param_set
    return param_set


def scene_params(scene: str) -> ParamSet:
    """The registered :class:`ParamSet` of ``scene``; an unknown scene is a ParameterError."""
    try:
        return _REGISTRY[scene]
    except KeyError:
        raise ParameterError("scene", scene, "one of " + ", ".join(sorted(_REGISTRY)) if _REGISTRY
                             else "a registered scene (none is registered)",
                             did_you_mean(scene, _REGISTRY)) from None


def registered_scenes() -> tuple[str, ...]:
    """Names of the scenes whose parameters are registered, sorted."""
    return tuple(sorted(_REGISTRY))


def contact_specs(materials: Iterable[str], material: str, restitution: float, sliding_friction: float,
                  rolling_friction: float) -> tuple[ParamSpec, ...]:
    """The specs of a scene's main contact pair (particle against ``material``), shared by every scene:
    ``material`` (a choice of ``materials``), ``restitution`` in (0, 1], ``sliding_friction`` and
    ``rolling_friction`` >= 0, with the given defaults."""
    materials = tuple(materials)
    defaults = {"restitution": restitution, "sliding_friction": sliding_friction, "rolling_friction": rolling_friction}
    return (
        ParamSpec("material", material, "", kind="choice", choices=materials,
                  help="material of the geometry the particles touch"),
        *(replace(PAIR_PROPERTY_SPECS[name], default=value) for name, value in defaults.items()),
    )


def time_step_spec(default: float | None = None) -> ParamSpec:
    """The ``dt`` spec [s]: ``None`` (shown as ``auto``) lets the solver choose 0.2 of the Rayleigh time."""
    return ParamSpec("dt", default, "s", lo=0.0, lo_open=True,
                     help="time step; auto = 0.2 x Rayleigh time of the smallest particle")


def flatten_table(prefix: str, table: Mapping, out: dict[str, Any]) -> dict[str, Any]:
    """Nested tables (a TOML file's ``[params]``, ``[pair.a.b]``, a campaign's ``[fixed]``) as dotted parameter
    names in ``out`` (``pair.fertilizer.PA.sliding_friction``), under ``prefix``; returns ``out``."""
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flatten_table(name, value, out)
        else:
            out[name] = value
    return out
