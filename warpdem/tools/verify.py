"""Verification against closed-form solutions (``warpdem verify``).

Each case builds a tiny scene, runs it and compares a simulated quantity with theory. The same functions are
called by the test suite (tests/test_verification.py) and by the CLI, so what CI checks is what users run.

Cases (Chung & Ooi 2011, Granular Matter 13, 643, "Benchmark tests for verifying DEM codes"):
- ``hertz_sphere_sphere``: test 1, elastic normal impact of two identical glass spheres (R 10 mm, ±10 m/s,
  E 48 GPa, ν 0.2, 2800 kg/m³): maximum overlap, maximum force and contact duration against Hertz theory.
- ``hertz_sphere_plane``: test 2, elastic normal impact of a sphere on a plane (aluminium oxide sphere on an
  aluminium alloy wall, 0.2 m/s).
- ``restitution_sweep``: test 3, normal impacts with e = 0.1 … 0.95: rebound over impact speed equals e.
- ``oblique_sliding``: test 4, oblique impacts in the gross-sliding regime: rebound spin 5 μ (1 + e) v_n / (2 R)
  and rebound tangential speed v_t − μ (1 + e) v_n.
- ``spin_sliding``: tests 6/8, normal impact of a spinning sphere: spin change 5 μ (1+e) v_n / (2 R), tangential
  speed gained μ (1 + e) v_n.
- ``oblique_sphere_sphere``: test 7, two identical spheres in an oblique sliding impact.
- ``rolling_standard``: a sphere rolling on a plane with the EDEM standard model decelerates at (5/7) μ_r g.
- ``rolling_none``: without a rolling law the same sphere keeps its speed (μ_r given, no deceleration).
- ``rolling_epsd_slope``: with EPSD a sphere on a slope with tan α < μ_r stays at rest (drift < 1e-6 m in 1 s);
  with tan α > μ_r it rolls away.
- ``momentum_energy``: a two-particle oblique impact conserves linear momentum; mechanical energy (kinetic +
  Hertz elastic) never grows.
- ``linear_spring_dashpot``: normal impacts (sphere–plane, sphere–sphere) under the linear spring–dashpot law:
  contact duration π / sqrt(k/m* − (c/2m*)²) and restitution exp(−ζπ / sqrt(1 − ζ²)) (a damped oscillator).
- ``cohesion_sjkr``: a sphere at rest on a plane with simplified-JKR cohesion sinks to the overlap where the
  Hertz force balances weight plus cohesion, 4/3 E* sqrt(R) δ^1.5 = m g + k π (2 R δ − δ²).

:data:`LAW_CASES` names the cases of every law of the registry (:data:`warpdem.kernels.contact_law.LAWS`); a
law without one stops the import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.contact_model import ContactModel
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver
from warpdem.kernels.contact_law import LAWS, CohesionLaw, NormalLaw, RollingLaw, TangentialLaw, check_registry
from warpdem.scenes.materials import FERTILIZER as FERTILIZER_NAME, MATERIALS, PAIRS

E_STAR = ContactModel.effective_youngs_modulus

HERTZ_TIME_FACTOR = 2.0 * math.gamma(1.4) * math.sqrt(math.pi) / math.gamma(0.9)  # t_c = factor · δ_max / v


CHECKS = ("relative", "absolute", "above")
"""How a case's quantity is judged: relative error |sim − ref| / |ref| ≤ tolerance, absolute error
|sim − ref| ≤ tolerance, or an inequality sim > ref (``reference`` is then the bound; no error, no tolerance)."""


@dataclass
class CaseResult:
    case: str
    quantity: str
    simulated: float
    reference: float
    rel_error: float
    """The error the check uses: relative or absolute per ``check`` (0 for an inequality)."""
    tolerance: float
    passed: bool
    check: str = "relative"
    """One of :data:`CHECKS`."""

    def describe(self) -> str:
        """The check in words: ``sim 0.421 ref 0.42 rel. error 2.4e-03 (tol 0.01)``, or ``sim 0.0123 > 0.001``."""
        if self.check == "above":
            return f"sim {self.simulated:<12.6g} > {self.reference:<12.6g} required"
        kind = "rel. error" if self.check == "relative" else "abs. error"
        return (f"sim {self.simulated:<12.6g} ref {self.reference:<12.6g} {kind} {self.rel_error:.2e} "
                f"(tol {self.tolerance:g})")


def _result(case, quantity, simulated, reference, tolerance, absolute=False) -> CaseResult:
    simulated, reference = float(simulated), float(reference)
    err = abs(simulated - reference) if absolute else abs(simulated - reference) / max(abs(reference), 1e-300)
    return CaseResult(case, quantity, simulated, reference, err, tolerance, bool(err <= tolerance),
                      "absolute" if absolute else "relative")


def _above(case, quantity, simulated, bound) -> CaseResult:
    """An inequality check: ``simulated`` > ``bound``."""
    simulated = float(simulated)
    return CaseResult(case, quantity, simulated, float(bound), 0.0, 0.0, bool(simulated > bound), "above")


GLASS = Material("glass", poisson_ratio=0.2, density=2800.0, youngs_modulus=4.8e10)
ALUMINA = Material("alumina", poisson_ratio=0.23, density=4000.0, youngs_modulus=3.8e11)
AL_ALLOY = Material("al_alloy", poisson_ratio=0.33, density=2700.0, youngs_modulus=7.0e10)
FERTILIZER = MATERIALS[FERTILIZER_NAME]  # Table 13
TABLE13_FERTILIZER_PAIR = PAIRS[(FERTILIZER_NAME, FERTILIZER_NAME)]  # (restitution, μ_s, μ_r)


def _builder(materials, gravity=(0.0, 0.0, 0.0), world_count=1) -> ModelBuilder:
    b = ModelBuilder(world_count)
    for m in materials:
        b.add_material(m)
    b.gravity = gravity
    return b


def _hertz(m_eff, r_eff, e_eff, v):
    d = (15.0 * m_eff * v * v / (16.0 * e_eff * math.sqrt(r_eff))) ** 0.4
    f = 4.0 / 3.0 * e_eff * math.sqrt(r_eff) * d**1.5
    return d, f, HERTZ_TIME_FACTOR * d / v


def _impact(solver, overlap_fn, max_steps):
    """Step until the contact ends; returns (max overlap, max |force| on particle 0, duration [s]) with the
    contact's start and end interpolated between steps."""
    dt = solver.dt
    prev = overlap_fn()
    t_start = t_end = None
    d_max = f_max = 0.0
    for k in range(max_steps):
        solver.step()
        d = overlap_fn()
        f_max = max(f_max, float(np.linalg.norm(solver.state.particle_force.numpy()[0])))
        d_max = max(d_max, d)
        if t_start is None and d > 0.0 >= prev:
            t_start = (k + prev / (prev - d)) * dt if prev != d else k * dt
        if t_start is not None and d <= 0.0 < prev:
            t_end = (k + prev / (prev - d)) * dt
            break
        prev = d
    if t_start is None or t_end is None:
        raise RuntimeError("verification impact did not complete; increase max_steps")
    return d_max, f_max, t_end - t_start


