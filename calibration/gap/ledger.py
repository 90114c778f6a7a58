"""The gap ledger: the same observables for simulation and measurement, per condition, with both noises.

For every (condition, observable): simulated mean ± SD over s seeds (one batch, seeds as worlds), measured
mean ± SD over r replicates, the gap Δ = sim − real, its standard error and a test that respects both counts:

    SE = sqrt(a + b),  a = sd_sim² / s,  b = sd_real² / r
    t = Δ / SE with Welch–Satterthwaite degrees of freedom  ν = (a + b)² / (a² / (s − 1) + b² / (r − 1))

(Welch 1947; Satterthwaite 1946), two-sided p = 2 P(T_ν > |t|). With 3 replicates and 5 seeds ν is 2–6, not
∞: reading |t| > 3 as a normal z would reject ~10 % of null rows instead of 0.3 %. Measured on null rows
(tests/test_gap_stats.py, 600 ledgers of 12 rows): per-row rate 4–6 % at α = 5 %, ledgers with any gap ≤ 6 %
when the replicates are no noisier than the seeds; when the measured SD is 3–5 × the seed SD the approximation
is liberal in the far tail (10–17 % of ledgers): an SD from 3 replicates is itself uncertain by a factor of
~2, which no test of one row can undo — more replicates can. The edge cases:

- a side with **zero spread** (a deterministic simulation, e.g. one particle dropped; identical replicates)
  contributes no variance: it is an exact value and the test is the other side's one-sample t (ν its n − 1);
- a side with **one sample** (one replicate, or a ``mean`` row without ``sd``) has no spread of its own: it
  borrows the other side's SD (both are draws of the same test: a prediction-interval t, ν the other's n − 1),
  and the row's note says so;
- **both** without spread: Δ = 0 is no gap (p = 1); Δ ≠ 0 is an exact gap (p = 0) when both sides have ≥ 2
  identical samples, and **not testable** (p = nan, never significant) when one side is a single sample —
  an exact simulation against one measurement says nothing about noise.

**A measurement without spread** (a published mean without SD — Table 2, the repose angle — or a single
replicate) is the normal case of real data, so it is not left untestable: :func:`measurement_sd` gives it, in
this order, the file's ``sd`` or ``cv``; the relative SD pooled over the file's own replicates of the same
observable; else the stated measurement CV of its kind of observable, :func:`measurement_cv` (the one its scene
declares from the study's own replicate spreads where it has them, else :data:`DEFAULT_CV`, an assumption). A CV from replicates
carries their degrees of freedom; an assumed one is taken as known (ν = ∞: a z-test on that side), and the
report gives the verdict's sensitivity to it — the measurement CV at which the verdict would change
(:func:`warpdem.calibration.gap.attribution.cv_sensitivity`). "Not testable" stays what it is — no verdict, never
agreement — where no CV is allowed (``--measurement-cv none``).

Multiplicity: the ledger is one family, its rows rejected by **Holm's step-down** at family-wise level
:data:`ALPHA` (Holm 1979). Family-wise, not false-discovery, control because the ledger's decision is one
claim — "this simulation differs from this measurement" — and Holm keeps the chance of any false row ≤ α under
any dependence between rows (cell masses of one run are correlated), where Benjamini–Hochberg needs positive
dependence and controls the share of false rows, not the chance of a false verdict. The standardised gap
z = Δ / SE is kept for plots and the waterfall (rms z); decisions use the Holm-adjusted p-values.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from warpdem.calibration.gap.data import RealData, condition_key
from warpdem.scenes.diagnosis import MeasurementCV

ALPHA = 0.05
"""Family-wise level of the ledger: the chance that a ledger of null rows shows any gap (Holm)."""

DEFAULT_CV = MeasurementCV(0.10, math.inf, "assumed: the study publishes no spread for it; 10 % is the order of "
                                           "the replicate CV it publishes for a single measured quantity, Table "
                                           "20's cell masses (10.0 %)")
"""The measurement CV of an observable without a source of its own (an assumption: the report gives the verdict's
sensitivity to it)."""


def measurement_cv(observable: str, scene_name: str | None = None) -> MeasurementCV:
    """The stated measurement CV of ``observable`` (``name`` or ``name[k]``) of ``scene_name`` (None: of the
    first declared scene that has it): the one the scene declares from the study's replicate spreads
    (:attr:`warpdem.scenes.diagnosis.Observable.measurement_cv`), else :data:`DEFAULT_CV`."""
    from warpdem.calibration.gap.observables import find_observable

    o = find_observable(observable, scene_name)
    return o.measurement_cv if o is not None and o.measurement_cv is not None else DEFAULT_CV


def __getattr__(name):
    # the table older code read: every declared observable with a stated CV of its own, by name
    if name == "MEASUREMENT_CV":
        from warpdem.calibration.gap.observables import declaration, declared_scenes

        return {o.name: o.measurement_cv for s in declared_scenes() for o in declaration(s).observables
                if o.measurement_cv is not None}
    raise AttributeError(name)


SD_SOURCES = ("replicates", "pooled replicates", "file", "file's replicates", "stated", "override", "none")
"""Where a row's measured SD comes from (:func:`measurement_sd`): its own replicates; the relative SD pooled
over the rows of its observable; the file's ``sd`` / ``cv`` of a single value; the file's own replicates of the
observable (a row without spread); the stated CV of :func:`measurement_cv`; a CV the user gave for rows without
spread (``--measurement-cv``); none (not testable where the simulation is exact)."""


def measurement_sd(observables, mean, sd, n, cv_override=None, pool: bool = True, scene_name: str | None = None):
    """The measured SD of every row, its degrees of freedom, where it comes from and whether it is assumed.

    ``observables`` [rows] names, ``mean`` / ``sd`` / ``n`` [rows] the rows' statistics (sd nan where the data
    give none). Rows with their own SD (n ≥ 2, or a ``mean`` row's sd / cv) keep it, pooled per observable
    (:func:`pooled_relative_sd`; ``pool``); a single value with a stated sd / cv has it as known (ν = ∞). A row
    without spread gets the pooled relative SD of its observable's rows in the same data where there are any
    (their ν), else ``cv_override`` (a fraction; ``"none"``: no SD, the old not-testable rule) or
    :func:`measurement_cv` of ``scene_name`` (an assumption: ν as stated, ∞ where assumed). Returns (sd, dof,
    source, assumed) arrays: dof nan where it is the row's own r − 1, source one of :data:`SD_SOURCES`, assumed True where the
    SD is a stated CV rather than these data's spread (the rows :func:`~warpdem.calibration.gap.attribution.
    cv_sensitivity` scales)."""
    mean, sd, n = (np.asarray(x, float) for x in (mean, sd, n))
    own = np.isfinite(sd)
    if pool:
        out_sd, dof = pooled_relative_sd(observables, mean, sd, n)
    else:
        out_sd, dof = sd.copy(), np.full(len(sd), np.nan)
    source = np.where(own, np.where(np.isfinite(dof), "pooled replicates", "replicates"), "none").astype(object)
    single = own & (n < 2)
    dof = np.where(single, np.inf, dof)
    source[single] = "file"
    assumed = np.zeros(len(sd), bool)
    base = np.array([o.split("[")[0] for o in observables])
    for r in np.flatnonzero(~own):
        donors = (base == base[r]) & own & (n >= 2) & (mean != 0)
        if donors.any() and cv_override is None:
            weight = n[donors] - 1
            cv2 = float((weight * (sd[donors] / mean[donors]) ** 2).sum() / weight.sum())
            out_sd[r], dof[r], source[r] = math.sqrt(cv2) * abs(mean[r]), float(weight.sum()), "file's replicates"
        elif cv_override == "none":
            continue
        elif cv_override is not None:
            out_sd[r], dof[r], source[r], assumed[r] = float(cv_override) * abs(mean[r]), np.inf, "override", True
        else:
            stated = measurement_cv(observables[r], scene_name)
            out_sd[r], dof[r], source[r], assumed[r] = stated.cv * abs(mean[r]), stated.dof, "stated", True
    return out_sd, dof, source.astype(str), assumed


def flatten_results(result: dict) -> dict[str, tuple[float, str]]:
    """A scene's result dict (name → Measurement) as scalar observables: name → (value, unit); a vector result
    becomes ``name[1]``, ``name[2]``, …; booleans and non-numbers are skipped."""
    out = {}
    for name, m in result.items():
        v = m.value if hasattr(m, "value") else m
        unit = getattr(m, "unit", "")
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, (list, tuple, np.ndarray)):
            arr = np.asarray(v, float).ravel()
            for k, x in enumerate(arr, 1):
                out[f"{name}[{k}]"] = (float(x), unit)
        elif isinstance(v, (int, float, np.floating, np.integer)):
            out[name] = (float(v), unit)
    return out


@dataclass
class SimStats:
    """Simulated values of one (condition, observable) over seeds."""

    values: np.ndarray
    unit: str = ""

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    @property
    def sd(self) -> float:
        return float(np.std(self.values, ddof=1)) if len(self.values) > 1 else 0.0

    @property
    def n(self) -> int:
        return int(len(self.values))


@dataclass
class LedgerEntry:
    condition: str
    """Condition key (scene and parameters, see data.condition_key)."""
    observable: str
    unit: str
    sim_mean: float
    sim_sd: float
    sim_n: int
    real_mean: float
    real_sd: float | None
    real_n: int
    gap: float
    """sim − real, in ``unit``."""
    se: float
    """Standard error of the gap."""
    z: float
    """Δ / SE, for plots; decisions use ``p_holm``."""
    dof: float
    """Welch–Satterthwaite degrees of freedom of the row's t (inf: both sides exact)."""
    p: float
    """Two-sided p-value of the row on its own."""
    p_holm: float = math.nan
    """Holm-adjusted p-value over the ledger (set by :func:`build_ledger`)."""
    significant: bool = False
    """p_holm < ALPHA."""
    note: str = ""
    role: str = "train"
    """'train' (used to recalibrate candidates) or 'heldout' (only to judge them)."""

    def as_dict(self) -> dict:
        return asdict(self)


def welch_tests(sim_mean, sim_sd, sim_n, real_mean, real_sd, real_n, real_dof=None):
    """Per-row gap tests (module docstring): arrays → (se, z, dof, p, note codes).

    ``real_sd`` nan where unknown (a ``mean`` row without ``sd``); ``sim_n`` / ``real_n`` counts; ``real_dof``
    the degrees of freedom of ``real_sd`` where it is pooled or stated (:func:`measurement_sd`; nan: its own
    r − 1; inf: a stated SD taken as known, which a single value may have too). Note codes:
    0 both spreads used, 1 sim exact, 2 real exact, 3 sim borrows the real SD, 4 real borrows the sim SD,
    5 both exact, 6 not testable (p and z nan: no spread on either side and one of them a single sample)."""
    from scipy.stats import t as student_t  # lazily: importing warpdem does not import scipy

    gap = np.asarray(sim_mean, float) - np.asarray(real_mean, float)
    s_sd, s_n = np.asarray(sim_sd, float) * np.ones_like(gap), np.asarray(sim_n, float) * np.ones_like(gap)
    r_sd, r_n = np.asarray(real_sd, float) * np.ones_like(gap), np.asarray(real_n, float) * np.ones_like(gap)
    s_one = (s_n < 2) | ~np.isfinite(s_sd)
    # a measured side without an SD; a single value has one where its SD comes with degrees of freedom of its
    # own (pooled from other rows, or stated: ∞)
    r_given = np.zeros(gap.shape, bool) if real_dof is None else ~np.isnan(np.asarray(real_dof, float)) * np.ones(gap.shape, bool)
    r_one = ~np.isfinite(r_sd) | ((r_n < 2) & ~r_given)
    s_sd, r_sd = np.where(s_one, 0.0, s_sd), np.where(r_one, 0.0, r_sd)
    note = np.zeros(gap.shape, int)
    # one sample: borrow the other side's SD (and its degrees of freedom)
    borrow_s = s_one & ~r_one & (r_sd > 0)
    borrow_r = r_one & ~s_one & (s_sd > 0)
    s_sd = np.where(borrow_s, r_sd, s_sd)
    r_sd = np.where(borrow_r, s_sd, r_sd)
    note[borrow_s], note[borrow_r] = 3, 4
    a, b = s_sd**2 / np.maximum(s_n, 1), r_sd**2 / np.maximum(r_n, 1)
    se = np.sqrt(a + b)
    r_nu = r_n - 1 if real_dof is None else np.where(np.isnan(real_dof), r_n - 1, real_dof) * np.ones_like(gap)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = np.where(a > 0, a**2 / np.maximum(s_n - 1, 1), 0.0) + np.where(b > 0, b**2 / np.maximum(r_nu, 1), 0.0)
        dof = np.where(denom > 0, (a + b) ** 2 / denom, np.inf)
        # a borrowed SD is the lender's one estimate: the t has the lender's degrees of freedom
        dof = np.where(borrow_s, r_nu, np.where(borrow_r, s_n - 1, dof))
        t = gap / se
    note[(a == 0) & (b > 0) & (note == 0)] = 1
    note[(b == 0) & (a > 0) & (note == 0)] = 2
    exact = se == 0
    # both sides measured at least twice without spread: truly exact; else one side's spread is unknown
    untestable = exact & (s_one | r_one) & (gap != 0)
    note[exact] = 5
    note[untestable] = 6
    with np.errstate(invalid="ignore"):
        p = np.where(exact, np.where(gap == 0, 1.0, 0.0), 2.0 * student_t.sf(np.abs(np.where(exact, 0.0, t)), dof))
        z = np.where(exact, np.where(gap == 0, 0.0, np.sign(gap) * np.inf), t)
    p = np.where(untestable, np.nan, p)
    z = np.where(untestable, np.nan, z)
    return se, z, dof, p, note


NOTES = {
    0: "",
    1: "simulation exact (no seed spread): a one-sample test on the measured SD",
    2: "measurement exact (no replicate spread): one-sample t on the seeds",
    3: "one seed: the simulation borrows the measured SD",
    4: "measured SD unknown (one replicate or no sd): it borrows the simulation's SD",
    5: "no spread on either side: the gap is exact",
    6: "no spread known on either side (an exact simulation against one measurement): not testable",
}
"""The text of each note code of :func:`welch_tests`."""


def pooled_relative_sd(observables, mean, sd, n):
    """The measured SD of each row from the relative SD pooled over the rows of the same observable.

    One measurement procedure has one relative error: the replicate CV of ``cell_masses_g[k]`` or of
    ``restitution`` is taken as common to the conditions (and vector entries) of that observable,
    cv² = Σ (r_i − 1) cv_i² / Σ (r_i − 1), with Σ (r_i − 1) degrees of freedom instead of r − 1 — with 3
    replicates per condition, 4 conditions give ν = 8, not 2, which both calibrates Welch's far tail and gives
    the test its power. Rows with their own SD (r ≥ 2, mean ≠ 0) of an observable that has at least two such
    rows are pooled; the others keep their own (or no) SD. Returns (sd, dof) arrays, dof nan where not pooled."""
    mean, sd, n = (np.asarray(x, float) for x in (mean, sd, n))
    base = np.array([o.split("[")[0] for o in observables])
    out_sd, out_dof = sd.copy(), np.full(len(sd), np.nan)
    usable = (n >= 2) & np.isfinite(sd) & (mean != 0)
    for name in set(base):
        rows = (base == name) & usable
        if rows.sum() < 2:
            continue
        weight = n[rows] - 1
        cv2 = float((weight * (sd[rows] / mean[rows]) ** 2).sum() / weight.sum())
        out_sd[rows] = math.sqrt(cv2) * np.abs(mean[rows])
        out_dof[rows] = weight.sum()
    return out_sd, out_dof


def holm(p, alpha: float = ALPHA):
    """Holm's step-down over the family ``p``: (rejected [bool], adjusted p-values), same order as ``p``."""
    p = np.nan_to_num(np.asarray(p, float), nan=1.0)  # an untestable row is never rejected
    m = p.size
    if m == 0:
        return np.zeros(0, bool), np.zeros(0)
    order = np.argsort(p, kind="stable")
    adjusted_sorted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    adjusted = np.empty(m)
    adjusted[order] = adjusted_sorted
    return adjusted < alpha, adjusted


def entry(cond: str, observable: str, sim: SimStats, real_mean: float, real_sd: float | None, real_n: int,
          unit: str = "", role: str = "train") -> LedgerEntry:
    """One ledger row with its own test (:func:`welch_tests`); ``p_holm`` and ``significant`` are the row
    alone (a family of one) until :func:`build_ledger` adjusts them over the ledger."""
    se, z, dof, p, note = (float(x[0]) for x in welch_tests([sim.mean], [sim.sd], [sim.n], [real_mean],
                                                           [math.nan if real_sd is None else real_sd], [real_n]))
    return LedgerEntry(cond, observable, unit or sim.unit, sim.mean, sim.sd, sim.n, real_mean, real_sd, real_n,
                       sim.mean - real_mean, se, z, dof, p, p, p < ALPHA, NOTES[int(note)], role)


def build_ledger(sim: dict[tuple[str, str], SimStats], real: RealData, roles: dict[str, str] | None = None,
                 alpha: float = ALPHA) -> list[LedgerEntry]:
    """Ledger rows for every measured (condition, observable) that the simulation also reports, Holm-adjusted
    over the whole ledger at ``alpha``.

    ``sim`` maps (condition key, observable) to its SimStats; ``roles`` maps a condition key to 'train' or
    'heldout' (default 'train')."""
    rows = []
    for o in real.observations.values():
        key = (o.key, o.observable)
        if key not in sim:
            continue
        mean, sd, n = o.stats()
        rows.append(entry(o.key, o.observable, sim[key], mean, sd, n, o.unit, (roles or {}).get(o.key, "train")))
    rejected, adjusted = holm([r.p for r in rows], alpha)
    for r, rej, adj in zip(rows, rejected, adjusted):
        r.p_holm, r.significant = float(adj), bool(rej)
    return rows


def sim_stats_from_results(scene_name: str, conditions: list[dict], results_per_condition: list[list[dict]]
                           ) -> dict[tuple[str, str], SimStats]:
    """SimStats per (condition key, observable) from each condition's per-seed result dicts."""
    out = {}
    for cond, results in zip(conditions, results_per_condition):
        key = condition_key(scene_name, cond)
        flat = [flatten_results(r) for r in results]
        for name in flat[0] if flat else []:
            vals = np.array([f[name][0] for f in flat if name in f])
            out[(key, name)] = SimStats(vals, flat[0][name][1])
    return out


def rms_z(rows: list[LedgerEntry]) -> float:
    """Root-mean-square standardised gap of ``rows`` (0 for none)."""
    return float(np.sqrt(np.mean([r.z**2 for r in rows]))) if rows else 0.0
