"""``warpdem calibrate paper [--preset tiny|small|paper] [--device D] [--out DIR] [--stages ...]``: the study's
calibration and optimisation pipeline with our simulations; writes DIR/report.md, DIR/pipeline.json, plots, and
resumes from DIR/pipeline.sqlite."""

from __future__ import annotations

TARGETS = ("paper",)


def register(parser) -> None:
    parser.add_argument("target", choices=TARGETS, help="'paper' = the fluted-wheel EDEM study")
    parser.add_argument("--preset", default="small", help="tiny | small | paper (default small)")
    parser.add_argument("--device", default=None, help="cpu or cuda:N (default: CUDA if present, else CPU)")
    parser.add_argument("--out", default="calibration_run", help="output folder (report.md, pipeline.json, plots/, pipeline.sqlite)")
    parser.add_argument("--stages", default="rolling,repose,metering",
                        help="comma-separated stages to run (default all: rolling,repose,metering)")
    parser.add_argument("--executor", default="local", choices=("local", "dask"), help="where batches run")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler (default: a LocalCluster)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from pathlib import Path

    from warpdem.calibration.executors import make_executor
    from warpdem.calibration.pipeline import run_pipeline

    from warpdem import io

    io.check_output_dir(args.out, "--out")  # before the pipeline runs, not after it
    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    executor = make_executor(args.executor, args.scheduler)
    try:
        results = run_pipeline(args.preset, args.device, args.out, executor, stages, progress=not args.quiet)
    finally:
        if hasattr(executor, "close"):
            executor.close()
    for stage, r in results["stages"].items():
        print(f"{stage}: " + (f"skipped ({r['skipped']})" if "skipped" in r else "done"))
    print(f"wall time {results['wall_time_s']:.1f} s on {results['device']}; wrote {Path(args.out) / 'report.md'}")
    return 0