def hertz_sphere_sphere(device=None) -> list[CaseResult]:
    r, v = 0.01, 10.0
    b = _builder([GLASS])
    b.set_pair("glass", "glass", restitution=1.0, sliding_friction=0.0, rolling_friction=0.0)
    b.add_particle((-r - 1e-5, 0, 0), r, "glass", velocity=(v, 0, 0))
    b.add_particle((r + 1e-5, 0, 0), r, "glass", velocity=(-v, 0, 0))
    model, state = b.finalize(device, rolling_model="none")
    m = GLASS.density * 4 / 3 * math.pi * r**3
    e_eff = E_STAR(GLASS, GLASS)
    d_ref, f_ref, t_ref = _hertz(m / 2, r / 2, e_eff, 2 * v)
    solver = Solver(model, state, dt=t_ref / 400)

    def overlap():
        q = state.particle_q.numpy()
        return 2 * r - float(np.linalg.norm(q[1] - q[0]))

    d, f, t = _impact(solver, overlap, 2000)
    name = "hertz_sphere_sphere"
    return [_result(name, "max_overlap_m", d, d_ref, 0.01), _result(name, "max_force_N", f, f_ref, 0.01),
            _result(name, "contact_duration_s", t, t_ref, 0.01)]


def _sphere_on_plane(sphere, wall, r, velocity, omega, e, mu, mu_r=0.0, rolling="none", device=None, gravity=(0, 0, 0),
                     contact_model=None):
    b = _builder([sphere] if sphere.name == wall.name else [sphere, wall], gravity)
    b.set_pair(sphere.name, wall.name, restitution=e, sliding_friction=mu, rolling_friction=mu_r)
    if sphere.name != wall.name:
        b.set_pair(sphere.name, sphere.name, restitution=e, sliding_friction=mu, rolling_friction=mu_r)
    b.add_plane((0, 0, 0), (0, 0, 1), wall.name)
    b.add_particle((0, 0, r + 1e-6), r, sphere.name, velocity=velocity, angular_velocity=omega)
    if contact_model is not None:
        return b.finalize(device, contact_model=contact_model)
    return b.finalize(device, rolling_model=rolling)


