"""Cylinder-lifting angle-of-repose test (paper Fig. 10): fill a bottomless cylinder standing on a plate, lift it,
measure the angle of the pile that forms.

    warpdem run repose --preset small --seeds 3 --out runs/repose
    warpdem run repose --preset tiny --set pair.fertilizer.fertilizer.sliding_friction=0.6 --out runs/repose_hi

The rig, as the study sets it up in EDEM: a bottomless PA cylinder (``cylinder_diameter_mm`` 100 inner ×
``cylinder_height_mm`` 200, :func:`warpdem.geometry.tube`, a kinematic mesh body of :mod:`warpdem.engine.bodies`)
stands on a bottom plate (an analytic plane, z = 0) of ``material`` (PA). A factory (:mod:`warpdem.engine.particles`,
the study's 15 / 80 / 5 % size classes) generates ``fill_mass_g`` (≈ 60 % of the cylinder; paper 1000 g) at
``fill_rate_g_per_s`` (paper 2000 g/s) in the cylinder's upper part, poured at ``pour_speed_m_per_s``. After the
fill, ``settle_s`` of rest; then the cylinder rises at ``lift_speed_mm_per_s`` (paper 1000 mm/min) by
``lift_height_mm`` (auto: the estimated fill height × 1.3 + 10 mm, at most the cylinder height) and stops.
After ``final_settle_s`` the run goes on, in :meth:`ReposeScene.measure`, until every world's RMS particle
speed is below ``settle_speed_mm_per_s`` (at most ``settle_max_s`` more).

Rig quantities and their source (paper, "Cylinder-lifting test for the angle of repose", Fig. 10, and the
text after Fig. 11):

- a bottomless PA cylinder, inner diameter 100 mm, height 200 mm, held in a CNC chuck (text); wall thickness and
  facets are ours (``wall_thickness_mm`` 3, ``cylinder_segments``);
- filled to "approximately 60 %", in EDEM "about 1000 g" generated at 2000 g/s by a particle factory (text);
  where the factory sits and how fast the granules enter are not given (ours: the bore above the estimated fill,
  ``pour_speed_m_per_s`` 1);
- "placed in close contact with the bottom plate" (text): no gap under the rim; the plate's material is not
  named — the angle is "of the fertilizer granules on PA", so ``material`` PA;
- lifted vertically at 1000 mm/min (text) "until a stable pile was formed": how far is not given (ours: auto,
  1.3 × fill height + 10 mm);
- the angle read by hand with AutoCAD's angle tool on a photograph (test) or a screenshot (EDEM), 5 tests; ours
  is automatic (below), and :mod:`warpdem.calibration.rigs` also reports the cone reading atan(height / base
  radius), nearer to a line drawn from toe to apex;
- the study's EDEM verification runs (22.10, 22.34, 22.77°) used Table 12's PA row (ff μs 0.402, f–PA μs 0.276,
  ff μr 0.177) with the Plackett–Burman centre values for the rest: fertilizer G 5.5 MPa and ν 0.3 (E 14.3 MPa,
  ``stiffness_scale`` 0.146 of Table 13's 98 MPa), e 0.4 and 0.4, f–PA μr 0.3 — not Table 13's values
  (:data:`warpdem.calibration.rigs.VERIFICATION_POINT`);
- the granule: a 3-D scan in EDEM; here spheres of the study's 15 / 80 / 5 % size classes (two-sphere clumps of its
  sphericity with the ``particle_shape`` effect: the ``clumps_sphericity`` variant of the factor study).

Measured automatically: ``repose_angle_deg`` — :func:`warpdem.scenes.measure.repose_angle` about the cylinder
axis on ``sector_count`` azimuthal sectors (free-surface profile and robust flank fit per sector), the mean of
the sectors, with their SD ``repose_angle_sd_deg``; also the pile height and base radius, the particles left
inside the lifted cylinder (should be 0), the final RMS speed, the mass and the particle balance.

What moves the angle, and why (the figures, at ``tiny`` and ``small`` with their commands, are in the README's
"Calibration rigs" and in ``calibration/records/README.md``): a stiffer granule mobilises EPSD's rolling torque
sooner (its rolling spring is 2.25 k_n μr² R², so the rotation that reaches the cap μr R F_n grows with the
overlap, i.e. with softening); the standard law applies the full torque at once; a slower lift lets the column
slump less; a taller column (more fill) piles steeper. How the angle is read matters as much: the cone reading
atan(height / base radius), nearer to a line drawn from toe to apex, lies below the flank fit because the pile
is not a straight cone. The study read its angle with AutoCAD's angle tool on an image and does not say which
line it drew; ``paper_cylinder`` (the study's 100 × 200 mm cylinder with 1000 g at 2000 g/s, ~15 000 granules a
world) is the rig in which its figure is to be compared.

Rolling friction: EPSD (type C; Ai et al. 2011: a spring–dashpot torque capped at μr R* Fn) by default, the law
for piles at rest; ``rolling_model=standard`` gives EDEM's default law (a constant directional torque).

Time-scale tricks (the ``paper`` preset uses none):

* ``stiffness_scale`` multiplies the fertilizer's Young's modulus (Table 13: 98 MPa). The time step follows its
  Rayleigh time, dt ∝ 1/√E, so 0.01 runs ~10× faster per simulated second; the angle of a free-flowing pile
  depends on friction far more than on stiffness (the study's own repose DOE ran its fertilizer at G = 5.5 MPa,
  about 0.15 × Table 13). ``small`` uses 0.01, ``tiny`` 0.002.
* scaled-down cylinders: ``small`` 50 × 100 mm with 125 g (~2000 particles: the paper's cylinder at half scale,
  60 % full), ``tiny`` 35 × 70 mm with 27.5 g (~450 particles, a pile only ~4 particles high). The fill rate
  scales with the cross-section (the same pour flux, g/s per mm², as 2000 g/s into 100 mm).
* ``small`` keeps the study's lift speed (the angle depends on it: a faster lift lets the column slump);
  ``tiny`` lifts at 100 mm/s, for CI only, where it checks the trends (finite angle, more friction, steeper
  pile, mass balance), not the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warpdem.engine.bodies import Kinematics, add_mesh_body
from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint_state import ListOf
from warpdem.engine.contact_model import ROLLING_MODELS
from warpdem.errors import ParameterError
from warpdem.geometry import tube
from warpdem.io.geometry import BodyMesh
from warpdem.engine.insertion import FactoryFeeder, slot_capacity
from warpdem.scenes.diagnosis import (NON_NEGATIVE, ContactHypotheses, Diagnosis, MeasurementCV, Observable,
                                      SelftestCase, Setup)
from warpdem.scenes.params import ParamSet, ParamSpec, check_shared, contact_specs, register_params, time_step_spec
from warpdem.engine.particles import CylinderRegion, Factory, paper_size_distribution
from warpdem.scenes.readings import world_granules
from warpdem.scenes.scene import Measurement, Scene, SceneOutputs, Simulation
from warpdem.scenes.materials import FERTILIZER, MATERIAL_NAMES, MATERIALS, add_paper_materials, softened_fertilizer
from warpdem.scenes.measure import cone_reading_deg, repose_angle
from warpdem.engine.solver import Solver

G = 9.81
PACKING_FRACTION = 0.58
"""Solid fraction assumed for the fill-height estimate (poured spheres: 0.58-0.62)."""
RAMP_TIME = 5e-3
"""Start-up and stop time of the lift [s] (the velocity table needs increasing times)."""

NAME = "repose"
"""The scene's name (its key in :data:`warpdem.scenes.scene.SCENES`)."""
PARAMS = register_params(ParamSet(NAME, (
    # main pair: fertilizer against the cylinder and the bottom plate; unset (auto) = Table 13
    *contact_specs(MATERIAL_NAMES, "PA", None, None, None),
    ParamSpec("cylinder_diameter_mm", 100.0, "mm", lo=10.0, hi=1000.0, help="inner diameter of the cylinder"),
    ParamSpec("cylinder_height_mm", 200.0, "mm", lo=10.0, hi=2000.0, help="height of the cylinder"),
    ParamSpec("wall_thickness_mm", 3.0, "mm", lo=0.0, hi=50.0, help="wall thickness (not in the paper)"),
    ParamSpec("cylinder_segments", 64, "-", kind="int", lo=8, hi=1024, help="facets of the cylinder wall"),
    ParamSpec("fill_mass_g", 1000.0, "g", lo=0.1, hi=1e5, help="mass generated in the cylinder (paper ~1000 g)"),
    ParamSpec("fill_rate_g_per_s", 2000.0, "g/s", lo=0.1, hi=1e6, help="generation rate (paper 2000 g/s)"),
    ParamSpec("pour_speed_m_per_s", 1.0, "m/s", lo=0.0, hi=20.0,
              help="downward speed of the generated particles (not in the paper)"),
    ParamSpec("settle_s", 0.5, "s", lo=0.0, hi=100.0, help="rest between the end of the fill and the lift"),
    ParamSpec("lift_speed_mm_per_s", 1000.0 / 60.0, "mm/s", lo=0.1, hi=10000.0,
              help="lifting speed of the cylinder (paper 1000 mm/min)"),
    ParamSpec("lift_height_mm", None, "mm", lo=1.0, hi=5000.0,
              help="how far the cylinder is lifted; auto = 1.3 x estimated fill height + 10 mm"),
    ParamSpec("final_settle_s", 0.5, "s", lo=0.0, hi=100.0, help="rest after the lift before the settle check"),
    ParamSpec("settle_speed_mm_per_s", 5.0, "mm/s", lo=0.0, lo_open=True,
              help="the pile has settled when the RMS particle speed is below this"),
    ParamSpec("settle_max_s", 2.0, "s", lo=0.0, hi=100.0, help="longest extra settling before measuring"),
    ParamSpec("rolling_model", "epsd", "", kind="choice", choices=ROLLING_MODELS,
              help="rolling resistance law (EPSD for piles at rest)"),
    ParamSpec("stiffness_scale", 1.0, "-", lo=1e-4, hi=1.0,
              help="factor on the fertilizer's Young's modulus (1 = Table 13; < 1 runs faster, softer)"),
    ParamSpec("sector_count", 8, "-", kind="int", lo=1, hi=72, help="azimuthal sectors of the angle measurement"),
    ParamSpec("frame_interval_s", 0.05, "s", lo=1e-4, hi=100.0,
              help="simulated time between frames when frames are written"),
    time_step_spec(),
), MATERIAL_NAMES))

