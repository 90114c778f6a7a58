"""Scene benchmarks of ``warpdem bench``: ``drum``, ``metering``, ``batch`` and ``softening``. Each writes the fields
of ``settle`` (:mod:`warpdem.tools.bench`) plus its own; nothing here is a timed test.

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

``softening``: the metering scene at ``--preset`` (default ``paper``) with the fertilizer's Young's modulus scaled by
each ``--stiffness`` (default 1 0.3 0.1 0.03), ``--seeds`` seeds a scale, each scale one batch run in full into
``--work``/stiffness_<scale>/ (resumable); the table compares every scale with the stiffest, within the seed noise
(:func:`softening_table`), as JSON and ``--csv``. ``metering`` and ``batch`` with ``--profile STEPS`` add the
hooks' time, a frame write and a stage-by-stage profile (:func:`_timed_scene`).

    warpdem bench drum --n 2000 --steps 200 --settle-time 0.1 --device cpu --json drum.json
    warpdem bench metering --preset tiny --settle-time 0.2 --sim-time 0.1 --device cpu --json metering.json
    warpdem bench batch --preset tiny --settle-time 0.2 --sim-time 0.1 --device cpu --json batch.json
"""

from __future__ import annotations

import csv
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

from warpdem.calibration.campaign import Campaign
from warpdem.calibration.doe import Factor
from warpdem.calibration.pipeline import OPERATING
from warpdem.engine.bodies import MeshBodiesStage
from warpdem.engine.builder import resolve_device
from warpdem.engine.checkpoint import checkpoint_files
from warpdem.engine.solver import Solver
from warpdem.engine.types import array_bytes
from warpdem.io.frames import FrameWriter
from warpdem.io.provenance import device_name
from warpdem.kernels.sensors import launch_accumulate_sphere_steps, launch_count_active_particles
from warpdem.scenes.drum import DEFAULT_RPM, DRUM_FILL, DRUM_RADIUS, DRUM_WALL, build_drum
from warpdem.scenes.frames import write_frame
from warpdem.scenes.metering import SCENE
from warpdem.scenes.run import RunOptions, advance, run_scene
from warpdem.tools.bench import SETTLE_DT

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
    device = model.device
    counts = state.particle_contact_count.numpy()
    active = state.particle_active.numpy().astype(bool)
    peak = None
    if device.is_cuda and wp.is_mempool_enabled(device):
        peak = int(wp.get_mempool_used_mem_high(device))
    arrays = array_bytes(model, state, solver, *model.extensions)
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


def bench_drum(n: int, steps: int, device=None, rpm: float = DEFAULT_RPM, settle_time: float = 0.3,
               skin: float | None = None) -> dict:
    """``drum``: ``settle_time`` [s] of the turning drum untimed, then ``steps`` steps timed."""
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
    """A scene hook summing, on the device, the active particles over the steps: the count taken at a hook (after
    the factory filled slots there) holds until the next hook, so at every hook the previous count times the
    steps since is added. Nothing is read back until :meth:`sphere_steps` / :attr:`active_end` (a benchmark that
    read the count at every hook would wait for the device there, which a run does not)."""

    def __init__(self, device):
        self.device = device
        self.first_step = None
        self.last_step = None
        self._count = wp.zeros(1, dtype=wp.int32, device=device)
        self._sum = wp.zeros(1, dtype=wp.float64, device=device)

    def __call__(self, sim) -> None:
        step = int(sim.state.step_count)
        if self.first_step is None:
            self.first_step = self.last_step = step
        launch_accumulate_sphere_steps(self.device, steps=step - self.last_step, active_count_in=self._count,
                                       sphere_steps_out=self._sum)
        self._count.zero_()
        launch_count_active_particles(self.device, particle_active_in=sim.state.particle_active,
                                      active_count_out=self._count)
        self.last_step = step

    def sphere_steps(self) -> float:
        """Sum over the steps since the first hook of the active particles [-]."""
        return float(self._sum.numpy()[0])

    def steps(self) -> int:
        return 0 if self.first_step is None else int(self.last_step - self.first_step)

    @property
    def active_end(self) -> int:
        """Active particles at the last hook."""
        return int(self._count.numpy()[0])


def default_preset(device) -> str:
    """``tiny`` on the CPU, ``small`` on CUDA."""
    return "small" if resolve_device(device).is_cuda else "tiny"


