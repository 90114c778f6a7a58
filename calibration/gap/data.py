"""Real (measured) data for the gap diagnosis: the CSV format, its loader, and the study's datasets.

CSV format (one measured value per row; ``#`` lines are comments)::

    scene,observable,replicate,value,unit[,sd|cv,n][,condition][,<parameter>...]

- ``scene``: the scene that reproduces the test (one that declares what the diagnosis needs:
  :attr:`warpdem.scenes.scene.Scene.diagnosis`).
- ``observable``: a result name of that scene; one entry of a vector result is ``name[k]`` (k from 1), e.g.
  ``cell_masses_g[3]`` for the third sampling cell along the travel (cells are ``cell_length_mm`` long: the
  study's 200 mm, or the preset's where the file does not say). ``warpdem gap observables SCENE`` lists the
  names, their units and their meaning.
- ``replicate``: the repeat (1, 2, …), or ``mean`` for a row that summarises repeats not published one by
  one; such a row may give ``sd`` (sample SD of the repeats, in ``unit``) **or** ``cv`` (their relative SD,
  a fraction: 0.05 = 5 %), empty if unknown, and ``n`` (their number; a single measurement with a known
  error is a ``mean`` row with ``n`` 1 and its ``sd`` or ``cv``). A ``mean`` row with neither, or a single
  replicate, has no spread of its own: the ledger gives it the measurement CV of its observable
  (:func:`warpdem.calibration.gap.ledger.measurement_cv`: the file's own replicates of that observable where
  it has them, else the CV its scene declares for it, else a stated default) and reports the verdict's sensitivity to it.
- ``value`` and ``unit``: the measurement in the unit the scene reports it in (``-`` for a number without
  unit); another unit is an error, the file is not converted. A value no measurement can have (a negative
  distance, mass or time, an angle of repose outside 0–90°, a restitution outside 0–1: the bounds the scene
  declares for the observable, :attr:`warpdem.scenes.diagnosis.Observable.bounds`) is refused naming the file,
  line and field.
- the test condition: scene parameters, as extra columns (``drop_height_mm``, ``material``, …) and/or a
  ``condition`` column holding a JSON object; columns win over the JSON. Rows with the same scene and
  parameters are one condition; conditions are numbered from 1 in the order they first appear (``--heldout``
  and the report use these numbers). A JSON object in a CSV cell is quoted and its inner quotes doubled::

      scene,observable,replicate,value,unit,condition
      metering,cvfu_pct,1,8.48,%,"{""shaft_speed_rpm"": 35, ""grooves"": 7}"

- parameters of the test setup that the file does not give are the preset's, not the real test's: the scene
  declares which (:func:`test_setup`; for the metering scene ``cell_length_mm``, ``fertilizer_mass_g`` and
  ``forward_speed_m_per_s``: e.g. ``tiny`` samples 40 mm cells). Give them as columns when the test differs
  from the preset.

Every row is checked when the file is read, before any simulation: the scene, the observable (and ``[k]``
within the vector's length), the unit against the scene's, and the condition's parameter names and values
against the scene's parameters; an error names the file, row and field, with a "did you mean" for a slip.

Examples shipped in ``calibration/gap/data/`` (:data:`STUDY_DATASETS`, ``warpdem gap diagnose --study``):
``table20_soilbin_cells.csv`` (replicate rows, condition as columns), ``table02_rolling_distance.csv`` and
``repose_angle_measured.csv`` (``mean`` rows with ``n`` and no ``sd``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.params import did_you_mean

REQUIRED = ("scene", "observable", "replicate", "value", "unit")
OPTIONAL = ("sd", "cv", "n", "condition")
DATA_DIR = Path(__file__).with_name("data")
STUDY_DATASETS = {
    "table02_rolling": "table02_rolling_distance.csv",
    "repose_angle": "repose_angle_measured.csv",
    "table20_soilbin": "table20_soilbin_cells.csv",
}


def condition_key(scene: str, params: dict) -> str:
    """Canonical text of a condition: the scene and its parameters as sorted JSON."""
    return scene + " " + json.dumps(params, sort_keys=True)


@dataclass
class Observation:
    """The measurements of one observable at one condition."""

    scene: str
    condition: dict
    observable: str
    unit: str
    values: list = field(default_factory=list)
    """Replicate values, in ``unit``."""
    summary: tuple | None = None
    """(mean, sd or None, n) of a ``mean`` row, when the replicates are not given one by one."""
    cv: float | None = None
    """Relative SD (a fraction) a ``mean`` row gives instead of ``sd`` (None: not given)."""

    @property
    def key(self) -> str:
        return condition_key(self.scene, self.condition)

    def stats(self) -> tuple[float, float | None, int]:
        """(mean, sample SD or None if unknown, number of replicates); a ``cv`` row's SD is cv · |mean|."""
        if self.summary is not None:
            mean, sd, n = self.summary
            return mean, (self.cv * abs(mean) if sd is None and self.cv is not None else sd), n
        v = np.asarray(self.values, float)
        return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else None), int(v.size)


