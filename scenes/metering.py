"""The fluted-wheel fertilizer metering device over a moving ground (the study's Fig. 12; CVFU by eqs. 9-11).

    warpdem run metering --preset small --out runs/metering
    warpdem run metering --preset paper --set shaft_speed_rpm=45 --seeds 3 --out runs/metering_n45

The model, as the study sets it up in EDEM:

* **device**: :func:`warpdem.geometry.metering_device_geometry` (hopper and housing PC, fluted wheel PLA with
  D, Z, θ, L, blocking wheel, flap at α and baffle PA; its docstring gives the layout) as mesh bodies; the
  fluted wheel and the blocking wheel turn with the shaft about +x at n r/min from t = 0, the rest is fixed.
* **fertilizer**: a Factory (:mod:`warpdem.engine.particles`) in a box inside the hopper generates ``fertilizer_mass_g``
  at ``generation_rate_kg_per_s`` (paper: 2 kg at 5 kg/s) with the 15 / 80 / 5 % size classes
  (:func:`~warpdem.engine.particles.paper_size_distribution`), into slots reserved per world; the box spans the
  hopper (``factory_span="hopper"``) or only the fluted wheel's length (``"wheel"``, the ``tiny`` preset: no
  fertilizer parked over the blocking wheel).
* **ground**: an analytic plane ``ground_drop_mm`` below the outlet whose surface moves at
  ``forward_speed_m_per_s`` towards −y (the device drives towards +y): particles that land are carried by
  friction, as on the study's ground under a moving device. Default drop 200 mm: the study's Fig. 15 particle
  reaches 2.04 m/s before the ground, a fall of v²/2g ≈ 0.21 m.
* **sampling strip** (the study's grid bin group, five 200 mm cells): a strip laid on the moving ground. Each
  particle's landing is recorded at its first touch of the ground (interpolated between hook samples) in
  ground coordinates s = y + V t (the ground point under it, fixed to the ground); its mass goes to the cell
  of s. Cells of ``cell_length_mm`` start at the ground point that is under the outlet at ``sampling_start_s``
  (after the start-up transient of filling the grooves), so the strip samples the discharge of the
  ``cell_count`` · cell_length / V that follows. A particle is sampled where it first lands: a sampling grid
  catches what falls into it, and rolling on the moving plane afterwards does not move it between cells.
  Landed particles ride out of the domain 150 mm downstream and are then dropped from the simulation.
* **outputs** per world: ``cell_masses_g`` (five cells), ``cvfu_pct`` (:func:`warpdem.scenes.measure.cvfu`,
  sample SD), ``mean_cell_mass_g``, ``mass_flow_g_per_s`` (net mass through a flow gate 5 mm below the outlet,
  per ``flow_window_s``) with ``flow_time_s`` and ``mean_mass_flow_g_per_s`` over the window whose discharge the
  strip samples, ``shaft_torque_N_m`` (torque the shaft must supply to the fluted and blocking wheels: minus
  the particles' reaction about the axis, mean over that window) and ``shaft_torque_over_time_N_m``; a mass
  balance ``generated_g`` = ``in_device_g`` (active, not landed: in the device or falling) + ``on_ground_g``
  (landed) + ``left_domain_g`` (left the domain without landing).
* **stages** of the path (:data:`STAGES`): the mass [g] and mean flow [g/s] of the discharge the strip samples,
  at each stage, from flow gates on the device (:class:`StageGate`): the groove discharge at the wheel
  (``wheel_mass_g``, ``wheel_flow_g_per_s``: net outward mass through the tip circle outside the inlet's arc,
  :func:`discharge_gate`), the outlet (``outlet_mass_g``, ``mean_mass_flow_g_per_s``), the exit of a delivery
  tube where a gap effect adds one (``tube_exit_…``) and the ground cells (``cells_mass_g`` = their sum,
  ``cells_flow_g_per_s`` = sum · V / strip length). Each gate's window is the strip's, earlier by the free fall
  from the gate to the ground (:func:`stage_window`). Over a whole run the gates balance exactly: what passed
  the wheel gate = what passed the outlet gate + what is between them (outside the tip circle, inside the
  housing, above the outlet gate) at the end; over a window they differ by the change of that hold-up, which
  a steady flow does not have.

Flow (the simulated device against the soil-bin test): the device meters what its grooves carry through the seal
(the layout is in the geometry's docstring; no gap on the particle path pinches a particle). The study's eq. 1,
q = L γ S ψ Z per turn, with the default wheel's flute area measured on its mesh, S = 2.59 cm² (D 38 mm, tip circle
68 mm, so 15 mm deep grooves; Z 6), L = 3 cm and the bulk density γ = 0.6 × 1580 = 948 kg/m³ gives 44 ψ g per
turn, 25.8 ψ g/s at 35 rpm; the filling coefficient ψ the ``paper`` preset reaches is in the README ("The metering
device at the study's scale"). Table 20's
soil-bin cells (21.55 g per 200 mm at 1 m/s) imply 108 g/s for its wheel (D 37 mm, Z 7, θ 63°, L 30 mm, 35 rpm),
185 g a turn: 3.7 × eq. 1 at ψ = 1, more than the whole root–tip annulus and 1.8 × the wheel's whole swept
cylinder, while the 50 × 29 mm outlet passes about 250 g/s (Beverloo). No parameter of the model, nor any fluted
wheel of that envelope, delivers it: a set-up or data question (:mod:`warpdem.calibration.gap.bounds` computes
these bounds and what would reconcile them). The scene does not scale its flow to match; the stage results above
say at which stage of the path a measured flow parts from the simulated one.

Fidelity: ``stiffness_scale`` multiplies the fertilizer's Young's modulus (Table 13: 98 MPa); the time step
follows its Rayleigh and Hertz times (dt ∝ E^-0.4 to E^-0.5). The ``tiny`` preset softens the fertilizer 100 ×
and ``small`` 33 × so a CPU can run them (a common DEM shortcut for free-flowing bulk solids; its cost here:
softer impacts, and particles pinched by the turning wheel overlap more, towards the watchdog's 25 % overlap
limit); ``paper`` keeps Table 13. Every preset keeps the size classes and pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import warp as wp

from warpdem.engine.bodies import Kinematics, add_mesh_body
from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint_state import DictOf, Maybe, Part, warp_arrays
from warpdem.engine.clumps import rotation_to_quaternion
from warpdem.engine.contact_model import ContactModel
from warpdem.engine.insertion import DeviceFeeder, slot_capacity
from warpdem.engine.particles import BoxRegion, Factory, paper_size_distribution
from warpdem.engine.sensors import CylinderGate, PlaneGate
from warpdem.engine.solver import Solver, warp_struct
from warpdem.engine.timestep import TimeStepAdvice
from warpdem.errors import ParameterError
from warpdem.geometry import MeteringDeviceParams, mesh_parts, metering_device_geometry
from warpdem.geometry.metering import housing_outline
from warpdem.io.geometry import BodyMesh
from warpdem.kernels.sensors import LandingGround, Landings, launch_record_landings
from warpdem.scenes.materials import (FERTILIZER, GROUND, MACHINE_MATERIALS, MATERIAL_NAMES, MATERIALS,
                                      add_ground_material, add_paper_materials, softened_fertilizer)
from warpdem.scenes.diagnosis import (NON_NEGATIVE, ContactHypotheses, Diagnosis, MeasurementCV, Observable,
                                      SelftestCase, Setup)
from warpdem.scenes.measure import cvfu, flow_harmonics
from warpdem.scenes.metering_outputs import TORQUE_CONVENTION, write_outputs
from warpdem.scenes.params import ParamSet, ParamSpec, check_shared, contact_specs, register_params, time_step_spec
from warpdem.scenes.scene import Measurement, Scene, SceneOutputs, Simulation

G = 9.81
HOOK_INTERVAL = 1e-3
"""Host sampling interval [s]: factories, flow gate, torque, landings. A particle falling at ≤ 3 m/s spends
more than this within LANDING_TOLERANCE of the ground, so no landing is missed."""
LANDING_TOLERANCE = 1e-3
"""A particle has landed when its lowest point is within this of the ground [m]."""
RUNOUT = 0.15
"""The domain ends this far downstream of the outlet [m]: landed particles ride out and are dropped."""
GATE_DROP = 0.005
"""The flow gate lies this far below the lowest outlet [m]."""
ROTATING = ("wheel", "blocking_wheel")
STAGES = (
    ("wheel", "wheel_mass_g", "wheel_flow_g_per_s", "groove discharge at the wheel (net outward through the tip "
     "circle outside the inlet's arc)"),
    ("outlet", "outlet_mass_g", "mean_mass_flow_g_per_s", f"flow gate {1e3 * GATE_DROP:.0f} mm below the outlet"),
    ("tube_exit", "tube_exit_mass_g", "tube_exit_flow_g_per_s", "a delivery tube's exit height, where a gap "
     "effect adds a tube (what falls past it, through the tube or beside it)"),
    ("cells", "cells_mass_g", "cells_flow_g_per_s", "the sampling cells on the ground (their sum; flow = sum · V / "
     "strip length)"),
)
"""The stages of the granules' path whose mass the scene reports, in order along it: (stage, mass result [g],
mean flow result [g/s], what is measured). Each is over the window of the discharge the strip samples."""
IMPACT_SPEED = 3.0
"""Relative speed for the Hertz-time limit of dt [m/s]: the study's fastest particle reaches 2.04 m/s, just
before the ground (Fig. 15c)."""

NAME = "metering"
"""The scene's name (its key in :data:`warpdem.scenes.scene.SCENES`)."""
PARAMS = register_params(ParamSet(NAME, (
    # main pair: fertilizer against the fluted wheel; unset (auto) = Table 13 for the wheel's material
    *contact_specs(MACHINE_MATERIALS, "PLA", None, None, None),
    ParamSpec("inscribed_diameter_mm", 38.0, "mm", lo=10.0, hi=66.0, lo_open=True, hi_open=True,
              help="fluted wheel inscribed-circle diameter D (Table 14: 34 / 38 / 42); tip circle 68 mm"),
    ParamSpec("grooves", 6, "-", kind="int", lo=1, hi=30, help="number of grooves Z (Table 14: 5 / 6 / 7)"),
    ParamSpec("lead_angle_deg", 65.0, "deg", lo=0.0, hi=90.0, lo_open=True,
              help="groove lead angle θ from the end face (Table 14: 60 / 65 / 70; 90 = straight grooves)"),
    ParamSpec("working_length_mm", 30.0, "mm", lo=0.0, hi=50.0, lo_open=True, hi_open=True,
              help="effective working length L of the fluted wheel (Table 15: 20 / 30 / 40), housing 50 mm"),
    ParamSpec("wheel_resolution", 17, "-", kind="int", lo=5, hi=65,
              help="mesh points on each groove arc (odd); coarser meshes run faster"),
    ParamSpec("wheel_twist_step_deg", 3.0, "deg", lo=0.1, hi=30.0,
              help="largest groove twist between mesh cross-sections"),
    ParamSpec("shaft_speed_rpm", 35.0, "rpm", lo=0.0, hi=300.0, help="shaft speed n (Table 15: 25 / 35 / 45)"),
    ParamSpec("flap_angle_deg", 0.0, "deg", lo=-30.0, hi=30.0, help="discharge flap angle α (Table 15: -5 / 0 / 5)"),
    ParamSpec("forward_speed_m_per_s", 1.0, "m/s", lo=0.0, hi=20.0, lo_open=True,
              help="forward speed of the device over the ground (paper: 1)"),
    ParamSpec("fertilizer_mass_g", 2000.0, "g", lo=0.0, hi=1e5, lo_open=True,
              help="fertilizer generated by the factory (paper: 2000)"),
    ParamSpec("generation_rate_kg_per_s", 5.0, "kg/s", lo=0.0, hi=1e3, lo_open=True,
              help="factory generation rate (paper: 5)"),
    ParamSpec("factory_height_mm", 150.0, "mm", lo=0.0, hi=190.0,
              help="bottom of the factory box above the hopper outlet (hopper: 150 sloped + 50 rim)"),
    ParamSpec("factory_depth_mm", 45.0, "mm", lo=6.0, hi=200.0, help="height of the factory box"),
    ParamSpec("factory_span", "hopper", "", kind="choice", choices=("hopper", "wheel"),
              help="factory box across the hopper's whole width in x, or only over the fluted wheel's length L"),
    ParamSpec("ground_drop_mm", 200.0, "mm", lo=10.0, hi=5000.0, help="height of the outlet above the ground"),
    ParamSpec("cell_length_mm", 200.0, "mm", lo=1.0, hi=10000.0,
              help="length of a sampling cell along the travel (paper: 200)"),
    ParamSpec("cell_count", 5, "-", kind="int", lo=2, hi=1000, help="sampling cells (paper: 5, 1000 mm)"),
    ParamSpec("sampling_start_s", 2.0, "s", lo=0.0, hi=1e4,
              help="time at which the strip's first cell starts under the outlet (start-up transient)"),
    ParamSpec("flow_window_s", 0.05, "s", lo=1e-3, hi=10.0, help="window of the mass-flow and torque series"),
    ParamSpec("stiffness_scale", 1.0, "-", lo=1e-4, hi=1.0,
              help="factor on the fertilizer's Young's modulus (1 = Table 13; < 1 runs faster, softer)"),
    ParamSpec("frame_interval_s", 0.02, "s", lo=1e-4, hi=100.0,
              help="simulated time between frames when frames are written"),
    time_step_spec(),
), MATERIAL_NAMES + (GROUND,)))

