"""The physical bounds of the metering device at a condition, and the counting noise of its cell masses.

**Bounds** (:func:`device_bounds`), per turn of the shaft and per second at its speed n, for the condition's
wheel (D, Z, θ, L and the scene's mesh settings: the wheel the simulation turns):

- **eq. 1** of the study at ψ = 1, q = L γ S Z: every groove filled at bulk density γ, with the flute area S
  measured on the wheel's own mesh (:func:`warpdem.geometry.measure_fluted_wheel`: (π r_tip² L − V) / (Z L));
- the **annulus** between the root circle (D) and the tip circle, π (r_tip² − D²/4) L γ, carried round whole at
  every turn: a wheel with no teeth left, the most any groove shape of this root and tip can hold;
- the **swept cylinder** of the tip circle, π r_tip² L γ: the wheel's whole envelope made of fertilizer;
- the **outlet's capacity** with the wheel out of the way, Beverloo's law for a slot (Beverloo, Leniger & van de
  Velde 1961, Chem. Eng. Sci. 15:260; the slot form in Nedderman 1992, *Statics and Kinematics of Granular
  Materials*, ch. 10): W = C ρ_b √g (a − k d)(b − k d)^1.5 for an a × b opening, with Beverloo's C = 0.58 and
  k = 1.5 and the granules' equivalent diameter d = 4.29 mm (slot constants in the literature run to C ≈ 1, so
  this is the low end of the capacity).

γ is the bulk density, a packing fraction φ times the granules' density (Table 13: 1580 kg/m³): φ = 0.6 for the
values (eq. 1's γ, a loosely poured bed) and φ = 0.64, random close packing of spheres (Scott & Kilgour 1969,
J. Phys. D 2:863), for the limits: no friction, restitution or stiffness of the model packs granules denser. A
measured flow is read against them per turn, m_rev = W · 60 / n (:func:`assess`): within eq. 1; beyond the
grooves (eq. 1 at close packing; the model's seals pass granules only inside them, so no parameter of the model
delivers it); beyond the swept cylinder, which no fluted wheel of this envelope delivers at this speed: **a
set-up or data question**, with the set-up values that would reconcile it (shaft speed, wheels into one strip,
cell length, forward speed).

**Counting noise** (:func:`counting_cv`): a cell that collects granules arriving independently holds a Poisson
number K of them, mean N, each of an independent mass m from the size distribution; its mass M = Σ m_i has
E M = N E m and, by the law of total variance, Var M = E K Var m + Var K (E m)² = N E m² (the compound Poisson
variance; e.g. Ross, *Introduction to Probability Models*, the compound Poisson random variable). So

    CV_count = sqrt(E[m²] / (N E[m]²)) = sqrt(E[d⁶] / (E[d³]² N)),  N = M / E[m],

the d-moments over the number distribution (:meth:`warpdem.engine.particles.SizeDistribution.moment`): 1.074 for
the study's 15 / 80 / 5 % classes, so CV_count ≈ 1.036 / √N. At the simulation's 4.4 g per 200 mm cell (N ≈ 70)
it is 12 %; at the soil bin's 21.55 g (N ≈ 345), 5.6 %. It is the noise of independent arrivals: a stream
more regular than that (grooves delivering near-equal loads, each granule's place fixed by its neighbours)
counts below it, one that comes in clumps above it.

**CVFU split** (:func:`cv_split`): counting and the device's own unevenness are independent, so their variances
add, CVFU² ≈ CV_count(m)² + CV_u². The simulated CVFU carried to the measured cell mass keeps its CV_u:
CVFU_sim→real = sqrt(max(CVFU_sim² − CV_count(m_sim)², 0) + CV_count(m_real)²). The **flow-level part** of a
CVFU gap is CVFU_sim − CVFU_sim→real (what the other cell mass alone accounts for), the **uniformity part**
CVFU_sim→real − CVFU_real (what the device's evenness differs by); they add up to the gap.

**A CV read from five cells** is itself noisy: between independent runs its SD is about a third of the CV
(:func:`cv_reading_sd`, :func:`sample_cv_readings`); the audit of the study (``warpdem audit paper``) reads the
spread of its centre points against it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from warpdem.errors import ParameterError, check_range

PACKING = 0.6
"""Packing fraction of the bulk density eq. 1 is evaluated with (a poured bed of near-spherical granules)."""
CLOSE_PACKING = 0.64
"""Random close packing of spheres: the densest random packing, the limit of every bound."""
BEVERLOO_C = 0.58
"""Beverloo's discharge constant (its 1961 fit; slot forms in the literature use up to about 1)."""
BEVERLOO_K = 1.5
"""Beverloo's empty-annulus constant: the opening shrinks by k granule diameters."""
G = 9.81


