"""ANOVA as a user reads it: every number fits its column, and a fit whose statistics mean nothing
says so, as Design-Expert flags it: an exact fit (R² = 1), zero pure error (identical replicates: the 17-row
Box-Behnken of a deterministic simulation run with one seed), a nearly saturated model."""

import numpy as np
import pytest

from warpdem.calibration.doe import Factor, box_behnken, full_factorial
from warpdem.calibration.rsm import MIN_RESIDUAL_DF, fit_surface, format_number

FACTORS = [Factor("A", 0.0, 1.0), Factor("B", 10.0, 20.0), Factor("C", -5.0, 5.0)]


def _quadratic(coded):
    a, b, c = coded.T
    return 3.0 + 0.8 * a - 0.5 * b + 0.3 * c + 0.2 * a * b - 0.4 * a * a + 0.1 * c * c


def _column_layout_holds(report: str) -> None:
    """Every ANOVA row has its numbers right-aligned within the header's columns (no overflow into the next)."""
    lines = report.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("Source"))
    width = len(lines[head])
    for line in lines[head + 2:]:
        if not line.strip():
            break
        numbers = line[22:width]
        # each column ends at a fixed position: Sum of Squares 37, df 42, Mean Square 55, F 66, p 76
        for end, start in ((37, 22), (42, 37), (55, 42), (66, 55), (76, 66)):
            cell = line[start:end]
            assert cell == "" or cell.startswith(" ") or cell.strip() == "", (line, cell)
        assert len(numbers) <= width


@pytest.mark.parametrize("exponent", range(-30, 31, 3))
@pytest.mark.parametrize("sign", (1.0, -1.0))
def test_format_number_fits_ten_characters(exponent, sign):
    for mantissa in (1.0, 2.3422405958573168, 9.999):
        text = format_number(sign * mantissa * 10.0 ** exponent)
        assert len(text) <= 10, text
        assert float(text) == pytest.approx(sign * mantissa * 10.0 ** exponent, rel=5e-3)


def test_identical_replicates_and_exact_fit_are_flagged():
    design = box_behnken(FACTORS, center_points=5)
    y = _quadratic(design.coded)  # a deterministic simulation: five centre runs give one value
    fit = fit_surface(design, y)
    assert fit.ss_pure_error == pytest.approx(0.0, abs=1e-20) and fit.df_pure_error == 4
    text = " ".join(fit.warnings)
    assert "exact fit" in text and "pure error is" in text and "identical responses" in text
    report = fit.report()
    assert "WARNING:" in report and "different particle seeds" in report
    _column_layout_holds(report)


def test_near_zero_pure_error_is_flagged_with_noise_elsewhere():
    rng = np.random.default_rng(7)
    design = box_behnken(FACTORS, center_points=5)
    y = _quadratic(design.coded) + rng.normal(0.0, 0.05, len(design.coded))
    centre = np.flatnonzero(np.all(design.coded == 0.0, axis=1))
    y[centre] = y[centre[0]] + 1e-9 * np.arange(centre.size)  # replicates that differ only by round-off
    fit = fit_surface(design, y)
    assert any("pure error is near zero" in w for w in fit.warnings)
    assert not any("exact fit" in w for w in fit.warnings)
    _column_layout_holds(fit.report())


def test_noisy_replicated_fit_has_no_warning():
    rng = np.random.default_rng(11)
    design = box_behnken(FACTORS, center_points=5)
    y = _quadratic(design.coded) + rng.normal(0.0, 0.05, len(design.coded))
    fit = fit_surface(design, y)
    assert fit.warnings == []
    assert "WARNING" not in fit.report()


def test_nearly_saturated_model_is_flagged():
    design = full_factorial(FACTORS[:2], levels=3)  # 9 runs for the 6 coefficients of a 2-factor quadratic
    rng = np.random.default_rng(3)
    y = _quadratic(np.c_[design.coded, np.zeros(9)]) + rng.normal(0.0, 0.05, 9)
    fit = fit_surface(design, y)
    assert fit.df_residual == 3 and not any("saturated" in w for w in fit.warnings)
    small = fit_surface(design.coded[:8], y[:8])
    assert small.df_residual == MIN_RESIDUAL_DF - 1
    assert any("nearly saturated" in w for w in small.warnings)
