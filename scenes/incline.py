"""Inclined-plane rolling test: a fertilizer particle rolls down a 30° plate onto a horizontal plate of the same
material; the rolling distance on the horizontal plate calibrates the rolling friction μr (paper Fig. 9, Tables
2–5).

    warpdem run incline --set material=PC --set rolling_friction=0.15 --out runs/incline
    warpdem calibrate rigs --rigs incline --preset small     # μr sweep and inversion of Table 2

Rig quantities and their source (paper, "Rolling friction coefficients", Fig. 9, Tables 2–5):

- two plates of the same material (PA, PC or PLA), one horizontal, one at 30° (text; ``incline_deg``);
- released "from a position 100 mm above the horizontal plate", at rest (text; ``release_height_mm``, read as
  ``release_reading`` says, below);
- the rolling distance on the horizontal plate, mean of 5 repeats (Table 2: PA 212.09, PC 244.09, PLA 230.36 mm,
  shipped in ``scenes/data``); EDEM: μr swept over 0.1–0.2 (Table 3), 5 repeats each, a straight line fitted
  (Table 4), Table 2 substituted (Table 5: 0.156, 0.154, 0.157);
- not in the study, our choices: the granule is a sphere of the equivalent diameter 4.29 mm (the study's EDEM
  granule was a 3-D scan); Table 13's fertilizer–plate μs and e (the study calibrated μs only later, by the
  repose tests, so its rolling-test simulations ran at a μs the paper does not give); the corner is the sharp
  valley where the two planes meet (the incline's lower edge lies on the horizontal plate); the distance is
  read from the foot (the valley line) to the centre at rest — the landing point is R tan 15° = 0.57 mm further,
  0.2 % of the distance.

Readings of "100 mm above the horizontal plate" (``release_reading``): ``lowest_point`` — the granule's lowest
point is h above the plate (the default); ``centre`` — its centre is; ``along_incline`` — its contact point is h
from the foot along the incline (a 50 mm height). No reading, and no release height, reproduces Table 2 for all
three materials, and the reason is in the study's tables themselves: Table 5's μr agree within 2 % while Table 2's
distances differ by 15 % (PC / PA 1.151), and a rolling sphere's distance depends on μr, the release and (weakly)
e alone. With Table 13's μs the materials differ by how much they slide (all three slide down: a 30° roll needs
μs ≥ (2/7) tan 30° + (5/7) μr = 0.276), in the opposite order (PLA shortest). ``lowest_point`` and
``along_incline`` bracket Table 2 without deciding between them; we keep ``lowest_point``, the literal one (a
position "above the horizontal plate" is a height). What remains is physics, not a reading: the study's granule
arrives on the plate with less energy than a sphere with its μr (the scanned shape and the corner are the
candidates), and the materials' spread of Table 2. The distances of each reading, the study's inversion and the
release heights that would give Table 2 (``warpdem calibrate rigs --preset small``) are in the README's
"Calibration rigs" and in ``calibration/records/README.md``.

PLA: μs = 0.173 is below what rolling needs, so the granule slides down the incline and onto the plate; once
μr ≥ μs friction cannot spin it up against the rolling torque and it slides to rest at μs g whatever μr is. The
distance therefore stops falling as μr grows, above Table 2's 230.36 mm: no μr reproduces it, and the μr sweep
of 0.10–0.20 is not monotonic. The study's 0.157 therefore implies that its granule did not slide like this:
its rolling-test simulations ran at a higher μs than Table 13's 0.173 (μs was calibrated after them), and with
less energy on the plate.

Geometry: both plates are analytic planes of ``material``: the horizontal plate z = 0 and the incline through
the foot line x = 0, rising towards −x. The infinite incline plane continues below z = 0 for x > 0, where a
particle on the horizontal plate never reaches it, so the two planes form exactly the valley of the rig. One
particle per world, so a μr sweep (and all three materials and readings) is one batch. The rolling distance
is measured from the foot of the incline along +x to the particle's centre where it stops
(:func:`warpdem.scenes.measure.rolling_distance`).

Rolling model: EDEM's standard model (constant directional torque) by default, as the study used EDEM's default
rolling friction; ``rolling_model=epsd`` or ``none`` can be chosen (one model for every world of a batch).

A sphere on analytic planes is deterministic: the seeds of a batch give identical distances (the study's
spread came from its scanned, non-spherical particle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint_state import HostArray, ListOf, Rows
from warpdem.engine.contact_model import ROLLING_MODELS
from warpdem.errors import ParameterError
from warpdem.scenes.diagnosis import NON_NEGATIVE, ContactHypotheses, Diagnosis, Observable, SelftestCase, Setup
from warpdem.scenes.params import ParamSet, ParamSpec, contact_specs, register_params, time_step_spec
from warpdem.scenes.readings import world_granules
from warpdem.scenes.run import advance
from warpdem.scenes.scene import Measurement, Scene, SceneOutputs, Simulation
from warpdem.scenes.materials import (EQUIVALENT_DIAMETER, FERTILIZER, MACHINE_MATERIALS, MATERIAL_NAMES,
                                      add_paper_materials, pair_defaults)
from warpdem.scenes.measure import rolling_distance
from warpdem.engine.solver import Solver

NAME = "incline"
"""The scene's name (its key in :data:`warpdem.scenes.scene.SCENES`)."""
G = 9.81
RELEASE_READINGS = ("lowest_point", "centre", "along_incline")
"""Readings of the study's "released from a position 100 mm above the horizontal plate" (see the module docstring)."""

