"""The search for the candidate that explains a gap: coarse prior grid, fine lattice, bootstrap, acceptance,
simplicity and aliases (steps 2–7 of :mod:`warpdem.calibration.gap.attribution`).

:func:`diagnosis_steps` is the procedure as a generator that asks for the simulations it needs (so
:func:`drive` batches the requests of many diagnoses, and :func:`diagnose` runs one); its statistics — rows,
tests, shrink — are :mod:`warpdem.calibration.gap.statistics`, its simulations a
:class:`~warpdem.calibration.gap.runner.Runner`'s (or a closed form in tests). :func:`cv_sensitivity` re-runs
the procedure from the runs made with other measurement CVs; :func:`alias_groups` and :func:`separation` say
which candidates the data cannot tell apart and what would.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from warpdem.calibration.gap.ledger import ALPHA
from warpdem.calibration.gap.parameters import coded, complexity, decoded, is_parameter
from warpdem.calibration.gap.runner import variant_key
from warpdem.calibration.gap.statistics import (Rows, Tests, assumed_cvs, critical_cv_factor, judged_shrink,
                                                not_testable_unless, rms, row_tests, seed_mean)

ALIAS_CORRELATION = 0.95
"""Signatures correlating above this make two candidates aliases."""
MIN_SHRINK = 0.3
"""An accepted candidate shrinks the judged rows' rms z by at least this share (see :func:`accepted`)."""
BOOTSTRAP = 100
"""Bootstrap resamples of R and its interval."""
LATTICE = 0.1
"""Step (coded units, prior = [−1, 1]) of the lattice the fine stage runs θ on: redraws landing on the same
point re-use its run."""
FINE_ROUNDS = 3
"""Rounds of the fine stage (run θ, refit the surrogate with that run, search again); round k snaps θ to a
lattice of step LATTICE / 4^k, so the first rounds are shared between redraws and the last is precise."""
VERDICTS = {
    "no significant gap": "No compared quantity differs from its measurement beyond noise (Holm over the "
                          "ledger), and none would at any measurement CV: the simulation's own seed spread "
                          "covers the gap; nothing to explain.",
    "not testable": "No compared quantity could be tested (no measured spread, no stated CV, and an exact "
                    "simulation): this is no agreement. The candidates are ranked by how far they close the "
                    "relative gap, untested.",
    "not testable unless the measurement CV is below <x> %": "The measured values come without a spread of their "
                                                             "own; at the stated CV no row differs beyond noise, "
                                                             "but one would at a CV below x %. This is no "
                                                             "agreement: measure the spread (replicates) to "
                                                             "decide.",
    "no gap on the held-out conditions": "The training conditions differ beyond noise but the held-out ones do "
                                         "not, so no candidate can be judged blind: hold out a condition that "
                                         "differs.",
    "re-fit <parameter>": "A calibrated parameter of the model (or one factor on a class of them, "
                          "``shared.…``), re-fitted, explains the gap as well as any candidate, and it is the "
                          "simplest explanation: re-calibrate it before adding physics. Effects named as its "
                          "alias predict the same on the measured rows.",
    "set-up <parameter>": "A set-up value of the test, mis-set or mis-read (``setup.…``: the same factor, offset "
                          "or reading at every condition), explains the gap as well as any candidate and is the "
                          "simplest explanation: check that value on the rig (the report says how).",
    "explained by <effect>": "One unmodelled effect passes the acceptance rule, no simpler candidate explains "
                             "as well, and no other accepted candidate is an alias of it.",
    "explained by one of <candidates>": "The best candidate passes the rule, but the observables cannot tell it "
                                        "from the others named (an alias group; the report names the "
                                        "measurement that would).",
    "unexplained": "There is a gap beyond noise and no candidate passes the rule: its cause is not in the "
                   "candidates tried (or lies in the run settings).",
}
"""The verdicts of :func:`diagnose`, each with its meaning."""


def _basis(x: np.ndarray) -> np.ndarray:
    """Quadratic basis in coded x [points, d]: 1, x_i, x_i x_j (i ≤ j)."""
    x = np.atleast_2d(x)
    cols = [np.ones(len(x))] + [x[:, i] for i in range(x.shape[1])]
    cols += [x[:, i] * x[:, j] for i, j in itertools.combinations_with_replacement(range(x.shape[1]), 2)]
    return np.stack(cols, axis=1)


