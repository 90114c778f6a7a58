"""Which candidate explains the gap, and how far it shrinks: coarse-to-fine prior search, re-run at the
recalibrated value, held-out judgement, simplicity and aliases.

Candidates are the unmodelled effects (:mod:`warpdem.calibration.gap.effects`) and the model's own calibrated
parameters (:mod:`warpdem.calibration.gap.parameters`); both are swept over a prior the same way.

1. :class:`Runner` simulates a scene for every (variant, condition, seed) and caches the results: a variant
   is None (the model as it is) or {candidate: {parameter: value}}. All the worlds of one call are one
   batched build per value of the scene's batch-wide parameters (:func:`batch_keys`), across conditions and
   candidates; every variant uses the **same seeds** (common random numbers), so differences between
   candidates are not seed noise. The simulations do not depend on the measured data: noise redraws of a
   synthetic case re-use them and only the statistics are recomputed.
2. **Coarse**: each candidate's prior grid is simulated once; per row a quadratic surrogate in the coded
   parameters (x ∈ [−1, 1]) is fitted to the seed means and its minimum of Σ t² over the **training** rows
   (t with the unmodified model's standard errors as fixed weights) gives a first θ.
3. **Fine**: θ is snapped to a lattice of step :data:`LATTICE` (coded; a quarter of it each later round),
   simulated with the same seeds, the surrogate refitted with that run and searched again
   (:data:`FINE_ROUNDS` rounds; none when no judged row
   differs beyond noise, since the verdict cannot change); of all the runs made for the candidate, coarse and
   fine, the one with the least Σ t² on the training rows — t from the runs themselves, with **their own seed
   spread** — is the recalibrated value θ*. Nothing is ever judged with a spread pooled over the prior.
4. **Judged rows**: the held-out conditions' rows (the training rows themselves when none is held out:
   in-sample, the report says so). At θ* the ledger is tested again (Welch t, Holm; :mod:`.ledger`).
5. **Shrink** R = 1 − rms z_with / rms z_without over the judged rows. R and its 90 % interval come from one
   bootstrap (:data:`BOOTSTRAP` resamples of the seeds — the same columns for every run — and of the measured
   replicates; each redoes the recalibration on the surrogate and corrects the θ* run to the new θ): R is the
   median, the interval the 5th–95th percentile, so R lies inside its interval by construction. Rows whose z
   is not finite (not testable) are left out of every rms.
6. **Accepted** (:func:`accepted`): some judged row differed beyond noise before, no judged row does at θ*,
   R ≥ :data:`MIN_SHRINK` and the interval's lower end > 0. Nothing differs beyond noise: nothing is
   explained. Among accepted candidates the simplest (:func:`warpdem.calibration.gap.parameters.complexity`)
   whose R reaches the best one's interval wins: a re-fit before new physics, fewer parameters before more.
7. **Aliases**: accepted candidates whose predicted changes (θ* run − unmodified, over every row, in
   standard errors) correlate above :data:`ALIAS_CORRELATION` or differ by < 1 SE rms, or whose R each lie in
   the other's interval, are one alias group; the report names the measurement that would separate them
   (:func:`separation`). An effect in the group of a calibration hypothesis (a re-fit, a shared factor, a
   set-up value) is reported as that hypothesis' alias, not as the cause.
"""

from __future__ import annotations

import numpy as np

from warpdem.calibration.gap.data import RealData
from warpdem.calibration.gap.runner import (CODE_PACKAGES, PROGRESS_EVERY_S, Runner, _simulate_in_worker,
                                            _start_worker, batch_keys, code_fingerprint, loaded_code, simulate,
                                            split_variant, stage_label, variant_key, with_one_time_step,
                                            worker_processes)
from warpdem.calibration.gap.search import (ALIAS_CORRELATION, BOOTSTRAP, FINE_ROUNDS, LATTICE, MIN_SHRINK,
                                            SENSITIVITY_FACTORS, VERDICTS, Candidate, Diagnosis, Surrogate,
                                            accepted, alias_groups, cv_sensitivity, diagnose, diagnosis_steps,
                                            drive, prior_grids, separation, verdict_kind)
from warpdem.calibration.gap.statistics import (SILENT_FRACTION, Rows, Tests, assumed_cvs, check_measured,
                                                critical_cv_factor, measured_rows, not_testable_unless, row_tests,
                                                sim_matrix)

