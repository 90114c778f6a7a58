"""``warpdem calibrate paper [--preset tiny|small|paper] [--device D] [--out DIR] [--stages ...]
[--wall-limit SECONDS]``: the study's calibration and optimisation pipeline with our simulations; writes
DIR/report.md, DIR/pipeline.json, plots, and resumes from DIR/pipeline.sqlite (after a crash, or after its
wall-time limit stopped it)."""

from __future__ import annotations

from warpdem.cli.doe import add_batch_options, run_with_executor


def register(parser) -> None:
    parser.epilog = ("how long on a 2-core CPU: 'rigs --preset small --rigs drop,incline' 294 s; a repose variant at "
                     "small 10 min (3 seeds, the preset's rig) to 50 min a seed (the study's cylinder); 'paper' at "
                     "small: hours (it resumes from OUT/pipeline.sqlite; --wall-limit). The paper preset is for a "
                     "GPU. Every batch shows a progress bar.")
    parser.add_argument("target", choices=tuple(TARGETS), help="'paper' = the fluted-wheel EDEM study; 'rigs' = its "
                        "three calibration rigs at its parameters (warpdem.calibration.rigs)")
    parser.add_argument("--preset", default="small", help="tiny | small | paper (default small)")
    parser.add_argument("--device", default=None, help="cpu or cuda:N (default: CUDA if present, else CPU)")
    parser.add_argument("--out", default="calibration_run", help="output folder (report.md, pipeline.json, plots/, pipeline.sqlite)")
    parser.add_argument("--stages", default="rolling,repose,metering",
                        help="comma-separated stages to run (default all: rolling,repose,metering)")
    add_batch_options(parser)
    parser.add_argument("--seeds", type=int, default=3, help="rigs: seeds per rig and variant (default 3)")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="rigs: the first seed, so the seeds are S … S+N-1 (default 0): one study split over "
                             "processes or machines, each its own seeds")
    parser.add_argument("--rigs", default="drop,incline,repose", help="rigs: which rigs (default all)")
    parser.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                        help="rigs: pool repose_factors.json files of one factor study run over disjoint seeds "
                             "(--first-seed) into OUT/repose_factors.json, statistics recomputed")
    parser.add_argument("--variants", default=None,
                        help="rigs: run the repose factor study on these variants ('all' or comma-separated) instead")


def run(args) -> int:
    return TARGETS[args.target](args)


def run_paper(args) -> int:
    """``calibrate paper``: the study's pipeline (rolling friction, repose, metering BBDs)."""
    from pathlib import Path

    from warpdem.calibration.executors import make_executor
    from warpdem.calibration.pipeline import run_pipeline
    from warpdem.calibration.pipeline import STAGES
    from warpdem.io.run_folder import check_output_dir
    from warpdem.scenes.run import wall_deadline

    deadline = wall_deadline(args.wall_limit)
    stages = check_names("--stages", args.stages, STAGES)
    check_output_dir(args.out, "--out", create=False)  # before the pipeline runs, not after it
    executor = make_executor(args.executor, args.scheduler, args.workers, args.gpus)
    results = run_with_executor(args, executor, lambda: run_pipeline(
        args.preset, args.device, args.out, executor, stages, progress=not args.quiet, deadline=deadline))
    if results is None:
        return 0
    for stage, r in results["stages"].items():
        print(f"{stage}: " + (f"skipped ({r['skipped']})" if "skipped" in r else "done"))
    print(f"wall time {results['wall_time_s']:.1f} s on {results['device']}; wrote {Path(args.out) / 'report.md'}")
    return 0


def check_names(field: str, text: str, accepted) -> tuple[str, ...]:
    """A comma-separated list of names (``--stages``, ``--rigs``), each one of ``accepted``: else a ParameterError
    naming it, with a did-you-mean, before anything runs or is written."""
    from warpdem.errors import ParameterError
    from warpdem.scenes.params import did_you_mean

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ParameterError(field, text, "one or more of " + ", ".join(accepted) + " (comma-separated)")
    for name in names:
        if name not in accepted:
            raise ParameterError(field, name, "one or more of " + ", ".join(accepted) + " (comma-separated)",
                                 did_you_mean(name, accepted))
    return names


def run_rigs(args) -> int:
    """``calibrate rigs``: the drop, incline and repose rigs at the study's parameters."""
    from warpdem.calibration.rigs import RIGS, run_cli
    from warpdem.io.run_folder import check_output_dir

    check_names("--rigs", args.rigs, RIGS)
    check_output_dir(args.out, "--out", create=False)
    return run_cli(args)


TARGETS = {"paper": run_paper, "rigs": run_rigs}
"""``calibrate TARGET`` -> the function (args -> exit code) that runs it; a new target is one more entry."""
