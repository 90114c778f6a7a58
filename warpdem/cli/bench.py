"""``warpdem bench …``: the command line of the benchmarks in :mod:`warpdem.tools.bench` (settle, scaling,
compare) and :mod:`warpdem.tools.bench_scenes` (drum, metering, batch, softening). Each writes JSON; speed is
measured here, never in timed tests."""

from __future__ import annotations

import argparse
import json

from warpdem.errors import ParameterError, check_range
from warpdem.tools.bench import SETTLE_TIME, bench_scaling, bench_settle, compare
from warpdem.scenes.drum import DEFAULT_RPM, MAX_RPM
from warpdem.tools.bench_scenes import (DEFAULT_SIM_TIME, MAX_SIM_TIME, SOFTENING_SCALES,
                                        bench_batch, bench_drum, bench_metering, bench_softening,
                                        write_softening_csv)

SCENE_BENCHMARKS = {"drum": bench_drum, "metering": bench_metering, "batch": bench_batch,
                    "softening": bench_softening}
BENCHMARKS = {"settle": bench_settle, "scaling": bench_scaling, **SCENE_BENCHMARKS}


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("benchmark", choices=sorted(BENCHMARKS) + ["compare"], help="benchmark to run, or "
                        "'compare' to compare two JSON results (flags a slowdown > 20 %%)")
    parser.add_argument("--n", type=int, nargs="+", default=[20000], help="particle count (several for scaling)")
    parser.add_argument("--steps", type=int, default=200, help="timed steps")
    parser.add_argument("--settle-time", type=float, default=SETTLE_TIME, help="untimed settling [s]")
    parser.add_argument("--jitter", type=float, default=0.0,
                        help="random lattice offset in radii (0: the literal lattice, which settles into columns; "
                             "0.05 gives a dense random bed); the same as the peers' --jitter")
    parser.add_argument("--skin", type=float, default=None, help="neighbour skin [m] (default: the solver's)")
    parser.add_argument("--contact-slots", type=int, default=16, help="contact slots per sphere (settle)")
    parser.add_argument("--wall-slots", type=int, default=8, help="wall contact slots per sphere (settle)")
    parser.add_argument("--contact-layout", choices=["particle-major", "slot-major"], default=None,
                        help="contact slot layout (settle; default: slot-major on CUDA, particle-major on the CPU)")
    parser.add_argument("--threads", type=int, default=1,
                        help="CPU threads for the particle stages (settle; Solver(threads=…)); 1 on CUDA")
    parser.add_argument("--profile", type=int, default=0, metavar="STEPS",
                        help="also time each stage over STEPS un-captured steps (settle; metering and batch: also "
                             "every hook, device synchronised, and one frame write)")
    parser.add_argument("--device", default=None)
    parser.add_argument("--json", default=None, help="write the result to this JSON file")
    parser.add_argument("--baseline", default=None, help="(compare) previous JSON")
    parser.add_argument("--current", default=None, help="(compare) new JSON")
    parser.add_argument("--threshold", type=float, default=0.2, help="(compare) slowdown fraction to flag")
    _register_scene_flags(parser)  # --preset, --rpm, --sim-time


def _register_scene_flags(parser: argparse.ArgumentParser) -> None:
    """The flags of these benchmarks that ``settle`` lacks (``--n``, ``--steps``, ``--settle-time``, ``--skin``,
    ``--device``, ``--json`` are :func:`register`'s)."""
    parser.add_argument("--preset", default=None,
                        help="(metering, batch) metering scene preset tiny | small | paper (default: tiny on the "
                             "CPU, small on CUDA); --settle-time is its untimed warm-up")
    parser.add_argument("--rpm", type=float, default=DEFAULT_RPM,
                        help=f"(drum) drum speed about its horizontal axis [r/min], in [0, {MAX_RPM:g}]")
    parser.add_argument("--sim-time", type=float, default=DEFAULT_SIM_TIME,
                        help=f"(metering, batch) timed simulated time [s], in (0, {MAX_SIM_TIME:g}]")
    parser.add_argument("--stiffness", type=float, nargs="+", default=list(SOFTENING_SCALES),
                        help="(softening) fertilizer stiffness scales, in (0, 1] (default 1 0.3 0.1 0.03)")
    parser.add_argument("--seeds", type=int, default=3, help="(softening) seeds per stiffness scale")
    parser.add_argument("--work", default="runs/softening",
                        help="(softening) folder of each scale's run (summary.json, checkpoints); reruns resume")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="(softening) a metering parameter for every run")
    parser.add_argument("--checkpoint-every", type=float, default=None, metavar="SECONDS",
                        help="(softening) checkpoint each run every SECONDS of simulated time")
    parser.add_argument("--csv", default=None, help="(softening) also write the table as CSV")


def _run_scene_benchmark(args) -> dict:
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
    if args.profile < 0:
        raise ParameterError("--profile", args.profile, "an integer ≥ 0 (steps profiled stage by stage)")
    if args.benchmark == "softening":
        for scale in args.stiffness:
            check_range("--stiffness", scale, 0.0, 1.0, lo_open=True)
        if args.seeds < 1:
            raise ParameterError("--seeds", args.seeds, "an integer ≥ 1")
        def write(table):  # after every finished scale
            if args.json:
                with open(args.json, "w") as f:
                    json.dump(table, f, indent=2)
            if args.csv:
                write_softening_csv(table, args.csv)

        return bench_softening(args.preset or "paper", args.device, args.stiffness, args.seeds, args.work, args.set,
                               args.checkpoint_every, on_scale=write)
    return SCENE_BENCHMARKS[args.benchmark](args.preset, args.device, args.settle_time, args.sim_time, args.profile)


def run(args) -> int:
    from warpdem.io import frames as io
    from warpdem.errors import ParameterError

    if args.json:
        io.check_output_file(args.json, "--json")  # before the benchmark, not after it

    if args.benchmark == "compare":
        if not args.baseline or not args.current:
            raise ParameterError("--baseline/--current", None, "two JSON files written by warpdem bench")
        with open(args.baseline) as f:
            base = json.load(f)
        with open(args.current) as f:
            cur = json.load(f)
        slow, line = compare(base, cur, args.threshold)
        print(line)
        return 0  # a slowdown is reported, not a failure
    if min(args.n) < 1:
        raise ParameterError("--n", min(args.n), "integers ≥ 1")
    if args.steps < 1:
        raise ParameterError("--steps", args.steps, "an integer ≥ 1")
    if args.benchmark in SCENE_BENCHMARKS:
        result = _run_scene_benchmark(args)
    elif args.benchmark == "scaling":
        result = bench_scaling(args.n, args.steps, args.device, args.settle_time, args.jitter, args.skin)
    else:
        if len(args.n) != 1:
            raise ParameterError("--n", args.n, "one particle count for settle (several for scaling)")
        for flag, value, lo in (("--contact-slots", args.contact_slots, 1), ("--wall-slots", args.wall_slots, 1),
                                ("--profile", args.profile, 0)):
            if value < lo:
                raise ParameterError(flag, value, f"an integer ≥ {lo}")
        result = bench_settle(args.n[0], args.steps, args.device, args.settle_time, args.jitter, args.skin,
                              args.contact_slots, args.wall_slots, args.profile, args.contact_layout,
                              args.threads)
    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0