def _fertilizer_density() -> float:
    from warpdem.scenes.materials import FERTILIZER, MATERIALS

    return MATERIALS[FERTILIZER].density


def _sizes(sizes):
    from warpdem.engine.particles import paper_size_distribution

    return paper_size_distribution() if sizes is None else sizes


def per_turn(flow_g_per_s: float, shaft_speed_rpm: float) -> float:
    """Mass per turn [g] of a flow [g/s] at ``shaft_speed_rpm``: W · 60 / n."""
    n = check_range("shaft_speed_rpm", shaft_speed_rpm, 0.0, None, lo_open=True)
    return float(flow_g_per_s) * 60.0 / n


def cell_flow(cell_mass_g: float, cell_length_m: float, forward_speed_m_per_s: float) -> float:
    """Flow [g/s] that fills a cell of ``cell_length_m`` with ``cell_mass_g`` at ``forward_speed_m_per_s``:
    m V / ℓ (the cell passes under the outlet in ℓ / V)."""
    length = check_range("cell_length_m", cell_length_m, 0.0, None, lo_open=True)
    return float(cell_mass_g) * check_range("forward_speed_m_per_s", forward_speed_m_per_s, 0.0, None,
                                            lo_open=True) / length


def beverloo_slot(length_m: float, width_m: float, bulk_density: float, diameter_m: float,
                  c: float = BEVERLOO_C, k: float = BEVERLOO_K) -> float:
    """Discharge [kg/s] of a slot ``length_m`` × ``width_m`` by Beverloo's law, C ρ_b √g (a − k d)(b − k d)^1.5
    (``bulk_density`` ρ_b [kg/m³], granule ``diameter_m`` d); 0 when the opening is under k d."""
    a, b = length_m - k * diameter_m, width_m - k * diameter_m
    if a <= 0.0 or b <= 0.0:
        return 0.0
    return c * bulk_density * math.sqrt(G) * a * b**1.5


@dataclass(frozen=True)
class DeviceBounds:
    """What the device can deliver at one condition; masses per turn [g], flows [g/s] at ``shaft_speed_rpm``."""

    shaft_speed_rpm: float
    flute_area_cm2: float
    """S of one flute, measured on the wheel's mesh [cm²]."""
    grooves: int
    working_length_mm: float
    root_diameter_mm: float
    tip_diameter_mm: float
    bulk_density_kg_m3: float
    """γ at :data:`PACKING`."""
    close_packed_density_kg_m3: float
    """γ at :data:`CLOSE_PACKING`."""
    eq1_g_per_turn: float
    """Eq. 1 at ψ = 1, L γ S Z."""
    annulus_g_per_turn: float
    swept_cylinder_g_per_turn: float
    outlet_mm: tuple
    """The outlet opening (along the axis, across) [mm]."""
    outlet_capacity_g_per_s: float
    """Beverloo's law for the outlet at γ."""

    def flow(self, g_per_turn: float) -> float:
        """The flow [g/s] of ``g_per_turn`` at the shaft speed."""
        return g_per_turn * self.shaft_speed_rpm / 60.0

    @property
    def close_factor(self) -> float:
        """γ at close packing over γ: how far any bound at γ can stretch."""
        return self.close_packed_density_kg_m3 / self.bulk_density_kg_m3

    def as_dict(self) -> dict:
        out = asdict(self)
        out["outlet_mm"] = list(self.outlet_mm)
        for key in ("eq1", "annulus", "swept_cylinder"):
            out[f"{key}_g_per_s"] = self.flow(out[f"{key}_g_per_turn"])
        return out