SHARED = ("stiffness_scale", "dt", "rolling_model", "settle_speed_mm_per_s", "settle_max_s")
"""Parameters every world of a batch must share (one material table, one time step, one rolling law)."""


def timeline(p) -> dict[str, float]:
    """Phases of one world [s] and lengths [m]: ``fill_end``, ``lift_start``, ``lift_end``, ``end`` (after the
    final rest), the ``fill_height`` estimate (fill mass at PACKING_FRACTION in the bore) and ``lift_height``."""
    rho = MATERIALS[FERTILIZER].density
    d = 1e-3 * p["cylinder_diameter_mm"]
    h_cyl = 1e-3 * p["cylinder_height_mm"]
    m = 1e-3 * p["fill_mass_g"]
    fill_height = m / (rho * PACKING_FRACTION * math.pi * d * d / 4.0)
    lift = 1e-3 * p["lift_height_mm"] if p["lift_height_mm"] is not None else min(1.3 * fill_height + 0.01, h_cyl)
    fill_end = m / (1e-3 * p["fill_rate_g_per_s"])
    lift_start = fill_end + p["settle_s"]
    lift_end = lift_start + lift / (1e-3 * p["lift_speed_mm_per_s"]) + RAMP_TIME
    return dict(fill_end=fill_end, lift_start=lift_start, lift_end=lift_end, end=lift_end + p["final_settle_s"],
                fill_height=fill_height, lift_height=lift)