class HookProfile:
    """Times each scene hook with the device synchronised before and after it (so a hook's time includes the
    device work it launched, and the steps before it are not charged to it): ``report()`` gives, per hook, the
    calls, total seconds and milliseconds per call. Install with :meth:`install` (wraps ``sim.hooks``)."""

    def __init__(self, device):
        self.device = device
        self.totals: dict[str, list] = {}

    def install(self, sim) -> None:
        sim.hooks[:] = [self._wrap(h) for h in sim.hooks]

    def _wrap(self, hook):
        name = getattr(hook, "__name__", None) or type(hook).__name__
        acc = self.totals.setdefault(name, [0.0, 0])

        def timed(sim):
            wp.synchronize_device(self.device)
            t0 = time.perf_counter()
            hook(sim)
            wp.synchronize_device(self.device)
            acc[0] += time.perf_counter() - t0
            acc[1] += 1

        timed.__name__ = name
        return timed

    def report(self) -> dict:
        return {name: {"calls": n, "s": t, "ms_per_call": 1e3 * t / max(n, 1)} for name, (t, n) in self.totals.items()}


def _frame_write_ms(sim) -> float:
    """Wall time [ms] of writing one frame of ``sim`` (particles and bodies, VTK) to a scratch folder."""
    with tempfile.TemporaryDirectory() as folder:
        frames = FrameWriter(folder)
        wp.synchronize_device(sim.model.device)
        t0 = time.perf_counter()
        write_frame(sim, frames)
        return 1e3 * (time.perf_counter() - t0)


def _mesh_stages(sim) -> list:
    return [ext for ext in sim.model.extensions if isinstance(ext, MeshBodiesStage)]


def mesh_work_done(sim) -> np.ndarray:
    """(triangle lists rebuilt, particle-steps with a list) since the start, over the scene's mesh stages."""
    return np.sum([stage.work_done() for stage in _mesh_stages(sim)] or [(0, 0)], axis=0)