def _search_points(dim: int) -> np.ndarray:
    if dim == 1:
        return np.linspace(-1, 1, 2001)[:, None]
    g = np.linspace(-1, 1, 81)
    return np.array(list(itertools.product(g, repeat=dim)))


def _snap(x: np.ndarray, step: float = LATTICE) -> np.ndarray:
    """Coded point on the fine lattice (``step``, inside [−1, 1])."""
    return np.clip(np.round(np.asarray(x, float) / step) * step, -1.0, 1.0)


class Surrogate:
    """Quadratic response surface per row in a candidate's coded parameters, fitted to seed means."""

    def __init__(self, x: np.ndarray, means: np.ndarray):
        self.coef, *_ = np.linalg.lstsq(_basis(x), means, rcond=None)  # [terms, rows]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return _basis(np.atleast_2d(x)) @ self.coef

    def minimum(self, real_mean: np.ndarray, weight_se: np.ndarray, train: np.ndarray) -> np.ndarray:
        """Coded point minimising Σ ((S(x) − real) / se)² over the training rows (dense search of the box)."""
        pts = _search_points(_dim(self.coef.shape[0]))
        pred = self(pts)
        cost = np.nansum(((pred[:, train] - real_mean[train]) / weight_se[train]) ** 2, axis=1)
        return pts[int(np.argmin(cost))]


def _dim(terms: int) -> int:
    """Dimension of a quadratic basis with ``terms`` terms (1 + d + d(d + 1)/2)."""
    return {3: 1, 6: 2}[terms]


@dataclass
class Candidate:
    name: str
    """Effect name or parameter key."""
    kind: str
    """'effect' or 'parameter'."""
    title: str
    complexity: int
    best: dict
    """Recalibrated values θ* (a run of the fine lattice)."""
    shrink: float
    """R over the judged rows: the median of its bootstrap."""
    interval: tuple = (math.nan, math.nan)
    """90 % bootstrap interval of R (5th–95th percentile of the same resamples)."""
    shrink_full: float = math.nan
    """R of the full data (not resampled), for reference."""
    train_rms_z: float = math.nan
    heldout_rms_z: float = math.nan
    """rms z of the judged rows at θ*."""
    judged_significant_after: int = 0
    """Judged rows still beyond noise at θ* (Holm over the ledger at θ*)."""
    accepted: bool = False
    predicted: np.ndarray = field(default=None, repr=False)
    """Simulated mean of every row at θ* (its own run)."""
    predicted_sd: np.ndarray = field(default=None, repr=False)
    signature: np.ndarray = field(default=None, repr=False)
    """(θ* mean − unmodified mean) / SE of every row."""
    runs: int = 0
    """Fine-stage points simulated for it."""
    tested: bool = True
    """False where no judged row could be tested (no measured spread and no stated CV): R is then over the
    relative gaps (sim − real) / real, a ranking, not a test, and the candidate is never accepted."""
    alias_of: str | None = None
    """The chosen hypothesis this candidate is an alias of (its predictions match it on the measured rows)."""
    setting: str = ""
    """The recalibrated value in words (a set-up value's factor and the values it gives, …)."""

    # the report's older name for the candidate
    @property
    def effect(self) -> str:
        return self.name


@dataclass
class Diagnosis:
    rows: Rows
    before: Tests
    """The ledger of the unmodified model (its ``significant``: rows beyond noise, Holm-adjusted p < alpha)."""
    judged: np.ndarray
    """Rows R and acceptance are judged on (held-out, or all when in-sample)."""
    candidates: list
    """Accepted candidates first (the chosen one first), then the others by R."""
    alias_groups: list
    """Groups of two or more accepted candidates the observables cannot tell apart."""
    separations: list
    """Per alias group, the measurements that would separate its members."""
    verdict: str
    best: str | None
    """Name of the chosen candidate (None when there is no gap or none explains it)."""
    in_sample: bool = False
    alpha: float = ALPHA
    min_shrink: float = MIN_SHRINK
    bootstrap: int = BOOTSTRAP
    producers: list = field(default_factory=list)
    """Groups (alias-linked) of the candidates that can produce most of the gap — R ≥ min_shrink, interval
    above 0 — accepted or not: which set-up values, re-fits and effects could be its cause."""
    producer_separations: list = field(default_factory=list)
    """Per producer group, the measurements that would tell its members apart."""
    runs_made: dict = field(default_factory=dict)
    """Per candidate, the values of every run made for it (coarse and fine): what :func:`cv_sensitivity`
    re-diagnoses from, without new runs."""
    critical_cv_factor: float | None = None
    """The largest factor on the stated (assumed) measurement CVs at which some row still differs beyond noise
    (None: no row has an assumed CV, or none differs at any factor)."""
    sensitivity: dict | None = None
    """The verdict against the assumed measurement CV (:func:`cv_sensitivity`), where it was computed."""
    predicted_separations: list = field(default_factory=list)
    """Per alias or producer group, the unmeasured results its members' runs predict differently
    (:func:`predicted_separation`)."""

    # the unmodified model's ledger, by the names the report and the selftest read
    baseline = property(lambda self: self.before.mean)
    baseline_sd = property(lambda self: self.before.sd)
    se = property(lambda self: self.before.se)
    z = property(lambda self: self.before.z)
    dof = property(lambda self: self.before.dof)
    p = property(lambda self: self.before.p)
    p_holm = property(lambda self: self.before.p_holm)
    significant = property(lambda self: self.before.significant)
    notes = property(lambda self: self.before.note)