def lift_kinematics(lift_start: float, lift_height: float, speed: float) -> Kinematics:
    """Rest until ``lift_start`` [s], then up at ``speed`` [m/s] (linear start and stop over RAMP_TIME) until
    the cylinder has risen ``lift_height`` [m]; then rest."""
    t0 = max(lift_start, 1e-9)
    t1 = t0 + RAMP_TIME
    t2 = t1 + lift_height / speed - RAMP_TIME
    up = (0.0, 0.0, speed)
    return Kinematics.translate_table([0.0, t0, t1, t2, t2 + RAMP_TIME], [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), up, up,
                                                                        (0.0, 0.0, 0.0)])


@dataclass
class ReposeOutputs(SceneOutputs):
    """The repose test's records beside the shared outputs: per world its ``timeline`` (:func:`timeline`) and
    ``fill_top``, the height [m] of the fill just before the lift (NaN until then)."""

    timeline: list = field(default_factory=list)
    fill_top: list = field(default_factory=list)

    checkpoint_static = SceneOutputs.checkpoint_static + ("timeline",)

    def checkpoint_state(self) -> dict:
        return {**super().checkpoint_state(), "fill_top": ListOf(float)}


_ANGLE = (0.0, 90.0, "an angle of repose")
STUDY_ANGLE_CV = MeasurementCV(
    0.0115, 4.0, "the study's t-test of its repose angle (t = −1.442, ν = 4, EDEM mean 22.40° against 22.57°) "
    "implies a measured SD of 0.26° over its 5 repeats")
