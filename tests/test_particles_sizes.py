"""Size distributions: class mass fractions (EDEM generation proportion), in-class laws, the paper's default."""

import math

import numpy as np
import pytest
from scipy import stats

from warpdem.errors import ParameterError
from warpdem.engine.particles import SizeClass, SizeDistribution, paper_size_distribution

mm = 1e-3


def test_paper_default_mass_weighted_mean_diameter_is_4_29_mm():
    d = paper_size_distribution()
    assert d.mass_weighted_mean_diameter() == pytest.approx(4.29 * mm, abs=0.005 * mm)
    # the sampled diameters reproduce it: D_m = sum d^4 / sum d^3
    diam, cls = d.sample(200_000, np.random.default_rng(3))
    assert np.sum(diam**4) / np.sum(diam**3) == pytest.approx(4.29 * mm, abs=0.01 * mm)
    # class bounds of the paper: large >= 5 mm, medium 4-5 mm, small < 4 mm
    assert np.all(diam[cls == 0] >= 5 * mm)
    assert np.all((diam[cls == 1] >= 4 * mm) & (diam[cls == 1] <= 5 * mm))
    assert np.all(diam[cls == 2] <= 4 * mm)


def test_sampled_mass_fractions_match_generation_proportion():
    d = paper_size_distribution()
    diam, cls = d.sample(200_000, np.random.default_rng(7))
    mass = diam**3
    frac = np.array([mass[cls == k].sum() for k in range(3)]) / mass.sum()
    np.testing.assert_allclose(frac, [0.15, 0.80, 0.05], atol=0.005)


def test_class_counts_pass_chi_square_against_number_fractions():
    d = paper_size_distribution()
    n = 50_000
    _, cls = d.sample(n, np.random.default_rng(11))
    observed = np.bincount(cls, minlength=3)
    chi2, p = stats.chisquare(observed, d.number_fractions * n)
    assert p > 0.001
    # and the number fractions are p_k ∝ f_k / E_k[d^3]: the uniform large class analytically
    e3_large = ((5.4 * mm) ** 4 - (5.0 * mm) ** 4) / (4 * 0.4 * mm)
    ratio = d.number_fractions[0] / d.number_fractions[2]
    e3_small = ((4.0 * mm) ** 4 - (3.6 * mm) ** 4) / (4 * 0.4 * mm)
    assert ratio == pytest.approx((0.15 / e3_large) / (0.05 / e3_small), rel=1e-9)


def test_truncated_normal_and_lognormal_moments_match_scipy():
    lo, hi = 3 * mm, 6 * mm
    c = SizeClass.normal("n", 1.0, 4.2 * mm, 0.6 * mm, lo, hi)
    d = SizeDistribution([c])
    ref = stats.truncnorm((lo - 4.2 * mm) / (0.6 * mm), (hi - 4.2 * mm) / (0.6 * mm), loc=4.2 * mm, scale=0.6 * mm)
    for k in (1, 3, 4):
        assert d.moment(k) == pytest.approx(ref.moment(k), rel=1e-5)
    # log-normal, median 4 mm, sigma 0.2, truncated: reference by quadrature of the scipy density
    lg = SizeDistribution([SizeClass.lognormal("l", 1.0, 4 * mm, 0.2, lo, hi)])
    x = np.linspace(lo, hi, 200_001)
    pdf = stats.lognorm(0.2, scale=4 * mm).pdf(x)
    ref3 = np.trapezoid(pdf * x**3, x) / np.trapezoid(pdf, x)
    assert lg.moment(3) == pytest.approx(ref3, rel=1e-5)
    sample, _ = lg.sample(100_000, np.random.default_rng(0))
    assert sample.mean() == pytest.approx(lg.moment(1), rel=2e-3)
    assert sample.min() >= lo and sample.max() <= hi


def test_fixed_and_uniform_classes():
    d = SizeDistribution([SizeClass.fixed("a", 0.5, 2 * mm), SizeClass.uniform("b", 0.5, 1 * mm, 3 * mm)])
    diam, cls = d.sample(1000, np.random.default_rng(1))
    assert np.all(diam[cls == 0] == 2 * mm)
    # uniform E[d^3] = (b^4 - a^4) / (4 (b - a)); equal mass fractions -> p_a / p_b = E_b[d^3] / (2 mm)^3
    e3 = ((3 * mm) ** 4 - (1 * mm) ** 4) / (4 * 2 * mm)
    assert d.number_fractions[0] / d.number_fractions[1] == pytest.approx(e3 / (2 * mm) ** 3)
    assert d.mean_particle_volume() == pytest.approx(math.pi / 6 * d.moment(3))


def test_fractions_not_summing_to_one_name_field_and_sum():
    with pytest.raises(ParameterError, match=r"fraction.*0\.95"):
        SizeDistribution([SizeClass.fixed("a", 0.5, 2 * mm), SizeClass.fixed("b", 0.45, 3 * mm)])


@pytest.mark.parametrize(
    "classes, field",
    [
        ([], "size_classes"),
        ([SizeClass.uniform("a", 1.0, -1 * mm, 2 * mm)], "diameter_min"),
        ([SizeClass.uniform("a", 1.0, 3 * mm, 2 * mm)], "diameter_max"),
        ([SizeClass.fixed("a", 1.0, 0.0)], "diameter_min"),
        ([SizeClass("a", 1.0, "gamma", 1 * mm, 2 * mm)], "law"),
        ([SizeClass("a", 1.0, "normal", 1 * mm, 2 * mm)], "mean"),
        ([SizeClass.uniform("a", 1.2, 1 * mm, 2 * mm)], "fraction"),
    ],
)
def test_bad_classes_are_refused(classes, field):
    with pytest.raises(ParameterError, match=field):
        SizeDistribution(classes)