def accepted(c: Candidate, gap_on_judged: bool, min_shrink: float = MIN_SHRINK) -> bool:
    """The acceptance rule (module docstring, 6)."""
    return bool(gap_on_judged and c.judged_significant_after == 0 and np.isfinite(c.shrink)
                and c.shrink >= min_shrink and np.isfinite(c.interval[0]) and c.interval[0] > 0.0)


def _coded(candidate, values: dict) -> np.ndarray:
    return np.array([coded(p, values[p.name]) for p in candidate.params])


def _decode(candidate, x: np.ndarray) -> dict:
    return {p.name: decoded(p, xi) for p, xi in zip(candidate.params, x)}


def _resampled_real(rows: Rows, rng) -> np.ndarray:
    rm = rows.real_mean.copy()
    for r, v in enumerate(rows.real_values):
        if v is not None and len(v) > 1:
            rm[r] = rng.choice(v, len(v)).mean()
        elif np.isfinite(rows.real_sd[r]):
            rm[r] = rows.real_mean[r] + rng.normal() * rows.real_sd[r] / math.sqrt(rows.real_n[r])
    return rm


def diagnose(rows: Rows, evaluate, catalogue: dict, grids: dict, bootstrap: int = BOOTSTRAP, rng_seed: int = 0,
             alpha: float = ALPHA, min_shrink: float = MIN_SHRINK, fine_rounds: int = FINE_ROUNDS) -> Diagnosis:
    """Rank the candidates of ``grids`` ({name: [grid values]}) against ``rows``.

    ``evaluate(variants)`` returns a [row, seed] array per variant (None = the unmodified model), the same
    seeds for all (a :class:`Runner`'s ``matrices``, or a closed form in tests); ``catalogue`` maps a name to
    its effect or parameter candidate (priors, kind)."""
    return drive([diagnosis_steps(rows, catalogue, grids, bootstrap, rng_seed, alpha, min_shrink,
                                  fine_rounds=fine_rounds)], lambda variants: evaluate(variants))[0]


def drive(steps: list, evaluate) -> list:
    """Run several :func:`diagnosis_steps` in lockstep: each round, the variants all of them ask for are
    evaluated in one call (one batch of simulations for every case of a selftest). Returns their results."""
    results = [None] * len(steps)
    pending = {}
    for i, g in enumerate(steps):
        pending[i] = next(g)
    while pending:
        union = list({variant_key(v): v for req in pending.values() for v in req}.values())
        arrays = dict(zip((variant_key(v) for v in union), evaluate(union))) if union else {}
        nxt = {}
        for i, req in pending.items():
            try:
                nxt[i] = steps[i].send([arrays[variant_key(v)] for v in req])
            except StopIteration as done:
                results[i] = done.value
        pending = nxt
    return results