"""The measurement CV of the study's angle of repose (its only spread: the text after Table 12)."""

DIAGNOSIS = Diagnosis(
    observables=(
        # the text after Table 12: t = −1.442 < t(0.05/2) = 2.776 (ν = 4) for the EDEM runs' mean 22.40° against
        # the 5 measured repeats' 22.57°: s / √5 = 0.167 / 1.442, s = 0.26°
        Observable("repose_angle_deg", "deg", "angle of repose of the pile, mean over the azimuthal sectors",
                   stage="ground", bounds=_ANGLE, measurement_cv=STUDY_ANGLE_CV),
        # the study read its angles, measured and simulated, with AutoCAD's angle tool on a side image: a chord
        Observable("cone_angle_deg", "deg", "cone reading of the pile: atan(pile height / base radius), the chord "
                   "from its edge to its apex (a line drawn on a side image)", stage="ground", bounds=_ANGLE,
                   measurement_cv=STUDY_ANGLE_CV),
        Observable("repose_angle_sd_deg", "deg", "SD of the angle over the sectors", stage="ground",
                   bounds=(0.0, 90.0, "an SD of angles of repose")),
        Observable("sector_angles_deg", "deg", "angle of repose in azimuthal sector k", "sector_count",
                   bounds=_ANGLE),
        Observable("pile_height_mm", "mm", "height of the pile's top above the plate",
                   bounds=(0.0, NON_NEGATIVE, "a height")),
        Observable("pile_radius_mm", "mm", "base radius of the pile", bounds=(0.0, NON_NEGATIVE, "a radius")),
        Observable("pile_mass_g", "g", "mass of the pile", bounds=(0.0, NON_NEGATIVE, "a mass")),
    ),
    contacts=ContactHypotheses(moves={"restitution": (), "sliding_friction": ("repose_angle_deg", "cone_angle_deg"),
                                      "rolling_friction": ("repose_angle_deg", "cone_angle_deg")},
                               self_contact=True, stiffness=("pile_height_mm",)),
    # priors: our choice — a mis-set or mis-read rig, a few tens of per cent; not in any paper
    setup=(
        Setup("lift_speed_mm_per_s", "factor", 0.5, 2.0, log=True, check_by="time the cylinder's lift over a "
              "known height", moves=("repose_angle_deg", "cone_angle_deg", "pile_height_mm", "pile_radius_mm")),
        Setup("fill_mass_g", "factor", 0.7, 1.3, check_by="weigh the fill (and the pile)",
              moves=("repose_angle_deg", "cone_angle_deg", "pile_height_mm", "pile_radius_mm", "pile_mass_g")),
    ),
    selftest=SelftestCase(
        # one plate (PA) at three lift speeds: the low-friction PLA plate leaves no measurable pile at tiny
        # (seeds give 11°, 6° and none), so a PLA condition is never testable there
        conditions=[{"material": "PA", "lift_speed_mm_per_s": 50.0}, {"material": "PA", "lift_speed_mm_per_s": 200.0},
                    {"material": "PA", "lift_speed_mm_per_s": 100.0}],
        heldout=[2], effects=["cohesion", "particle_shape", "size_width", "air_drag"],
        parameters=["pair.fertilizer.fertilizer.rolling_friction"],
        hidden_parameters=["pair.fertilizer.fertilizer.rolling_friction"], magnitudes=3, redraws=2,
        hidden_setup=["setup.lift_speed_mm_per_s", "setup.fill_mass_g"],
        pairs=[("cohesion", "particle_shape")], grid_points=3, lattice=0.25,
        observables=("repose_angle_deg", "pile_height_mm")),
    mechanisms=frozenset({"factory_fill", "rolling_rest"}),
)
"""What the gap diagnosis needs of the repose test (:mod:`warpdem.scenes.diagnosis`)."""