PARAMS = register_params(ParamSet(NAME, (
    # main pair: fertilizer against both plates; unset (auto) = Table 13 for the chosen material
    *contact_specs(MATERIAL_NAMES, "PA", None, None, None),
    ParamSpec("incline_deg", 30.0, "deg", lo=1.0, hi=80.0, help="angle of the inclined plate to the horizontal"),
    ParamSpec("release_height_mm", 100.0, "mm", lo=1.0, hi=2000.0,
              help="where the particle starts, read as release_reading says (the study: 100 mm)"),
    ParamSpec("release_reading", "lowest_point", "", kind="choice", choices=RELEASE_READINGS,
              help="how release_height_mm is read: height of the particle's lowest point (or of its centre) above "
                   "the horizontal plate, or distance from the foot to the contact point along the incline"),
    ParamSpec("particle_diameter_mm", EQUIVALENT_DIAMETER * 1e3, "mm", lo=0.1, hi=100.0, help="particle diameter"),
    ParamSpec("rolling_model", "standard", "", kind="choice", choices=ROLLING_MODELS,
              help="rolling resistance law (EDEM standard = the study's default)"),
    ParamSpec("stop_speed_mm_per_s", 5.0, "mm/s", lo=0.0, lo_open=True,
              help="the particle has stopped once its speed stays below this"),
    ParamSpec("duration_s", None, "s", lo=0.0, lo_open=True,
              help="simulated time; auto = 1.25 x the closed-form stop time of the slowest world + 0.1 s"),
    time_step_spec(),
), MATERIAL_NAMES))