class _Baseline:
    """The unmodified model's ledger and the weights the search uses: ``tests`` its row tests, ``judged`` the
    rows R is judged on (held-out, or all when in-sample), ``gap_on_judged`` whether one of them differs beyond
    noise, ``untested`` whether none could be tested (then z is the relative gap: a ranking, not a test),
    ``weight`` the fixed standard errors of the surrogate's Σ t²."""

    def __init__(self, base: np.ndarray, rows: Rows, alpha: float):
        self.rows, self.alpha = rows, alpha
        self.tests = row_tests(base, rows, alpha=alpha)
        self.judged = ~rows.train if (~rows.train).any() else np.ones(len(rows.keys), bool)
        self.gap_on_judged = bool((self.tests.significant & self.judged).any())
        self.untested = not np.isfinite(self.tests.z[self.judged]).any()
        self.scale = np.maximum(np.abs(rows.real_mean), 1e-30)
        weight = np.where(self.tests.se > 0, self.tests.se, 1e-9 * self.scale) if not self.untested else self.scale
        self.weight = np.maximum(weight, 1e-9 * self.scale)

    def zs(self, t: Tests, rm=None) -> np.ndarray:
        """Standardised gaps; every judged row untestable: the relative gaps (a ranking, not a test)."""
        return t.z if not self.untested else (t.mean - (self.rows.real_mean if rm is None else rm)) / self.scale

    def cost_of_run(self, arr: np.ndarray) -> float:
        """Σ z² over the training rows of a run, each with its own seed spread."""
        z = self.zs(row_tests(arr, self.rows, alpha=self.alpha))[self.rows.train]
        return float(np.nansum(np.where(np.isfinite(z), z, 0.0) ** 2))


def diagnosis_steps(rows: Rows, catalogue: dict, grids: dict, bootstrap: int = BOOTSTRAP, rng_seed: int = 0,
                    alpha: float = ALPHA, min_shrink: float = MIN_SHRINK, lattice: float = LATTICE,
                    fine_rounds: int = FINE_ROUNDS):
    """:func:`diagnose` as a generator: it yields the variants it needs and is sent their [row, seed] arrays;
    it returns the Diagnosis (so :func:`drive` can batch the requests of many diagnoses).

    A discrete candidate (a set-up reading) is run at each of its values; its θ* is the best run, in the
    bootstrap too (no surrogate between readings). ``fine_rounds`` 0: no fine stage (a re-diagnosis from runs
    already made)."""
    base = (yield [None])[0]
    b0 = _Baseline(base, rows, alpha)
    names = list(grids)
    coarse = yield [{n: g} for n in names for g in grids[n]]
    data = _coarse_runs(names, catalogue, grids, coarse)
    # nothing to explain on the judged rows: the verdict cannot change, so no fine-stage runs are spent
    rounds = fine_rounds if (b0.gap_on_judged or b0.untested) else 0
    fine = yield from _fine_stage(names, catalogue, data, b0, lattice, rounds)
    rng = np.random.default_rng(rng_seed)
    n_seeds = base.shape[1]
    draws = [(rng.integers(0, n_seeds, n_seeds), _resampled_real(rows, rng)) for _ in range(bootstrap)]
    candidates = [_recalibrated(n, catalogue[n], data[n], len(fine[n]), base, b0, draws, min_shrink)
                  for n in names]
    candidates, ok = _ranked(candidates)
    groups = alias_groups(ok)
    measured = {o for _, o in rows.keys}
    separations = [separation(g, catalogue, measured, rows.scene) for g in groups]
    producers = _producers(candidates, min_shrink)
    producer_separations = [separation(g, catalogue, measured, rows.scene) if len(g) > 1 else [] for g in producers]
    critical = critical_cv_factor(base, rows, alpha)
    verdict, best = _verdict(b0, candidates, ok, groups, catalogue, critical)
    return Diagnosis(rows, b0.tests, b0.judged, candidates, groups, separations, verdict, best,
                     in_sample=not bool((~rows.train).any()), alpha=alpha, min_shrink=min_shrink,
                     bootstrap=bootstrap, producers=producers, producer_separations=producer_separations,
                     runs_made={n: [dict(v) for v in data[n][2]] for n in names}, critical_cv_factor=critical)


def _coarse_runs(names: list, catalogue: dict, grids: dict, coarse: list) -> dict:
    """name -> (coded points, [row, seed] arrays, values) of the coarse grid's runs, in the grids' order."""
    data, k = {}, 0
    for n in names:
        cand = catalogue[n]
        data[n] = ([_coded(cand, g) for g in grids[n]], coarse[k:k + len(grids[n])], [dict(g) for g in grids[n]])
        k += len(grids[n])
    return data


