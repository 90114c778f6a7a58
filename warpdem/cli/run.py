"""``warpdem run SCENE|CONFIG.toml [--preset P] [--device D] [--set key=value ...] [--seed S] --out DIR``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from warpdem.errors import ParameterError, check_range


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="drop | incline | repose | metering, or a TOML run file")
    parser.add_argument("--preset", default=None, help=preset_help())
    parser.add_argument("--device", default=None, help="cpu or cuda:0 (default: CUDA if present, else CPU)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="set a parameter")
    parser.add_argument("--seed", type=int, default=None, help="particle seed (default 0)")
    parser.add_argument("--seeds", type=int, default=1, help="run this many seeds as a batch of worlds")
    parser.add_argument("--out", default=None, help="output directory (summary.json, frames/, renders/)")
    parser.add_argument("--frames", type=float, default=None, metavar="SECONDS",
                        help="write a frame every SECONDS (> 0) of simulated time (default: the preset's, else 50 "
                             "frames over the run)")
    parser.add_argument("--no-render", action="store_true", help="do not render the last frame")
    parser.add_argument("--list-params", action="store_true",
                        help="print the scene's parameters with the values of --preset (and --set) and exit")
    parser.add_argument("--force-dt", action="store_true", help="accept a dt above the stability limit")
    # robustness (warpdem.engine.checkpoint): periodic checkpoints under OUT/checkpoints/ and restart from them
    parser.add_argument("--checkpoint-every", type=float, default=None, metavar="SECONDS",
                        help="write a checkpoint every SECONDS of simulated time (needs --out)")
    parser.add_argument("--resume", default=None, metavar="DIR",
                        help="continue from the newest valid checkpoint of a run folder (or a checkpoint file)")
    parser.add_argument("--wall-limit", type=float, default=None, metavar="SECONDS",
                        help="after SECONDS of wall time, checkpoint, exit 0 and print the command that resumes "
                             "(needs --out)")


def listed_values(scene, params) -> dict:
    """The values ``--list-params`` shows: ``params``, with an ``auto`` parameter whose value is known before the
    build shown as that value marked "(auto)" — the main pair's contact properties (Table 13 for fertilizer
    against ``material``, or a ``pair.`` key given for that pair) and what the scene derives from the parameters
    alone (the repose lift height). ``dt`` stays auto: it comes from the smallest particle at the build."""
    from warpdem.engine.materials import PAIR_PROPERTIES
    from warpdem.scenes.materials import FERTILIZER, pair_defaults

    values = params.as_dict()
    known = {}
    main = values.get("material")
    if main in scene.params.materials and main != "ground":
        table = pair_defaults(FERTILIZER, main)
        for k in PAIR_PROPERTIES:
            given = values.get(f"pair.{FERTILIZER}.{main}.{k}", values.get(f"pair.{main}.{FERTILIZER}.{k}"))
            known[k] = table.get(k) if given is None else given
    try:  # a scene whose auto values follow from the parameters alone answers without a built simulation
        known.update(scene.auto_values(None, params, 0))
    except (AttributeError, TypeError, KeyError):
        pass
    for k, v in known.items():
        if k in values and values[k] is None and v is not None:
            values[k] = f"{v:.6g} (auto)"
    return values


def preset_help() -> str:
    """``--preset``'s help: the presets every scene has and those only some have (metering's paper-soft-*)."""
    from warpdem.scenes.scene import SCENES, get_scene

    presets = {name: list(get_scene(name).presets) for name in SCENES}
    common = [p for p in next(iter(presets.values())) if all(p in v for v in presets.values())]
    extra = "; ".join(f"{name} also " + ", ".join(p for p in v if p not in common) for name, v in presets.items()
                      if any(p not in common for p in v))
    return (" | ".join(common) + (f" ({extra})" if extra else "") + "; default: small, or the run file's. tiny: "
            "seconds on a CPU (tests); small: minutes on a CPU; paper: the study's size, for a GPU")


def run(args) -> int:
    from warpdem.engine.builder import resolve_device
    from warpdem.scenes.run import Interrupted, RunOptions, WallLimitReached, resume_message, run_scene, wall_deadline
    from warpdem.scenes.scene import get_scene

    deadline = wall_deadline(args.wall_limit)

    config = None
    if args.scene.endswith(".toml") or Path(args.scene).is_file():
        from warpdem.cli.config import load_run_config

        config = load_run_config(args.scene)
        if not config.scene:
            raise ParameterError(f"{args.scene}: scene", None, "a scene name (scene = \"metering\")")
        scene = get_scene(config.scene)
    else:
        scene = get_scene(args.scene)
    preset = args.preset or (config.preset if config and config.preset else "small")
    values = dict(config.params) if config else {}
    params = scene.resolve(values, args.set, preset)
    if args.list_params:
        print(f"scene {scene.name}, preset {preset}: the values a run would use")
        print(scene.params.format_table(listed_values(scene, params), f"preset {preset}"))
        print("\npresets: " + ", ".join(scene.presets) + "  (--list-params --preset P shows P's values)")
        return 0
    device = resolve_device(args.device or (config.device if config else None))
    seed0 = args.seed if args.seed is not None else (config.seed if config and config.seed is not None else 0)
    if args.seeds < 1:
        raise ParameterError("--seeds", args.seeds, "an integer ≥ 1")
    if args.frames is not None:
        check_range("--frames", args.frames, lo=0.0, lo_open=True)
    if args.checkpoint_every is not None:
        check_range("--checkpoint-every", args.checkpoint_every, lo=0.0, lo_open=True)
    out = args.out or (config.out if config else None)
    frame_interval = args.frames
    if frame_interval is None:  # the scene's own parameter (metering), else 50 frames over the run
        frame_interval = params["frame_interval_s"] if "frame_interval_s" in params else "auto"
    if args.force_dt:
        scene.force_dt = True
    if deadline is not None and not out:
        raise ParameterError("--wall-limit", args.wall_limit, "a value together with --out DIR (the checkpoint "
                             "it resumes from is written to DIR/checkpoints/)")
    try:
        options = RunOptions(out=out, preset=preset, frame_interval=frame_interval if out else None,
                             renders=not args.no_render, progress=True, checkpoint_every=args.checkpoint_every,
                             resume=args.resume, deadline=deadline, command=getattr(args, "command_line", None))
        results = run_scene(scene, [params] * args.seeds, [seed0 + k for k in range(args.seeds)], device, options)
    except WallLimitReached as stop:  # the wall-time limit, or Ctrl-C (Interrupted): checkpointed, resumable
        print(resume_message(stop, getattr(args, "argv", sys.argv[1:]), "--resume", str(out)))
        return 130 if isinstance(stop, Interrupted) else 0
    for k, r in enumerate(results):
        head = f"seed {seed0 + k}: " if args.seeds > 1 else ""
        if "failed" in r:
            print(head + "FAILED: " + r["failed"].value)
            continue
        print(head + ", ".join(f"{name} = {_fmt(m.value)} {m.unit}".rstrip() for name, m in r.items()
                               if not scene.headline or name in scene.headline))
        if r.get("measurement_failure") is not None and r["measurement_failure"].value:
            print(head + r["measurement_failure"].value)
    if out:
        print_outputs(Path(out))
    return 0


def print_outputs(out: Path) -> None:
    """Where a run folder's files are: the summary, the log and every output the summary lists."""
    import json

    summary = out / "summary.json"
    written = json.loads(summary.read_text()).get("outputs", {}) if summary.is_file() else {}
    print(f"wrote {out}/: summary.json, run.log" + "".join(f", {Path(p).relative_to(out) if Path(p).is_relative_to(out) else p}"
                                                        for p in written.values()))


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)