SHARED = ("stiffness_scale", "dt", "fertilizer_mass_g", "cell_length_mm", "cell_count", "sampling_start_s",
          "flow_window_s", "frame_interval_s")
"""Parameters every world of a batch must share (one material table, one time step, one run length)."""


def device_params(p) -> dict:
    """The :class:`~warpdem.geometry.MeteringDeviceParams` fields (SI) of one world's parameters; the device's
    gaps are checked against the scene's particle sizes."""
    sizes = paper_size_distribution()
    return {
        "particle_diameter_min": sizes.diameter_min,
        "particle_diameter_max": sizes.diameter_max,
        "inscribed_diameter": 1e-3 * p["inscribed_diameter_mm"],
        "grooves": int(p["grooves"]),
        "lead_angle_deg": float(p["lead_angle_deg"]),
        "working_length": 1e-3 * p["working_length_mm"],
        "flap_angle_deg": float(p["flap_angle_deg"]),
        "resolution": int(p["wheel_resolution"]),
        "max_twist_step_deg": float(p["wheel_twist_step_deg"]),
    }


def factory_box(geometry: dict, device: dict, height: float, depth: float, span: str = "hopper") -> BoxRegion:
    """The largest axis-aligned box inside the hopper frustum between ``height`` and ``height + depth`` [m]
    above its outlet: the frustum's cross-section grows linearly from the outlet slot (housing width in x,
    inlet width in y) to the square top over the sloped height, then stays (the rim). ``span="wheel"`` keeps
    only its part over the fluted wheel, x in [0, L], so no fertilizer is generated over the blocking wheel."""
    d = MeteringDeviceParams.from_dict(device)
    lo_mesh, hi_mesh = geometry["hopper"].mesh.bounds
    z0 = float(lo_mesh[2])
    top = min(height + depth, d.hopper_height + d.hopper_rim)
    if top - height < 2 * paper_size_distribution().diameter_max / 2 + 1e-4:
        raise ParameterError("factory_depth_mm", 1e3 * depth, "a box that fits below the hopper's top "
                             f"({1e3 * (d.hopper_height + d.hopper_rim - height):.0f} mm above factory_height_mm)")
    frac = min(height / d.hopper_height, 1.0)
    half_x = 0.5 * (d.housing_width + (d.hopper_top - d.housing_width) * frac)
    half_y = 0.5 * (d.inlet_width + (d.hopper_top - d.inlet_width) * frac)
    cx = 0.5 * float(lo_mesh[0] + hi_mesh[0])
    x0, x1 = cx - half_x, cx + half_x
    if span == "wheel":
        x0, x1 = max(x0, 0.0), min(x1, d.wheel.working_length)
    return BoxRegion((x0, -half_y, z0 + height), (x1, half_y, z0 + top))