def rolling_distance_closed_form(release_height: float, radius: float, mu_r: float, mu_s: float,
                                 incline_deg: float = 30.0, g: float = G) -> dict[str, float]:
    """Closed-form rolling test of a sphere with the standard (constant torque τ = μr F_n R) rolling model.

    Below, speeds are per unit mass and s = R ω is the spin speed (s = v when rolling).

    Incline: the centre descends ``release_height`` h [m], path h / sin θ. The sphere rolls without slip if the
    friction it needs, (2/7) tan θ + (5/7) μr, is at most ``mu_s`` μs: then a = (5/7) g (sin θ − μr cos θ) and
    s₁ = v₁. Otherwise it slides, a = g (sin θ − μs cos θ), while ds/dt = (5/2) (μs − μr) g cos θ.
    v₁ = √(2 a h / sin θ) at the foot, reached after t₁ = v₁ / a.

    Landing (plastic, normal impulse v_n = v₁ sin θ; bounces change nothing: the normal impulse beyond gravity
    is v_n whatever they are): horizontal speed v₁ cos θ, the rolling torque takes (5/2) μr v_n of spin, and the
    friction impulse F (|F| ≤ μs v_n) changes v by F and s by −(5/2) F. If friction can make the sphere roll, it
    rolls off at v₂ = (5/7) (v₁ cos θ + (2/5) s₁ − μr v_n) (the angular momentum about the contact point, less
    the rolling-torque impulse). Otherwise it slides on, du/dt = −g (7/2 μs − 5/2 μr) for the slip u = v − s > 0,
    until it rolls (with μs ≤ μr friction cannot spin it up: it slides to rest at μs g, whatever μr). Then it
    decelerates at (5/7) μr g. Its centre starts R tan(θ/2) past the foot, where it
    touches both plates.

    Returns ``foot_speed`` v₁ and ``plate_speed`` (when it starts rolling on the plate) [m/s], ``distance`` [m]
    (foot to the centre at rest), ``incline_time`` t₁ and ``stop_time`` [s] from release, ``slides`` (1.0 if it
    slid down the incline). A sphere held by friction on the incline gives distance NaN; μr = 0 never stops
    (distance inf).
    """
    th = math.radians(incline_deg)
    rolls = mu_s >= 2.0 / 7.0 * math.tan(th) + 5.0 / 7.0 * mu_r
    a = 5.0 / 7.0 * g * (math.sin(th) - mu_r * math.cos(th)) if rolls else g * (math.sin(th) - mu_s * math.cos(th))
    if a <= 0.0:
        return dict(foot_speed=0.0, plate_speed=0.0, distance=math.nan, incline_time=math.inf,
                    stop_time=math.inf, slides=0.0)
    v1 = math.sqrt(2.0 * a * release_height / math.sin(th))
    t1 = v1 / a
    spin = v1 if rolls else max(0.0, 2.5 * (mu_s - mu_r) * g * math.cos(th)) * t1
    # landing
    vn, v = v1 * math.sin(th), v1 * math.cos(th)
    need = (spin - v - 2.5 * mu_r * vn) / 3.5  # friction impulse that makes it roll
    friction = max(-mu_s * vn, min(mu_s * vn, need))
    v, spin = v + friction, max(0.0, spin - 2.5 * friction - 2.5 * mu_r * vn)  # the torque never reverses spin
    # sliding on the plate until it rolls
    x, t = radius * math.tan(th / 2.0), t1
    slip = v - spin
    if abs(slip) > 1e-12 * max(v1, 1e-30):
        sign = 1.0 if slip > 0.0 else -1.0
        if sign > 0.0 and mu_s <= mu_r:
            # friction cannot spin it up against the rolling torque: it slides to rest at μs g
            return dict(foot_speed=v1, plate_speed=0.0, distance=x + v * v / (2.0 * mu_s * g), incline_time=t1,
                        stop_time=t + v / (mu_s * g), slides=float(not rolls))
        ts = abs(slip) / (g * (3.5 * mu_s - sign * 2.5 * mu_r))  # u / |du/dt|
        x += v * ts - 0.5 * sign * mu_s * g * ts * ts
        v -= sign * mu_s * g * ts
        t += ts
    v = max(v, 0.0)
    decel = 5.0 / 7.0 * mu_r * g
    out = dict(foot_speed=v1, plate_speed=v, incline_time=t1, slides=0.0 if rolls else 1.0)
    if decel <= 0.0:
        return dict(out, distance=math.inf, stop_time=math.inf)
    return dict(out, distance=x + v * v / (2.0 * decel), stop_time=t + v / decel)


def centre_descent(p) -> float:
    """How far the particle's centre descends [m] from the release to where it touches the horizontal plate
    (at the foot its centre is one radius r above it), under the world's ``release_reading`` of
    ``release_height_mm`` h: ``lowest_point`` h, ``centre`` h − r, ``along_incline`` (contact point h from the
    foot along the incline) h sin θ + r cos θ − r."""
    h = 1e-3 * p["release_height_mm"]
    r = 0.5e-3 * p["particle_diameter_mm"]
    th = math.radians(p["incline_deg"])
    descent = {"lowest_point": h, "centre": h - r,
               "along_incline": h * math.sin(th) + r * math.cos(th) - r}[p["release_reading"]]
    if descent <= 0.0:
        raise ParameterError("release_height_mm", p["release_height_mm"],
                             f"a release that puts the particle above the foot (read as {p['release_reading']})")
    return descent


