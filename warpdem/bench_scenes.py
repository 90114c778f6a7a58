"""Scene benchmarks of ``warpdem bench``: ``drum``, ``metering`` and ``batch`` (issue 7). Each writes the fields
of ``settle`` (:mod:`warpdem.bench`) plus its own; nothing here is a timed test.

``drum``: N monodisperse fertilizer spheres (R 2.145 mm, Table 13 fertilizer, EPSD rolling) in a closed drum of
PC (Table 13) turning about its horizontal axis (+x) at ``--rpm``: the bore is :func:`warpdem.geometry.tube`
(inner wall only), the ends two :func:`warpdem.geometry.plate` caps, one kinematic mesh body. Length = half the
diameter, the diameter chosen so that the spheres at a packing of 0.6 fill :data:`DRUM_FILL` of the drum. The
spheres start on the settle benchmark's lattice (spacing 2.2 R) in the lowest part of the bore; dt 1e-5 s as
``settle``; the drum turns from t = 0, ``--settle-time`` of it is untimed, then S steps are timed.

``metering``: the metering scene (:mod:`warpdem.scenes.metering`, hooks included: factory, flow gate, landings,
torque record) at ``--preset`` (default ``tiny`` on the CPU, ``small`` on CUDA), ``--settle-time`` of untimed
warm-up, then ``--sim-time`` of simulated time timed. Sphere-steps count the active particles of each hook
interval (the factory fills reserved slots, the runout drops landed particles), not the reserved capacity.

``batch``: the operating Box–Behnken design of the study (Table 15: working length 20/30/40 mm, shaft speed
25/35/45 r/min, flap −5/0/5°; 3 factors, 5 centre points = 17 rows), built as a DOE campaign builds it
(:meth:`warpdem.calibration.campaign.Campaign.tasks`, one world per row), run as ONE batch of 17 worlds and
then its first centre row alone, each with the same warm-up and the same timed simulated time.
``batch_over_single`` is the ratio of their timed wall times (target ≤ 3 on a GPU). A preset that overrides the
shaft speed (``tiny``: 90 r/min) gets the levels scaled by its speed over the study's 35 r/min.

    warpdem bench drum --n 2000 --steps 200 --settle-time 0.1 --device cpu --json drum.json
    warpdem bench metering --preset tiny --settle-time 0.2 --sim-time 0.1 --device cpu --json metering.json
    warpdem bench batch --preset tiny --settle-time 0.2 --sim-time 0.1 --device cpu --json batch.json
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import warp as wp

from warpdem.builder import ModelBuilder, resolve_device
from warpdem.errors import ParameterError, check_range
from warpdem.solver import Solver

DRUM_RADIUS = 2.145e-3
"""Sphere radius of the drum [m] (the study's equivalent diameter 4.29 mm, as ``settle``)."""
DRUM_FILL = 0.35
"""Share of the drum's volume the bed fills at DRUM_PACKING [-]."""
DRUM_PACKING = 0.6
"""Solid fraction assumed for sizing the drum [-]."""
DRUM_LENGTH_OVER_DIAMETER = 0.5
"""Drum length over its inner diameter [-]."""
DRUM_SEGMENTS = 64
"""Facets of the drum's bore [-]."""
DRUM_WALL = "PC"
"""Drum material (Table 13)."""
DEFAULT_RPM = 30.0
"""Default drum speed [r/min]."""
MAX_RPM = 300.0
"""Highest accepted drum speed [r/min] (the metering scene's shaft-speed bound)."""
DEFAULT_SIM_TIME = 0.1
"""Default timed simulated time of ``metering`` and ``batch`` [s]."""
MAX_SIM_TIME = 100.0
"""Longest accepted timed simulated time [s]."""
CENTER_POINTS = 5
"""Centre points of the ``batch`` Box–Behnken design (17 rows for 3 factors)."""
OPERATING_CENTER_RPM = 35.0
"""Centre shaft speed of the study's operating design (Table 15) [r/min]."""


# --- shared ----------------------------------------------------------------------------------------------------


def _result(benchmark: str, model, state, solver, n: int, steps: int, wall: float, sphere_steps: float) -> dict:
    """The fields every benchmark writes (those of ``settle``): ``n`` spheres (active) over ``steps`` steps in
    ``wall`` [s]; ``sphere_steps`` the sum over steps of the active spheres; memory per particle slot."""
    from warpdem.bench import _array_bytes
    from warpdem.scenes.base import device_name

    device = model.device
    counts = state.particle_contact_count.numpy()
    active = state.particle_active.numpy().astype(bool)
    peak = None
    if device.is_cuda and wp.is_mempool_enabled(device):
        peak = int(wp.get_mempool_used_mem_high(device))
    arrays = _array_bytes(model, state, solver, *model.extensions)
    return {
        "benchmark": benchmark,
        "n": int(n),
        "steps": int(steps),
        "device": str(device),
        "device_name": device_name(device),
        "wall_s": wall,
        "sphere_steps_per_s": sphere_steps / wall,
        "contacts_per_particle": float(counts[active].mean()) if active.any() else 0.0,
        "peak_device_memory_bytes": peak,
        "array_bytes": arrays,
        "array_bytes_per_particle": arrays / max(1, model.particle_count),
        "particle_capacity": int(model.particle_count),
        "dt": solver.dt,
        "skin": solver.skin,
        "warp_version": wp.__version__,
        "cpu_threads": None if device.is_cuda else 1,
    }


def _timed_steps(solver, steps: int) -> float:
    """Wall time [s] of ``steps`` solver steps, the device synchronised before and after."""
    device = solver.model.device
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    solver.step(steps)
    wp.synchronize_device(device)
    return time.perf_counter() - t0


# --- drum ------------------------------------------------------------------------------------------------------


def drum_mesh(inner_diameter: float, length: float, segments: int = DRUM_SEGMENTS):
    """A closed drum, axis +x from x = 0 to ``length`` [m] through y = z = 0, particles inside: the tube
    builder's bore (inner wall only) turned from +z onto +x, closed by two square end plates that cover it.
    Returns (vertices [V, 3] m, faces [T, 3])."""
    from warpdem.geometry import plate, tube

    bore = tube(inner_diameter, length, 0.0, segments)
    z_to_x = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # +90° about y: +z -> +x
    side = inner_diameter / math.cos(math.pi / segments) + 1e-3  # covers the bore's circumscribed polygon
    parts = [(np.asarray(bore.vertices) @ z_to_x.T, np.asarray(bore.faces))]
    for x, normal in ((0.0, (1.0, 0.0, 0.0)), (length, (-1.0, 0.0, 0.0))):
        cap = plate(side, side, center=(x, 0.0, 0.0), normal=normal)
        parts.append((np.asarray(cap.vertices), np.asarray(cap.faces)))
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
    return vertices.astype(np.float64), faces.astype(np.int64)


def drum_size(n: int, radius: float = DRUM_RADIUS) -> tuple[float, float]:
    """(inner diameter, length) [m] of the drum whose volume the bed of ``n`` spheres fills to DRUM_FILL."""
    solid = n * 4.0 / 3.0 * math.pi * radius**3
    volume = solid / (DRUM_PACKING * DRUM_FILL)  # = pi D^2 L / 4 with L = k D
    d = (4.0 * volume / (math.pi * DRUM_LENGTH_OVER_DIAMETER)) ** (1.0 / 3.0)
    return d, DRUM_LENGTH_OVER_DIAMETER * d


def drum_positions(n: int, inner_diameter: float, length: float, radius: float = DRUM_RADIUS):
    """The ``n`` lowest sites of the settle lattice (spacing 2.2 R) that lie inside the bore with a gap of
    0.1 R to every wall, shape [n, 3] m; None if fewer fit."""
    from warpdem.peers.scene import LATTICE_SPACING_FACTOR

    a = LATTICE_SPACING_FACTOR * radius
    clear = 1.1 * radius  # centre to wall
    r_max = 0.5 * inner_diameter - clear
    xs = np.arange(clear, length - clear + 1e-12, a)
    ys = a * np.arange(-math.floor(r_max / a), math.floor(r_max / a) + 1)  # symmetric about the axis
    grid = np.stack(np.meshgrid(xs, ys, ys, indexing="ij"), axis=-1).reshape(-1, 3)
    sites = grid[np.hypot(grid[:, 1], grid[:, 2]) <= r_max]
    if r_max < 0 or len(sites) < n:
        return None
    order = np.lexsort((sites[:, 0], sites[:, 1], sites[:, 2]))  # lowest layers first
    return sites[order[:n]]


def drum_layout(n: int) -> tuple[float, float, np.ndarray]:
    """(inner diameter [m], length [m], start positions [n, 3] m) of the drum of ``n`` spheres: :func:`drum_size`,
    grown by 10 % steps while the walls' clearance leaves too few lattice sites (a drum of a few spheres)."""
    d, length = drum_size(n)
    pos = drum_positions(n, d, length)
    while pos is None:
        d, length = 1.1 * d, 1.1 * length
        pos = drum_positions(n, d, length)
    return d, length, pos


def build_drum(n: int, rpm: float = DEFAULT_RPM, device=None):
    """The drum scene (module docstring): returns (model, state, drum dict: diameter, length [m], rpm,
    triangles)."""
    from warpdem.bodies import Kinematics, add_mesh_body
    from warpdem.scenes.materials import FERTILIZER, MATERIALS, pair_defaults

    d, length, pos = drum_layout(n)
    b = ModelBuilder(1)
    for name in (FERTILIZER, DRUM_WALL):
        b.add_material(MATERIALS[name])
        b.set_pair(FERTILIZER, name, **pair_defaults(FERTILIZER, name))
    b.add_particles(pos, DRUM_RADIUS, FERTILIZER)
    mesh = drum_mesh(d, length)
    omega = rpm * 2.0 * math.pi / 60.0
    add_mesh_body(b, mesh, DRUM_WALL, kinematics=Kinematics.rotate((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), omega),
                  name="drum")
    r = 0.5 * d + 0.02
    b.set_domain((-0.02, -r, -r), (length + 0.02, r, r))
    model, state = b.finalize(device, rolling_model="epsd")
    return model, state, {"drum_diameter_m": d, "drum_length_m": length, "rpm": rpm, "triangles": len(mesh[1])}


def bench_drum(n: int, steps: int, device=None, rpm: float = DEFAULT_RPM, settle_time: float = 0.3,
               skin: float | None = None) -> dict:
    """``drum``: ``settle_time`` [s] of the turning drum untimed, then ``steps`` steps timed."""
    from warpdem.bench import SETTLE_DT

    device = resolve_device(device)
    model, state, drum = build_drum(n, rpm, device)
    # falls inside the drum stay below sqrt(2 g D) < 2 m/s for D < 0.2 m: the Hertz check of settle holds
    solver = Solver(model, state, dt=SETTLE_DT, impact_speed=2.0, steps_per_graph=100, skin=skin)
    settle_wall = _timed_steps(solver, int(round(settle_time / SETTLE_DT)))
    if device.is_cuda:
        solver.step(solver.steps_per_graph)  # graph captured and replayed once before timing
    wall = _timed_steps(solver, steps)
    solver.check()
    out = _result("drum", model, state, solver, n, steps, wall, float(n) * steps)
    out.update(drum, settle_time_s=settle_time, settle_wall_s=settle_wall,
               fill_fraction=DRUM_FILL, particle_radius_m=DRUM_RADIUS, wall_material=DRUM_WALL)
    return out


# --- metering and batch ----------------------------------------------------------------------------------------


class ActiveCounter:
    """A scene hook recording (step count, active particles) at every hook interval; the active count after
    the hooks (the factory fills slots there) holds until the next interval."""

    def __init__(self):
        self.samples: list[tuple[int, int]] = []

    def __call__(self, sim) -> None:
        self.samples.append((int(sim.state.step_count), int(np.count_nonzero(sim.state.particle_active.numpy()))))

    def sphere_steps(self) -> float:
        """Sum over the steps since the first sample of the active particles [-]."""
        s = np.asarray(self.samples, dtype=np.float64).reshape(-1, 2)
        return float(np.sum(s[:-1, 1] * np.diff(s[:, 0])))

    def steps(self) -> int:
        return int(self.samples[-1][0] - self.samples[0][0]) if self.samples else 0


def default_preset(device) -> str:
    """``tiny`` on the CPU, ``small`` on CUDA."""
    return "small" if resolve_device(device).is_cuda else "tiny"


def _timed_scene(benchmark: str, worlds, seeds, device, settle_time: float, sim_time: float) -> dict:
    """Build the metering scene with one world per entry of ``worlds``, run ``settle_time`` [s] untimed, then
    ``sim_time`` [s] timed; returns the shared fields with ``n`` = mean active particles, and the build time."""
    from warpdem.scenes.base import advance
    from warpdem.scenes.metering import SCENE

    t0 = time.perf_counter()
    sim = SCENE.build(worlds, seeds, device)
    build_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    if settle_time > 0:  # the factories fill the device here (host-side insertion, once per world and hook)
        advance(sim, settle_time)
    wp.synchronize_device(sim.model.device)
    settle_wall = time.perf_counter() - t0
    counter = ActiveCounter()
    sim.hooks.append(counter)
    wp.synchronize_device(sim.model.device)
    t0 = time.perf_counter()
    advance(sim, sim_time)
    wp.synchronize_device(sim.model.device)
    wall = time.perf_counter() - t0
    steps = counter.steps()
    sphere_steps = counter.sphere_steps()
    out = _result(benchmark, sim.model, sim.state, sim.solver, round(sphere_steps / max(1, steps)), steps, wall,
                  sphere_steps)
    out.update(worlds=len(worlds), build_wall_s=build_wall, settle_wall_s=settle_wall, settle_time_s=settle_time,
               sim_time_s=sim_time,
               active_particles_end=counter.samples[-1][1])
    return out


def bench_metering(preset: str | None = None, device=None, settle_time: float = 0.3,
                   sim_time: float = DEFAULT_SIM_TIME) -> dict:
    """``metering``: one world of the metering scene at ``preset``."""
    from warpdem.scenes.metering import SCENE

    device = resolve_device(device)
    preset = default_preset(device) if preset is None else preset
    out = _timed_scene("metering", [SCENE.resolve(preset=preset)], [0], device, settle_time, sim_time)
    out["preset"] = preset
    return out


def operating_campaign(preset: str):
    """The 17-row operating Box–Behnken campaign of the metering scene at ``preset`` (Table 15 levels, the shaft
    speed scaled by the preset's speed over 35 r/min)."""
    from warpdem.calibration.campaign import Campaign
    from warpdem.calibration.doe import Factor
    from warpdem.calibration.pipeline import OPERATING
    from warpdem.scenes.metering import SCENE

    scale = SCENE.resolve(preset=preset)["shaft_speed_rpm"] / OPERATING_CENTER_RPM
    factors = [Factor(name, lo * scale, hi * scale, integer=integer) if name == "shaft_speed_rpm"
               else Factor(name, lo, hi, integer=integer) for name, lo, hi, integer in OPERATING]
    return Campaign(name="bench-batch", scene="metering", factors=tuple(factors),
                    design_spec={"kind": "bbd", "center_points": CENTER_POINTS},
                    responses=("mean_mass_flow_g_per_s",), preset=preset)


def bench_batch(preset: str | None = None, device=None, settle_time: float = 0.3,
                sim_time: float = DEFAULT_SIM_TIME) -> dict:
    """``batch``: the 17 rows of :func:`operating_campaign` as one batch, then its first centre row alone."""
    from warpdem.scenes.metering import SCENE

    device = resolve_device(device)
    preset = default_preset(device) if preset is None else preset
    campaign = operating_campaign(preset)
    tasks = campaign.tasks()
    worlds = [SCENE.resolve(t.params, preset=preset) for t in tasks]
    seeds = [t.seed for t in tasks]
    single = int(np.flatnonzero(campaign.design().point_type == "center")[0])
    alone = _timed_scene("batch", [worlds[single]], [seeds[single]], device, settle_time, sim_time)
    out = _timed_scene("batch", worlds, seeds, device, settle_time, sim_time)
    out.update(
        preset=preset,
        batch_wall_s=out["wall_s"],
        single_wall_s=alone["wall_s"],
        batch_over_single=out["wall_s"] / alone["wall_s"],
        single_row=single,
        single_n=alone["n"],
        single_sphere_steps_per_s=alone["sphere_steps_per_s"],
        single_build_wall_s=alone["build_wall_s"],
        single_settle_wall_s=alone["settle_wall_s"],
        factors=[f.name for f in campaign.factors],
        rows=[[t.params[f.name] for f in campaign.factors] for t in tasks],
    )
    return out


BENCHMARKS = {"drum": bench_drum, "metering": bench_metering, "batch": bench_batch}


# --- command line ----------------------------------------------------------------------------------------------


def register(parser: argparse.ArgumentParser) -> None:
    """The flags of these benchmarks that ``settle`` lacks (``--n``, ``--steps``, ``--settle-time``, ``--skin``,
    ``--device``, ``--json`` are :func:`warpdem.bench.register`'s)."""
    parser.add_argument("--preset", default=None,
                        help="(metering, batch) metering scene preset tiny | small | paper (default: tiny on the "
                             "CPU, small on CUDA); --settle-time is its untimed warm-up")
    parser.add_argument("--rpm", type=float, default=DEFAULT_RPM,
                        help=f"(drum) drum speed about its horizontal axis [r/min], in [0, {MAX_RPM:g}]")
    parser.add_argument("--sim-time", type=float, default=DEFAULT_SIM_TIME,
                        help=f"(metering, batch) timed simulated time [s], in (0, {MAX_SIM_TIME:g}]")


def run(args) -> dict:
    """Check the flags of ``args.benchmark`` (one of BENCHMARKS) and run it; returns its result."""
    from warpdem.scenes.metering import SCENE

    check_range("--settle-time", args.settle_time, 0.0, MAX_SIM_TIME)
    if args.benchmark == "drum":
        if len(args.n) != 1 or args.n[0] < 1:
            raise ParameterError("--n", args.n, "one particle count ≥ 1 for drum")
        check_range("--rpm", args.rpm, 0.0, MAX_RPM)
        return bench_drum(args.n[0], args.steps, args.device, args.rpm, args.settle_time, args.skin)
    if args.preset is not None and args.preset not in SCENE.presets:
        raise ParameterError("--preset", args.preset, " | ".join(SCENE.presets))
    check_range("--sim-time", args.sim_time, 0.0, MAX_SIM_TIME, lo_open=True)
    return BENCHMARKS[args.benchmark](args.preset, args.device, args.settle_time, args.sim_time)

