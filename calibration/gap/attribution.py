"""Which effect explains the gap, and how far it shrinks: batched prior sweeps, surrogates, held-out shrink.

1. :func:`simulate` runs a scene for every (variant, condition, seed): a variant is None (the model as it is)
   or {effect: {parameter: value}}; the worlds of one condition are one batched simulation.
2. For each candidate effect, its prior grid is simulated once; per (condition, observable) a quadratic
   surrogate in the coded effect parameters (x ∈ [−1, 1]) is fitted to the seed means.
3. Recalibration: the effect's value θ* minimises Σ z(θ)² over the **training** conditions' ledger rows
   (dense search of the coded box on the surrogate).
4. Held-out shrink: R = 1 − rms z_with / rms z_without over the **held-out** rows, z_with from the surrogate at
   θ*, z_without from the unmodified model. A 90 % interval comes from a bootstrap over seeds and replicates
   (the whole fit redone each time). Acceptance and the verdicts: :data:`MIN_SHRINK`, :data:`VERDICTS`.
5. Aliases: two candidates whose predicted signatures (change from the unmodified model over every row, in
   standard errors) correlate above 0.95, or differ by less than one standard error in rms, are one alias
   group: the observables cannot tell them apart, and the report says so instead of choosing.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from warpdem.calibration.gap.data import RealData, condition_key
from warpdem.calibration.gap.effects import EFFECTS, build_with_effects
from warpdem.calibration.gap.ledger import Z_THRESHOLD, flatten_results
from warpdem.errors import ParameterError

ALIAS_CORRELATION = 0.95
"""Signatures correlating above this make two candidates aliases."""
MIN_SHRINK = 0.3
"""A candidate explains the gap when its shrink R is at least this and its 90 % interval lies above 0."""
BOOTSTRAP = 100
"""Bootstrap resamples of the interval of R."""
VERDICTS = {
    "no significant gap": "No compared quantity differs from its measurement beyond noise; nothing to explain.",
    "explained by <effect>": "One candidate passes the acceptance rule and no other accepted candidate is an "
                             "alias of it.",
    "explained by one of <effects>": "The best candidate passes the rule, but the observables cannot tell it "
                                     "from the others named (an alias group).",
    "unexplained": "There is a gap beyond noise and no candidate passes the rule: its cause is not in the "
                   "candidates tried (or lies in the run settings).",
}
"""The verdicts of :func:`diagnose`, each with its meaning."""


def simulate(scene, preset: str, conditions: list[dict], seeds: list[int], variants: list, device=None,
             overrides: dict | None = None) -> list[list[list[dict]]]:
    """Flattened results [variant][condition][seed] (dicts observable → (value, unit)): the scene's results and
    the derived ones (:mod:`warpdem.calibration.gap.observables`), restricted to the observables the diagnosis
    compares for the scene.

    ``overrides``: scene parameters applied to every world (e.g. a time step). One batched simulation per
    condition holds every variant × seed as worlds."""
    from warpdem.calibration.gap.observables import derived, selected
    from warpdem.scenes.base import advance

    out = [[None] * len(conditions) for _ in variants]
    for c, cond in enumerate(conditions):
        params = scene.resolve({**cond, **(overrides or {})}, preset=preset)
        worlds, wseeds, settings = [], [], []
        for v in variants:
            for s in seeds:
                worlds.append(params)
                wseeds.append(int(s))
                settings.append(v)
        sim = build_with_effects(scene, worlds, wseeds, device, settings)
        advance(sim)
        results = scene.measure(sim)
        k = 0
        for vi in range(len(variants)):
            out[vi][c] = [selected(scene.name, flatten_results({**r, **derived(scene.name, params, r)}))
                          for r in results[k:k + len(seeds)]]
            k += len(seeds)
    return out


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


def measured_rows(scene_name: str, conditions: list[dict], real: RealData, heldout: list[int],
                  observables: set[str] | None = None) -> Rows:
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
    return Rows(keys, np.array(mean), np.array(sd), np.array(n), vals, np.array(train), units)


def sim_matrix(results_cs: list[list[dict]], rows: Rows) -> np.ndarray:
    """[row, seed] simulated values."""
    out = np.full((len(rows.keys), len(results_cs[0])), np.nan)
    for r, (c, obs) in enumerate(rows.keys):
        for s, flat in enumerate(results_cs[c]):
            if obs in flat:
                out[r, s] = flat[obs][0]
    return out


def _coded(effect, values: dict) -> np.ndarray:
    return np.array([2.0 * (values[p.name] - p.lo) / (p.hi - p.lo) - 1.0 for p in effect.params])


def _decode(effect, x: np.ndarray) -> dict:
    return {p.name: float(p.lo + (xi + 1.0) / 2.0 * (p.hi - p.lo)) for p, xi in zip(effect.params, x)}


def _basis(x: np.ndarray) -> np.ndarray:
    """Quadratic basis in coded x [points, d]: 1, x_i, x_i x_j (i ≤ j)."""
    x = np.atleast_2d(x)
    cols = [np.ones(len(x))] + [x[:, i] for i in range(x.shape[1])]
    cols += [x[:, i] * x[:, j] for i, j in itertools.combinations_with_replacement(range(x.shape[1]), 2)]
    return np.stack(cols, axis=1)


def _search_points(dim: int) -> np.ndarray:
    if dim == 1:
        return np.linspace(-1, 1, 201)[:, None]
    g = np.linspace(-1, 1, 41)
    return np.array(list(itertools.product(g, repeat=dim)))


@dataclass
class Candidate:
    effect: str
    best: dict
    """Recalibrated parameter values θ*."""
    shrink: float
    """Held-out R = 1 − rms z_with / rms z_without."""
    interval: tuple = (math.nan, math.nan)
    """90 % bootstrap interval of R."""
    train_rms_z: float = math.nan
    heldout_rms_z: float = math.nan
    predicted: np.ndarray = field(default=None, repr=False)
    """Predicted sim mean of every row at θ*."""
    signature: np.ndarray = field(default=None, repr=False)
    """(predicted − unmodified) / se of every row."""
    surrogate: tuple = field(default=None, repr=False)
    """(coefficients [rows, terms], effect) to predict any θ."""

    def predict(self, values: dict) -> np.ndarray:
        coef, effect = self.surrogate
        return _basis(_coded(effect, values)[None, :]) @ coef.T


@dataclass
class Diagnosis:
    rows: Rows
    baseline: np.ndarray
    """Unmodified sim mean of every row."""
    baseline_sd: np.ndarray
    se: np.ndarray
    z: np.ndarray
    significant: np.ndarray
    candidates: list
    """Candidates sorted by held-out shrink, best first."""
    alias_groups: list
    """Groups of two or more candidates the observables cannot tell apart (:func:`alias_groups`)."""
    verdict: str
    """One of :data:`VERDICTS`."""
    best: str | None
    """Name of the top candidate (None when there is no gap or none explains it)."""
    in_sample: bool = False
    """True when no condition is held out: R is then judged on the training rows themselves (in-sample)."""
    z_threshold: float = Z_THRESHOLD
    min_shrink: float = MIN_SHRINK
    bootstrap: int = BOOTSTRAP


def _stats(sim: np.ndarray):
    mean = np.nanmean(sim, axis=1)
    sd = np.nanstd(sim, axis=1, ddof=1) if sim.shape[1] > 1 else np.zeros(len(sim))
    return mean, sd


def _se(sim_sd, n_sim, rows: Rows, real_sd):
    rs = np.nan_to_num(real_sd, nan=0.0)
    se = np.sqrt(sim_sd**2 / n_sim + rs**2 / rows.real_n)
    return np.maximum(se, 1e-9 * np.maximum(np.abs(rows.real_mean), 1e-30))


def _fit_candidate(effect, grid_x, grid_means, grid_sd_pooled, n_seeds, rows: Rows, real_mean, real_sd,
                   base_mean, base_sd):
    A = _basis(grid_x)
    coef, *_ = np.linalg.lstsq(A, grid_means, rcond=None)  # [terms, rows]
    coef = coef.T
    pts = _search_points(grid_x.shape[1])
    pred_all = _basis(pts) @ coef.T  # [points, rows]
    se = _se(grid_sd_pooled, n_seeds, rows, real_sd)
    tr = rows.train
    cost = (((pred_all[:, tr] - real_mean[tr]) / se[tr]) ** 2).sum(axis=1)
    k = int(np.argmin(cost))
    pred = pred_all[k]
    ho = ~tr if (~tr).any() else tr  # no held-out condition: the shrink is in-sample (the report says so)
    se0 = _se(base_sd, n_seeds, rows, real_sd)
    z_with = (pred - real_mean) / se
    z_without = (base_mean - real_mean) / se0
    rms_with = float(np.sqrt(np.mean(z_with[ho] ** 2))) if ho.any() else math.nan
    rms_without = float(np.sqrt(np.mean(z_without[ho] ** 2))) if ho.any() else math.nan
    shrink = 1.0 - rms_with / rms_without if rms_without > 0 else math.nan
    return pts[k], pred, coef, shrink, float(np.sqrt(np.mean(z_with[tr] ** 2))), rms_with, se


def diagnose(rows: Rows, baseline_sim: np.ndarray, sweeps: dict, bootstrap: int = BOOTSTRAP, rng_seed: int = 0,
             z_threshold: float = Z_THRESHOLD, min_shrink: float = MIN_SHRINK) -> Diagnosis:
    """Rank the candidates of ``sweeps`` ({effect: (grid values list, [grid point] of [row, seed] arrays)}).

    ``baseline_sim`` [row, seed]: the unmodified model. A candidate explains the gap when its held-out shrink
    is at least ``min_shrink`` and the lower end of its interval is above 0."""
    n_seeds = baseline_sim.shape[1]
    base_mean, base_sd = _stats(baseline_sim)
    se0 = _se(base_sd, n_seeds, rows, rows.real_sd)
    z = (base_mean - rows.real_mean) / se0
    se_sim = base_sd / math.sqrt(n_seeds)
    se_real = np.nan_to_num(rows.real_sd, nan=0.0) / np.sqrt(rows.real_n)
    gap = np.abs(base_mean - rows.real_mean)
    significant = (np.abs(z) > z_threshold) & (gap > 2 * se_sim) & (gap > 2 * se_real)

    def fit_all(real_mean, real_sd, sims_base, sims):
        bm, bs = _stats(sims_base)
        out = {}
        for name, (grid, arrays) in sims.items():
            effect = EFFECTS[name]
            gx = np.array([_coded(effect, g) for g in grid])
            means = np.array([_stats(a)[0] for a in arrays])
            pooled = np.sqrt(np.mean([_stats(a)[1] ** 2 for a in arrays], axis=0))
            out[name] = _fit_candidate(effect, gx, means, pooled, n_seeds, rows, real_mean, real_sd, bm, bs)
        return out

    fits = fit_all(rows.real_mean, rows.real_sd, baseline_sim, sweeps)
    # bootstrap: seeds (columns of every sim array) and replicates resampled together
    rng = np.random.default_rng(rng_seed)
    boot = {name: [] for name in sweeps}
    for _ in range(bootstrap):
        cols = rng.integers(0, n_seeds, n_seeds)
        rm = rows.real_mean.copy()
        for r, v in enumerate(rows.real_values):
            if v is not None and len(v) > 1:
                rm[r] = rng.choice(v, len(v)).mean()
            elif np.isfinite(rows.real_sd[r]):
                rm[r] = rows.real_mean[r] + rng.normal() * rows.real_sd[r] / math.sqrt(rows.real_n[r])
        sims = {n: (g, [a[:, cols] for a in arrs]) for n, (g, arrs) in sweeps.items()}
        for name, f in fit_all(rm, rows.real_sd, baseline_sim[:, cols], sims).items():
            boot[name].append(f[3])

    candidates = []
    for name, (x, pred, coef, shrink, tr_rms, ho_rms, se) in fits.items():
        effect = EFFECTS[name]
        b = np.array([v for v in boot[name] if np.isfinite(v)])
        interval = (float(np.percentile(b, 5)), float(np.percentile(b, 95))) if b.size else (math.nan, math.nan)
        candidates.append(Candidate(name, _decode(effect, x), shrink, interval, tr_rms, ho_rms, pred,
                                    (pred - base_mean) / se, (coef, effect)))
    candidates.sort(key=lambda c: -np.nan_to_num(c.shrink, nan=-np.inf))
    # only candidates that also explain the held-out gap can be aliases of each other
    explaining = [c for c in candidates if c.shrink >= min_shrink and c.interval[1] >= candidates[0].interval[0]]
    groups = alias_groups(explaining)

    if not significant.any():
        verdict, best = "no significant gap", None
    else:
        top = candidates[0] if candidates else None
        if top is None or not (top.shrink >= min_shrink and top.interval[0] > 0.0):
            verdict, best = "unexplained", None
        else:
            group = next((g for g in groups if top.effect in g), [top.effect])
            best = top.effect
            verdict = f"explained by {best}" if len(group) == 1 else "explained by one of " + ", ".join(group)
    return Diagnosis(rows, base_mean, base_sd, se0, z, significant, candidates, groups, verdict, best,
                     in_sample=not bool((~rows.train).any()), z_threshold=z_threshold, min_shrink=min_shrink,
                     bootstrap=bootstrap)


def alias_groups(candidates: list[Candidate], threshold: float = ALIAS_CORRELATION) -> list[list[str]]:
    """Alias groups: the groups of two or more candidates whose signatures correlate above ``threshold`` or
    differ by < 1 SE (rms), linked transitively. A candidate like no other is in no group."""
    names = [c.effect for c in candidates]
    sig = {c.effect: c.signature for c in candidates}
    parent = {n: n for n in names}

    def find(n):
        while parent[n] != n:
            n = parent[n]
        return n

    for a, b in itertools.combinations(names, 2):
        sa, sb = sig[a], sig[b]
        close = float(np.sqrt(np.mean((sa - sb) ** 2))) < 1.0
        corr = 0.0
        if np.std(sa) > 0 and np.std(sb) > 0 and len(sa) > 2:
            corr = float(np.corrcoef(sa, sb)[0, 1])
        elif len(sa) <= 2 and np.linalg.norm(sa) > 0 and np.linalg.norm(sb) > 0:
            corr = float(sa @ sb / (np.linalg.norm(sa) * np.linalg.norm(sb)))
        if close or corr > threshold:
            parent[find(a)] = find(b)
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(find(n), []).append(n)
    return [g for g in groups.values() if len(g) > 1]


def run_diagnosis(scene, preset: str, conditions: list[dict], real: RealData, heldout: list[int],
                  effects: list[str], seeds: list[int], grid_points: int = 4, device=None,
                  overrides: dict | None = None, bootstrap: int = BOOTSTRAP, observables=None):
    """Simulate the unmodified model and every candidate's prior grid, then :func:`diagnose`.

    Returns (Diagnosis, raw) with raw = {'variants', 'results'} for reports and re-use."""
    variants = [None]
    grids = {}
    for name in effects:
        grid = EFFECTS[name].prior_grid(grid_points if len(EFFECTS[name].params) == 1 else max(grid_points, 7))
        grids[name] = (len(variants), grid)
        variants += [{name: g} for g in grid]
    results = simulate(scene, preset, conditions, seeds, variants, device, overrides)
    rows = measured_rows(scene.name, conditions, real, heldout, observables)
    return diagnose_results(rows, results, grids, bootstrap), {"variants": variants, "results": results,
                                                                "grids": grids}


def diagnose_results(rows: Rows, results, grids: dict, bootstrap: int = BOOTSTRAP) -> Diagnosis:
    """:func:`diagnose` from :func:`simulate` output and the grid index {effect: (first variant, grid)}."""
    baseline = sim_matrix(results[0], rows)
    sweeps = {name: (grid, [sim_matrix(results[first + k], rows) for k in range(len(grid))])
              for name, (first, grid) in grids.items()}
    return diagnose(rows, baseline, sweeps, bootstrap)