def _main_pair(p, prop: str) -> float:
    """``prop`` of the main pair (fertilizer against the plates) of a world, Table 13 when unset."""
    default = pair_defaults(FERTILIZER, p["material"])[prop]
    value = p[prop] if p[prop] is not None else default
    return p.pair(FERTILIZER, p["material"], prop, value)


@dataclass
class InclineOutputs(SceneOutputs):
    """The incline test's records, one entry per hook sample: ``time`` [s], and per world the centre of its
    granule ``position`` [W, 3] m, ``velocity`` [W, 3] m/s, ``angular_velocity`` [W, 3] rad/s (:func:`warpdem.scenes.readings.world_granules`: the
    sphere, or the clump an effect replaced it with); ``closed_form`` per world
    (:func:`rolling_distance_closed_form`)."""

    closed_form: list = field(default_factory=list)
    time: list = field(default_factory=list)
    position: list = field(default_factory=list)
    velocity: list = field(default_factory=list)
    angular_velocity: list = field(default_factory=list)

    checkpoint_static = SceneOutputs.checkpoint_static + ("closed_form",)

    def checkpoint_state(self) -> dict:
        per_world = Rows(HostArray(np.float64, (len(self.closed_form), 3)))
        return {**super().checkpoint_state(), "time": ListOf(float), "position": per_world, "velocity": per_world,
                "angular_velocity": per_world}


_ROLL = ("rolling_distance_mm", "foot_speed_m_per_s", "stop_time_s")
DIAGNOSIS = Diagnosis(
    observables=(
        Observable("rolling_distance_mm", "mm", "distance rolled on the horizontal plate from the incline's foot",
                   stage="ground", bounds=(0.0, NON_NEGATIVE, "a distance")),
        Observable("lateral_offset_mm", "mm", "sideways offset of the stopped particle from the rolling line"),
        Observable("stop_time_s", "s", "time at which the particle stops", bounds=(0.0, NON_NEGATIVE, "a time")),
        Observable("foot_speed_m_per_s", "m/s", "particle speed at the foot of the incline",
                   bounds=(0.0, NON_NEGATIVE, "a speed")),
    ),
    contacts=ContactHypotheses(moves={"restitution": ("foot_speed_m_per_s",),
                                      "sliding_friction": ("foot_speed_m_per_s",),
                                      "rolling_friction": ("rolling_distance_mm", "stop_time_s")}),
    # priors: our choice — a mis-set or mis-read rig, a few tens of per cent, a few degrees; not in any paper
    setup=(
        Setup("release_height_mm", "factor", 0.7, 1.3, check_by="measure the release height above the horizontal "
              "plate (a ruler, or the video's first frame)", moves=_ROLL),
        Setup("release_reading", "choice", check_by="state which point of the granule was at the release height "
              "(its lowest point, its centre, or its contact point along the incline)", moves=_ROLL),
        Setup("incline_deg", "offset", -3.0, 3.0, check_by="measure the incline's angle (an inclinometer on the "
              "plate)", moves=_ROLL),
    ),
    selftest=SelftestCase(
        # one plate material, three release heights: a mis-set PA pair acts on every condition, held-out included
        # (conditions on three materials would leave a pair error on its own, never judged blind)
        conditions=[{"release_height_mm": 8.0}, {"release_height_mm": 14.0}, {"release_height_mm": 11.0}],
        heldout=[2], effects=["cohesion", "air_drag", "particle_shape"],
        hidden_parameters=["pair.fertilizer.PA.rolling_friction", "pair.fertilizer.PA.restitution"],
        hidden_setup=["setup.release_height_mm", "setup.incline_deg", "setup.release_reading"],
        # lattice 0.2: the six hypotheses' fine-stage points are shared between more redraws
        pairs=[("cohesion", "air_drag")], dt=1e-5, redraws=3, lattice=0.2,
        observables=("rolling_distance_mm", "stop_time_s", "foot_speed_m_per_s")),
    mechanisms=frozenset({"rolling_rest"}),
)
"""What the gap diagnosis needs of the incline test (:mod:`warpdem.scenes.diagnosis`)."""