def hertz_sphere_plane(device=None) -> list[CaseResult]:
    r, v = 0.1, 0.2
    model, state = _sphere_on_plane(ALUMINA, AL_ALLOY, r, (0, 0, -v), (0, 0, 0), 1.0, 0.0, device=device)
    m = ALUMINA.density * 4 / 3 * math.pi * r**3
    d_ref, f_ref, t_ref = _hertz(m, r, E_STAR(ALUMINA, AL_ALLOY), v)
    solver = Solver(model, state, dt=t_ref / 400)
    d, f, t = _impact(solver, lambda: r - float(state.particle_q.numpy()[0, 2]), 4000)
    name = "hertz_sphere_plane"
    return [_result(name, "max_overlap_m", d, d_ref, 0.01), _result(name, "max_force_N", f, f_ref, 0.01),
            _result(name, "contact_duration_s", t, t_ref, 0.01)]


def _bounce(model, state, steps_per_contact=200):
    """Run one sphere–plane impact; return the particle's velocity and spin after it (contact ended)."""
    mat = model.materials.materials
    r = float(model.particle_radius.numpy()[0])
    m = float(model.particle_mass.numpy()[0])
    v_n = abs(float(state.particle_qd.numpy()[0, 2]))
    e_eff = E_STAR(mat[int(model.particle_material.numpy()[0])], mat[int(model.plane_material.numpy()[0])])
    _, _, t_ref = _hertz(m, r, e_eff, v_n)
    solver = Solver(model, state, dt=t_ref / steps_per_contact)
    _impact(solver, lambda: r - float(state.particle_q.numpy()[0, 2]), 40 * steps_per_contact)
    return state.particle_qd.numpy()[0], state.particle_omega.numpy()[0]


def restitution_sweep(device=None) -> list[CaseResult]:
    out = []
    for e in (0.1, 0.3, 0.5, 0.7, 0.9, 0.95):
        model, state = _sphere_on_plane(GLASS, GLASS, 0.01, (0, 0, -1.0), (0, 0, 0), e, 0.0, device=device)
        v, _ = _bounce(model, state)
        out.append(_result("restitution_sweep", f"restitution_e{e:g}", v[2] / 1.0, e, 0.01))
    return out


def oblique_sliding(device=None) -> list[CaseResult]:
    r, v_n, e, mu = 0.01, 1.0, 0.5, 0.3
    out = []
    for ratio in (2.0, 3.0, 5.0):  # tan of the incidence angle, all beyond (7/2) μ (1+e) = 1.575
        v_t = ratio * v_n
        model, state = _sphere_on_plane(AL_ALLOY, AL_ALLOY, r, (v_t, 0, -v_n), (0, 0, 0), e, mu, device=device)
        v, w = _bounce(model, state)
        spin_ref = 5 * mu * (1 + e) * v_n / (2 * r)
        out.append(_result("oblique_sliding", f"rebound_spin_tan{ratio:g}", w[1], spin_ref, 0.02))
        out.append(_result("oblique_sliding", f"rebound_vt_tan{ratio:g}", v[0], v_t - mu * (1 + e) * v_n, 0.02))
    return out


def spin_sliding(device=None) -> list[CaseResult]:
    r, v_n, e, mu = 0.01, 1.0, 0.5, 0.3
    w0 = 10 * (7 / 2) * mu * (1 + e) * v_n / r  # contact point keeps sliding through the impact
    model, state = _sphere_on_plane(AL_ALLOY, AL_ALLOY, r, (0, 0, -v_n), (0, w0, 0), e, mu, device=device)
    v, w = _bounce(model, state)
    # the contact point moves at ω × (−R ẑ) = −ω_y R x̂, so friction pushes +x and slows the spin
    return [_result("spin_sliding", "spin_change", w0 - w[1], 5 * mu * (1 + e) * v_n / (2 * r), 0.02),
            _result("spin_sliding", "tangential_speed", v[0], mu * (1 + e) * v_n, 0.02)]