class ReposeScene(Scene):
    name = NAME
    description = "cylinder-lifting test: angle of repose of the pile"
    params = PARAMS
    force_dt = False
    presets = {
        # CI: 35 x 70 mm cylinder, 27.5 g (~450 particles, a pile ~4 particles high), 500 x softer, fast lift
        "tiny": {"cylinder_diameter_mm": 35.0, "cylinder_height_mm": 70.0, "cylinder_segments": 32,
                 "fill_mass_g": 27.5, "fill_rate_g_per_s": 245.0, "pour_speed_m_per_s": 0.5, "settle_s": 0.1,
                 "lift_speed_mm_per_s": 100.0, "final_settle_s": 0.15, "settle_max_s": 0.5,
                 "stiffness_scale": 0.002, "frame_interval_s": 0.02},
        # minutes on a CPU: 50 x 100 mm cylinder, 125 g (~2000 particles)
        "small": {"cylinder_diameter_mm": 50.0, "cylinder_height_mm": 100.0, "cylinder_segments": 48,
                  "fill_mass_g": 125.0, "fill_rate_g_per_s": 500.0, "settle_s": 0.25, "final_settle_s": 0.3,
                  "settle_max_s": 1.5, "stiffness_scale": 0.01},
        # the study: 100 x 200 mm, 1000 g at 2000 g/s, lifted at 1000 mm/min, Table 13 stiffness
        "paper": {},
    }
    headline = ("repose_angle_deg", "repose_angle_sd_deg")
    diagnosis = DIAGNOSIS

    def auto_values(self, sim, params, world):
        """The lift height used when ``lift_height_mm`` is auto (:func:`timeline`), for summary.json."""
        return {"lift_height_mm": 1e3 * timeline(params)["lift_height"]}

    def build(self, worlds, seeds, device=None) -> Simulation:
        check_shared(worlds, SHARED)
        p0 = worlds[0]
        sizes = paper_size_distribution()
        r_max, r_min = 0.5 * sizes.diameter_max, 0.5 * sizes.diameter_min
        fertilizer = softened_fertilizer(p0["stiffness_scale"])
        b = ModelBuilder(len(worlds))
        b.gravity = (0.0, 0.0, -G)
        b.add_material(fertilizer)  # before add_paper_materials, which adds only the materials still missing
        factories, slots, lines, meshes, reach = [], [], [], [], 0.0
        for w, p in enumerate(worlds):
            add_paper_materials(b, p, w, main=p["material"])
            line = timeline(p)
            lines.append(line)
            d = 1e-3 * p["cylinder_diameter_mm"]
            h_cyl = 1e-3 * p["cylinder_height_mm"]
            if line["fill_height"] > 0.95 * h_cyl:
                raise ParameterError("fill_mass_g", p["fill_mass_g"], f"a fill that fits the cylinder (at most "
                                     f"{0.95 * h_cyl / line['fill_height'] * p['fill_mass_g']:.4g} g)")
            if d < 4.0 * r_max:
                raise ParameterError("cylinder_diameter_mm", p["cylinder_diameter_mm"],
                                     f"at least {4e3 * r_max:.1f} mm (two of the largest particles)")
            b.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), p["material"], world=w)
            mesh = tube(d, h_cyl, 1e-3 * p["wall_thickness_mm"], p["cylinder_segments"])
            meshes.append((np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)))
            add_mesh_body(b, meshes[-1], p["material"], world=w,
                          kinematics=lift_kinematics(line["lift_start"], line["lift_height"],
                                                     1e-3 * p["lift_speed_mm_per_s"]), name="cylinder")
            # pour from the part of the bore above the estimated fill (at least its top third)
            z_lo = min(line["fill_height"] + 2.0 * r_max, 2.0 / 3.0 * h_cyl)
            region = CylinderRegion((0.0, 0.0, z_lo), (0.0, 0.0, 1.0), 0.5 * d - 2e-4, h_cyl - z_lo - 2e-4)
            mass = 1e-3 * p["fill_mass_g"]
            count = slot_capacity(sizes, mass, fertilizer.density)
            factories.append(Factory(region, sizes, fertilizer.density, rate=1e-3 * p["fill_rate_g_per_s"],
                                     total_mass=mass, total_count=count, velocity=(0.0, 0.0, -p["pour_speed_m_per_s"]),
                                     seed=int(seeds[w]), world=w))
            slots.append(b.add_factory(factories[-1], count, r_max, FERTILIZER))
            # a cone of the fill at 15° reaches this far: the domain holds every pile
            reach = max(reach, (3.0 * mass / (fertilizer.density * PACKING_FRACTION * math.pi
                                              * math.tan(math.radians(15.0)))) ** (1.0 / 3.0) + d)
        top = max(1e-3 * p["cylinder_height_mm"] for p in worlds) + 0.05
        b.set_domain((-reach, -reach, -0.01), (reach, reach, top))
        model, state = b.finalize(device, rolling_model=p0["rolling_model"])

        # the reserved slots all carry the largest radius: advise for the smallest particle
        impact = math.sqrt(2.0 * G * max(1e-3 * p["cylinder_height_mm"] for p in worlds)) + p0["pour_speed_m_per_s"]
        advice = model.contact.advise(model, impact, radius=r_min)
        dt = advice.default_dt if p0["dt"] is None else advice.check(p0["dt"], self.force_dt)
        solver = Solver(model, state, dt=dt, force_dt=True)  # checked above against the smallest particle
        stage = b.stages[0].stage
        # host work (factory, fill record) every ~2 ms, in whole CUDA graphs of the solver
        graph = solver.steps_per_graph * dt
        interval = graph * math.ceil(2e-3 / graph - 1e-9)
        feeder = FactoryFeeder(model, factories, slots, interval)
        sim = Simulation(model, state, solver, list(worlds), list(seeds), duration=max(l["end"] for l in lines),
                         hook_interval=interval)
        sim.outputs = ReposeOutputs(factories=factories, feeder=feeder, mesh_stage=stage, advice=advice,
                                    ground_height=[0.0] * len(worlds), timeline=lines,
                                    fill_top=[math.nan] * len(worlds))

        def record_fill(s):
            # height of the fill just before each world's lift
            for w, line in enumerate(lines):
                if math.isnan(s.outputs.fill_top[w]) and s.state.time >= line["lift_start"] - interval:
                    on = (state.particle_active.numpy() != 0) & (model.particle_world.numpy() == w)
                    z = state.particle_q.numpy()[on, 2] + model.particle_radius.numpy()[on]
                    s.outputs.fill_top[w] = float(z.max()) if z.size else 0.0

        sim.hooks += [feeder, record_fill]
        sim.bodies = lambda: _body_meshes(stage, meshes, state.time)
        return sim

    def measure(self, sim):
        settle_time = settle(sim)
        model, state = sim.model, sim.state
        active = state.particle_active.numpy().astype(bool)
        world = model.particle_world.numpy()
        q = state.particle_q.numpy().astype(np.float64)
        qd = state.particle_qd.numpy().astype(np.float64)
        radius = model.particle_radius.numpy().astype(np.float64)
        granules = world_granules(model, state)  # spheres or clumps: a clump's mass counts once
        left = state.world_left_domain.numpy()
        stage = sim.outputs.mesh_stage
        out = []
        for w, p in enumerate(sim.worlds):
            on = active & (world == w)
            x, r = q[on], radius[on]
            rim = stage.pose(("cylinder", w))[1][2]  # bottom rim height now [m]
            rho = np.hypot(x[:, 0], x[:, 1])
            inside = int(np.count_nonzero((rho < 0.5e-3 * p["cylinder_diameter_mm"]) & (x[:, 2] - r > rim)))
            failure = None
            try:
                pile = repose_angle(x, r, centre=(0.0, 0.0, 0.0), floor_height=0.0, sector_count=p["sector_count"])
                angle, sd = pile.mean_deg, pile.sd_deg
                base_radius = float(np.nanmean(pile.pile_radius))
                sectors = pile.sector_deg.tolist()
            except ParameterError as err:
                angle, sd, base_radius, sectors = math.nan, math.nan, math.nan, []
                failure = measurement_failure(err)
            height = float((x[:, 2] + r).max()) if on.any() else 0.0  # the pile's top above the plate [m]
            factory = sim.outputs.factories[w]
            rms = float(np.sqrt(np.mean(np.sum(qd[on] ** 2, axis=1)))) if on.any() else 0.0
            out.append({
                "repose_angle_deg": Measurement(angle, "deg", sd=sd if math.isfinite(sd) else None),
                "repose_angle_sd_deg": Measurement(sd, "deg"),
                "sector_angles_deg": Measurement(sectors, "deg"),
                "cone_angle_deg": Measurement(cone_reading_deg(height, base_radius), "deg"),
                "pile_height_mm": Measurement(1e3 * height, "mm"),
                "pile_radius_mm": Measurement(1e3 * base_radius, "mm"),
                "fill_height_mm": Measurement(1e3 * sim.outputs.fill_top[w], "mm"),
                "particles_in_cylinder": Measurement(inside),
                "generated_g": Measurement(1e3 * factory.delivered_mass, "g"),
                "generated_count": Measurement(int(factory.delivered_count)),
                "active_count": Measurement(int(granules.count[w])),
                "left_domain_count": Measurement(int(left[w])),
                "pile_mass_g": Measurement(1e3 * float(granules.mass[w]), "g"),
                "rms_speed_mm_per_s": Measurement(1e3 * rms, "mm/s"),
                "settled": Measurement(bool(1e3 * rms < p["settle_speed_mm_per_s"])),
                "extra_settle_s": Measurement(settle_time, "s"),
                "dt_s": Measurement(sim.solver.dt, "s"),
                "measurement_failure": Measurement(failure),
            })
        return out