def mesh_contact_fields(sim, work=None, sphere_steps: float = 0.0) -> dict:
    """Mesh-contact figures of a scene's mesh-body stages: bodies, triangles, the mesh contacts per active
    particle now (occupied wall slots), the triangles listed per active particle (mean and most) and, given the
    ``work`` done over ``sphere_steps`` (:func:`mesh_work_done` differences), the lists rebuilt per particle and
    step and the share of particle-steps with a list (whose contacts were computed)."""
    stages = _mesh_stages(sim)
    active = sim.state.particle_active.numpy().astype(bool)
    bodies = triangles = contacts = listed = most = 0
    n = sim.model.particle_count
    for stage in stages:
        bodies += int(stage.body_count)
        triangles += sum(int(m.indices.shape[0]) // 3 for m in stage.meshes.values())
        slots = stage.slot_body.numpy().reshape(n, -1)
        contacts += int(np.count_nonzero(slots[active] >= 0))
        lengths = stage.listed_triangles()[active]
        listed += int(lengths.sum())
        most = max(most, int(lengths.max(initial=0)))
    active_count = max(1, int(active.sum()))
    out = {"mesh_bodies": bodies, "mesh_triangles": triangles, "mesh_contacts_per_particle": contacts / active_count,
           "mesh_candidates_per_particle": listed / active_count, "mesh_candidates_max": most,
           "mesh_rebuilds_per_particle_step": None, "mesh_listed_share": None}
    if work is not None and sphere_steps > 0:
        out["mesh_rebuilds_per_particle_step"] = float(work[0]) / sphere_steps
        out["mesh_listed_share"] = float(work[1]) / sphere_steps
    return out


def _timed_scene(benchmark: str, worlds, seeds, device, settle_time: float, sim_time: float,
                 profile_steps: int = 0) -> dict:
    """Build the metering scene with one world per entry of ``worlds``, run ``settle_time`` [s] untimed, then
    ``sim_time`` [s] timed; returns the shared fields with ``n`` = mean active particles, the build time and the
    mesh-contact figures. With ``profile_steps`` > 0 (``--profile``) the timed part also times every hook (device
    synchronised around it: the wall time then includes those synchronisations), one frame write, and after it
    ``profile_steps`` un-captured steps stage by stage (:meth:`Solver.profile_steps`), under ``profile``."""
    t0 = time.perf_counter()
    sim = SCENE.build(worlds, seeds, device)
    build_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    if settle_time > 0:  # the factories fill the device here
        advance(sim, settle_time)
    wp.synchronize_device(sim.model.device)
    settle_wall = time.perf_counter() - t0
    hooks = HookProfile(sim.model.device) if profile_steps > 0 else None
    if hooks is not None:
        hooks.install(sim)
    counter = ActiveCounter(sim.model.device)
    sim.hooks.append(counter)
    wp.synchronize_device(sim.model.device)
    work = mesh_work_done(sim)
    t0 = time.perf_counter()
    advance(sim, sim_time)
    wp.synchronize_device(sim.model.device)
    wall = time.perf_counter() - t0
    steps = counter.steps()
    sphere_steps = counter.sphere_steps()
    out = _result(benchmark, sim.model, sim.state, sim.solver, round(sphere_steps / max(1, steps)), steps, wall,
                  sphere_steps)
    out.update(worlds=len(worlds), build_wall_s=build_wall, settle_wall_s=settle_wall, settle_time_s=settle_time,
               sim_time_s=sim_time, active_particles_end=counter.active_end,
               **mesh_contact_fields(sim, mesh_work_done(sim) - work, sphere_steps))
    out["profile"] = None
    if hooks is not None:
        host = hooks.report()
        hook_s = sum(h["s"] for h in host.values())
        frame_ms = _frame_write_ms(sim)
        frame_interval = float(worlds[0]["frame_interval_s"])
        out["profile"] = {
            "hooks": host,
            "hooks_s": hook_s,
            "steps_s": wall - hook_s,
            "hook_interval_s": sim.hook_interval,
            "frame_write_ms": frame_ms,
            "frame_interval_s": frame_interval,
            "frame_output_s_per_simulated_s": 1e-3 * frame_ms / frame_interval,
            "stages": sim.solver.profile_steps(profile_steps),
        }
    return out


def bench_metering(preset: str | None = None, device=None, settle_time: float = 0.3,
                   sim_time: float = DEFAULT_SIM_TIME, profile_steps: int = 0) -> dict:
    """``metering``: one world of the metering scene at ``preset`` (``profile_steps``: see :func:`_timed_scene`)."""
    device = resolve_device(device)
    preset = default_preset(device) if preset is None else preset
    out = _timed_scene("metering", [SCENE.resolve(preset=preset)], [0], device, settle_time, sim_time, profile_steps)
    out["preset"] = preset
    return out


def operating_campaign(preset: str):
    """The 17-row operating Box–Behnken campaign of the metering scene at ``preset`` (Table 15 levels, the shaft
    speed scaled by the preset's speed over 35 r/min)."""
    scale = SCENE.resolve(preset=preset)["shaft_speed_rpm"] / OPERATING_CENTER_RPM
    factors = [Factor(name, lo * scale, hi * scale, integer=integer) if name == "shaft_speed_rpm"
               else Factor(name, lo, hi, integer=integer) for name, lo, hi, integer in OPERATING]
    return Campaign(name="bench-batch", scene=SCENE.name, factors=tuple(factors),
                    design_spec={"kind": "bbd", "center_points": CENTER_POINTS},
                    responses=("mean_mass_flow_g_per_s",), preset=preset)


def bench_batch(preset: str | None = None, device=None, settle_time: float = 0.3,
                sim_time: float = DEFAULT_SIM_TIME, profile_steps: int = 0) -> dict:
    """``batch``: the 17 rows of :func:`operating_campaign` as one batch, then its first centre row alone."""
    device = resolve_device(device)
    preset = default_preset(device) if preset is None else preset
    campaign = operating_campaign(preset)
    tasks = campaign.tasks()
    worlds = [SCENE.resolve(t.params, preset=preset) for t in tasks]
    seeds = [t.seed for t in tasks]
    single = int(np.flatnonzero(campaign.design().point_type == "center")[0])
    alone = _timed_scene("batch", [worlds[single]], [seeds[single]], device, settle_time, sim_time)
    out = _timed_scene("batch", worlds, seeds, device, settle_time, sim_time, profile_steps)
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


# --- softening -------------------------------------------------------------------------------------------------

SOFTENING_SCALES = (1.0, 0.3, 0.1, 0.03)
"""Default fertilizer stiffness scales of ``softening`` (1 = Table 13)."""
SOFTENING_SCALARS = ("mean_mass_flow_g_per_s", "mean_cell_mass_g", "cvfu_pct", "shaft_torque_N_m")
"""Per-world results compared across stiffness scales (with the five cell masses)."""


def softening_batch(preset: str, scale: float, seeds: int, sets=()):
    """(worlds, seeds) of one stiffness scale: the metering scene at ``preset`` with ``stiffness_scale`` = ``scale``
    and the ``sets`` overrides, seeds 0 … seeds-1 (the same for every scale: a paired comparison)."""
    world = SCENE.resolve({"stiffness_scale": float(scale)}, list(sets), preset)
    return [world] * int(seeds), list(range(int(seeds)))


def _seed_stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    sd = float(v.std(ddof=1)) if v.size > 1 else math.nan
    return {"mean": float(v.mean()) if v.size else math.nan, "sd": sd, "n": int(v.size)}


def softening_table(summaries: dict) -> dict:
    """Rows of the comparison from each scale's ``summary.json`` (dict scale -> summary): every seed's results, and
    per result the mean and the seed SD over the worlds; beside the stiffest scale (``reference``), the difference and whether it lies
    within the seed noise, |Δ| ≤ 2 √(SD²/n + SD_ref²/n_ref) (two standard errors of the difference)."""
    rows = []
    for scale, summary in sorted(summaries.items(), reverse=True):
        ok = [w for w in summary["worlds"] if w.get("status") != "failed"]
        worlds = [w["results"] for w in ok]
        row = {"stiffness_scale": scale, "seeds": len(worlds), "dt_s": summary["dt"],
               "simulated_time_s": summary["simulated_time_s"], "wall_time_s": summary["wall_time_s"],
               "device": summary["device"], "preset": summary["preset"],
               "failed_seeds": [w["seed"] for w in summary["worlds"] if w.get("status") == "failed"],
               "per_seed": [{"seed": w["seed"], **{k: w["results"][k]["value"] for k in
                                                   ("cell_masses_g",) + SOFTENING_SCALARS}} for w in ok]}
        for key in SOFTENING_SCALARS:
            row[key] = _seed_stats([w[key]["value"] for w in worlds])
        cells = np.array([w["cell_masses_g"]["value"] for w in worlds], float).reshape(len(worlds), -1)
        row["cell_masses_g"] = {"mean": cells.mean(axis=0).tolist(),
                                "sd": (cells.std(axis=0, ddof=1) if len(worlds) > 1 else np.full(cells.shape[1], np.nan)).tolist()}
        rows.append(row)
    reference = rows[0] if rows else None
    for row in rows:
        agree = {}
        for key in SOFTENING_SCALARS:
            a, b = row[key], reference[key]
            noise = 2.0 * math.sqrt(a["sd"] ** 2 / max(a["n"], 1) + b["sd"] ** 2 / max(b["n"], 1))
            diff = a["mean"] - b["mean"]
            agree[key] = {"difference": diff, "noise": noise, "within_noise": bool(abs(diff) <= noise)}
        row["against_reference"] = agree
        row["agrees"] = all(v["within_noise"] for v in agree.values())
    return {"reference_stiffness_scale": reference["stiffness_scale"] if reference else None, "rows": rows}


def write_softening_csv(table: dict, path) -> None:
    """One line per stiffness scale: mean and seed SD of every compared result, the cells' means, the wall time."""
    head = ["stiffness_scale", "seeds", "dt_s", "wall_time_s"]
    for key in SOFTENING_SCALARS:
        head += [f"{key}_mean", f"{key}_sd", f"{key}_within_noise"]
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(head + [f"cell{k + 1}_g_mean" for k in range(len(table["rows"][0]["cell_masses_g"]["mean"]))]
                     + ["agrees"] if table["rows"] else head)
        for row in table["rows"]:
            line = [row["stiffness_scale"], row["seeds"], row["dt_s"], row["wall_time_s"]]
            for key in SOFTENING_SCALARS:
                line += [row[key]["mean"], row[key]["sd"], row["against_reference"][key]["within_noise"]]
            out.writerow(line + row["cell_masses_g"]["mean"] + [row["agrees"]])


def bench_softening(preset: str = "paper", device=None, scales=SOFTENING_SCALES, seeds: int = 3, work="runs/softening",
                    sets=(), checkpoint_every: float | None = None, on_scale=None) -> dict:
    """``softening``: the metering scene at ``preset`` (paper geometry and mass) with the fertilizer's Young's
    modulus scaled by each of ``scales``, ``seeds`` seeds each, every scale one batch of worlds (the time step
    follows the stiffness, so scales cannot share a batch), then the comparison table (:func:`softening_table`).

    Each scale runs into ``work``/stiffness_<scale>/ (summary.json; with ``checkpoint_every`` [s simulated],
    checkpoints): a scale whose summary exists is not run again, one with checkpoints resumes from the newest, so
    a command killed at its time limit loses at most one checkpoint interval and the next one goes on.
    ``on_scale(table)`` is called with the table of the scales finished so far after each one (the command
    line writes its JSON and CSV there, so a killed command leaves the finished rows)."""
    device = resolve_device(device)
    work = Path(work)
    summaries = {}
    for scale in scales:
        folder = work / f"stiffness_{scale:g}"
        summary = folder / "summary.json"
        if not summary.is_file():
            worlds, seed_list = softening_batch(preset, scale, seeds, sets)
            resume = folder if checkpoint_files(folder / "checkpoints") else None
            run_scene(SCENE, worlds, seed_list, device, RunOptions(out=folder, preset=preset, progress=True,
                                                                   checkpoint_every=checkpoint_every, resume=resume))
        with open(summary) as f:
            summaries[float(scale)] = json.load(f)
        table = softening_table(summaries)
        table.update(benchmark="softening", preset=preset, device=str(device),
                     device_name=device.name if device.is_cuda else None, seeds=int(seeds), sets=list(sets),
                     scales_requested=[float(x) for x in scales])
        if on_scale is not None:
            on_scale(table)
    return table




# --- command line ----------------------------------------------------------------------------------------------