class InclineScene(Scene):
    name = NAME
    description = "inclined-plane rolling test: rolling distance on the horizontal plate"
    params = PARAMS
    # one particle: `small` is already the study's rig (100 mm release); `tiny` releases from 10 mm for tests
    presets = {"tiny": {"release_height_mm": 10.0}, "small": {}, "paper": {}}
    headline = ("rolling_distance_mm", "stopped")
    diagnosis = DIAGNOSIS

    def build(self, worlds, seeds, device=None) -> Simulation:
        models = {p["rolling_model"] for p in worlds}
        if len(models) > 1:
            raise ParameterError("rolling_model", sorted(models), "one rolling model for every world of a batch")
        b = ModelBuilder(len(worlds))
        b.gravity = (0.0, 0.0, -G)
        geometry = []
        for w, p in enumerate(worlds):
            add_paper_materials(b, p, w, main=p["material"])
            th = math.radians(p["incline_deg"])
            normal = np.array([math.sin(th), 0.0, math.cos(th)])
            r = 0.5e-3 * p["particle_diameter_mm"]
            h = centre_descent(p)
            b.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), p["material"], world=w)
            b.add_plane((0.0, 0.0, 0.0), normal, p["material"], world=w)
            # centre at height h + r (where it touches both plates, at the foot, it is at height r), one radius
            # off the incline along its normal
            z = h + r
            x = -(z - r * normal[2]) / math.tan(th) + r * normal[0]
            b.add_particle((x, 0.0, z), r, FERTILIZER, world=w)
            geometry.append(rolling_distance_closed_form(h, r, _main_pair(p, "rolling_friction"),
                                                         _main_pair(p, "sliding_friction"), p["incline_deg"]))
        model, state = b.finalize(device, rolling_model=models.pop())
        impact = max(g["foot_speed"] for g in geometry) * 0.5 + 0.05
        dts = {p["dt"] for p in worlds}
        dt = dts.pop() if len(dts) == 1 else None
        solver = Solver(model, state, dt=dt, impact_speed=impact, force_dt=getattr(self, "force_dt", False))
        durations = {p["duration_s"] for p in worlds}
        duration = durations.pop() if len(durations) == 1 else None
        if duration is None:
            stop = max(g["stop_time"] for g in geometry)
            if not math.isfinite(stop):
                raise ParameterError("duration_s", None, "a duration > 0 s when a world never stops in closed "
                                     "form (rolling_friction 0 or rolling_model none)")
            duration = 1.25 * stop + 0.1
        sim = Simulation(model, state, solver, list(worlds), list(seeds), duration=duration, hook_interval=1e-3)
        sim.outputs = InclineOutputs(closed_form=geometry, ground_height=[0.0] * len(worlds))

        def record(s):
            granules = world_granules(s.model, s.state)
            s.outputs.time.append(s.state.time)
            s.outputs.position.append(granules.centre)
            s.outputs.velocity.append(granules.velocity)
            s.outputs.angular_velocity.append(granules.angular_velocity)

        sim.hooks.append(record)
        return sim

    def measure(self, sim):
        t = np.array(sim.outputs.time)
        x = np.array(sim.outputs.position)  # [samples, worlds, 3]
        v = np.array(sim.outputs.velocity)
        out = []
        for w, p in enumerate(sim.worlds):
            res = rolling_distance(t, x[:, w], (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), velocity=v[:, w],
                                   speed_threshold=1e-3 * p["stop_speed_mm_per_s"])
            past = np.flatnonzero(x[:, w, 0] >= 0.0)
            foot_speed = float(np.linalg.norm(v[past[0], w])) if past.size else math.nan
            cf = sim.outputs.closed_form[w]
            out.append({
                "rolling_distance_mm": Measurement(1e3 * res.distance, "mm"),
                "stopped": Measurement(res.stopped),
                "lateral_offset_mm": Measurement(1e3 * res.lateral, "mm"),
                "stop_time_s": Measurement(res.stop_time, "s"),
                "foot_speed_m_per_s": Measurement(foot_speed, "m/s"),
                "rolling_friction": Measurement(_main_pair(p, "rolling_friction")),
                "closed_form_distance_mm": Measurement(1e3 * cf["distance"], "mm"),
            })
        return out