@dataclass
class RealData:
    """Every observation of a file, grouped by (condition, observable)."""

    observations: dict = field(default_factory=dict)
    source: str = ""

    def conditions(self) -> list[tuple[str, dict]]:
        """(scene, parameters) of every distinct condition, in file order."""
        seen = {}
        for o in self.observations.values():
            seen.setdefault(o.key, (o.scene, o.condition))
        return list(seen.values())

    def scenes(self) -> list[str]:
        return sorted({o.scene for o in self.observations.values()})

    def for_condition(self, key: str) -> list[Observation]:
        return [o for o in self.observations.values() if o.key == key]

    def merge(self, other: "RealData") -> "RealData":
        out = RealData(dict(self.observations), f"{self.source}+{other.source}")
        for k, o in other.observations.items():
            if k in out.observations:
                raise ParameterError("real data", k, "each (condition, observable) in one file only")
            out.observations[k] = o
        return out


def _number(text: str, field_name: str, where: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ParameterError(f"{where} {field_name}", text, "a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"{where} {field_name}", text, "a finite number")
    return v


def test_setup(scene_name: str) -> tuple[str, ...]:
    """The parameters of the test set-up (not the device) that a file of ``scene_name`` should give; else the
    preset's (:attr:`warpdem.scenes.diagnosis.Diagnosis.test_setup`)."""
    from warpdem.calibration.gap.observables import declaration

    return declaration(scene_name).test_setup


def check_value(scene_name: str, observable: str, unit: str, value: float, where: str) -> None:
    """Refuse a measured ``value`` no measurement of ``observable`` of ``scene_name`` can have (its declared
    :attr:`~warpdem.scenes.diagnosis.Observable.bounds`; a mass [g] or mass flow [g/s] is never negative),
    naming ``where`` (file and line) and the field."""
    from warpdem.calibration.gap.observables import find_observable

    declared = find_observable(observable, scene_name)
    bounds = declared.bounds if declared is not None else None
    lo, hi, what = bounds or ((0.0, math.inf, "a mass") if unit.strip() in ("g", "g/s") else (-math.inf, math.inf, ""))
    if not lo <= value <= hi:
        span = f">= {lo:g}" if hi == math.inf else f"in [{lo:g}, {hi:g}]"
        raise ParameterError(f"{where} value", value, f"{observable} {span} {unit.strip() or '-'} ({what}: no "
                             "measurement can be outside this)")


def _coerce(text: str):
    """A condition value: a number where it reads as one, else the text."""
    try:
        v = float(text)
    except ValueError:
        return text.strip()
    return int(v) if v.is_integer() and "." not in text and "e" not in text.lower() else v


def _condition_params(scene_name: str, cond: dict, where: str, checked: dict):
    """The scene parameters of a condition (scene defaults + the condition), every name and value checked.

    ``checked`` caches them per condition key, so each condition is checked once."""
    from warpdem.scenes.scene import SCENES, get_scene

    key = condition_key(scene_name, cond)
    if key in checked:
        return checked[key]
    if scene_name not in SCENES:
        raise ParameterError(f"{where} scene", scene_name, " | ".join(SCENES), did_you_mean(scene_name, SCENES))
    params = get_scene(scene_name).params
    for name in cond:
        if name not in params and not name.startswith("pair."):
            raise ParameterError(f"{where} condition parameter", name, f"a parameter of scene {scene_name!r}: "
                                 + ", ".join(params.specs), did_you_mean(name, params.specs)
                                 or f"see `warpdem run {scene_name} --list-params`")
    try:
        checked[key] = params.resolve(cond)
    except ParameterError as err:
        raise ParameterError(f"{where} condition {err.field}", err.value, err.accepted) from None
    return checked[key]


def parse_real_data(text: str, source: str = "<text>") -> RealData:
    """Parse the CSV ``text`` (format in the module docstring); errors name the file, line and field.

    Every row is checked against its scene (observable, unit, condition parameters) before it is kept."""
    from warpdem.calibration.gap.observables import check_observable, declared_scenes

    kept = [(no, ln) for no, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not kept:
        raise ParameterError(source, "an empty file", "a CSV with a header row: " + ",".join(REQUIRED))
    reader = csv.DictReader(io.StringIO("\n".join(ln for _, ln in kept)))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ParameterError(f"{source} header", ",".join(header), "columns " + ", ".join(REQUIRED) + " (missing "
                             + ", ".join(missing) + ")")
    param_cols = [h for h in header if h not in REQUIRED + OPTIONAL]
    out = RealData(source=source)
    checked = {}
    for raw in reader:
        row = {k.strip(): (v or "").strip() for k, v in raw.items() if k is not None}
        where = f"{source} line {kept[reader.line_num - 1][0]}"
        cond = {}
        if row.get("condition"):
            try:
                cond = json.loads(row["condition"])
            except json.JSONDecodeError as err:
                raise ParameterError(f"{where} condition", row["condition"], f"a JSON object ({err.msg})") from None
            if not isinstance(cond, dict):
                raise ParameterError(f"{where} condition", row["condition"], "a JSON object {\"name\": value}")
        for c in param_cols:
            if row.get(c, "") != "":
                cond[c] = _coerce(row[c])
        if not row["scene"]:
            raise ParameterError(f"{where} scene", "", "a scene name (" + ", ".join(declared_scenes()) + ")")
        if not row["observable"]:
            raise ParameterError(f"{where} observable", "", "a result name of the scene")
        params = _condition_params(row["scene"], cond, where, checked)
        check_observable(row["scene"], row["observable"], row["unit"], params, where)
        value = _number(row["value"], "value", where)
        check_value(row["scene"], row["observable"], row["unit"], value, where)
        obs = Observation(row["scene"], cond, row["observable"], row["unit"])
        key = obs.key + " " + obs.observable
        obs = out.observations.setdefault(key, obs)
        if row["replicate"].lower() == "mean":
            n = _number(row.get("n") or "1", "n", where)
            if n < 1 or not n.is_integer():
                raise ParameterError(f"{where} n", row.get("n"), "an integer >= 1 (the number of repeats the mean "
                                     "is over)")
            sd = _number(row["sd"], "sd", where) if row.get("sd") else None
            cv = _number(row["cv"], "cv", where) if row.get("cv") else None
            if sd is not None and sd < 0:
                raise ParameterError(f"{where} sd", sd, "a number >= 0 (the repeats' sample SD)")
            if cv is not None and not 0 <= cv < 1:
                raise ParameterError(f"{where} cv", cv, "a fraction in [0, 1) (the repeats' relative SD: 0.05 = 5 %)")
            if sd is not None and cv is not None:
                raise ParameterError(f"{where} cv", cv, "sd or cv, not both (the same spread twice)")
            if obs.values or obs.summary:
                raise ParameterError(f"{where} replicate", "mean", "one mean row, without replicate rows, per "
                                     "condition and observable")
            obs.summary, obs.cv = (value, sd, int(n)), cv
        else:
            if row.get("sd") or row.get("cv"):
                field_name = "sd" if row.get("sd") else "cv"
                raise ParameterError(f"{where} {field_name}", row[field_name], "empty on a replicate row (a spread "
                                     "is given on a `mean` row, with its n)")
            if obs.summary is not None:
                raise ParameterError(f"{where} replicate", row["replicate"], "no replicate rows next to a mean row")
            obs.values.append(value)
    if not out.observations:
        raise ParameterError(source, "no data rows", "at least one measurement row")
    return out


def load_real_data(path, source: str | None = None) -> RealData:
    """Load a real-data CSV file (see the module docstring for the format); ``source`` names it in errors and
    reports (default: the path)."""
    p = Path(path)
    if not p.is_file():
        raise WarpDEMError(f"real data file {str(p)!r} not found")
    return parse_real_data(p.read_text(encoding="utf-8"), str(p) if source is None else source)


def study_data(names=None) -> RealData:
    """The study's measurements shipped with warpdem (``STUDY_DATASETS``; default all)."""
    names = list(STUDY_DATASETS) if names is None else list(names)
    out = None
    for n in names:
        if n not in STUDY_DATASETS:
            raise ParameterError("dataset", n, " | ".join(STUDY_DATASETS))
        name = STUDY_DATASETS[n]  # named as shipped, not by the install's absolute path (reports quote it)
        d = load_real_data(DATA_DIR / name, f"calibration/gap/data/{name}")
        out = d if out is None else out.merge(d)
    return out


def to_csv(data: RealData) -> str:
    """``data`` in the CSV format (conditions as a JSON column); parse_real_data reads it back."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(list(REQUIRED) + ["sd", "cv", "n", "condition"])
    for o in data.observations.values():
        cond = json.dumps(o.condition, sort_keys=True)
        if o.summary is not None:
            m, sd, n = o.summary
            w.writerow([o.scene, o.observable, "mean", repr(m), o.unit, "" if sd is None else repr(sd),
                        "" if o.cv is None else repr(o.cv), n, cond])
        for i, v in enumerate(o.values, 1):
            w.writerow([o.scene, o.observable, i, repr(float(v)), o.unit, "", "", "", cond])
    return buf.getvalue()
