"""What a run leaves in its folder besides the frames: ``summary.json`` (every world's parameters as they ran
and its results, with the provenance) and the scene's own tables, the ParaView state and the last-frame render."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from warpdem.engine.materials import PAIR_PROPERTIES
from warpdem.errors import WarpDEMError
from warpdem.io.frames import FrameWriter
from warpdem.io.paraview import write_paraview_script
from warpdem.io.provenance import device_name, provenance, versions
from warpdem.io.render import render_frame
from warpdem.io.run_folder import PARTICLES_PREFIX, RunLog
from warpdem.scenes.materials import FERTILIZER
from warpdem.scenes.params import ResolvedParams
from warpdem.scenes.scene import Scene, Simulation, jsonable


def effective_params(scene: Scene, sim: Simulation, params: ResolvedParams, world: int
                     ) -> tuple[dict[str, Any], list[str]]:
    """The parameters ``params`` of ``world`` as it ran, every ``auto`` (None) replaced by the value used, and the names that
    were auto. Resolved here for every scene: ``dt`` (the solver's), ``duration_s`` (the simulated time), the
    main pair's ``restitution`` / ``sliding_friction`` / ``rolling_friction`` / ``cohesion_energy_density`` (the
    particle material against ``material``, read back from the model's pair table); then
    :meth:`Scene.auto_values`. A value still unknown is reported as the string ``"auto"``."""
    values = params.as_dict()
    auto = sorted(k for k, v in values.items() if v is None)
    chosen: dict[str, Any] = {"dt": sim.solver.dt, "duration_s": sim.duration}
    table = sim.model.materials
    names = [m.name for m in table.materials]
    main = values.get("material")
    if main in names and FERTILIZER in names:
        pair = table.pair(names.index(FERTILIZER), names.index(main), world)
        chosen.update({k: float(getattr(pair, k)) for k in PAIR_PROPERTIES})
    chosen.update(scene.auto_values(sim, params, world))
    resolved = {k: (jsonable(chosen.get(k, "auto")) if v is None else jsonable(v)) for k, v in values.items()}
    return resolved, auto


def run_summary(scene: Scene, sim: Simulation, worlds, seeds, results, preset: str, wall: float,
                command: str | None = None) -> dict:
    """The ``summary.json`` of a run: scene, preset, command line, versions, device and its name, dt, times, and
    per world its seed, resolved parameters (:func:`effective_params`), the names that were auto, and results;
    a one-world run repeats its params and results at the top level."""
    per_world = []
    for w, (seed, r) in enumerate(zip(seeds, results)):
        params, auto = effective_params(scene, sim, worlds[w], w)
        per_world.append({"seed": seed, "params": params, "auto_params": auto,
                          "results": {k: m.as_dict() for k, m in r.items()}})
    summary = {
        "scene": scene.name,
        "preset": preset,
        **provenance(command),
        "warpdem_version": versions()["warpdem"],
        "device": str(sim.model.device),
        "device_name": device_name(sim.model.device),
        "dt": sim.solver.dt,
        "simulated_time_s": sim.state.time,
        "wall_time_s": wall,
        "particle_capacity": sim.model.particle_count,
        "conventions": dict(scene.conventions),
        "worlds": per_world,
    }
    if len(worlds) == 1:
        summary["params"] = per_world[0]["params"]
        summary["auto_params"] = per_world[0]["auto_params"]
        summary["results"] = per_world[0]["results"]
    return summary


def write_run_outputs(scene: Scene, worlds, seeds, results, out: Path, frames: FrameWriter | None, renders: bool,
                      log: RunLog) -> dict[str, Path]:
    """The scene's tables and plots, the ParaView state script and the last-frame render of a run folder;
    a failure of one (a missing OpenGL library for the render) is logged and printed, never fatal."""
    written = {}
    try:
        written.update(scene.write_outputs(out, results, worlds, seeds))
    except (OSError, WarpDEMError) as err:
        print(f"warpdem: the {scene.name} tables were not written: {err}", file=sys.stderr)
    if frames is not None and frames.frame_count:
        written["frames"] = frames.frames_dir / f"{PARTICLES_PREFIX}.pvd"
        written["paraview"] = write_paraview_script(out)
        if renders:
            try:
                written["render"] = render_frame(out)
            except (OSError, WarpDEMError) as err:
                print(f"warpdem: no render of the last frame: {err}", file=sys.stderr)
    for name, path in written.items():
        log.line(f"wrote {name}: {path}")
    return written
