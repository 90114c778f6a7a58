"""Response surfaces in coded units, with the ANOVA that Design-Expert prints.

A model is a list of terms; a term is a sorted tuple of factor indices, so ``(0,)`` is A, ``(0, 2)`` is AC and
``(1, 1)`` is B². The intercept is implicit. Least squares on the coded design matrix gives the coefficients.

ANOVA (Montgomery, *Design and Analysis of Experiments*, ch. 10-11; Design-Expert's layout):

- model SS = corrected total SS − residual SS, df = number of terms;
- per-term SS is the partial (Type III) SS: the rise in residual SS when that term alone is removed. For the
  orthogonal parts of a Box-Behnken or factorial design this equals the sequential SS, and it is what
  Design-Expert prints (checked against the study's Tables 11, 17 and 19 in the tests);
- F = MS / MS_residual, p from the F distribution (scipy, imported lazily);
- lack of fit vs pure error, where pure error pools the scatter of runs with identical coded settings;
- R², adjusted R² = 1 − MS_res / (SS_tot / (n − 1)), predicted R² = 1 − PRESS / SS_tot with
  PRESS = Σ (e_i / (1 − h_ii))²; CV % = 100 √MS_res / ȳ;
- adequate precision = (max ŷ − min ŷ) / √(p · MS_res / n): range of the predictions at the design points over
  the square root of their mean prediction variance (mean of h_ii σ² is p σ² / n). Above 4 is adequate.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from warpdem.errors import ParameterError

# Design-Expert names factors A, B, C, … and skips I (kept for the intercept).
FACTOR_LETTERS = "ABCDEFGHJKLMNOPQRSTUVWXYZ"

MODEL_ORDERS = ("linear", "2fi", "quadratic")

Term = tuple[int, ...]


def model_terms(factor_count: int, order: str = "quadratic") -> list[Term]:
    """Terms of a linear, two-factor-interaction ("2fi") or full quadratic model, in Design-Expert's order
    (main effects, interactions, squares); the intercept is not listed."""
    if order not in MODEL_ORDERS:
        raise ParameterError("model", order, f"one of {MODEL_ORDERS}")
    if not 1 <= int(factor_count) <= len(FACTOR_LETTERS):
        raise ParameterError("factor_count", factor_count, f"1 to {len(FACTOR_LETTERS)}")
    k = int(factor_count)
    terms: list[Term] = [(i,) for i in range(k)]
    if order in ("2fi", "quadratic"):
        terms += list(itertools.combinations(range(k), 2))
    if order == "quadratic":
        terms += [(i, i) for i in range(k)]
    return terms


def term_name(term: Term) -> str:
    """Design-Expert label of a term: "A", "AB", "A²", "A²B"."""
    if len(term) == 0:
        return "Intercept"
    counts: dict[int, int] = {}
    for i in term:
        counts[i] = counts.get(i, 0) + 1
    sup = {2: "²", 3: "³"}
    return "".join(FACTOR_LETTERS[i] + (sup.get(c, f"^{c}") if c > 1 else "") for i, c in sorted(counts.items()))


def parse_term(name: str) -> Term:
    """Inverse of :func:`term_name` (also accepts "A^2" and "A2")."""
    s = name.strip().replace("^2", "²").replace("^3", "³")
    out: list[int] = []
    i = 0
    while i < len(s):
        ch = s[i].upper()
        if ch not in FACTOR_LETTERS:
            raise ParameterError("term", name, "letters A, B, C, … optionally squared (A², AB, B^2)")
        power = 1
        if i + 1 < len(s) and s[i + 1] in "²³23":
            power = {"²": 2, "2": 2, "³": 3, "3": 3}[s[i + 1]]
            i += 1
        out += [FACTOR_LETTERS.index(ch)] * power
        i += 1
    if not out:
        raise ParameterError("term", name, "a non-empty term name")
    return tuple(sorted(out))


def term_columns(coded: np.ndarray, terms: list[Term]) -> np.ndarray:
    """Design matrix, shape [runs, 1 + len(terms)]: a column of ones then the product columns of the terms."""
    x = np.atleast_2d(np.asarray(coded, dtype=float))
    cols = [np.ones(x.shape[0])]
    for t in terms:
        cols.append(np.prod(x[:, list(t)], axis=1) if t else np.ones(x.shape[0]))
    return np.column_stack(cols)


def _parents(term: Term) -> set[Term]:
    """Lower-order terms contained in ``term`` (AB -> A, B; A²B -> A, B, A², AB)."""
    out = set()
    for r in range(1, len(term)):
        out.update(tuple(sorted(c)) for c in itertools.combinations(term, r))
    return out


@dataclass
class AnovaRow:
    """One line of the ANOVA table. ``f`` and ``p`` are None where Design-Expert prints nothing."""

    source: str
    ss: float
    df: int
    ms: float | None
    f: float | None = None
    p: float | None = None


@dataclass
class Coefficient:
    """A coded-unit coefficient with its standard error, 95 % interval and variance inflation factor."""

    term: str
    estimate: float
    se: float
    ci_low: float
    ci_high: float
    vif: float | None


def _f_sf(f: float, d1: int, d2: int) -> float:
    from scipy import stats

    return float(stats.f.sf(f, d1, d2))


def _t_ppf(q: float, df: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(q, df))


@dataclass
class ResponseSurface:
    """A least-squares polynomial fitted in coded units.

    ``coded`` shape [runs, factors] (dimensionless), ``y`` shape [runs] in the response's unit.
    """

    coded: np.ndarray
    y: np.ndarray
    terms: list[Term]
    factors: tuple | None = None
    response: str = "response"
    order: str = "quadratic"
    hierarchy_kept: list[Term] = field(default_factory=list)

    def __post_init__(self):
        self.coded = np.atleast_2d(np.asarray(self.coded, dtype=float))
        self.y = np.asarray(self.y, dtype=float).reshape(-1)
        n, k = self.coded.shape
        if self.y.shape != (n,):
            raise ParameterError("y", self.y.shape, f"one response per run, shape ({n},)")
        if not np.all(np.isfinite(self.y)):
            raise ParameterError("y", self.y.tolist(), "finite numbers")
        for t in self.terms:
            if any(i >= k for i in t):
                raise ParameterError("terms", term_name(t), f"terms of the {k} design factors")
        self.X = term_columns(self.coded, self.terms)
        p = self.X.shape[1]
        if n <= p:
            raise ParameterError("runs", n, f"more than {p} runs to fit {p} coefficients and estimate error")
        if np.linalg.matrix_rank(self.X) < p:
            raise ParameterError("terms", [term_name(t) for t in self.terms], "terms the design can estimate (the model is aliased)")
        self.xtx_inv = np.linalg.inv(self.X.T @ self.X)
        self.coefficients = self.xtx_inv @ self.X.T @ self.y
        """Coded coefficients, shape [1 + terms]: intercept first."""
        self.fitted = self.X @ self.coefficients
        self.residuals = self.y - self.fitted
        self.leverage = np.einsum("ij,jk,ik->i", self.X, self.xtx_inv, self.X)
        self._stats()

    # --- statistics ------------------------------------------------------------------------------------------

    def _rss(self, terms: list[Term]) -> float:
        X = term_columns(self.coded, terms)
        beta, *_ = np.linalg.lstsq(X, self.y, rcond=None)
        r = self.y - X @ beta
        return float(r @ r)

    def _stats(self):
        n, p = self.X.shape
        self.n, self.p = n, p
        self.ss_total = float(((self.y - self.y.mean()) ** 2).sum())
        self.ss_residual = float(self.residuals @ self.residuals)
        self.df_residual = n - p
        self.ms_residual = self.ss_residual / self.df_residual
        self.ss_model = self.ss_total - self.ss_residual
        self.df_model = p - 1
        # Pure error: runs with identical coded settings.
        pe = 0.0
        df_pe = 0
        for idx in self.replicate_groups():
            yy = self.y[idx]
            pe += float(((yy - yy.mean()) ** 2).sum())
            df_pe += len(idx) - 1
        self.ss_pure_error, self.df_pure_error = pe, df_pe
        self.ss_lack_of_fit = self.ss_residual - pe
        self.df_lack_of_fit = self.df_residual - df_pe

    @property
    def term_names(self) -> list[str]:
        return [term_name(t) for t in self.terms]

    def term_ss(self, term: Term) -> float:
        """Partial (Type III) sum of squares of one term [response unit²]."""
        others = [t for t in self.terms if t != term]
        return self._rss(others) - self.ss_residual

    def anova(self) -> list[AnovaRow]:
        """Rows: Model, each term, Residual, Lack of Fit and Pure Error (when replicates exist), Cor Total."""
        mse = self.ms_residual
        rows = []
        ms_model = self.ss_model / self.df_model if self.df_model else None
        f_model = ms_model / mse if ms_model is not None and mse > 0 else None
        rows.append(AnovaRow("Model", self.ss_model, self.df_model, ms_model, f_model,
                             _f_sf(f_model, self.df_model, self.df_residual) if f_model is not None else None))
        for t in self.terms:
            ss = self.term_ss(t)
            f = ss / mse if mse > 0 else None
            rows.append(AnovaRow(self._label(t), ss, 1, ss, f, _f_sf(f, 1, self.df_residual) if f is not None else None))
        rows.append(AnovaRow("Residual", self.ss_residual, self.df_residual, mse))
        if self.df_pure_error > 0 and self.df_lack_of_fit > 0:
            ms_lof = self.ss_lack_of_fit / self.df_lack_of_fit
            ms_pe = self.ss_pure_error / self.df_pure_error
            f = ms_lof / ms_pe if ms_pe > 0 else None
            rows.append(AnovaRow("Lack of Fit", self.ss_lack_of_fit, self.df_lack_of_fit, ms_lof, f,
                                 _f_sf(f, self.df_lack_of_fit, self.df_pure_error) if f is not None else None))
            rows.append(AnovaRow("Pure Error", self.ss_pure_error, self.df_pure_error, ms_pe))
        rows.append(AnovaRow("Cor Total", self.ss_total, self.n - 1, None))
        return rows

    def anova_dict(self) -> dict[str, AnovaRow]:
        """ANOVA rows keyed by source; terms keyed by their bare label ("A", "AB", "A²")."""
        out = {}
        for r in self.anova():
            out[r.source.split("-")[0] if r.source not in ("Lack of Fit", "Pure Error", "Cor Total") else r.source] = r
        return out

    def _label(self, t: Term) -> str:
        name = term_name(t)
        if len(t) == 1 and self.factors is not None:
            return f"{name}-{_factor_name(self.factors[t[0]])}"
        return name

    @property
    def r2(self) -> float:
        return 1.0 - self.ss_residual / self.ss_total

    @property
    def r2_adjusted(self) -> float:
        return 1.0 - self.ms_residual / (self.ss_total / (self.n - 1))

    @property
    def press(self) -> float:
        """Prediction error sum of squares Σ (e_i / (1 − h_ii))² [response unit²]."""
        h = np.minimum(self.leverage, 1.0 - 1e-12)
        return float(((self.residuals / (1.0 - h)) ** 2).sum())

    @property
    def r2_predicted(self) -> float:
        return 1.0 - self.press / self.ss_total

    @property
    def std_dev(self) -> float:
        return float(np.sqrt(self.ms_residual))

    @property
    def mean(self) -> float:
        return float(self.y.mean())

    @property
    def cv_percent(self) -> float:
        return 100.0 * self.std_dev / self.mean

    @property
    def adequate_precision(self) -> float:
        """(max ŷ − min ŷ) / √(p·MS_res/n) over the design points (Design-Expert's signal-to-noise ratio)."""
        mean_var = self.p * self.ms_residual / self.n
        return float((self.fitted.max() - self.fitted.min()) / np.sqrt(mean_var))

    def coefficient_table(self, confidence: float = 0.95) -> list[Coefficient]:
        """Coded coefficients with standard error, confidence interval and VIF (intercept first, VIF None)."""
        se = np.sqrt(np.diag(self.xtx_inv) * self.ms_residual)
        t = _t_ppf(0.5 + confidence / 2.0, self.df_residual)
        Xc = self.X[:, 1:] - self.X[:, 1:].mean(axis=0)
        vif = np.diag(np.linalg.inv(Xc.T @ Xc)) * np.einsum("ij,ij->j", Xc, Xc) if Xc.shape[1] else []
        out = []
        for j, b in enumerate(self.coefficients):
            name = "Intercept" if j == 0 else self._label(self.terms[j - 1])
            out.append(Coefficient(name, float(b), float(se[j]), float(b - t * se[j]), float(b + t * se[j]),
                                   None if j == 0 else float(vif[j - 1])))
        return out

    def coefficient(self, name: str) -> float:
        """Coded coefficient of a term named "A", "AB", "A²" …, or "Intercept"; 0 for a term not in the model."""
        if name.lower() == "intercept":
            return float(self.coefficients[0])
        t = parse_term(name)
        return float(self.coefficients[1 + self.terms.index(t)]) if t in self.terms else 0.0

    # --- prediction ------------------------------------------------------------------------------------------

    def predict(self, coded) -> np.ndarray:
        """Prediction at coded points, shape [points, factors] (or [factors]) -> [points]."""
        x = np.atleast_2d(np.asarray(coded, dtype=float))
        return term_columns(x, self.terms) @ self.coefficients

    def predict_natural(self, natural) -> np.ndarray:
        """Prediction at natural points, shape [points, factors] in the factors' units -> [points]."""
        if self.factors is None:
            raise ParameterError("factors", None, "factors with low/high levels to convert natural units")
        x = np.atleast_2d(np.asarray(natural, dtype=float))
        coded = np.column_stack([(x[:, j] - f.center) / f.half_range for j, f in enumerate(self.factors)])
        return self.predict(coded)

    def actual_coefficients(self) -> dict[tuple[int, ...], float]:
        """Coefficients of the same polynomial in natural units, keyed by exponent tuples (length factors).

        Each coded variable is (X − centre) / half_range; the products are expanded exactly, so a model that is
        not hierarchical gains the lower-order terms its expansion produces.
        """
        if self.factors is None:
            raise ParameterError("factors", None, "factors with low/high levels for coefficients in actual units")
        k = self.coded.shape[1]
        poly: dict[tuple[int, ...], float] = {}
        for j, b in enumerate(self.coefficients):
            term = () if j == 0 else self.terms[j - 1]
            part = {tuple([0] * k): float(b)}
            for i in term:
                f = self.factors[i]
                nxt: dict[tuple[int, ...], float] = {}
                for e, c in part.items():
                    up = list(e)
                    up[i] += 1
                    for key, val in ((tuple(up), c / f.half_range), (e, -c * f.center / f.half_range)):
                        nxt[key] = nxt.get(key, 0.0) + val
                part = nxt
            for e, c in part.items():
                poly[e] = poly.get(e, 0.0) + c
        return poly

    # --- reduction -------------------------------------------------------------------------------------------

    def reduce(self, drop, hierarchical: bool = True) -> "ResponseSurface":
        """A new fit without the terms in ``drop`` (names or tuples). With ``hierarchical`` a term that a
        remaining higher-order term contains is kept and listed in ``hierarchy_kept``."""
        drop_t = {parse_term(d) if isinstance(d, str) else tuple(sorted(d)) for d in drop}
        unknown = drop_t - set(self.terms)
        if unknown:
            raise ParameterError("drop", sorted(term_name(t) for t in unknown), f"terms of the model {self.term_names}")
        keep = [t for t in self.terms if t not in drop_t]
        kept_for_hierarchy = []
        if hierarchical:
            needed = set().union(*(_parents(t) for t in keep)) if keep else set()
            for t in self.terms:
                if t in drop_t and t in needed:
                    kept_for_hierarchy.append(t)
            keep = [t for t in self.terms if t in keep or t in kept_for_hierarchy]
        if not keep:
            raise ParameterError("drop", sorted(term_name(t) for t in drop_t), "fewer terms than the whole model")
        return ResponseSurface(self.coded, self.y, keep, self.factors, self.response, self.order, kept_for_hierarchy)

    def backward(self, alpha: float = 0.1, hierarchical: bool = True) -> "ResponseSurface":
        """Backward elimination: drop the least significant term while its p exceeds ``alpha``."""
        fit = self
        while len(fit.terms) > 1:
            parents = set().union(*(_parents(t) for t in fit.terms)) if hierarchical else set()
            rows = {r.source.split("-")[0]: r for r in fit.anova()[1: 1 + len(fit.terms)]}
            cand = [(rows[term_name(t)].p, t) for t in fit.terms if t not in parents and rows[term_name(t)].p is not None]
            if not cand:
                break
            p, worst = max(cand)
            if p <= alpha:
                break
            fit = fit.reduce([worst], hierarchical=hierarchical)
        return fit

    # --- printing --------------------------------------------------------------------------------------------

    @property
    def model_name(self) -> str:
        full = set(model_terms(self.coded.shape[1], self.order))
        base = {"linear": "Linear", "2fi": "2FI", "quadratic": "Quadratic"}.get(self.order, self.order)
        return base if set(self.terms) == full else f"Reduced {base}"

    def equation(self, actual: bool = False, digits: int = 4) -> str:
        """The fitted equation in coded (A, B, …) or actual (factor names) terms."""
        if not actual:
            parts = [f"{self.coefficients[0]:+.{digits}g}"]
            parts += [f"{b:+.{digits}g}·{term_name(t)}" for b, t in zip(self.coefficients[1:], self.terms)]
        else:
            names = [_factor_name(f) for f in self.factors]
            parts = []
            for e, c in sorted(self.actual_coefficients().items(), key=lambda kv: (sum(kv[0]), [-x for x in kv[0]])):
                mono = "·".join(n + ("" if p == 1 else f"^{p}") for n, p in zip(names, e) if p)
                parts.append(f"{c:+.{digits}g}" + (f"·{mono}" if mono else ""))
        return f"{self.response} = " + " ".join(parts).lstrip("+")

    @property
    def warnings(self) -> list[str]:
        """What makes this fit's statistics unreliable, as Design-Expert flags it (empty when nothing does):
        an exact fit (R² = 1 with no residual), zero or near-zero pure error (identical replicates: lack of fit
        cannot be tested and F-values explode), few residual degrees of freedom (a nearly saturated model).
        "Near zero" is below :data:`NEAR_ZERO` of the total sum of squares."""
        out = []
        tiny = NEAR_ZERO * max(self.ss_total, np.finfo(float).tiny)
        if self.ss_total <= np.finfo(float).tiny:
            out.append("the response does not vary over the design (total sum of squares 0): nothing to fit")
            return out
        if self.ss_residual <= tiny:
            out.append(f"exact fit: the residual sum of squares is {self.ss_residual:.3g} (R² = {self.r2:.4f} "
                       "means nothing; F- and p-values are not meaningful)")
        if self.df_pure_error > 0 and self.ss_pure_error <= tiny:
            groups = self.replicate_groups()
            out.append(f"pure error is {'zero' if self.ss_pure_error == 0 else 'near zero'} "
                       f"({self.ss_pure_error:.3g} over {self.df_pure_error} df): the {len(groups)} replicated "
                       "point(s) gave identical responses, so lack of fit cannot be tested; replicate with "
                       "different particle seeds")
        if self.df_residual < MIN_RESIDUAL_DF:
            out.append(f"{self.df_residual} residual df for {self.p} coefficients from {self.n} runs: the model "
                       f"is nearly saturated (fewer than {MIN_RESIDUAL_DF}); its F-tests have little power")
        return out

    def replicate_groups(self) -> list[list[int]]:
        """Runs (0-based indices into ``y``) that share their coded settings, groups of two or more."""
        groups: dict[tuple, list[int]] = {}
        for i, row in enumerate(np.round(self.coded, 9)):
            groups.setdefault(tuple(row), []).append(i)
        return [g for g in groups.values() if len(g) > 1]

    def report(self) -> str:
        """The ANOVA, fit statistics and coefficient tables as Design-Expert lays them out, every number
        formatted to its column (:func:`format_number`), then the :attr:`warnings`."""
        lines = [f"ANOVA for {self.model_name} model", f"Response: {self.response}", ""]
        head = f"{'Source':<22}{'Sum of Squares':>15}{'df':>5}{'Mean Square':>13}{'F-value':>11}{'p-value':>10}"
        lines += [head, "-" * len(head)]
        for r in self.anova():
            note = ""
            if r.source == "Model" and r.p is not None:
                note = "  significant" if r.p < 0.05 else "  not significant"
            if r.source == "Lack of Fit" and r.p is not None:
                note = "  not significant" if r.p >= 0.05 else "  significant"
            lines.append(f"{r.source:<22}{format_number(r.ss):>15}{r.df:>5}{format_number(r.ms):>13}"
                         f"{format_number(r.f):>11}{format_p(r.p):>10}{note}")
        if self.hierarchy_kept:
            lines.append(f"(kept for hierarchy: {', '.join(term_name(t) for t in self.hierarchy_kept)})")
        lines += ["", f"{'Std. Dev.':<16}{self.std_dev:>10.4g}    {'R²':<16}{self.r2:>10.4f}",
                  f"{'Mean':<16}{self.mean:>10.4g}    {'Adjusted R²':<16}{self.r2_adjusted:>10.4f}",
                  f"{'C.V. %':<16}{self.cv_percent:>10.2f}    {'Predicted R²':<16}{self.r2_predicted:>10.4f}",
                  f"{'':<30}{'Adeq Precision':<16}{self.adequate_precision:>10.4f}", ""]
        head = f"{'Factor':<22}{'Coefficient':>12}{'df':>4}{'Std Error':>11}{'95% CI Low':>12}{'95% CI High':>12}{'VIF':>8}"
        lines += [head, "-" * len(head)]
        for c in self.coefficient_table():
            vif = "" if c.vif is None else f"{c.vif:.4g}"
            lines.append(f"{c.term:<22}{c.estimate:>12.4f}{1:>4}{c.se:>11.4f}{c.ci_low:>12.4f}{c.ci_high:>12.4f}{vif:>8}")
        lines += ["", "Final equation in terms of coded factors:", "  " + self.equation()]
        if self.factors is not None:
            lines += ["Final equation in terms of actual factors:", "  " + self.equation(actual=True, digits=6)]
        warnings = self.warnings
        if warnings:
            lines += ["", "WARNING:"] + [f"  * {w}" for w in warnings]
        return "\n".join(lines)


def _factor_name(f) -> str:
    return getattr(f, "name", str(f))


NEAR_ZERO = 1e-10
"""A sum of squares below this fraction of the total counts as zero (:attr:`ResponseSurface.warnings`)."""
MIN_RESIDUAL_DF = 3
"""Fewer residual degrees of freedom than this: a nearly saturated model (:attr:`ResponseSurface.warnings`)."""


def format_number(x) -> str:
    """Design-Expert style: 2 decimals from 1 to 10^6, 4 significant digits from 10^-4 to 1, and a 4-digit
    exponent form outside (``2.342E+28``, ``9.022E-08``), so every number fits its ANOVA column (at most 10
    characters); blank for None."""
    if x is None:
        return ""
    if x == 0:
        return "0.00"
    if not np.isfinite(x):
        return str(x)
    if 1 <= abs(x) < 1e6:
        return f"{x:.2f}"
    if 1e-4 <= abs(x) < 1:
        return f"{x:.4g}"
    return f"{x:.3E}"


def format_p(p) -> str:
    """p-values as Design-Expert prints them: "< 0.0001" or 4 decimals; blank for None."""
    if p is None:
        return ""
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def fit_surface(design, y, model: str = "quadratic", terms=None, factors=None, response: str = "response") -> ResponseSurface:
    """Fit a linear, "2fi" or quadratic model (or the given ``terms``) by least squares in coded units.

    ``design`` is a :class:`warpdem.calibration.doe.Design` (its factors are used) or a coded array of shape
    [runs, factors]; ``y`` has shape [runs].
    """
    if hasattr(design, "coded"):
        coded = design.coded
        factors = design.factors if factors is None else factors
    else:
        coded = np.atleast_2d(np.asarray(design, dtype=float))
    k = coded.shape[1]
    if factors is not None and len(factors) != k:
        raise ParameterError("factors", len(factors), f"{k} factors, one per design column")
    if terms is None:
        t = model_terms(k, model)
    else:
        t = [parse_term(x) if isinstance(x, str) else tuple(sorted(x)) for x in terms]
    return ResponseSurface(coded, y, t, tuple(factors) if factors is not None else None, response, model)