def device_bounds(params) -> DeviceBounds:
    """The bounds of the metering scene's device at the resolved parameters ``params`` (a world of the scene,
    e.g. ``get_scene("metering").resolve(condition, preset=...)``): its wheel built and measured as the scene
    builds it, its outlet from the housing's layout."""
    from warpdem.geometry import fluted_wheel, measure_fluted_wheel
    from warpdem.geometry.metering import MeteringDeviceParams, housing_outline
    from warpdem.scenes.metering import device_params

    d = MeteringDeviceParams.from_dict(device_params(params))
    m = measure_fluted_wheel(fluted_wheel(d.wheel))
    o = housing_outline(d)
    rho = _fertilizer_density()
    gamma, gamma_max = PACKING * rho, CLOSE_PACKING * rho
    length, r_tip, r_root = d.wheel.working_length, m["outer_diameter"] / 2, m["inscribed_diameter"] / 2
    outlet = (d.housing_width, float(o["right_wall_foot"][0] - o["flap_tip"][0]))
    diameter = _sizes(None).mass_weighted_mean_diameter()
    return DeviceBounds(
        shaft_speed_rpm=float(params["shaft_speed_rpm"]), flute_area_cm2=1e4 * m["flute_area"],
        grooves=int(m["grooves"]), working_length_mm=1e3 * length, root_diameter_mm=2e3 * r_root,
        tip_diameter_mm=2e3 * r_tip, bulk_density_kg_m3=gamma, close_packed_density_kg_m3=gamma_max,
        eq1_g_per_turn=1e3 * length * gamma * m["flute_area"] * m["grooves"],
        annulus_g_per_turn=1e3 * math.pi * (r_tip**2 - r_root**2) * length * gamma,
        swept_cylinder_g_per_turn=1e3 * math.pi * r_tip**2 * length * gamma,
        outlet_mm=(1e3 * outlet[0], 1e3 * outlet[1]),
        outlet_capacity_g_per_s=1e3 * beverloo_slot(*outlet, gamma, diameter))


LEVELS = {
    "within eq. 1": "no more than eq. 1 fills the grooves with (ψ ≤ 1)",
    "beyond eq. 1": "above eq. 1 at ψ = 1, within the grooves at close packing",
    "beyond the grooves": "more than the grooves hold at close packing: granules must pass outside them (the "
                          "model's seals let none), so no parameter of the model delivers it",
    "beyond the annulus": "more than the whole annulus between root and tip circle at close packing",
    "beyond the swept cylinder": "more than the wheel's whole swept cylinder holds at close packing: no fluted "
                                 "wheel of this envelope delivers it at this speed",
}
"""What each level of :func:`assess` means, in order."""


