"""The metering device's physical bounds and the counting noise of its cells (calibration/gap/bounds.py):
closed forms of eq. 1, the annulus, the swept cylinder and Beverloo's slot; Table 20's flow read against them;
the compound-Poisson counting CV against a Monte Carlo of granule counts; the CVFU split."""

import math

import numpy as np
import pytest

from warpdem.calibration.gap import bounds
from warpdem.engine.particles import SizeClass, SizeDistribution
from warpdem.errors import ParameterError
from warpdem.geometry import FlutedWheelParams, flute_area
from warpdem.scenes.base import get_scene

GAMMA = 0.6 * 1580.0  # kg/m^3, eq. 1's bulk density


@pytest.fixture(scope="module")
def centre():
    return bounds.device_bounds(get_scene("metering").resolve({}, preset="paper"))


@pytest.fixture(scope="module")
def table20():
    cond = {"inscribed_diameter_mm": 37, "grooves": 7, "lead_angle_deg": 63}
    return bounds.device_bounds(get_scene("metering").resolve(cond, preset="paper"))


def test_bounds_are_the_closed_forms_of_the_wheel(centre, table20):
    length, r_tip = 0.030, 0.034
    for b, d, z, theta in ((centre, 0.038, 6, 65.0), (table20, 0.037, 7, 63.0)):
        s = flute_area(FlutedWheelParams(inscribed_diameter=d, grooves=z, lead_angle_deg=theta))
        assert b.bulk_density_kg_m3 == pytest.approx(GAMMA) and b.close_factor == pytest.approx(0.64 / 0.6)
        # eq. 1 at psi = 1: L gamma S Z, S measured on the mesh (within its facets' 0.6 % of the profile's)
        assert b.eq1_g_per_turn == pytest.approx(1e3 * length * GAMMA * s * z, rel=6e-3)
        assert b.annulus_g_per_turn == pytest.approx(1e3 * math.pi * (r_tip**2 - (d / 2) ** 2) * length * GAMMA)
        assert b.swept_cylinder_g_per_turn == pytest.approx(1e3 * math.pi * r_tip**2 * length * GAMMA)
        assert b.flow(60.0) == pytest.approx(35.0)  # 60 g a turn at 35 r/min
    # the README's table: 25.8 and 29.3 g/s by eq. 1, 41.4 and 42.4 g/s for the whole annulus, at 35 r/min
    assert centre.flow(centre.eq1_g_per_turn) == pytest.approx(25.8, abs=0.05)
    assert table20.flow(table20.eq1_g_per_turn) == pytest.approx(29.3, abs=0.05)
    assert centre.flow(centre.annulus_g_per_turn) == pytest.approx(41.4, abs=0.05)
    assert table20.flow(table20.annulus_g_per_turn) == pytest.approx(42.4, abs=0.05)
    assert table20.swept_cylinder_g_per_turn == pytest.approx(103.3, abs=0.05)


def test_beverloo_slot_closed_form(centre):
    # W = C rho_b sqrt(g) (a - k d)(b - k d)^1.5 for the 50 x 29 mm outlet, d = 4.29 mm
    a, b, d = 0.050, 0.029, 0.00429
    w = 0.58 * GAMMA * math.sqrt(9.81) * (a - 1.5 * d) * (b - 1.5 * d) ** 1.5
    assert centre.outlet_mm == pytest.approx((50.0, 29.0))
    assert centre.outlet_capacity_g_per_s == pytest.approx(1e3 * w, rel=2e-3)
    assert 240.0 < centre.outlet_capacity_g_per_s < 270.0
    assert bounds.beverloo_slot(0.005, 0.05, GAMMA, 0.004) == 0.0  # narrower than 1.5 granules: nothing flows


