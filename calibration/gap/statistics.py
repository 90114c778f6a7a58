"""The statistics of a gap diagnosis: the measured rows, the simulated [row, seed] matrices, the ledger's tests
of one simulated variant against them, the shrink R, and what the verdict owes to an assumed measurement CV.

- :class:`Rows` / :func:`measured_rows`: the (condition, observable) rows of the data the simulation also
  reports, each with its measured SD (:func:`warpdem.calibration.gap.ledger.measurement_sd`), training or
  held out; :func:`sim_matrix`: a variant's [row, seed] simulated values for them;
- :func:`row_tests`: Welch's t per row and Holm over the rows (:mod:`warpdem.calibration.gap.ledger`), for a
  simulated variant, a surrogate-corrected mean or a bootstrap draw of the measurement;
- R = 1 − rms z_with / rms z_without over the judged rows (:func:`judged_shrink`); rows whose z is not finite (not
  testable) are left out of every rms;
- :func:`critical_cv_factor`, :func:`assumed_cvs`, :func:`not_testable_unless`: the factor on the assumed
  measurement CVs at which the ledger would change; :func:`check_measured`: a preset that measures nothing.

The search that uses them (coarse grid, fine lattice, bootstrap, acceptance, aliases) is
:mod:`warpdem.calibration.gap.search`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from warpdem.calibration.gap.data import RealData, condition_key
from warpdem.calibration.gap.ledger import ALPHA, holm, measurement_sd, welch_tests
from warpdem.errors import ParameterError


@dataclass
class Rows:
    """The measured rows the diagnosis works on: one per (condition, observable) present in sim and real."""

    keys: list  # (condition index, observable)
    real_mean: np.ndarray
    real_sd: np.ndarray  # nan where unknown
    real_n: np.ndarray
    real_values: list  # replicate arrays (or None for a summary row)
    train: np.ndarray  # bool
    units: list
    real_dof: np.ndarray | None = None
    """Degrees of freedom of a pooled or stated ``real_sd`` (nan: its own replicates' r − 1; inf: a stated CV
    taken as known; None: none pooled)."""
    sd_source: np.ndarray | None = None
    """Where each row's ``real_sd`` comes from (:data:`warpdem.calibration.gap.ledger.SD_SOURCES`)."""
    assumed: np.ndarray | None = None
    """True where ``real_sd`` is a stated CV, not these data's spread (the rows :func:`cv_sensitivity` scales)."""
    scene: str | None = None
    """The scene the rows are of (the observables an alias group's separating measurement may name)."""

    def with_cv_factor(self, factor: float) -> "Rows":
        """These rows with every assumed measurement SD × ``factor`` (the rest unchanged)."""
        if self.assumed is None or not self.assumed.any():
            return self
        sd = np.where(self.assumed, self.real_sd * factor, self.real_sd)
        return Rows(self.keys, self.real_mean, sd, self.real_n, self.real_values, self.train, self.units,
                    self.real_dof, self.sd_source, self.assumed, self.scene)


def measured_rows(scene_name: str, conditions: list[dict], real: RealData, heldout: list[int],
                  observables: set[str] | None = None, pool: bool = True, cv=None) -> Rows:
    """The rows of ``real`` at ``conditions``, each with its measured SD (:func:`warpdem.calibration.gap.ledger.
    measurement_sd`): ``pool`` the relative replicate SD pooled per observable; ``cv`` the measurement CV of
    rows without spread (a fraction; None: the file's replicates of the observable, else the stated CV;
    "none": no SD, such a row is not testable against an exact simulation)."""
    keys, mean, sd, n, vals, train, units = [], [], [], [], [], [], []
    for c, cond in enumerate(conditions):
        for o in real.for_condition(condition_key(scene_name, cond)):
            if observables is not None and o.observable not in observables:
                continue
            m, s, k = o.stats()
            keys.append((c, o.observable))
            mean.append(m)
            sd.append(np.nan if s is None else s)
            n.append(k)
            vals.append(None if o.summary is not None else np.asarray(o.values, float))
            train.append(c not in heldout)
            units.append(o.unit)
    if not keys:
        raise ParameterError("real data", "no (condition, observable) that the simulation reports",
                             "measured observables of the scene's conditions")
    sd, dof, source, assumed = measurement_sd([o for _, o in keys], mean, sd, n, cv, pool, scene_name)
    return Rows(keys, np.array(mean), sd, np.array(n), vals, np.array(train), units, dof, source, assumed, scene_name)


def sim_matrix(results_cs: list[list[dict]], rows: Rows) -> np.ndarray:
    """[row, seed] simulated values."""
    out = np.full((len(rows.keys), len(results_cs[0])), np.nan)
    for r, (c, obs) in enumerate(rows.keys):
        for s, flat in enumerate(results_cs[c]):
            if obs in flat:
                out[r, s] = flat[obs][0]
    return out


@dataclass
class Tests:
    """The ledger's tests of one simulated variant against the measurement, per row."""

    mean: np.ndarray
    sd: np.ndarray
    se: np.ndarray
    z: np.ndarray
    dof: np.ndarray
    p: np.ndarray
    p_holm: np.ndarray
    significant: np.ndarray
    note: np.ndarray