def _fine_stage(names: list, catalogue: dict, data: dict, b0: _Baseline, lattice: float, rounds: int):
    """The fine stage (a sub-generator of :func:`diagnosis_steps`): each round, every continuous candidate's
    surrogate minimum snapped to a lattice of step ``lattice`` / 4^round, run unless already run; ``data`` grows
    by the runs. Returns name -> indices into ``data[name]`` of its fine runs."""
    fine = {n: [] for n in names}
    continuous = [n for n in names if not getattr(catalogue[n], "discrete", False)]
    rows = b0.rows
    for k in range(rounds):
        wanted = {}
        for n in continuous:
            xs, arrs, _ = data[n]
            sg = Surrogate(np.array(xs), np.array([seed_mean(a) for a in arrs]))
            x = _snap(sg.minimum(rows.real_mean, b0.weight, rows.train), lattice / 4**k)
            if not any(np.allclose(x, xs[i]) for i in fine[n]):
                wanted[n] = x
        if not wanted:
            break
        runs = yield [{n: _decode(catalogue[n], x)} for n, x in wanted.items()]
        for (n, x), arr in zip(wanted.items(), runs):
            data[n][0].append(x)
            data[n][1].append(arr)
            data[n][2].append(_decode(catalogue[n], x))
            fine[n].append(len(data[n][0]) - 1)
    return fine


def _recalibrated(name: str, cand, data: tuple, fine_runs: int, base: np.ndarray, b0: _Baseline, draws: list,
                  min_shrink: float) -> Candidate:
    """One candidate at θ* (its best run, coarse or fine) with R over the judged rows, R's bootstrap median and
    90 % interval (``draws``: seed columns and measured means per resample), and the acceptance rule."""
    rows, alpha, judged = b0.rows, b0.alpha, b0.judged
    xs, arrs, vals = data
    star = min(range(len(arrs)), key=lambda i: b0.cost_of_run(arrs[i]))
    x_star, a_star = xs[star], arrs[star]
    t1 = row_tests(a_star, rows, alpha=alpha)
    shrink_full = judged_shrink(b0.zs(t1), b0.zs(b0.tests), judged)
    discrete = getattr(cand, "discrete", False)
    boot = []
    for cols, rm in draws:
        z0 = b0.zs(row_tests(base[:, cols], rows, rm, alpha), rm)
        if discrete:  # the best reading of this resample
            means = [seed_mean(a[:, cols]) for a in arrs]
            pick = min(range(len(arrs)), key=lambda i: float(np.nansum(
                (((means[i] - rm) / b0.weight)[rows.train]) ** 2)))
            zb = b0.zs(row_tests(arrs[pick][:, cols], rows, rm, alpha), rm)
        else:
            sg = Surrogate(np.array(xs), np.array([seed_mean(a[:, cols]) for a in arrs]))
            xb = sg.minimum(rm, b0.weight, rows.train)
            pred = seed_mean(a_star[:, cols]) + (sg(xb) - sg(x_star))[0]
            zb = b0.zs(row_tests(a_star[:, cols], rows, rm, alpha, mean=pred), rm)
        boot.append(judged_shrink(zb, z0, judged))
    b = np.array([v for v in boot if np.isfinite(v)])
    shrink = float(np.median(b)) if b.size else shrink_full
    interval = (float(np.percentile(b, 5)), float(np.percentile(b, 95))) if b.size else (math.nan, math.nan)
    best = dict(vals[star])
    c = Candidate(name, getattr(cand, "kind", "effect"), cand.title, complexity(cand), best, shrink, interval,
                  shrink_full, rms(b0.zs(t1)[rows.train]), rms(b0.zs(t1)[judged]),
                  int((t1.significant & judged).sum()), predicted=t1.mean, predicted_sd=t1.sd,
                  signature=(t1.mean - b0.tests.mean) / b0.weight, runs=fine_runs, tested=not b0.untested,
                  setting=cand.setting_text(best) if hasattr(cand, "setting_text") else "")
    c.accepted = c.tested and accepted(c, b0.gap_on_judged, min_shrink)
    return c


def _ranked(candidates: list) -> tuple[list, list]:
    """(every candidate: the accepted first by R, the chosen one — the simplest accepted whose R reaches the best
    one's interval — first of all; the accepted ones)."""
    candidates = sorted(candidates, key=lambda c: (not c.accepted, -np.nan_to_num(c.shrink, nan=-np.inf)))
    ok = [c for c in candidates if c.accepted]
    if ok:
        top = ok[0]
        tied = [c for c in ok if c.shrink >= top.interval[0]]
        chosen = min(tied, key=lambda c: (c.complexity, -c.shrink))
        candidates.remove(chosen)
        candidates.insert(0, chosen)
    return candidates, ok