def test_table20_flow_is_a_setup_question(table20):
    # 21.55 g per 200 mm at 1 m/s = 107.75 g/s; at 35 r/min 184.7 g a turn, 1.79 x the swept cylinder at
    # gamma and 1.68 x at close packing: no fluted wheel of this envelope delivers it
    flow = bounds.cell_flow(21.55, 0.2, 1.0)
    assert flow == pytest.approx(107.75)
    a = bounds.assess(flow, table20, reference_g_per_s=22.1, cell_length_mm=200.0, forward_speed_m_per_s=1.0)
    assert a["g_per_turn"] == pytest.approx(184.71, abs=0.01)
    assert a["over_swept_cylinder"] == pytest.approx(1.788, abs=1e-3)
    assert a["over_swept_cylinder_close"] == pytest.approx(1.788 * 0.6 / 0.64, abs=1e-3)
    assert a["level"] == "beyond the swept cylinder" and a["setup_question"]
    assert a["over_outlet_capacity"] < 0.5  # the outlet is not what limits it
    k = flow / 22.1
    rec = a["reconcile"]
    assert rec["wheels_into_one_strip"] == pytest.approx(k) and rec["shaft_speed_rpm"] == pytest.approx(35.0 * k)
    assert rec["cell_length_mm"] == pytest.approx(200.0 * k) and rec["forward_speed_m_per_s"] == pytest.approx(1 / k)
    # each reconciling value gives the measured cell mass from the simulated flow
    assert bounds.cell_flow(21.55, 1e-3 * rec["cell_length_mm"], 1.0) == pytest.approx(22.1)
    assert bounds.cell_flow(21.55, 0.2, rec["forward_speed_m_per_s"]) * 0.2 / rec["forward_speed_m_per_s"] \
        == pytest.approx(21.55)


def test_levels_follow_the_bounds_in_order(table20):
    eq1 = table20.flow(table20.eq1_g_per_turn)
    c = 0.64 / 0.6
    a = bounds.assess(0.9 * eq1, table20)
    assert a["level"] == "within eq. 1" and a["psi"] == pytest.approx(0.9) and not a["setup_question"]
    assert a["reference"] == "eq. 1 at psi = 1" and a["ratio_to_reference"] == pytest.approx(0.9)
    assert bounds.assess(1.05 * eq1, table20)["level"] == "beyond eq. 1"
    assert bounds.assess(1.01 * c * eq1, table20)["level"] == "beyond the grooves"
    assert bounds.assess(1.01 * c * table20.flow(table20.annulus_g_per_turn), table20)["level"] == "beyond the annulus"
    assert "reconcile" not in bounds.assess(eq1, table20)
    with pytest.raises(ParameterError, match="shaft_speed_rpm"):
        bounds.per_turn(10.0, 0.0)


def test_counting_cv_is_the_compound_poisson_cv():
    # one size: CV = 1 / sqrt(N) exactly; the study's classes: E[d^6] / E[d^3]^2 = 1.074, so about 12 % at the
    # simulation's 4.41 g per cell (N ~ 70) and 5.6 % at the soil bin's 21.55 g (N ~ 345)
    mono = SizeDistribution([SizeClass.fixed("one", 1.0, 0.004)])
    m1 = 1580.0 * math.pi / 6 * 0.004**3 * 1e3  # g
    assert bounds.counting_cv(100 * m1, mono) == pytest.approx(0.1, rel=1e-9)
    mean, ratio = bounds.granule_mass_moments()
    assert 1e3 * mean == pytest.approx(0.0625, abs=5e-4) and ratio == pytest.approx(1.074, abs=1e-3)
    assert bounds.granules_per_cell(4.41) == pytest.approx(70.5, abs=0.1)
    assert bounds.counting_cv(4.41) == pytest.approx(0.1234, abs=1e-4)
    assert bounds.counting_cv(21.55) == pytest.approx(0.0558, abs=1e-4)
    assert bounds.counting_cv(0.0) == math.inf
    # Monte Carlo: Poisson counts of granules drawn from the distribution, 40 000 cells
    rng = np.random.default_rng(11)
    for mass in (4.41, 21.55):
        cells = bounds.sample_counting_cells(mass, 5, 8000, rng).ravel()
        assert cells.mean() == pytest.approx(mass, rel=0.01)
        # the CV of 40 000 cells has a relative SE of ~ 1 / sqrt(2 * 40 000) = 0.35 %
        assert cells.std(ddof=1) / cells.mean() == pytest.approx(bounds.counting_cv(mass), rel=0.02)


