"""Which results of a scene the gap diagnosis compares (names, units, meaning), and the ones it derives.

:data:`OBSERVABLES` is the one list of what a real-data CSV may name per scene, with the unit the scene reports
it in (``warpdem gap observables SCENE`` prints it; :func:`check_observable` checks a CSV row against it, and
:func:`selected` checks every simulated result against it, so the list cannot drift from the scenes). A vector
result is compared entry by entry, ``name[k]`` with k from 1.

The metering scene's stage results (mass and flow at the wheel, the outlet, a tube's exit, the cells:
:data:`warpdem.scenes.metering.STAGES`) let a ledger say at which stage of the path the mass differs
(:mod:`warpdem.calibration.gap.locate` maps each to its stage); a measured file may give any of them.

A scene reports its own results (:meth:`warpdem.scenes.base.Scene.measure`); some observables are derived here
from them, without editing the scene:

- **metering** ``flow_harmonics_g_per_s[k]``: amplitude [g/s] of the outlet mass flow at k · Z n/60 (the
  groove-passing frequency and its harmonics), by :func:`warpdem.scenes.measure.harmonic_amplitudes` on the
  scene's windowed flow series ``mass_flow_g_per_s`` (samples every ``flow_window_s``). The series is the one
  whose discharge the sampling strip catches (the scene's ``sampling_window_s``), extended back in time, where
  the run has it, to :data:`MIN_PERIODS` groove-passing periods so neighbouring harmonics separate. Harmonics
  at or above the Nyquist frequency 1 / (2 · flow_window_s) are not reported; when the run is shorter than
  4 periods, none are (the ledger then has no flow-spectrum row for that run).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.params import did_you_mean
from warpdem.scenes.base import Measurement

HARMONICS = 3
"""Harmonics of the groove-passing frequency reported (fewer where the flow sampling cannot resolve them)."""
MIN_PERIODS = 4.5
"""Groove-passing periods the flow series spans at least (harmonic_amplitudes needs 4)."""


@dataclass(frozen=True)
class Observable:
    """A result of a scene that measured data can name."""

    name: str
    unit: str
    """The unit the scene reports it in ('' = dimensionless, written ``-`` in a CSV)."""
    description: str
    count: int | str | None = None
    """A vector result: entries ``name[1]`` … ``name[count]``, count a number or the scene parameter giving it."""

    def label(self) -> str:
        """The name as a CSV writes it: ``name[k]`` for a vector."""
        return f"{self.name}[k]" if self.count is not None else self.name


OBSERVABLES: dict[str, tuple[Observable, ...]] = {
    "drop": (
        Observable("restitution", "", "coefficient of restitution e = sqrt(rebound height / drop height)"),
        Observable("rebound_height_mm", "mm", "height of the first rebound of the particle's lowest point"),
    ),
    "incline": (
        Observable("rolling_distance_mm", "mm", "distance rolled on the horizontal plate from the incline's foot"),
        Observable("lateral_offset_mm", "mm", "sideways offset of the stopped particle from the rolling line"),
        Observable("stop_time_s", "s", "time at which the particle stops"),
        Observable("foot_speed_m_per_s", "m/s", "particle speed at the foot of the incline"),
    ),
    "repose": (
        Observable("repose_angle_deg", "deg", "angle of repose of the pile, mean over the azimuthal sectors"),
        Observable("repose_angle_sd_deg", "deg", "SD of the angle over the sectors"),
        Observable("sector_angles_deg", "deg", "angle of repose in azimuthal sector k", "sector_count"),
        Observable("pile_height_mm", "mm", "height of the pile's top above the plate"),
        Observable("pile_radius_mm", "mm", "base radius of the pile"),
        Observable("pile_mass_g", "g", "mass of the pile"),
    ),
    "metering": (
        Observable("cell_masses_g", "g", "mass in sampling cell k (1 = first along the travel)", "cell_count"),
        Observable("cvfu_pct", "%", "coefficient of variation of the cell masses, 100 · sample SD / mean"),
        Observable("mean_cell_mass_g", "g", "mean of the cell masses"),
        Observable("mean_mass_flow_g_per_s", "g/s", "mean outlet mass flow over the window the cells sample"),
        Observable("wheel_mass_g", "g", "mass the grooves discharged at the wheel over that window (net outward "
                   "through the tip circle outside the inlet's arc)"),
        Observable("wheel_flow_g_per_s", "g/s", "mean groove discharge at the wheel over that window"),
        Observable("outlet_mass_g", "g", "mass through the outlet over that window"),
        Observable("tube_exit_mass_g", "g", "mass that fell past a delivery tube's exit height over that window"),
        Observable("tube_exit_flow_g_per_s", "g/s", "mean flow past a delivery tube's exit height"),
        Observable("cells_mass_g", "g", "mass in all the sampling cells together"),
        Observable("cells_flow_g_per_s", "g/s", "flow the cells received: their mass · forward speed / strip "
                   "length"),
        Observable("shaft_torque_N_m", "N m", "mean torque the shaft supplies over that window"),
        Observable("flow_harmonics_g_per_s", "g/s", "amplitude of the outlet mass flow at k × the "
                   "groove-passing frequency Z·n/60", HARMONICS),
    ),
}
"""The observables the diagnosis compares, per scene (see the module docstring)."""


def scene_observables(scene_name: str) -> dict[str, Observable]:
    """The observables of ``scene_name`` by name (an error naming the scenes if it has none)."""
    if scene_name not in OBSERVABLES:
        raise ParameterError("scene", scene_name, " | ".join(OBSERVABLES), did_you_mean(scene_name, OBSERVABLES))
    return {o.name: o for o in OBSERVABLES[scene_name]}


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
    from warpdem.scenes.base import get_scene

    observables = scene_observables(scene_name).values()
    defaults = get_scene(scene_name).params.defaults()
    lines = []
    for o in observables:
        meaning = o.description
        if isinstance(o.count, str):
            meaning += f"; k = 1 … {o.count} (default {defaults[o.count]})"
        elif o.count is not None:
            meaning += f"; k = 1 … {o.count}"
        lines.append(f"{o.label():28s} {unit_text(o.unit):5s} {meaning}")
    return lines


def groove_frequency(params) -> float:
    """Groove-passing frequency Z n / 60 [Hz] of a metering world's parameters."""
    return int(params["grooves"]) * float(params["shaft_speed_rpm"]) / 60.0