def _producers(candidates: list, min_shrink: float) -> list[list[str]]:
    """The candidates that can produce most of the gap (R ≥ min_shrink, interval above 0), accepted or not, in
    alias-linked groups (a candidate like no other alone)."""
    producing = [c for c in candidates if np.isfinite(c.shrink) and c.shrink >= min_shrink
                 and np.isfinite(c.interval[0]) and c.interval[0] > 0]
    linked = alias_groups(producing)
    return linked + [[c.name] for c in producing if not any(c.name in g for g in linked)]


def _verdict(b0: _Baseline, candidates: list, ok: list, groups: list, catalogue: dict, critical):
    """(verdict, chosen name or None) of :data:`VERDICTS`; marks the chosen one's aliases (``alias_of``)."""
    t0 = b0.tests
    if b0.untested or (not t0.significant.any() and not np.isfinite(t0.z).all()):
        return "not testable", None
    if not t0.significant.any():
        return ("no significant gap", None) if critical is None else (not_testable_unless(b0.rows, critical), None)
    if not b0.gap_on_judged:
        return "no gap on the held-out conditions", None
    if not ok:
        return "unexplained", None
    best = candidates[0].name
    group = next((g for g in groups if best in g), [best])
    hypotheses = [g for g in group if is_parameter(catalogue[g])]
    effects = [g for g in group if not is_parameter(catalogue[g])]
    if len(group) > 1 and (len(hypotheses) != 1 or not is_parameter(catalogue[best])):
        verdict = "explained by one of " + ", ".join([best] + [g for g in group if g != best])
    elif is_parameter(catalogue[best]):
        verdict = _hypothesis_verdict(candidates[0])
        if effects:  # an effect that mimics the hypothesis on the measured rows is its alias, not the cause
            verdict += " (alias: " + ", ".join(effects) + ")"
    else:
        verdict = f"explained by {best}"
    for c in candidates[1:]:
        if c.name in group:
            c.alias_of = best
    return verdict, best


def _hypothesis_verdict(c: Candidate) -> str:
    """The verdict naming one calibration hypothesis: ``re-fit KEY`` (a re-fit or a shared factor) or
    ``set-up KEY``."""
    return f"set-up {c.name}" if c.kind == "setup" else f"re-fit {c.name}"


SENSITIVITY_FACTORS = tuple(float(f) for f in np.geomspace(0.1, 10.0, 21))
"""Factors on the assumed measurement CVs at which :func:`cv_sensitivity` re-diagnoses (0.1–10 ×, 21 steps)."""


def verdict_kind(verdict: str) -> str:
    """The verdict without its number ("not testable unless the measurement CV is below …" is one verdict)."""
    return "not testable unless the measurement CV is below x %" if verdict.startswith("not testable unless") \
        else verdict


def cv_sensitivity(diagnosis: Diagnosis, evaluate, catalogue: dict, factors=SENSITIVITY_FACTORS,
                   bootstrap: int = 40, bisections: int = 6) -> dict | None:
    """The verdict against the assumed measurement CV: the diagnosis redone, from the runs it made (no new
    runs: ``evaluate`` is served from the cache), with every assumed CV × f for each f of ``factors`` (and 1),
    then each change of verdict next to f = 1 bisected ``bisections`` times in log f. None where no row's SD is
    assumed.

    Returns {"cv": {observable: assumed CV}, "grid": [{"factor", "verdict"}], "holds": [f_lo, f_hi] (the
    factors around 1 with the verdict the re-diagnosis gives at 1; None: it holds to the end of the grid),
    "below" / "above": the verdicts past them, "verdict_at_1", "critical_factor": the ledger's
    (:func:`critical_cv_factor`)}."""
    rows = diagnosis.rows
    if rows.assumed is None or not rows.assumed.any():
        return None
    grids = diagnosis.runs_made

    def verdicts(fs):
        steps = [diagnosis_steps(rows.with_cv_factor(f), catalogue, grids, bootstrap, 0, diagnosis.alpha,
                                 diagnosis.min_shrink, fine_rounds=0) for f in fs]
        return [d.verdict for d in drive(steps, evaluate)]

    fs = sorted(set(factors) | {1.0})
    grid = dict(zip(fs, verdicts(fs)))
    centre = verdict_kind(grid[1.0])
    i = fs.index(1.0)
    lo_i = i
    while lo_i > 0 and verdict_kind(grid[fs[lo_i - 1]]) == centre:
        lo_i -= 1
    hi_i = i
    while hi_i < len(fs) - 1 and verdict_kind(grid[fs[hi_i + 1]]) == centre:
        hi_i += 1
    edges = {}
    for side, inside, outside in (("below", lo_i, lo_i - 1), ("above", hi_i, hi_i + 1)):
        if 0 <= outside < len(fs):
            edges[side] = [math.log(fs[inside]), math.log(fs[outside]), grid[fs[outside]]]
    for _ in range(bisections if edges else 0):
        mids = {side: 0.5 * (a + b) for side, (a, b, _) in edges.items()}
        got = dict(zip(mids, verdicts([math.exp(m) for m in mids.values()])))
        for side, m in mids.items():
            a, b, v = edges[side]
            edges[side] = [m, b, v] if verdict_kind(got[side]) == centre else [a, m, got[side]]
    holds = [math.exp(edges["below"][0]) if "below" in edges else None,
             math.exp(edges["above"][0]) if "above" in edges else None]
    return {"cv": assumed_cvs(rows), "grid": [{"factor": f, "verdict": v} for f, v in grid.items()],
            "holds": holds, "below": edges.get("below", [None, None, None])[2],
            "above": edges.get("above", [None, None, None])[2], "verdict_at_1": grid[1.0],
            "critical_factor": diagnosis.critical_cv_factor, "bootstrap": bootstrap}