def seed_sd(sim: np.ndarray) -> np.ndarray:
    """Row SDs over the finite seeds of a [row, seed] array (0 for one seed; NaN where none is finite)."""
    if sim.shape[1] < 2:
        return np.zeros(len(sim))
    with warnings.catch_warnings():  # a row no seed measured (NaN throughout) stays NaN: not testable
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanstd(sim, axis=1, ddof=1)


def seed_mean(a: np.ndarray) -> np.ndarray:
    """Row means over the finite seeds (NaN, silently, where none is finite: the row is not testable)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=1)


def row_tests(sim: np.ndarray, rows: Rows, real_mean=None, alpha: float = ALPHA, mean=None) -> Tests:
    """Welch tests of a [row, seed] simulation against the rows (Holm over all rows). ``mean`` replaces the
    simulated mean (a surrogate-corrected prediction), ``real_mean`` the measured one (a bootstrap draw)."""
    m = seed_mean(sim) if mean is None else mean
    sd = seed_sd(sim)
    n = np.sum(np.isfinite(sim), axis=1)
    rm = rows.real_mean if real_mean is None else real_mean
    se, z, dof, p, note = welch_tests(m, sd, n, rm, rows.real_sd, rows.real_n, rows.real_dof)
    rejected, adjusted = holm(p, alpha)
    return Tests(m, sd, se, z, dof, p, adjusted, rejected, note)


def rms(z: np.ndarray) -> float:
    """Root-mean-square of the finite entries of ``z`` (NaN for none)."""
    z = z[np.isfinite(z)]
    return float(np.sqrt(np.mean(z**2))) if z.size else math.nan


def judged_shrink(z_with: np.ndarray, z_without: np.ndarray, judged: np.ndarray) -> float:
    """R = 1 − rms z_with / rms z_without over the ``judged`` rows both test (NaN where nothing differed)."""
    ok = judged & np.isfinite(z_with) & np.isfinite(z_without)
    before = rms(z_without[ok])
    return 1.0 - rms(z_with[ok]) / before if before > 0 else math.nan


def critical_cv_factor(base: np.ndarray, rows: Rows, alpha: float = ALPHA, lo: float = 1e-3, hi: float = 1e3
                       ) -> float | None:
    """The largest factor f on the rows' assumed measurement SDs at which some row still differs beyond noise
    (Holm at ``alpha``), by bisection in log f to 0.1 %; None where no row's SD is assumed, or no row differs
    even at f = ``lo`` (the simulation's own seed noise covers the gap). ``hi`` where rows differ even there."""
    if rows.assumed is None or not rows.assumed.any():
        return None

    def gap_at(f):
        return bool(row_tests(base, rows.with_cv_factor(f), alpha=alpha).significant.any())

    if not gap_at(lo):
        return None
    if gap_at(hi):
        return hi
    a, b = math.log(lo), math.log(hi)
    while b - a > 1e-3:
        m = 0.5 * (a + b)
        a, b = (m, b) if gap_at(math.exp(m)) else (a, m)
    return math.exp(a)


def assumed_cvs(rows: Rows) -> dict[str, float]:
    """The assumed measurement CV of each observable (base name) that has one (a fraction)."""
    out = {}
    if rows.assumed is None:
        return out
    for r in np.flatnonzero(rows.assumed):
        name = rows.keys[r][1].split("[")[0]
        if rows.real_mean[r] != 0:
            out.setdefault(name, float(rows.real_sd[r] / abs(rows.real_mean[r])))
    return out


def not_testable_unless(rows: Rows, factor: float) -> str:
    """The verdict "not testable unless the measurement CV is below x %" (per observable with an assumed CV)."""
    cvs = assumed_cvs(rows)
    parts = [f"{100 * factor * cv:.2g} %" + (f" ({name})" if len(cvs) > 1 else "") for name, cv in cvs.items()]
    return "not testable unless the measurement CV is below " + ", ".join(parts)


SILENT_FRACTION = 0.5
"""A condition whose unmodified runs leave more than this fraction of its rows silent (every seed NaN or exactly
0) measures nothing: :func:`check_measured` stops the diagnosis before its runs are spent on it."""


def check_measured(scene_name: str, preset: str, conditions: list[dict], results_cs, observables=None,
                   advice: str = "choose another preset (e.g. small) or conditions the preset is set up for") -> None:
    """Raise a ParameterError naming ``--preset`` when the unmodified model's runs (``results_cs`` [condition][seed]
    flat results) leave a condition silent (:data:`SILENT_FRACTION` of its rows among ``observables`` — base
    names or row names; None: all): e.g. a metering preset whose cells are still empty when it samples. Nothing
    could be diagnosed there, and the ledger would report the model's silence as a gap."""
    for cond, seeds in zip(conditions, results_cs):
        names = [n for n in seeds[0] if observables is None or n in observables or n.split("[")[0] in observables]
        silent = [n for n in names if all(not np.isfinite(r[n][0]) or r[n][0] == 0.0 for r in seeds)]
        if names and len(silent) > SILENT_FRACTION * len(names):
            raise ParameterError(
                "--preset", preset, f"a preset whose unmodified {scene_name} runs measure something at condition "
                f"{cond} ({len(silent)} of {len(names)} rows are NaN or 0 in every seed: {', '.join(silent[:4])}"
                f"{' …' if len(silent) > 4 else ''}); {advice}")