def time_step_advice(fertilizer, walls, radius: float, impact_speed: float = IMPACT_SPEED,
                     contact: ContactModel | None = None) -> TimeStepAdvice:
    """Rayleigh time of the smallest fertilizer particle (``radius`` [m]) and the shortest contact time of its
    contacts with another such particle and with each of ``walls`` (Materials) at ``impact_speed`` [m/s], for
    the ``contact`` model (default Hertz–Mindlin). (The solver's own advice sees the reserved slots, which carry
    the largest radius.)"""
    contact = ContactModel() if contact is None else contact
    e_star = contact.effective_youngs_modulus
    mass = fertilizer.density * 4.0 / 3.0 * math.pi * radius**3
    sample = (radius, mass, fertilizer, [e_star(fertilizer, fertilizer)], [e_star(fertilizer, w) for w in walls])
    return contact.sample_advice([sample], impact_speed)


def run_duration(p) -> float:
    """Simulated time [s]: the strip's start, its length at the forward speed, and 0.1 s (or 100 mm of travel,
    whichever is longer) for the last particles of the strip to land."""
    v = p["forward_speed_m_per_s"]
    strip = 1e-3 * p["cell_length_mm"] * p["cell_count"] / v
    return p["sampling_start_s"] + strip + max(0.1, 0.1 / v)