SCENE = InclineScene()


# ---------------------------------------------------------------------------------------------------------------
# μr sweep and the inversion of the study's Table 2

SWEEP_MU_R = tuple(round(0.10 + 0.01 * k, 2) for k in range(11))
"""The rolling friction values of the study's sweep (paper Table 3: 0.1-0.2)."""


def measured_rolling_distances() -> dict[str, float]:
    """Paper Table 2: measured mean rolling distance [mm] on the horizontal plate (5 repeats), per material."""
    text = resources.files("warpdem.scenes").joinpath("data/rolling_test_real_table2.csv").read_text()
    rows = [line.split(",") for line in text.splitlines() if line and not line.startswith("#")]
    header, body = rows[0], rows[1:]
    i, j = header.index("material"), header.index("mean_rolling_distance_mm")
    return {r[i]: float(r[j]) for r in body}


def incline_sweep(material: str | list[str] = "PA", mu_r_values=SWEEP_MU_R, seeds=(0,), device=None,
                  preset: str = "small", values: dict | None = None) -> list[dict]:
    """Rolling distance for every (material, μr, seed) as one batch of worlds.

    ``material``: one of PA, PC, PLA or a list of them; ``mu_r_values``: fertilizer–material rolling friction
    values [-]; ``values``: further scene parameters. Returns one row per world: ``material``, ``mu_r``, ``seed``,
    ``rolling_distance_mm``, ``closed_form_distance_mm``, ``stopped``.
    """
    materials = [material] if isinstance(material, str) else list(material)
    for m in materials:
        if m not in MACHINE_MATERIALS:
            raise ParameterError("material", m, "one of " + ", ".join(MACHINE_MATERIALS))
    mus = [float(m) for m in mu_r_values]
    if not mus:
        raise ParameterError("mu_r_values", mu_r_values, "at least one rolling friction value")
    seeds = list(seeds)
    if not seeds:
        raise ParameterError("seeds", seeds, "at least one seed")
    keys, worlds, world_seeds = [], [], []
    for m in materials:
        for mu in mus:
            for seed in seeds:
                worlds.append(SCENE.resolve({**(values or {}), "material": m, "rolling_friction": mu}, (), preset))
                keys.append((m, mu, seed))
                world_seeds.append(seed)
    sim = SCENE.build(worlds, world_seeds, device)
    advance(sim)
    results = SCENE.measure(sim)
    return [dict(material=m, mu_r=mu, seed=seed, rolling_distance_mm=r["rolling_distance_mm"].value,
                 closed_form_distance_mm=r["closed_form_distance_mm"].value, stopped=r["stopped"].value)
            for (m, mu, seed), r in zip(keys, results)]