def assess(flow_g_per_s: float, bounds: DeviceBounds, reference_g_per_s: float | None = None,
           cell_length_mm: float | None = None, forward_speed_m_per_s: float | None = None) -> dict:
    """A flow [g/s] against the device's bounds: its mass per turn, ψ = flow / eq. 1, the ratios to each bound,
    the ``level`` (:data:`LEVELS`) and, beyond the swept cylinder or the outlet's capacity, ``setup_question``
    True with ``reconcile``: the set-up values that would give the flow, scaling the ``reference_g_per_s`` (the
    simulated flow; default eq. 1 at ψ = 1) by k = flow / reference: the shaft speed k n, k wheels (or rows)
    into one strip, cells k ℓ long, a forward speed V / k (``cell_length_mm``, ``forward_speed_m_per_s``: the
    test's)."""
    m = per_turn(flow_g_per_s, bounds.shaft_speed_rpm)
    c = bounds.close_factor
    limits = (("within eq. 1", bounds.eq1_g_per_turn), ("beyond eq. 1", c * bounds.eq1_g_per_turn),
              ("beyond the grooves", c * bounds.annulus_g_per_turn),
              ("beyond the annulus", c * bounds.swept_cylinder_g_per_turn))
    level = next((name for name, limit in limits if m <= limit), "beyond the swept cylinder")
    ref = bounds.flow(bounds.eq1_g_per_turn) if reference_g_per_s is None else float(reference_g_per_s)
    k = flow_g_per_s / ref if ref > 0 else math.nan
    question = level == "beyond the swept cylinder" or flow_g_per_s > bounds.outlet_capacity_g_per_s
    out = {"flow_g_per_s": float(flow_g_per_s), "g_per_turn": m, "psi": m / bounds.eq1_g_per_turn,
           "over_annulus_close": m / (c * bounds.annulus_g_per_turn),
           "over_swept_cylinder": m / bounds.swept_cylinder_g_per_turn,
           "over_swept_cylinder_close": m / (c * bounds.swept_cylinder_g_per_turn),
           "over_outlet_capacity": flow_g_per_s / bounds.outlet_capacity_g_per_s,
           "level": level, "meaning": LEVELS[level], "setup_question": bool(question),
           "reference": "simulated" if reference_g_per_s is not None else "eq. 1 at psi = 1",
           "reference_g_per_s": ref, "ratio_to_reference": k}
    if question:
        out["reconcile"] = {"shaft_speed_rpm": k * bounds.shaft_speed_rpm, "wheels_into_one_strip": k}
        if cell_length_mm is not None:
            out["reconcile"]["cell_length_mm"] = k * float(cell_length_mm)
        if forward_speed_m_per_s is not None:
            out["reconcile"]["forward_speed_m_per_s"] = float(forward_speed_m_per_s) / k
    return out


def granule_mass_moments(sizes=None, density: float | None = None) -> tuple[float, float]:
    """(E[m] [kg], E[m²] / E[m]²) of one granule drawn from ``sizes`` (default the study's classes) at
    ``density`` (default the fertilizer's): E[m] = ρ π/6 E[d³], E[m²] / E[m]² = E[d⁶] / E[d³]²."""
    s = _sizes(sizes)
    rho = _fertilizer_density() if density is None else float(density)
    return rho * math.pi / 6.0 * s.moment(3), s.moment(6) / s.moment(3) ** 2


def granules_per_cell(cell_mass_g: float, sizes=None, density: float | None = None) -> float:
    """N = M / E[m]: the mean number of granules in a cell of ``cell_mass_g``."""
    mean, _ = granule_mass_moments(sizes, density)
    return 1e-3 * float(cell_mass_g) / mean


def counting_cv(cell_mass_g: float, sizes=None, density: float | None = None) -> float:
    """CV [-] of the cell masses from counting alone, sqrt(E[m²] / (N E[m]²)) for N = M / E[m] granules per cell
    (the module docstring derives it); inf for an empty cell."""
    mass = check_range("cell_mass_g", cell_mass_g, 0.0, None)
    if mass == 0.0:
        return math.inf
    _, ratio = granule_mass_moments(sizes, density)
    return math.sqrt(ratio / granules_per_cell(mass, sizes, density))


def sample_counting_cells(cell_mass_g: float, cells: int, runs: int, rng, sizes=None,
                          density: float | None = None) -> np.ndarray:
    """Cell masses [runs, cells] g drawn by counting alone: a Poisson number of granules of mean N per cell,
    each of a mass drawn from the size distribution (the Monte Carlo of :func:`counting_cv`)."""
    s = _sizes(sizes)
    rho = _fertilizer_density() if density is None else float(density)
    counts = rng.poisson(granules_per_cell(cell_mass_g, s, rho), size=(runs, cells))
    d, _ = s.sample(int(counts.sum()), rng)
    m = 1e3 * rho * math.pi / 6.0 * d**3
    owner = np.repeat(np.arange(counts.size), counts.ravel())
    return np.bincount(owner, weights=m, minlength=counts.size).reshape(runs, cells)