def oblique_sphere_sphere(device=None) -> list[CaseResult]:
    # v_t / v_n = 2 > (7/2) μ (1+e) keeps the contact sliding; a small v_t keeps the contact normal from
    # turning much during the impact (the closed form assumes a fixed normal)
    r, v_n, v_t, e, mu = 0.01, 0.5, 1.0, 0.5, 0.3
    b = _builder([AL_ALLOY])
    b.set_pair("al_alloy", "al_alloy", restitution=e, sliding_friction=mu, rolling_friction=0.0)
    b.add_particle((0, 0, -r - 1e-6), r, "al_alloy", velocity=(v_t, 0, v_n))
    b.add_particle((0, 0, r + 1e-6), r, "al_alloy", velocity=(-v_t, 0, -v_n))
    model, state = b.finalize(device, rolling_model="none")
    m = AL_ALLOY.density * 4 / 3 * math.pi * r**3
    _, _, t_ref = _hertz(m / 2, r / 2, E_STAR(AL_ALLOY, AL_ALLOY), 2 * v_n)
    solver = Solver(model, state, dt=t_ref / 200)

    def overlap():
        q = state.particle_q.numpy()
        return 2 * r - float(np.linalg.norm(q[1] - q[0]))

    _impact(solver, overlap, 8000)
    v = state.particle_qd.numpy()
    w = state.particle_omega.numpy()
    # impulse J_t = μ (1+e) m* (2 v_n) with m* = m/2 → Δω = J_t R / (2/5 m R²), Δv_t = J_t / m
    spin_ref = 2.5 * mu * (1 + e) * v_n / r
    return [_result("oblique_sphere_sphere", "rebound_spin", abs(w[0, 1]), spin_ref, 0.02),
            _result("oblique_sphere_sphere", "rebound_vt", v[0, 0], v_t - mu * (1 + e) * v_n, 0.02),
            # both spheres turn the same way (like meshing gears), by the same amount
            _result("oblique_sphere_sphere", "spin_symmetry", w[0, 1] - w[1, 1], 0.0, 1e-4 * spin_ref, True)]


def linear_spring_dashpot(device=None) -> list[CaseResult]:
    """Normal impacts under the linear spring–dashpot law, a damped oscillator m* δ'' = −k δ − c δ' with
    c = 2 ζ sqrt(k m*): the contact lasts t_c = π / sqrt(k/m* − (c/2m*)²) and the rebound speed over the impact
    speed is exp(−ζπ / sqrt(1 − ζ²)), for the ζ the model stored. Sphere on a plane (m* = m) at e = 0.3, and two
    spheres of unequal size (m* = m₁m₂/(m₁+m₂)) at e = 0.8."""
    k = 2.0e5  # N/m
    out = []
    cases = (("plane", (0.01,), 0.3), ("sphere_sphere", (0.01, 0.006), 0.8))
    for kind, radii, e in cases:
        contact = ContactModel(normal="linear", normal_stiffness=k, rolling="none")
        if kind == "plane":
            model, state = _sphere_on_plane(GLASS, GLASS, radii[0], (0, 0, -1.0), (0, 0, 0), e, 0.0, device=device,
                                            contact_model=contact)
        else:
            b = _builder([GLASS])
            b.set_pair("glass", "glass", restitution=e, sliding_friction=0.0, rolling_friction=0.0)
            b.add_particle((-radii[0] - 1e-6, 0, 0), radii[0], "glass", velocity=(0.5, 0, 0))
            b.add_particle((radii[1] + 1e-6, 0, 0), radii[1], "glass", velocity=(-0.5, 0, 0))
            model, state = b.finalize(device, contact_model=contact)
        mass = model.particle_mass.numpy().astype(float)
        m_eff = mass[0] if kind == "plane" else mass[0] * mass[1] / (mass[0] + mass[1])
        zeta = float(model.pair_damping.numpy()[0])
        c = 2.0 * zeta * math.sqrt(k * m_eff)
        t_ref = math.pi / math.sqrt(k / m_eff - (c / (2.0 * m_eff)) ** 2)
        solver = Solver(model, state, dt=t_ref / 400)
        if kind == "plane":
            def overlap():
                return radii[0] - float(state.particle_q.numpy()[0, 2])

            def approach_speed():
                return -float(state.particle_qd.numpy()[0, 2])
        else:
            def overlap():
                q = state.particle_q.numpy()
                return radii[0] + radii[1] - float(np.linalg.norm(q[1] - q[0]))

            def approach_speed():
                v = state.particle_qd.numpy()
                return float(v[0, 0] - v[1, 0])
        v0 = approach_speed()
        _, _, t = _impact(solver, overlap, 4000)
        name = "linear_spring_dashpot"
        out.append(_result(name, f"{kind}_contact_duration_s", t, t_ref, 0.01))
        out.append(_result(name, f"{kind}_restitution_e{e:g}", -approach_speed() / v0,
                           math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta)), 0.01))
    out.append(_linear_tangential_period(k, device))
    return out