def invert_distances(mu_r, distance_mm, measured_mm: float) -> dict[str, float]:
    """μr whose fitted rolling distance equals ``measured_mm``, from a sweep (``mu_r`` [k], ``distance_mm`` [k]).

    ``mu_r_linear``: the study's method (Tables 4–5): least-squares line d = a + b μr, solved for the measured
    d; ``slope_mm``, ``intercept_mm``, ``r_squared`` describe the line. ``mu_r_reciprocal``: the same with
    d = a + b / μr, the shape of the closed form of the standard model
    (:func:`rolling_distance_closed_form`), which stays exact outside the swept range. ``extrapolated`` is
    True when the measured distance lies outside the simulated ones; ``monotonic`` is False when the distance
    stops falling with μr somewhere in the sweep (μr > μs: the sphere slides without spinning, its distance no
    longer depends on μr), so that no μr is determined by a distance beyond that point.
    """
    x = np.asarray(mu_r, dtype=np.float64)
    y = np.asarray(distance_mm, dtype=np.float64)
    if x.shape != y.shape or x.size < 2 or np.unique(x).size < 2:
        raise ParameterError("mu_r", x.tolist(), "at least 2 distinct values, one distance each")
    if not (np.all(np.isfinite(y)) and np.all(x > 0.0)):
        raise ParameterError("distance_mm", y.tolist(), "finite distances at rolling friction values > 0")
    b, a = np.polyfit(x, y, 1)
    fit = a + b * x
    r2 = 1.0 - float(np.sum((y - fit) ** 2) / np.sum((y - y.mean()) ** 2)) if np.ptp(y) > 0 else math.nan
    br, ar = np.polyfit(1.0 / x, y, 1)
    order = np.argsort(x)
    return dict(monotonic=bool(np.all(np.diff(y[order]) < 0.0)),mu_r_linear=float((measured_mm - a) / b) if b != 0 else math.nan,
                mu_r_reciprocal=float(br / (measured_mm - ar)) if measured_mm != ar else math.nan,
                slope_mm=float(b), intercept_mm=float(a), r_squared=r2,
                extrapolated=bool(not y.min() <= measured_mm <= y.max()))


PAPER_TABLE5 = {"PA": 0.156, "PC": 0.154, "PLA": 0.157}
"""Paper Table 5: the study's inverted rolling friction of fertilizer against each material."""


def invert_table2(preset: str = "small", device=None, mu_r_values=SWEEP_MU_R, seeds=(0,),
                  materials=MACHINE_MATERIALS) -> dict:
    """The study's calibration of μr (Tables 2–5) with our simulation: one batch sweeps μr for PA, PC and PLA,
    fits the distance against μr per material and inverts the measured distances of Table 2.

    Returns ``{"sweep": rows of incline_sweep, "materials": {material: {"measured_mm", "paper_mu_r",
    **invert_distances(...)}}}``.
    """
    rows = incline_sweep(list(materials), mu_r_values, seeds, device, preset)
    measured = measured_rolling_distances()
    table = {}
    for m in materials:
        mine = [r for r in rows if r["material"] == m]
        inv = invert_distances([r["mu_r"] for r in mine], [r["rolling_distance_mm"] for r in mine], measured[m])
        table[m] = dict(measured_mm=measured[m], paper_mu_r=PAPER_TABLE5[m], **inv)
    return {"preset": preset, "sweep": rows, "materials": table}


def format_inversion(result: dict) -> str:
    """The sweep table (distance [mm] per μr and material) and the inversion table, as text."""
    rows = result["sweep"]
    materials = list(result["materials"])
    mus = sorted({r["mu_r"] for r in rows})
    lines = ["rolling distance [mm] (simulated; closed form in brackets)", "mu_r   " + "".join(f"{m:>20}" for m in materials)]
    for mu in mus:
        cells = []
        for m in materials:
            sel = [r for r in rows if r["material"] == m and r["mu_r"] == mu]
            d = np.mean([r["rolling_distance_mm"] for r in sel])
            cells.append(f"{d:9.1f} ({sel[0]['closed_form_distance_mm']:6.1f})")
        lines.append(f"{mu:5.3f}  " + "".join(f"{c:>20}" for c in cells))
    lines += ["", "material  Table 2 [mm]  fit d = a + b mu_r (R^2)        mu_r linear  mu_r a+b/mu_r  paper (Table 5)"]
    for m, t in result["materials"].items():
        flag = (" (extrapolated)" if t["extrapolated"] else "") + ("" if t["monotonic"] else
                                                                  " (distance stops falling with mu_r: no solution)")
        lines.append(f"{m:8s}  {t['measured_mm']:12.2f}  d = {t['intercept_mm']:7.1f} {t['slope_mm']:+8.1f} mu_r "
                     f"({t['r_squared']:.3f})  {t['mu_r_linear']:11.3f}  {t['mu_r_reciprocal']:13.3f}  "
                     f"{t['paper_mu_r']:15.3f}{flag}")
    return "\n".join(lines)