def c4(n: int) -> float:
    """E[s] / σ for a normal sample of ``n``: sqrt(2 / (n − 1)) Γ(n / 2) / Γ((n − 1) / 2) (0.940 at n = 5)."""
    n = int(check_range("n", n, 2))
    return math.sqrt(2.0 / (n - 1)) * math.exp(math.lgamma(n / 2.0) - math.lgamma((n - 1) / 2.0))


def cv_reading_sd(cv: float, cells: int) -> float:
    """SD between independent runs of a CV read from ``cells`` cells (eqs. 9–11: sample SD / mean) whose masses
    are normal with coefficient of variation ``cv``: the SD of s / σ is sqrt(1 − c4²) exactly, and the sample
    mean's own scatter (relative SD cv / √n) adds O(cv²), so cv sqrt(1 − c4(n)²) (≈ cv / sqrt(2 (n − 1)) for a
    large n: 0.341 cv at five cells, a third of the CV itself)."""
    return float(cv) * math.sqrt(1.0 - c4(cells) ** 2)


def sample_cv_readings(cv: float, cells: int, shape, rng) -> np.ndarray:
    """CVs [shape] read as the study reads them (sample SD / mean) from ``cells`` normal cell masses of CV
    ``cv`` each, every reading an independent run: the Monte Carlo of :func:`cv_reading_sd`."""
    shape = tuple(np.atleast_1d(shape))
    m = 1.0 + float(cv) * rng.standard_normal(shape + (int(cells),))
    return m.std(axis=-1, ddof=1) / m.mean(axis=-1)


@dataclass(frozen=True)
class CVSplit:
    """A CVFU gap split into a flow-level and a uniformity part (module docstring); CVs in %."""

    sim_cvfu_pct: float
    real_cvfu_pct: float
    sim_cell_mass_g: float
    real_cell_mass_g: float
    sim_counting_pct: float
    real_counting_pct: float
    sim_uniformity_pct: float
    """The simulation's CVFU beyond counting, sqrt(max(CVFU² − CV_count², 0))."""
    real_uniformity_pct: float
    sim_at_real_mass_pct: float
    """The simulated CVFU carried to the measured cell mass."""
    gap_pct: float
    flow_level_pct: float
    uniformity_pct: float

    def as_dict(self) -> dict:
        return asdict(self)


def cv_split(sim_cvfu_pct: float, real_cvfu_pct: float, sim_cell_mass_g: float, real_cell_mass_g: float,
             sizes=None, density: float | None = None) -> CVSplit:
    """Split CVFU_sim − CVFU_real [% points] into the part the cell masses' counting noise accounts for and
    the part the device's evenness does (module docstring). Cell masses [g] > 0."""
    for name, v in (("sim_cell_mass_g", sim_cell_mass_g), ("real_cell_mass_g", real_cell_mass_g)):
        check_range(name, v, 0.0, None, lo_open=True)
    for name, v in (("sim_cvfu_pct", sim_cvfu_pct), ("real_cvfu_pct", real_cvfu_pct)):
        if not (math.isfinite(v) and v >= 0.0):
            raise ParameterError(name, v, "a finite CVFU >= 0 %")
    c_sim = 100.0 * counting_cv(sim_cell_mass_g, sizes, density)
    c_real = 100.0 * counting_cv(real_cell_mass_g, sizes, density)
    u_sim = math.sqrt(max(sim_cvfu_pct**2 - c_sim**2, 0.0))
    u_real = math.sqrt(max(real_cvfu_pct**2 - c_real**2, 0.0))
    carried = math.sqrt(u_sim**2 + c_real**2)
    return CVSplit(float(sim_cvfu_pct), float(real_cvfu_pct), float(sim_cell_mass_g), float(real_cell_mass_g),
                   c_sim, c_real, u_sim, u_real, carried, sim_cvfu_pct - real_cvfu_pct, sim_cvfu_pct - carried,
                   carried - real_cvfu_pct)