def alias_groups(candidates: list, threshold: float = ALIAS_CORRELATION) -> list[list[str]]:
    """Alias groups: the groups of two or more candidates whose signatures correlate above ``threshold`` or
    differ by < 1 SE (rms), or whose shrinks each lie in the other's 90 % interval (the data cannot rank them:
    two hypotheses that both close the gap within noise, by other routes), linked transitively. A candidate
    like no other is in no group."""
    names = [c.name for c in candidates]
    sig = {c.name: np.nan_to_num(c.signature) for c in candidates}
    by_name = {c.name: c for c in candidates}

    def inside(x, c):
        lo, hi = getattr(c, "interval", (math.nan, math.nan))
        return bool(np.isfinite(x) and np.isfinite(lo) and lo <= x <= hi)

    def tied(a, b):
        ca, cb = by_name[a], by_name[b]
        return inside(getattr(ca, "shrink", math.nan), cb) and inside(getattr(cb, "shrink", math.nan), ca)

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
        if close or corr > threshold or tied(a, b):
            parent[find(a)] = find(b)
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(find(n), []).append(n)
    return [g for g in groups.values() if len(g) > 1]


def separation(group: list[str], catalogue: dict, measured: set[str], scene: str | None = None) -> list[str]:
    """Measurements that would tell the members of an alias group apart: an observable of ``scene`` (any, when
    None) one member's physics moves and another's does not (not measured yet, or measured at other
    conditions); for a re-fit of a fertilizer–material pair, a condition on another material (an effect acts
    whatever the material); for a set-up value, measuring it on the rig."""
    from warpdem.calibration.gap.observables import scene_observables

    reported = set(scene_observables(scene)) if scene else None
    out = []
    for a, b in itertools.combinations(group, 2):
        ca, cb = catalogue[a], catalogue[b]
        only = [(a, o) for o in ca.observables if o not in cb.observables] + \
               [(b, o) for o in cb.observables if o not in ca.observables]
        for who, o in only:
            if reported is not None and o not in reported:
                continue
            done = any(m.split("[")[0] == o for m in measured)
            out.append(f"`{o}` ({'at other conditions; ' if done else ''}moved by {who}, not by "
                       f"{b if who == a else a})")
        for c, other in ((ca, b), (cb, a)):
            material = getattr(c, "material", None)
            if material and getattr(catalogue[other], "material", None) != material:
                out.append(f"a condition with another `material` than {material} (moves {other}, not {c.name})")
    for name in group:
        check = getattr(getattr(catalogue[name], "setup", None), "check_by", "")
        if check:
            out.append(f"{check} (`{name}`)")
    return list(dict.fromkeys(out))


def prior_grids(catalogue: dict, grid_points: int) -> dict[str, list[dict]]:
    """The coarse grid of every candidate: ``grid_points`` along one parameter, at least 7 over two."""
    return {n: c.prior_grid(grid_points if len(c.params) == 1 else max(grid_points, 7)) for n, c in catalogue.items()}
