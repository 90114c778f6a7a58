"""``warpdem demo [--out DIR] [--device D]``: the fluted-wheel metering device at the study's centre point
(D 38 mm, Z 6, θ 65°, n 35 r/min, α 0°) at a size that finishes within minutes on two CPU cores.

Writes into DIR (default ``warpdem-demo``): ``summary.json``; ``cell_masses.csv`` (the sampling cells along the
strip, g) and ``mass_flow.csv`` (outlet flow and shaft torque over time); ``frames/`` (VTP series for ParaView);
``paraview_state.py`` (opens the frames in ParaView); ``mass_flow_torque.png``; ``run.log``;
``renders/``: the last frame coloured by speed, a cut-away through the wheel (the study's Fig. 14), the path and
speed of one particle from the hopper to the ground (Fig. 15) and a movie. It prints where each one is.

The demo is the metering scene's ``tiny`` preset (the coarser wheel mesh, fertilizer softened 50 ×, 30 g dropped
onto the wheel, a 200 mm strip of five 40 mm cells) at the centre point's 35 r/min, with frames every 20 ms.
"""

from __future__ import annotations

import argparse
from pathlib import Path

DEMO = {"shaft_speed_rpm": 35.0, "fertilizer_mass_g": 30.0, "sampling_start_s": 1.3, "stiffness_scale": 0.02,
        "frame_interval_s": 0.02}
"""Overrides of the ``tiny`` preset for the demo."""


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="warpdem-demo", help="output directory (default: warpdem-demo)")
    parser.add_argument("--device", default=None, help="cpu or cuda:0 (default: CUDA if present, else CPU)")
    parser.add_argument("--preset", default="demo", help=argparse.SUPPRESS)  # tests: 'tiny' runs faster
    parser.add_argument("--no-render", action="store_true", help="skip the renders")


def demo_params(preset: str = "demo"):
    """The demo's parameters: the tiny preset with :data:`DEMO` (``preset="tiny"``: the tiny preset itself)."""
    from warpdem.scenes.metering import SCENE

    return SCENE.resolve(DEMO if preset == "demo" else {}, preset="tiny" if preset == "demo" else preset)


def torque_meaning(torque: float) -> str:
    """What the sign of the shaft torque [N m] says (the convention of the metering scene's summary)."""
    if torque > 0:
        return "> 0: the shaft drives the wheels against the fertilizer's resistance"
    if torque < 0:
        return "< 0: the fertilizer pushes the wheels round (filled grooves descending)"
    return "0: no net torque on the wheels"


def tracked_particle(sim) -> int:
    """A particle for the trajectory picture: the first generated of those that reached the ground (else the
    first generated)."""
    import numpy as np

    landing = sim.outputs.landing
    born = sim.outputs.feeder.activation_time
    pool = np.flatnonzero(landing.landed) if landing.landed.any() else np.flatnonzero(np.isfinite(born))
    return int(pool[np.argmin(born[pool])])


def render_all(out, particle_id: int) -> dict[str, Path]:
    """The demo's pictures in ``out/renders``: last frame, wheel section (Fig. 14), trajectory (Fig. 15), movie."""
    from warpdem.io.render import render_frame, render_movie, render_trajectory

    paths = {"frame": render_frame(out), "section": render_frame(out, section="wheel")}
    traj = render_trajectory(out, particle_id)
    paths.update({f"trajectory_{k}": v for k, v in traj.items()})
    paths["movie"] = render_movie(out, section="wheel", every=2)
    return paths


def run(args) -> int:
    import json

    from warpdem.errors import WarpDEMError

    from warpdem.engine.builder import resolve_device
    from warpdem.scenes.run import RunOptions, run_scene
    from warpdem.scenes.metering import SCENE

    params = demo_params(args.preset)
    device = resolve_device(args.device)
    out = Path(args.out)
    kept = {}
    measure = SCENE.measure

    def keep(sim):
        kept["sim"] = sim
        return measure(sim)

    print(f"warpdem demo: fluted-wheel metering device, {params['fertilizer_mass_g']:g} g of fertilizer at "
          f"{params['shaft_speed_rpm']:g} r/min on {device}; writing {out}/")
    SCENE.measure = keep
    try:
        options = RunOptions(out=out, preset=args.preset, frame_interval=params["frame_interval_s"], progress=True,
                             command=getattr(args, "command_line", None))
        results = run_scene(SCENE, [params], [0], device, options)
    finally:
        SCENE.measure = measure
    r = results[0]
    if "failed" in r:
        print(f"warpdem demo: the run failed: {r['failed'].value}")
        return 1
    cells = ", ".join(f"{m:.2f}" for m in r["cell_masses_g"].value)
    torque = r["shaft_torque_N_m"].value
    print(f"cell masses [g]: {cells}; CVFU {r['cvfu_pct'].value:.1f} %; mean outlet flow "
          f"{r['mean_mass_flow_g_per_s'].value:.1f} g/s; shaft torque {torque:.2e} N m ({torque_meaning(torque)})")
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    written = summary.get("outputs", {})
    paths = {"summary": summary_path, "log": out / "run.log", **{k: Path(v) for k, v in written.items()}}
    renders = {}
    if not args.no_render:
        try:
            renders = render_all(out, tracked_particle(kept["sim"]))
        except WarpDEMError as err:  # no pyvista or no OpenGL: the run and its files stand, the pictures are missing
            print(f"warpdem demo: no renders: {err}")
        paths.update(renders)
    if renders and summary:  # the summary lists every file of the folder, the demo's pictures included
        summary["outputs"] = {**written, **{k: str(v) for k, v in renders.items()}}
        summary_path.write_text(json.dumps(summary, indent=2))
    for name, path in paths.items():
        print(f"  {name:22s} {path}")
    return 0