class LandingRecorder:
    """Where and when each particle first touches its world's ground plane, in ground coordinates, recorded on
    the device (:func:`warpdem.kernels.sensors.record_landings`, one launch per hook, nothing read back).

    ``ground_height`` [world_count] m, ``ground_speed`` [world_count] m/s (the ground surface moves at −V ŷ, so
    the ground point under y at time t has the fixed coordinate s = y + V t). Call as a hook. Arrays over the
    particle slots, read from the device when asked: ``landed`` (bool), ``landing_time`` [s], ``landing_s`` [m],
    ``landing_mass`` [kg], ``ever_active`` (bool) and ``mass`` [kg] (each slot's mass when first seen active).
    """

    def __init__(self, model, ground_height, ground_speed):
        n = model.particle_count
        self.device = model.device
        self.particle_world = model.particle_world
        with wp.ScopedDevice(self.device):
            self.ground_height = wp.array(np.asarray(ground_height, np.float64), dtype=wp.float64)
            self.ground_speed = wp.array(np.asarray(ground_speed, np.float64), dtype=wp.float64)
            self._ever_active = wp.zeros(n, dtype=wp.int32)
            self._mass = wp.zeros(n, dtype=wp.float64)
            self._landed = wp.zeros(n, dtype=wp.int32)
            self._landing_time = wp.full(n, math.nan, dtype=wp.float64)
            self._landing_s = wp.full(n, math.nan, dtype=wp.float64)
            self._landing_mass = wp.zeros(n, dtype=wp.float64)
            self._prev_q = wp.zeros(n, dtype=wp.vec3)
            self._prev_active = wp.zeros(n, dtype=wp.int32)
        self._prev_t = 0.0
        self._has_prev = 0
        self._ground = warp_struct(LandingGround, height=self.ground_height, speed=self.ground_speed,
                                   tolerance=wp.float64(LANDING_TOLERANCE))
        self._landings = warp_struct(Landings, ever_active=self._ever_active, slot_mass=self._mass,
                                     landed=self._landed, time=self._landing_time, s=self._landing_s,
                                     mass=self._landing_mass)

    def __call__(self, sim) -> None:
        self.sample(sim.state.time, sim.state.particle_q, sim.state.particle_active, sim.model.particle_radius,
                    sim.model.particle_mass)

    def sample(self, t: float, q, active, radius, mass) -> None:
        """Record new landings at time ``t`` [s] from positions q [n, 3] m, active [n], radius [n] m, mass [n] kg
        (Warp arrays on the recorder's device, or NumPy arrays, copied there)."""
        def dev(x, dtype):
            return x if isinstance(x, wp.array) else wp.array(np.asarray(x), dtype=dtype, device=self.device)

        q, active = dev(np.asarray(q, np.float32) if not isinstance(q, wp.array) else q, wp.vec3), \
            dev(np.asarray(active, np.int32) if not isinstance(active, wp.array) else active, wp.int32)
        radius = dev(np.asarray(radius, np.float32) if not isinstance(radius, wp.array) else radius, float)
        mass = dev(np.asarray(mass, np.float32) if not isinstance(mass, wp.array) else mass, float)
        launch_record_landings(self.device, particle_world=self.particle_world, particle_radius=radius,
                               particle_mass=mass, ground=self._ground, time=t, previous_time=self._prev_t,
                               has_previous=self._has_prev, particle_q_prev_in=self._prev_q,
                               particle_active_prev_in=self._prev_active, particle_q_in=q, particle_active_in=active,
                               landings_out=self._landings)
        wp.copy(self._prev_q, q)
        wp.copy(self._prev_active, active)
        self._prev_t, self._has_prev = float(t), 1

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the per-slot records and the previous
        sample (positions [m], active flags, time [s], whether there was one)."""
        return {**warp_arrays(self, "_ever_active", "_mass", "_landed", "_landing_time", "_landing_s",
                              "_landing_mass", "_prev_q", "_prev_active"), "_prev_t": float, "_has_prev": int}

    @property
    def landed(self) -> np.ndarray:
        return self._landed.numpy().astype(bool)

    @property
    def ever_active(self) -> np.ndarray:
        return self._ever_active.numpy().astype(bool)

    @property
    def mass(self) -> np.ndarray:
        return self._mass.numpy().copy()

    @property
    def landing_time(self) -> np.ndarray:
        return self._landing_time.numpy().copy()

    @property
    def landing_s(self) -> np.ndarray:
        return self._landing_s.numpy().copy()

    @property
    def landing_mass(self) -> np.ndarray:
        return self._landing_mass.numpy().copy()


@dataclass
class StageGate:
    """A flow gate at one stage of the granules' path (:data:`STAGES`), sampled by the scene's gate hook.

    ``gate``: a :class:`warpdem.engine.sensors.PlaneGate` or :class:`~warpdem.engine.sensors.CylinderGate` whose
    ``mass_in`` is the downstream direction; ``height``: per world, the height z [m] granules leave the gate from
    (the sampling window of the stage is the strip's, earlier by the free fall from there to the ground);
    ``worlds``: the worlds the stage exists in (None: all; the delivery tube of a gap effect hangs in some)."""

    gate: object
    height: list
    worlds: frozenset | None = None

    checkpoint_static = ("height", "worlds")

    def checkpoint_state(self) -> dict:
        return {"gate": Part()}


@dataclass
class MeteringOutputs(SceneOutputs):
    """The device's sensors and geometry beside the shared outputs: ``landing`` (:class:`LandingRecorder`),
    ``gate`` (the :class:`warpdem.engine.sensors.PlaneGate` under the outlets at height ``gate_z`` [m]), the
    per-world ``geometries`` (:func:`warpdem.geometry.metering_device_geometry`) and ``stage_gates`` (stage
    name -> :class:`StageGate`: ``wheel`` and ``outlet`` from the build; a gap effect may add ``tube_exit``)."""

    landing: object = None
    gate: object = None
    geometries: list = field(default_factory=list)
    gate_z: float = 0.0
    stage_gates: dict = field(default_factory=dict)

    checkpoint_static = SceneOutputs.checkpoint_static + ("geometries", "gate_z")

    def checkpoint_state(self) -> dict:
        return {**super().checkpoint_state(), "landing": Maybe(Part()), "gate": Maybe(Part()),
                "stage_gates": DictOf(Part())}


GATE_PATH_STAGE = {"wheel": "conveying", "outlet": "outlet", "tube_exit": "free fall", "cells": "ground"}
"""The path stage (:data:`warpdem.scenes.diagnosis.PATH_STAGES`) of each stage gate of :data:`STAGES`: the grooves'
discharge ends the conveying, a delivery tube's exit ends the fall."""
HARMONICS = 3
"""Harmonics of the groove-passing frequency reported (fewer where the flow sampling cannot resolve them)."""


def groove_frequency(params) -> float:
    """Groove-passing frequency Z n / 60 [Hz] of a metering world's parameters."""
    return int(params["grooves"]) * float(params["shaft_speed_rpm"]) / 60.0


def flow_harmonics_of(params, result) -> list[float] | None:
    """``flow_harmonics_g_per_s`` of one world: the amplitudes [g/s] of its outlet mass flow at k · Z n/60
    (:func:`warpdem.scenes.measure.flow_harmonics` on the windowed series ``mass_flow_g_per_s``, samples every
    ``flow_window_s``, over the window the sampling strip catches, extended back to MIN_PERIODS periods where
    the run has them); None for a result without the series. Harmonics at or above the Nyquist frequency
    1 / (2 · flow_window_s) are not reported; when the run is shorter than 4 periods, none are."""
    if "mass_flow_g_per_s" not in result:
        return None
    return flow_harmonics(result["mass_flow_g_per_s"].value, result["flow_time_s"].value,
                          result["sampling_window_s"].value, groove_frequency(params), float(params["flow_window_s"]),
                          HARMONICS)


_MASS = (0.0, NON_NEGATIVE, "a mass")
_TUBE = "a delivery tube: the delivery_tube effect adds its exit gate"
_FLOW_SETUP = ("mean_mass_flow_g_per_s", "cell_masses_g", "mean_cell_mass_g", "shaft_torque_N_m")
DIAGNOSIS = Diagnosis(
    observables=(
        # Table 20: 5 repeats of the soil-bin test at the optimum, five 200 mm cells each
        Observable("cell_masses_g", "g", "mass in sampling cell k (1 = first along the travel)", "cell_count",
                   stage="ground", bounds=_MASS, measurement_cv=MeasurementCV(
                       0.100, 20.0, "Table 20: replicate CV of the five cells over the 5 repeats, pooled "
                       "(9.0–11.7 % per cell; ν = 5 × 4)")),
        Observable("cvfu_pct", "%", "coefficient of variation of the cell masses, 100 · sample SD / mean",
                   stage="ground", bounds=(0.0, NON_NEGATIVE, "a coefficient of variation"),
                   measurement_cv=MeasurementCV(0.138, 4.0, "Table 20: CV of the 5 repeats' CVFU (7.03–10.06 %)")),
        Observable("mean_cell_mass_g", "g", "mean of the cell masses", stage="ground", bounds=_MASS,
                   measurement_cv=MeasurementCV(0.045, 4.0, "Table 20: CV of the 5 repeats' mean cell mass")),
        Observable("mean_mass_flow_g_per_s", "g/s", "mean outlet mass flow over the window the cells sample",
                   stage=GATE_PATH_STAGE["outlet"], bounds=(0.0, NON_NEGATIVE, "a mass flow")),
        # the stage gates (STAGES) beyond the outlet's mean flow, each at its path stage
        Observable("wheel_mass_g", "g", "mass the grooves discharged at the wheel over that window (net outward "
                   "through the tip circle outside the inlet's arc)", stage=GATE_PATH_STAGE["wheel"]),
        Observable("wheel_flow_g_per_s", "g/s", "mean groove discharge at the wheel over that window",
                   stage=GATE_PATH_STAGE["wheel"]),
        Observable("outlet_mass_g", "g", "mass through the outlet over that window", stage=GATE_PATH_STAGE["outlet"]),
        Observable("tube_exit_mass_g", "g", "mass that fell past a delivery tube's exit height over that window",
                   stage=GATE_PATH_STAGE["tube_exit"], only_with=_TUBE),
        Observable("tube_exit_flow_g_per_s", "g/s", "mean flow past a delivery tube's exit height",
                   stage=GATE_PATH_STAGE["tube_exit"], only_with=_TUBE),
        Observable("cells_mass_g", "g", "mass in all the sampling cells together", stage=GATE_PATH_STAGE["cells"]),
        Observable("cells_flow_g_per_s", "g/s", "flow the cells received: their mass · forward speed / strip "
                   "length", stage=GATE_PATH_STAGE["cells"]),
        Observable("shaft_torque_N_m", "N m", "mean torque the shaft supplies over that window",
                   stage="groove filling"),
        Observable("flow_harmonics_g_per_s", "g/s", "amplitude of the outlet mass flow at k × the "
                   "groove-passing frequency Z·n/60", HARMONICS, stage="outlet",
                   bounds=(0.0, NON_NEGATIVE, "an amplitude"), derive=flow_harmonics_of),
    ),
    # the blocking wheel and flap are PA, the housing PC, the fluted wheel PLA
    contacts=ContactHypotheses(moves={"restitution": ("cvfu_pct",),
                                      "sliding_friction": ("mean_mass_flow_g_per_s", "cell_masses_g"),
                                      "rolling_friction": ("cell_masses_g",)},
                               self_contact=True, stiffness=("mean_mass_flow_g_per_s",), walls=("PA", "PC", "PLA")),
    # priors: our choice — a mis-set or mis-read rig, a few tens of per cent; not in any paper
    setup=(
        Setup("shaft_speed_rpm", "factor", 0.8, 1.25, log=True, check_by="measure the shaft speed (a tachometer, "
              "or the groove-passing frequency Z n/60 in the outlet flow)",
              moves=("mean_mass_flow_g_per_s", "flow_harmonics_g_per_s", "cell_masses_g", "mean_cell_mass_g",
                     "shaft_torque_N_m")),
        Setup("working_length_mm", "factor", 0.7, 1.3, check_by="measure the wheel's exposed working length L",
              moves=_FLOW_SETUP),
        Setup("forward_speed_m_per_s", "factor", 0.8, 1.25, log=True, check_by="time the soil bin's carriage over "
              "a known length", moves=("cell_masses_g", "mean_cell_mass_g")),
        Setup("fertilizer_mass_g", "factor", 0.5, 2.0, log=True, check_by="weigh the hopper's fill",
              moves=_FLOW_SETUP),
    ),
    # the scene has no parameter for the fertilizer's bulk density or size distribution
    setup_missing=("bulk density", "size distribution", "fill height in the hopper"),
    test_setup=("cell_length_mm", "fertilizer_mass_g", "forward_speed_m_per_s"),
    selftest=SelftestCase(
        conditions=[{"shaft_speed_rpm": 25.0}, {"shaft_speed_rpm": 45.0}, {"shaft_speed_rpm": 35.0,
                                                                           "flap_angle_deg": 5.0},
                    {"shaft_speed_rpm": 35.0}],
        heldout=[3], effects=["cohesion", "delivery_tube", "shaft_ripple"],
        # `tiny` drops its 25 g straight onto a fast wheel (90 rpm) and samples from 0.65 s: at the study's
        # 25-45 rpm its grooves have not filled by then and every cell is empty (a selftest of 1 120 worlds
        # found 0 detectable cases); 70-100 rpm deliver into all five cells
        preset_conditions={"tiny": ([{"shaft_speed_rpm": 70.0}, {"shaft_speed_rpm": 100.0},
                                     {"shaft_speed_rpm": 90.0, "flap_angle_deg": 5.0}, {"shaft_speed_rpm": 90.0}],
                                    [3])},
        # the forward speed is the shaft speed's alias on the cell masses (mass per cell ∝ n / v), not on the
        # mean outlet flow: a candidate, not hidden
        parameters=["pair.fertilizer.fertilizer.sliding_friction", "pair.fertilizer.PLA.sliding_friction",
                    "setup.forward_speed_m_per_s"],
        # three magnitudes per cause: at tiny one draw each left no case detectable (own held-out z 1.3-3.2
        # against the ledger's Holm-corrected Welch threshold; ~380 granules, cells of 1-2 g)
        hidden_parameters=["pair.fertilizer.PLA.sliding_friction"], magnitudes=3, redraws=2, grid_points=3,
        hidden_setup=["setup.shaft_speed_rpm", "setup.working_length_mm"],
        lattice=0.25,
        observables=("cell_masses_g", "cvfu_pct", "mean_cell_mass_g", "mean_mass_flow_g_per_s"),
        excluded={"ground_bounce": "left out of the default case: the cells record the first ground contact, "
                                   "so a bounce on soil changes no cell mass (--effects all adds it)",
                  "housing_vibration": "left out of the default case for time (--effects all adds it)",
                  "size_width": "left out of the default case for time (--effects all adds it)",
                  "air_drag": "left out of the default case for time (--effects all adds it)"}),
    mechanisms=frozenset({"ground_impact", "outlet", "rotating_body", "housing", "factory_fill"}),
)
"""What the gap diagnosis needs of the metering device (:mod:`warpdem.scenes.diagnosis`)."""


class MeteringScene(Scene):
    name = NAME
    description = "fluted-wheel fertilizer metering device over a moving ground: cell masses, CVFU, flow, torque"
    params = PARAMS
    force_dt = False
    presets = {
        # CI: 25 g (~380 particles) dropped straight onto the fluted part of a coarser wheel turning fast, so its
        # grooves and the flap fill within 0.5 s and the five 40 mm cells of a 200 mm strip all receive mass
        # (also at the structural BBD's corners, D 34-42 mm, Z 5-7, theta 60-70 deg); a shaft at the operating
        # BBD's 25 rpm has not filled the device by then (it takes about 1.3 s)
        "tiny": {"fertilizer_mass_g": 25.0, "factory_height_mm": 0.0, "factory_depth_mm": 40.0,
                 "factory_span": "wheel", "shaft_speed_rpm": 90.0, "wheel_resolution": 9,
                 "wheel_twist_step_deg": 6.0, "cell_length_mm": 40.0, "sampling_start_s": 0.65,
                 "stiffness_scale": 0.01, "ground_drop_mm": 60.0, "frame_interval_s": 0.05},
        # minutes on a CPU: ~2300 particles over the wheel keep it flooded for the five 200 mm cells; the flow
        # is steady from about 1.55 s, so the strip starts at 1.8 s (it samples what left the outlet from 1.6 s)
        "small": {"fertilizer_mass_g": 150.0, "factory_height_mm": 10.0, "factory_depth_mm": 100.0,
                  "sampling_start_s": 1.8, "stiffness_scale": 0.03, "frame_interval_s": 0.02},
        # the study: 2 kg at 5 kg/s generated at the top of the hopper, Table 13 stiffness
        "paper": {},
        # the study's geometry, mass and rate with the fertilizer softened (E × 0.3, 0.1, 0.03: dt 13.9, 21.5 and
        # 34.7 µs against paper's 7.93 µs, 1.7, 2.7 and 4.4 × fewer steps): candidates for a reduced preset, to be
        # chosen with `warpdem bench softening` (README, "The study's scale") as the softest that agrees with
        # `paper` within the seed noise
        "paper-soft-0.3": {"stiffness_scale": 0.3},
        "paper-soft-0.1": {"stiffness_scale": 0.1},
        "paper-soft-0.03": {"stiffness_scale": 0.03},
    }
    headline = ("cell_masses_g", "cvfu_pct", "mean_mass_flow_g_per_s", "shaft_torque_N_m")
    diagnosis = DIAGNOSIS

    conventions = {"shaft_torque_N_m": TORQUE_CONVENTION, "shaft_torque_over_time_N_m": TORQUE_CONVENTION,
                   **{key: f"stage '{name}': {what}, over the window of the discharge the strip samples"
                      for name, mass, flow, what in STAGES for key in (mass, flow)}}

    def write_outputs(self, out, results, worlds, seeds):
        """cell_masses.csv, mass_flow.csv and mass_flow_torque.png (:mod:`warpdem.scenes.metering_outputs`)."""
        return write_outputs(out, results, worlds, seeds)

    def build(self, worlds, seeds, device=None) -> Simulation:
        check_shared(worlds, SHARED)
        p0 = worlds[0]
        W = len(worlds)
        sizes = paper_size_distribution()
        fertilizer = softened_fertilizer(p0["stiffness_scale"])
        b = ModelBuilder(W)
        b.gravity = (0.0, 0.0, -G)
        b.add_material(fertilizer)  # before add_paper_materials, which adds only the materials still missing
        capacity = slot_capacity(sizes, 1e-3 * p0["fertilizer_mass_g"], fertilizer.density)
        cache = {}
        built = [add_world(b, p, w, int(seeds[w]), fertilizer, sizes, capacity, cache) for w, p in enumerate(worlds)]
        outlets = [x.geometry["outlet"] for x in built]
        ground_z = [x.ground_height for x in built]
        set_domain(b, [x.geometry for x in built], outlets, ground_z)
        model, state = b.finalize(device, rolling_model="epsd")

        walls = [MATERIALS[m] for m in MACHINE_MATERIALS] + [b.materials.materials[b.materials.index(GROUND)]]
        advice = time_step_advice(fertilizer, walls, 0.5 * sizes.diameter_min, contact=model.contact)
        dt = advice.default_dt if p0["dt"] is None else advice.check(p0["dt"], self.force_dt)
        solver = Solver(model, state, dt=dt, force_dt=True)  # checked above against the smallest particle
        stage = b.stages[0].stage

        gate, gate_z = outlet_gate(outlets, W, model.device)
        wheel, wheel_bottom = discharge_gate([x.device for x in built], W, model.device)
        factories = [x.factory for x in built]
        feeder = DeviceFeeder(model, factories, [x.slots for x in built], HOOK_INTERVAL)
        landing = LandingRecorder(model, ground_z, [x.ground_speed for x in built])

        sim = Simulation(model, state, solver, list(worlds), list(seeds), duration=max(map(run_duration, worlds)),
                         hook_interval=HOOK_INTERVAL)
        stage_gates = {"wheel": StageGate(wheel, [wheel_bottom] * W), "outlet": StageGate(gate, [gate_z] * W)}
        sim.outputs = MeteringOutputs(factories=factories, feeder=feeder, mesh_stage=stage, rotating_bodies=ROTATING,
                                      outlets=outlets, ground_height=ground_z, advice=advice, landing=landing,
                                      gate=gate, geometries=[x.geometry for x in built], gate_z=gate_z,
                                      stage_gates=stage_gates)

        def record_torque(s):
            stage.record(s.solver)

        sim.hooks += [feeder, landing, sample_gate, record_torque]
        bodies = [x.bodies for x in built]
        sim.bodies = lambda: body_meshes(stage, bodies, state.time)
        return sim

    def measure(self, sim):
        out = []
        o = sim.outputs
        feeder, landing, stage = o.feeder, o.landing, o.mesh_stage
        state, model = sim.state, sim.model
        active = state.particle_active.numpy().astype(bool)
        world = model.particle_world.numpy()
        # read from the device once: each slot's mass when first active [kg], the landings, the delivered mass,
        # each stage gate's history (net mass downstream per interval [intervals, W] kg)
        mass, landed, ever_active = landing.mass, landing.landed, landing.ever_active
        landing_s, landing_mass, generated = landing.landing_s, landing.landing_mass, feeder.generated_mass
        gates = {name: (np.array(g.gate.interval_start), np.array(g.gate.times), g.gate.mass_in - g.gate.mass_out, g)
                 for name, g in o.stage_gates.items()}
        start, end, outlet_net, _ = gates["outlet"]
        flow_t, flow = windowed(start, end, outlet_net, sim.worlds[0]["flow_window_s"])
        left = state.world_left_domain.numpy()
        for w, p in enumerate(sim.worlds):
            mine = world == w
            v = p["forward_speed_m_per_s"]
            length = 1e-3 * p["cell_length_mm"]
            n_cells = int(p["cell_count"])
            t0 = p["sampling_start_s"]
            strip_time = n_cells * length / v
            s0 = float(o.outlets[w].center[1]) + v * t0
            edges = s0 + length * np.arange(n_cells + 1)
            sel = mine & landed
            cells, _ = np.histogram(landing_s[sel], bins=edges, weights=landing_mass[sel])
            cells_g = 1e3 * cells
            cv = cvfu(cells_g) if cells_g.mean() > 0 else math.nan
            stages = {}
            for name, (g_start, g_end, net, g) in gates.items():
                if g.worlds is None or w in g.worlds:
                    window = stage_window(t0, strip_time, g.height[w], o.ground_height[w])
                    stages[name] = window_total(g_start, g_end, net[:, w], window) + (window,)
            window = stages["outlet"][2]
            torque_t, torque = shaft_torque(stage, w)
            tq_window = (torque_t > window[0]) & (torque_t <= window[1] + 1e-9)
            torque_start = np.concatenate([[0.0], torque_t[:-1]])
            _, torque_series = windowed(torque_start, torque_t, torque * (torque_t - torque_start), p["flow_window_s"])
            ever = mine & ever_active
            on_ground = float(mass[ever & landed].sum())
            in_device = float(mass[ever & active & ~landed].sum())
            gone = float(mass[ever & ~active & ~landed].sum())
            r = {
                "cell_masses_g": Measurement(cells_g.tolist(), "g"),
                "cvfu_pct": Measurement(cv, "%"),
                "mean_cell_mass_g": Measurement(float(cells_g.mean()), "g"),
                "mass_flow_g_per_s": Measurement((1e3 * flow[:, w]).tolist(), "g/s"),
                "flow_time_s": Measurement(flow_t.tolist(), "s"),
            }
            stages["cells"] = (float(cells.sum()), strip_time, None)
            for name, mass_key, flow_key, _ in STAGES:
                if name in stages:
                    total, span, _ = stages[name]
                    r[mass_key] = Measurement(1e3 * total, "g")
                    r[flow_key] = Measurement(1e3 * total / span if span > 0 else math.nan, "g/s")
            r.update({
                "shaft_torque_N_m": Measurement(float(np.mean(torque[tq_window])) if tq_window.any() else math.nan,
                                                "N m", sd=float(np.std(torque[tq_window])) if tq_window.any() else None),
                "shaft_torque_over_time_N_m": Measurement(torque_series[:, 0].tolist(), "N m"),
                "generated_g": Measurement(1e3 * float(generated[w]), "g"),
                "in_device_g": Measurement(1e3 * in_device, "g"),
                "on_ground_g": Measurement(1e3 * on_ground, "g"),
                "left_domain_g": Measurement(1e3 * gone, "g"),
                "left_domain_count": Measurement(int(left[w]), ""),
                "landed_outside_strip_g": Measurement(1e3 * (on_ground - float(cells.sum())), "g"),
                "sampling_window_s": Measurement(list(window), "s"),
                "dt_s": Measurement(sim.solver.dt, "s"),
            })
            out.append(r)
        return out


class MeteringWorld(NamedTuple):
    """What :func:`add_world` adds for one world: its device geometry and parameters, its ground, its factory."""

    geometry: dict
    """:func:`warpdem.geometry.metering_device_geometry` of the world's device."""
    device: dict
    """Its :class:`~warpdem.geometry.MeteringDeviceParams` fields (:func:`device_params`)."""
    ground_height: float
    """Height z of the ground plane [m], ``ground_drop_mm`` below the outlet."""
    ground_speed: float
    """Speed of the ground surface towards −y [m/s] (the forward speed)."""
    factory: Factory
    slots: np.ndarray
    """The particle slots reserved for the factory."""
    bodies: list
    """(name, vertices [v, 3] m, faces [t, 3], rotating) of each mesh body, for the frames."""


def add_world(b: ModelBuilder, p, w: int, seed: int, fertilizer, sizes, capacity: int, cache: dict) -> MeteringWorld:
    """World ``w`` of parameters ``p``: the study's materials and the ground's, the device's parts as mesh bodies
    (the wheel of ``material`` and the blocking wheel turning with the shaft), the moving ground plane and the
    fertilizer factory (``fertilizer`` of the size distribution ``sizes``) with ``capacity`` reserved slots.
    ``cache`` shares one geometry among worlds of the same device parameters."""
    add_paper_materials(b, p, w, main=p["material"])
    add_ground_material(b, p, w)
    dev = device_params(p)
    key = tuple(sorted(dev.items()))
    if key not in cache:
        cache[key] = metering_device_geometry(dev)
    geom = cache[key]
    omega = p["shaft_speed_rpm"] * 2.0 * math.pi / 60.0
    axis = geom["wheel_axis"]
    world_bodies = []
    for name, part in mesh_parts(geom).items():
        material = p["material"] if name == "wheel" else part.material
        kin = Kinematics.rotate(axis.point, axis.direction, omega) if part.role == "rotating" else None
        verts = np.asarray(part.mesh.vertices, np.float64)
        faces = np.asarray(part.mesh.faces, np.int64)
        add_mesh_body(b, (verts, faces), material, world=w, kinematics=kin, name=name)
        world_bodies.append((name, verts, faces, part.role == "rotating"))
    z_g = float(geom["outlet"].center[2]) - 1e-3 * p["ground_drop_mm"]
    v = p["forward_speed_m_per_s"]
    b.add_plane((0.0, 0.0, z_g), (0.0, 0.0, 1.0), GROUND, world=w, velocity=(0.0, -v, 0.0))
    region = factory_box(geom, dev, 1e-3 * p["factory_height_mm"], 1e-3 * p["factory_depth_mm"], p["factory_span"])
    factory = Factory(region, sizes, fertilizer.density, rate=p["generation_rate_kg_per_s"],
                      total_mass=1e-3 * p["fertilizer_mass_g"], total_count=capacity, seed=seed, world=w)
    slots = b.add_factory(factory, capacity, 0.5 * sizes.diameter_max, FERTILIZER)
    return MeteringWorld(geom, dev, z_g, v, factory, slots, world_bodies)


def set_domain(b: ModelBuilder, geometries: list[dict], outlets: list, ground_z: list[float]) -> None:
    """The domain: the hoppers' extent in x and above, from the ground (20 mm below the lowest) and
    :data:`RUNOUT` downstream of the outlets (landed particles ride out of it and are dropped)."""
    lo = np.min([g["hopper"].mesh.bounds[0] for g in geometries], axis=0)
    hi = np.max([g["hopper"].mesh.bounds[1] for g in geometries], axis=0)
    y_out = min(float(o.center[1]) for o in outlets)
    b.set_domain((lo[0] - 0.05, y_out - RUNOUT, min(ground_z) - 0.02), (hi[0] + 0.05, hi[1] + 0.05, hi[2] + 0.05))


def outlet_gate(outlets: list, world_count: int, device=None) -> tuple[PlaneGate, float]:
    """The outlet's stage gate: a :class:`~warpdem.engine.sensors.PlaneGate` facing down :data:`GATE_DROP` below
    the lowest outlet, 10 mm wider than the outlets on every side. Returns (gate, its height z [m])."""
    gate_z = min(float(o.center[2]) for o in outlets) - GATE_DROP
    y0 = min(float(o.center[1] - o.size[1] / 2) for o in outlets) - 0.01
    y1 = max(float(o.center[1] + o.size[1] / 2) for o in outlets) + 0.01
    cx = float(outlets[0].center[0])
    half_x = max(o.size[0] for o in outlets) / 2 + 0.01
    gate = PlaneGate((cx, 0.5 * (y0 + y1), gate_z), (0.0, 0.0, -1.0), (half_x, 0.5 * (y1 - y0)),
                     u_axis=(1.0, 0.0, 0.0), world_count=world_count, device=device)
    return gate, gate_z


def sample_gate(sim) -> None:
    """The hook sampling every stage gate of ``sim``, including those an effect adds after the build."""
    for g in sim.outputs.stage_gates.values():
        g.gate.sample(sim.state.time, sim.state.particle_q, particle_mass=sim.model.particle_mass,
                      particle_world=sim.model.particle_world, particle_active=sim.state.particle_active, read=False)


def stage_window(sampling_start: float, strip_time: float, height: float, ground_height: float) -> tuple:
    """(start, end) [s] of the discharge through a gate at ``height`` [m] that the strip samples: the strip's
    ``strip_time`` [s] from ``sampling_start`` [s], earlier by the free fall from rest from the gate to the ground
    at ``ground_height`` [m], sqrt(2 h / g) (an upper bound on the transit: granules leave a gate moving; at a
    steady flow the shift changes a window's mass only by the change of what is held in between)."""
    fall = math.sqrt(2.0 * max(height - ground_height, 0.0) / G)
    return sampling_start - fall, sampling_start - fall + strip_time


def window_total(start, end, amount, window) -> tuple[float, float]:
    """(sum of the per-interval ``amount`` [k] over the sample intervals [start_k, end_k] s lying in ``window``
    (start, end) s, total length [s] of those intervals)."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    inside = (start >= window[0] - 1e-9) & (end <= window[1] + 1e-9)
    return float(np.asarray(amount, float)[inside].sum()), float(np.sum(end[inside] - start[inside]))


def discharge_gate(devices: list[dict], world_count: int, device=None) -> tuple[CylinderGate, float]:
    """The wheel's stage gate for the worlds' :class:`~warpdem.geometry.MeteringDeviceParams` fields ``devices``:
    a :class:`~warpdem.engine.sensors.CylinderGate` on the tip circle (the geometry's frame: axis +x through the
    origin, angles from +y towards +z) over the housing's width and the sector outside the inlet, from the brush
    (where the seal starts) the positive way round through the seal, the discharge under the wheel and the +y
    side up to the baffle. Its net outward mass is what the grooves discharge: the seals and the baffle leave
    granules no other way from the inlet to the outlet, and the inlet's arc, where the grooves fill, is left
    out. Returns (gate, z [m] of the wheel's lowest point)."""
    layouts = set()
    for dev in devices:
        d = MeteringDeviceParams.from_dict(dev)
        o = housing_outline(d)
        edge = o["baffle"][1]
        layouts.add((d.wheel.outer_diameter / 2, d.housing_width, o["seal_deg"][0],
                     float(np.degrees(np.arctan2(edge[1], edge[0])))))
    if len(layouts) != 1:  # the tip circle, housing and seals are the layout's, not a world's parameters
        raise ParameterError("worlds", sorted(layouts), "one tip circle, housing width, brush and baffle for a batch")
    radius, width, brush, baffle = layouts.pop()
    gate = CylinderGate((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), radius, (0.0, width), (brush, baffle + 360.0),
                        u_axis=(0.0, 1.0, 0.0), world_count=world_count, device=device)
    return gate, -radius


def windowed(start, end, amount, window: float):
    """Sum per-interval amounts (intervals [start_k, end_k] s, ``amount`` [k, c]) into consecutive windows of
    ``window`` [s] from the first start and divide by the window: returns (window centres [m] s, rates [m, c]
    per second). An interval counts in the window that holds its end."""
    start = np.asarray(start, float)
    end = np.asarray(end, float)
    amount = np.asarray(amount, float).reshape(len(end), -1)
    if end.size == 0:
        return np.zeros(0), np.zeros((0, amount.shape[1]))
    t0 = float(start.min())
    count = max(1, int(math.ceil((float(end.max()) - t0) / window - 1e-9)))
    k = np.clip(np.ceil((end - t0) / window - 1e-9).astype(int) - 1, 0, count - 1)
    sums = np.zeros((count, amount.shape[1]))
    np.add.at(sums, k, amount)
    return t0 + window * (np.arange(count) + 0.5), sums / window


def shaft_torque(stage, world: int) -> tuple[np.ndarray, np.ndarray]:
    """(sample times [k] s, torque [k] N m) the shaft supplies to the fluted and blocking wheels of ``world``:
    minus the particles' reaction torque about the wheel axis, averaged over each sample interval."""
    total = 0.0
    for name in ROTATING:
        b = stage.index(name, world)
        hist = stage.history(b)
        axis = np.asarray(stage.kinematics[b].axis_direction, float)
        total = total - hist["torque_mean"] @ axis
    keep = np.isfinite(total)  # a sample taken at the time of the previous one spans nothing
    return hist["time"][keep], total[keep]


def body_meshes(stage, bodies, time: float):
    """io.BodyMesh of every body of every world at ``time`` [s] (the wheel turned by its kinematics)."""
    out = []
    for w, world_bodies in enumerate(bodies):
        for name, verts, faces, rotating in world_bodies:
            b = stage.index(name, w)
            rot, shift = stage.kinematics[b].pose(time)
            out.append(BodyMesh(name, verts, faces, position=shift, quaternion=rotation_to_quaternion(rot),
                                world_id=w, axis=np.asarray(stage.kinematics[b].axis_direction) if rotating else None,
                                fields={"torque": stage.torque(b)}))
    return out


SCENE = MeteringScene()