def test_cv_split_adds_up_to_the_gap():
    s = bounds.cv_split(15.0, 8.68, 4.41, 21.55)
    assert s.flow_level_pct + s.uniformity_pct == pytest.approx(s.gap_pct) and s.gap_pct == pytest.approx(6.32)
    assert s.sim_counting_pct == pytest.approx(100 * bounds.counting_cv(4.41))
    # variances add: the simulation's own unevenness is what its CVFU has beyond counting (none below it)
    assert s.sim_uniformity_pct == pytest.approx(math.sqrt(15.0**2 - s.sim_counting_pct**2))
    assert bounds.cv_split(9.0, 8.68, 4.41, 21.55).sim_uniformity_pct == 0.0
    assert s.sim_at_real_mass_pct == pytest.approx(math.hypot(s.sim_uniformity_pct, s.real_counting_pct))
    # the same cell mass: no flow-level part; pure counting on both sides: all of the gap is flow level
    same = bounds.cv_split(12.0, 9.0, 21.55, 21.55)
    assert same.flow_level_pct == pytest.approx(0.0, abs=1e-12) and same.uniformity_pct == pytest.approx(3.0)
    c_sim, c_real = 100 * bounds.counting_cv(4.41), 100 * bounds.counting_cv(21.55)
    pure = bounds.cv_split(c_sim, c_real, 4.41, 21.55)
    assert pure.flow_level_pct == pytest.approx(c_sim - c_real) and pure.uniformity_pct == pytest.approx(0.0,
                                                                                                         abs=1e-9)
    with pytest.raises(ParameterError, match="real_cell_mass_g"):
        bounds.cv_split(12.0, 8.0, 4.41, 0.0)
    with pytest.raises(ParameterError, match="sim_cvfu_pct"):
        bounds.cv_split(math.nan, 8.0, 4.41, 21.0)


def test_sd_of_a_cv_read_from_five_cells():
    # normal cells: SD(s / sigma) = sqrt(1 - c4^2) exactly, c4(5) = 3 sqrt(2 pi) / 8 = 0.9400; the CV's SD between
    # independent runs is then 0.341 CV, up to the sample mean's O(CV^2) share (1 % at CV 8.7 %)
    assert bounds.c4(5) == pytest.approx(3 * math.sqrt(2 * math.pi) / 8, rel=1e-12)
    assert bounds.cv_reading_sd(0.1, 5) == pytest.approx(0.1 * math.sqrt(1 - bounds.c4(5) ** 2))
    assert bounds.cv_reading_sd(0.1, 1000) == pytest.approx(0.1 / math.sqrt(2 * 999), rel=1e-3)
    rng = np.random.default_rng(3)
    for cv in (0.0558, 0.0866):
        readings = bounds.sample_cv_readings(cv, 5, 400_000, rng)
        # 400 000 readings: the SD to 0.2 %
        assert readings.std() == pytest.approx(bounds.cv_reading_sd(cv, 5), rel=0.02)
        assert readings.mean() == pytest.approx(bounds.c4(5) * cv, rel=0.01)
    # counting cells at Table 20's 21.55 g (345 granules) are normal enough: the same SD from granule counts
    cells = bounds.sample_counting_cells(21.55, 5, 6000, rng)
    cv = cells.std(axis=1, ddof=1) / cells.mean(axis=1)
    assert cv.std() == pytest.approx(bounds.cv_reading_sd(bounds.counting_cv(21.55), 5), rel=0.05)