def measurement_failure(err: ParameterError) -> str:
    """Why :func:`repose_angle` gave no angle (the ``measurement_failure`` result; NaN angle and base radius):
    the flank-fit requirement it names and the pile it met."""
    return f"no angle of repose: the flank fit needs {err.accepted}; this world left {err.value}"


def rms_speed(sim) -> np.ndarray:
    """RMS speed of the active particles of each world [m/s], shape [world_count] (0 for an empty world)."""
    m, s = sim.model, sim.state
    active = s.particle_active.numpy() != 0
    world = m.particle_world.numpy()[active]
    v2 = np.sum(s.particle_qd.numpy()[active].astype(np.float64) ** 2, axis=1)
    count = np.bincount(world, minlength=m.world_count)
    total = np.bincount(world, weights=v2, minlength=m.world_count)
    return np.sqrt(np.divide(total, count, out=np.zeros(m.world_count), where=count > 0))


def settle(sim) -> float:
    """Step ``sim`` (hooks every interval) until every world's RMS particle speed is below its
    ``settle_speed_mm_per_s``, for at most ``settle_max_s``; returns the extra simulated time [s]."""
    p = sim.worlds[0]
    limit = 1e-3 * p["settle_speed_mm_per_s"]
    start = sim.state.time
    while np.any(rms_speed(sim) >= limit) and sim.state.time - start < p["settle_max_s"] - 0.5 * sim.solver.dt:
        sim.solver.step(max(1, int(round(sim.hook_interval / sim.solver.dt))))
        for hook in sim.hooks:
            hook(sim)
    sim.solver.check()
    return sim.state.time - start


def _body_meshes(stage, meshes, time: float):
    """The cylinder of every world (``meshes``: (vertices [v, 3] m, faces [t, 3]) per world) at its pose at
    ``time`` [s], for frames (io.BodyMesh list; the lift is a pure translation)."""
    out = []
    for w, (verts, faces) in enumerate(meshes):
        _, shift = stage.pose(("cylinder", w), time)
        out.append(BodyMesh("cylinder", verts, faces, position=np.asarray(shift, float), world_id=w))
    return out


SCENE = ReposeScene()