__all__ = [
    "ALIAS_CORRELATION", "BOOTSTRAP", "CODE_PACKAGES", "FINE_ROUNDS", "LATTICE", "MIN_SHRINK", "PROGRESS_EVERY_S",
    "SENSITIVITY_FACTORS", "SILENT_FRACTION", "VERDICTS", "Candidate", "Diagnosis", "Rows", "Runner", "Surrogate",
    "Tests", "accepted", "alias_groups", "assumed_cvs", "batch_keys", "check_measured", "code_fingerprint",
    "critical_cv_factor", "cv_sensitivity", "diagnose", "diagnosis_steps", "drive", "loaded_code",
    "measured_rows", "not_testable_unless", "predicted_separation", "prior_grids", "row_tests", "run_diagnosis",
    "separation", "sim_matrix", "simulate", "split_variant", "stage_label", "variant_key", "verdict_kind",
    "worker_processes", "_simulate_in_worker", "_start_worker",
]


def run_diagnosis(scene, preset: str, conditions: list[dict], real: RealData, heldout: list[int],
                  effects: list[str], seeds: list[int], grid_points: int = 4, device=None,
                  overrides: dict | None = None, bootstrap: int = BOOTSTRAP, observables=None,
                  parameters: list[str] | None = None, runner: Runner | None = None, cv=None,
                  sensitivity: bool = True):
    """Simulate the unmodified model and every candidate's prior (coarse grid, then the fine stage), then
    :func:`diagnose`. ``parameters``: parameter hypotheses by key — re-fits, shared factors, set-up values
    (None: all the scene offers; [] none). ``cv``: the measurement CV of rows without spread (see
    :func:`measured_rows`); ``sensitivity``: also the verdict against that CV (:func:`cv_sensitivity`, from the
    runs made) where it is assumed.

    Returns (Diagnosis, raw) with raw = {'runner', 'catalogue', 'grids'} for reports and re-use."""
    from warpdem.calibration.gap.parameters import catalogue as make_catalogue

    cat = make_catalogue(scene, preset, conditions, effects, parameters, overrides)
    grids = prior_grids(cat, grid_points)
    if runner is None:  # a Runner passed in carries its own overrides (the CLI gives it the one step too)
        runner = Runner(scene, preset, conditions, seeds, device,
                        with_one_time_step(scene, preset, conditions, cat, overrides))
    rows = measured_rows(scene.name, conditions, real, heldout, observables, cv=cv)
    # the unmodified model first (one batch), so a preset that measures nothing stops before the candidates run
    check_measured(scene.name, preset, conditions, runner.results([None])[0], {o for _, o in rows.keys})
    runner.results([None] + [{n: g} for n, grid in grids.items() for g in grid])  # the coarse stage: one batch
    d = diagnose(rows, lambda variants: runner.matrices(variants, rows), cat, grids, bootstrap)
    if sensitivity:
        d.sensitivity = cv_sensitivity(d, lambda variants: runner.matrices(variants, rows), cat)
    d.predicted_separations = predicted_separation(d, runner)
    return d, {"runner": runner, "catalogue": cat, "grids": grids}


def predicted_separation(d: Diagnosis, runner: Runner, top: int = 3, min_relative: float = 0.02) -> list[dict]:
    """The measurements that would tell each alias group (and each group of candidates that could produce the
    gap) apart, read from the members' own runs at their recalibrated values (cached: no new runs): the
    results the scene reports but the data do not hold, at the data's conditions, whose predicted means differ
    most between the members (relative spread of the means, at least ``min_relative``; the ``top`` observables,
    each at the condition where they differ most). Returns [{"group", "results": [{"condition" (index),
    "observable", "unit", "predictions" {member: mean}, "relative"}]}]."""
    cands = {c.name: c for c in d.candidates}
    measured = set(d.rows.keys)
    groups = [g for g in d.alias_groups] + [g for g in d.producers if len(g) > 1
                                            and set(g) not in [set(a) for a in d.alias_groups]]
    out = []
    for group in groups:
        res = runner.results([{n: cands[n].best} for n in group])
        found = []
        for c in range(len(runner.conditions)):
            names = sorted({k for r in res for k in r[c][0]})
            for obs in names:
                if (c, obs) in measured:
                    continue
                means, unit = {}, ""
                for n, r in zip(group, res):
                    unit = next((f[obs][1] for f in r[c] if obs in f), unit)
                    vals = np.array([f[obs][0] for f in r[c] if obs in f], float)
                    vals = vals[np.isfinite(vals)]
                    if vals.size:
                        means[n] = float(vals.mean())
                if len(means) < 2:
                    continue
                level = float(np.mean(np.abs(list(means.values()))))
                rel = (max(means.values()) - min(means.values())) / level if level > 0 else 0.0
                if rel >= min_relative:
                    found.append({"condition": c, "observable": obs, "unit": unit, "predictions": means,
                                  "relative": rel})
        found.sort(key=lambda f: -f["relative"])
        best = {}  # each observable once, at the condition where the members differ most
        for f in found:
            best.setdefault(f["observable"], f)
        out.append({"group": list(group), "results": list(best.values())[:top]})
    return out