def _linear_tangential_period(k: float, device) -> CaseResult:
    """The tangential spring of the linear law: a sphere resting on a plane (k δ = m g, no damping, μ_s large)
    whose contact point is set moving sticks and oscillates, ξ(t) ∝ sin(ω t), with ω = sqrt(k_t / m_t),
    k_t = (4 G*/E*) k = 2(1 − ν)/(2 − ν) k for like materials and m_t = 2m/7 the mass of a free solid sphere's
    contact point (1/m_t = 1/m + R²/I)."""
    r, g = 0.01, 9.81
    m = GLASS.density * 4 / 3 * math.pi * r**3
    contact = ContactModel(normal="linear", normal_stiffness=k, rolling="none")
    b = _builder([GLASS], gravity=(0, 0, -g))
    b.set_pair("glass", "glass", restitution=1.0, sliding_friction=10.0, rolling_friction=0.0)
    b.add_plane((0, 0, 0), (0, 0, 1), "glass")
    b.add_particle((0, 0, r - m * g / k), r, "glass", velocity=(0.01, 0, 0))
    model, state = b.finalize(device, contact_model=contact)
    nu = GLASS.poisson_ratio
    k_t = 2.0 * (1.0 - nu) / (2.0 - nu) * k  # 4 G*/E* of like materials
    period = 2.0 * math.pi * math.sqrt(2.0 * m / 7.0 / k_t)
    solver = Solver(model, state, dt=period / 400)
    crossings = []
    prev = 0.0
    for step in range(1, 1200):
        solver.step()
        xi = float(state.wall_tangential_spring.numpy()[0, 0])
        if step > 1 and (xi > 0.0) != (prev > 0.0):
            crossings.append((step - 1 + prev / (prev - xi)) * solver.dt)
        prev = xi
    if len(crossings) < 3:
        raise RuntimeError("verification oscillation did not complete two half periods; increase the steps")
    return _result("linear_spring_dashpot", "tangential_period_s", crossings[2] - crossings[0], period, 0.01)


def _resting_overlap(material_a, material_b, r, g):
    m = material_a.density * 4 / 3 * math.pi * r**3
    return (m * g / (4 / 3 * E_STAR(material_a, material_b) * math.sqrt(r))) ** (2 / 3)


def _rolling_deceleration(rolling: str, mu_r: float, device) -> float:
    """Deceleration [m/s²] of a fertilizer sphere rolling (no slip) on a plane at 0.5 m/s under ``rolling``."""
    r, g, v0 = 2.145e-3, 9.81, 0.5
    b = _builder([FERTILIZER], gravity=(0, 0, -g))
    b.set_pair("fertilizer", "fertilizer", restitution=TABLE13_FERTILIZER_PAIR[0], sliding_friction=0.5,
               rolling_friction=mu_r)
    b.add_plane((0, 0, 0), (0, 0, 1), "fertilizer")
    z = r - _resting_overlap(FERTILIZER, FERTILIZER, r, g)
    b.add_particle((0, 0, z), r, "fertilizer", velocity=(v0, 0, 0), angular_velocity=(0, v0 / r, 0))
    model, state = b.finalize(device, rolling_model=rolling)
    solver = Solver(model, state)
    times, speeds = [], []
    for _ in range(30):
        solver.run(0.01)
        times.append(state.time)
        speeds.append(float(state.particle_qd.numpy()[0, 0]))
    return -float(np.polyfit(times[2:], speeds[2:], 1)[0])