def flow_harmonics(flow, flow_time, window, fundamental_hz: float, sample_interval: float,
                   count: int = HARMONICS) -> list[float]:
    """Amplitudes [unit of ``flow``] at k · ``fundamental_hz``, k = 1 … (≤ ``count``, below Nyquist).

    ``flow`` [samples] rate per window of ``sample_interval`` [s] centred at ``flow_time`` [samples] s;
    ``window`` (start, end) [s] the span of interest, extended back to MIN_PERIODS periods. Returns [] when the
    series is too short or the fundamental is 0."""
    from warpdem.scenes.measure import harmonic_amplitudes

    flow = np.asarray(flow, float)
    t = np.asarray(flow_time, float)
    if not fundamental_hz > 0.0 or flow.size == 0:
        return []
    n = min(int(count), math.ceil(0.5 / (sample_interval * fundamental_hz)) - 1)
    if n < 1:
        return []
    end = float(window[1])
    span = max(end - float(window[0]), MIN_PERIODS / fundamental_hz)
    sel = (t >= end - span - 1e-9) & (t <= end + 1e-9)
    if sel.sum() * sample_interval * fundamental_hz < 4.0 or sel.sum() < 8:
        return []
    return harmonic_amplitudes(flow[sel], sample_interval, fundamental_hz, n).tolist()


def derived(scene_name: str, params, result: dict) -> dict:
    """Observables derived from one world's ``result`` (name → Measurement) with its ``params``."""
    if scene_name != "metering" or "mass_flow_g_per_s" not in result:
        return {}
    amp = flow_harmonics(result["mass_flow_g_per_s"].value, result["flow_time_s"].value,
                         result["sampling_window_s"].value, groove_frequency(params), float(params["flow_window_s"]))
    return {"flow_harmonics_g_per_s": Measurement(amp, "g/s")} if amp else {}


def selected(scene_name: str, flat: dict) -> dict:
    """The entries of a flattened result (``name[k]`` → (value, unit)) the diagnosis compares for the scene.

    A compared entry whose unit is not the one :data:`OBSERVABLES` lists is an error (the list is stale)."""
    known = scene_observables(scene_name)
    out = {}
    for k, (value, unit) in flat.items():
        o = known.get(k.split("[")[0])
        if o is None:
            continue
        if not same_unit(unit, o.unit):
            raise WarpDEMError(f"scene {scene_name!r} reports {k} in {unit!r} but the gap diagnosis lists "
                               f"{unit_text(o.unit)!r} (warpdem.calibration.gap.observables.OBSERVABLES)")
        out[k] = (value, unit)
    return out