def rolling_standard(device=None) -> list[CaseResult]:
    mu_r, g = 0.1, 9.81
    return [_result("rolling_standard", "deceleration_m_s2", _rolling_deceleration("standard", mu_r, device),
                    5 / 7 * mu_r * g, 0.01)]


def rolling_none(device=None) -> list[CaseResult]:
    # the standard law would decelerate this sphere at 5/7 μ_r g = 0.70 m/s²
    return [_result("rolling_none", "deceleration_m_s2", _rolling_deceleration("none", 0.1, device), 0.0, 1e-3,
                    absolute=True)]


def _slope_drift(tan_alpha, mu_r, device, settle=0.2, hold=1.0):
    r, g = 2.145e-3, 9.81
    alpha = math.atan(tan_alpha)
    normal = np.array([math.sin(alpha), 0.0, math.cos(alpha)])
    b = _builder([FERTILIZER], gravity=(0, 0, -g))
    e, mu_s, _ = TABLE13_FERTILIZER_PAIR
    b.set_pair("fertilizer", "fertilizer", restitution=e, sliding_friction=mu_s, rolling_friction=mu_r)
    b.add_plane((0, 0, 0), normal, "fertilizer")
    d = _resting_overlap(FERTILIZER, FERTILIZER, r, g * math.cos(alpha))
    b.add_particle(normal * (r - d), r, "fertilizer")
    model, state = b.finalize(device, rolling_model="epsd")
    solver = Solver(model, state)
    solver.run(settle)
    x0 = state.particle_q.numpy()[0].copy()
    solver.run(hold)
    return float(np.linalg.norm(state.particle_q.numpy()[0] - x0))


def rolling_epsd_slope(device=None) -> list[CaseResult]:
    mu_r = TABLE13_FERTILIZER_PAIR[2]
    held = _slope_drift(0.5 * mu_r, mu_r, device)
    rolls = _slope_drift(2.0 * mu_r, mu_r, device, settle=0.05, hold=0.1)
    return [_result("rolling_epsd_slope", "drift_m_tan_below_mu_r", held, 0.0, 1e-6, absolute=True),
            _above("rolling_epsd_slope", "drift_m_tan_above_mu_r", rolls, 1e-3)]


def cohesion_sjkr(device=None) -> list[CaseResult]:
    """A fertilizer sphere at rest on a fertilizer plane with cohesion energy density k: the simplified JKR law
    pulls with k times the area of the circle the undeformed sphere cuts from the plane, π (2 R δ − δ²), so the
    sphere sinks until the Hertz force 4/3 E* sqrt(R) δ^1.5 carries its weight and that pull. Started at the
    cohesionless rest overlap, strongly damped (e = 0.1), read after 50 ms (≈ 50 oscillation periods). The plane
    lies at z = −R so that the centre rests near the origin, where float32 resolves the 0.5 μm overlap (at z ≈ R
    the position moves in steps of 2e-10 m: the sphere cannot settle and a residual velocity's damping force
    carries 1 % of the weight)."""
    from scipy.optimize import brentq

    r, g, k = 2.145e-3, 9.81, 1.0e5
    m = FERTILIZER.density * 4 / 3 * math.pi * r**3
    b = _builder([FERTILIZER], gravity=(0, 0, -g))
    b.set_pair("fertilizer", "fertilizer", restitution=0.1, sliding_friction=0.5, rolling_friction=0.0,
               cohesion_energy_density=k)
    b.add_plane((0, 0, -r), (0, 0, 1), "fertilizer")
    b.add_particle((0, 0, -_resting_overlap(FERTILIZER, FERTILIZER, r, g)), r, "fertilizer")
    model, state = b.finalize(device, rolling_model="none")
    Solver(model, state).run(0.05)
    hertz = 4 / 3 * E_STAR(FERTILIZER, FERTILIZER) * math.sqrt(r)
    reference = brentq(lambda d: hertz * d**1.5 - k * math.pi * (2 * r * d - d * d) - m * g, 1e-12, 0.1 * r,
                       xtol=1e-16)
    overlap = -float(state.particle_q.numpy()[0, 2])
    cohesionless = _resting_overlap(FERTILIZER, FERTILIZER, r, g)
    # the pull matters: the sphere sits 1.68 times deeper than without cohesion
    return [_result("cohesion_sjkr", "rest_overlap_m", overlap, reference, 2e-3),
            _above("cohesion_sjkr", "overlap_over_cohesionless", overlap / cohesionless, 1.5)]


def momentum_energy(device=None) -> list[CaseResult]:
    b = _builder([GLASS, AL_ALLOY])
    b.set_pair("glass", "glass", restitution=0.6, sliding_friction=0.4, rolling_friction=0.05)
    b.set_pair("al_alloy", "al_alloy", restitution=0.6, sliding_friction=0.4, rolling_friction=0.05)
    b.set_pair("glass", "al_alloy", restitution=0.6, sliding_friction=0.4, rolling_friction=0.05)
    b.add_particle((0.0, 0.0, 0.0), 0.01, "glass", velocity=(1.0, 0.2, 0.0), angular_velocity=(0, 0, 30))
    b.add_particle((0.0168, 0.004, 0.001), 0.006, "al_alloy", velocity=(-1.5, 0.0, 0.1))
    model, state = b.finalize(device, rolling_model="epsd")
    m = model.particle_mass.numpy()
    r = model.particle_radius.numpy()
    inertia = 0.4 * m * r**2
    e_eff = E_STAR(GLASS, AL_ALLOY)
    r_eff = r[0] * r[1] / (r[0] + r[1])

    def momentum():
        return (m[:, None] * state.particle_qd.numpy()).sum(axis=0)

    def energy():
        v = state.particle_qd.numpy()
        w = state.particle_omega.numpy()
        q = state.particle_q.numpy()
        d = max(r[0] + r[1] - float(np.linalg.norm(q[1] - q[0])), 0.0)
        elastic = 8.0 / 15.0 * e_eff * math.sqrt(r_eff) * d**2.5
        return 0.5 * float((m * (v**2).sum(1)).sum() + (inertia * (w**2).sum(1)).sum()) + elastic

    p0 = momentum()
    e0 = energy()
    solver = Solver(model, state, dt=2e-7)
    worst_growth = 0.0
    prev = e0
    for _ in range(600):
        solver.step(10)
        e = energy()
        worst_growth = max(worst_growth, (e - prev) / e0)
        prev = e
    p1 = momentum()
    dp = float(np.linalg.norm(p1 - p0) / np.linalg.norm(p0))
    return [_result("momentum_energy", "momentum_rel_change", dp, 0.0, 1e-6, absolute=True),
            _above("momentum_energy", "energy_dissipated_fraction", (e0 - energy()) / e0, 0.01),
            _result("momentum_energy", "max_energy_growth_fraction", max(worst_growth, 0.0), 0.0, 1e-4, True)]


CASES = {
    "hertz_sphere_sphere": hertz_sphere_sphere,
    "hertz_sphere_plane": hertz_sphere_plane,
    "restitution_sweep": restitution_sweep,
    "oblique_sliding": oblique_sliding,
    "spin_sliding": spin_sliding,
    "oblique_sphere_sphere": oblique_sphere_sphere,
    "rolling_standard": rolling_standard,
    "rolling_none": rolling_none,
    "rolling_epsd_slope": rolling_epsd_slope,
    "momentum_energy": momentum_energy,
    "linear_spring_dashpot": linear_spring_dashpot,
    "cohesion_sjkr": cohesion_sjkr,
}

LAW_CASES = {
    NormalLaw: {NormalLaw.HERTZ: ("hertz_sphere_sphere", "hertz_sphere_plane", "restitution_sweep"),
                NormalLaw.LINEAR: ("linear_spring_dashpot",)},
    CohesionLaw: {CohesionLaw.SJKR: ("cohesion_sjkr",)},
    TangentialLaw: {TangentialLaw.MINDLIN: ("oblique_sliding", "spin_sliding", "oblique_sphere_sphere"),
                    TangentialLaw.LINEAR: ("linear_spring_dashpot",)},
    RollingLaw: {RollingLaw.NONE: ("rolling_none",), RollingLaw.STANDARD: ("rolling_standard",),
                 RollingLaw.EPSD: ("rolling_epsd_slope",)},
}
"""The closed-form cases of every law: its kind's enum → {member: names in :data:`CASES`}."""
for _kind in LAWS:
    check_registry(_kind, LAW_CASES.get(_kind, {}), "the closed-form cases (LAW_CASES)")


def run_cases(device=None, names=None) -> list[CaseResult]:
    out = []
    for name in names or CASES:
        out += CASES[name](device)
    return out
