"""``warpdem bench …``: the command line of the benchmarks in :mod:`warpdem.tools.bench` (settle, scaling,
compare) and :mod:`warpdem.tools.bench_scenes` (drum, metering, batch, softening). Each writes JSON; speed is
measured here, never in timed tests."""

from __future__ import annotations

import argparse
import json

from warpdem.engine.types import CONTACT_SLOTS, WALL_SLOTS
from warpdem.errors import ParameterError, check_range
from warpdem.tools.bench import SETTLE_TIME, bench_scaling, bench_settle, compare
from warpdem.scenes.drum import DEFAULT_RPM, MAX_RPM
from warpdem.tools.bench_scenes import (DEFAULT_SIM_TIME, MAX_SIM_TIME, SOFTENING_SCALES,
                                        bench_batch, bench_drum, bench_metering, bench_softening,
                                        write_softening_csv)

SCENE_BENCHMARKS = {"drum": bench_drum, "metering": bench_metering, "batch": bench_batch,
                    "softening": bench_softening}
BENCHMARKS = {"settle": bench_settle, "scaling": bench_scaling, **SCENE_BENCHMARKS}


BENCHMARK_HELP = {
    "settle": "N spheres settling in a box (sphere-steps/s, contacts, memory per sphere)",
    "scaling": "settle at several --n (how the speed grows with N)",
    "drum": "N spheres in a closed drum turning about its horizontal axis",
    "metering": "the metering device scene at --preset, timed after a warm-up",
    "batch": "the operating Box-Behnken design (17 rows) as one batch vs its centre row alone",
    "softening": "the metering scene at several fertilizer stiffness scales, seeds each (a table, resumable)",
    "compare": "compare two JSON results, flag a slowdown over --threshold",
}
"""One line per benchmark for ``warpdem bench --help``."""


def register(parser: argparse.ArgumentParser) -> None:
    parser.epilog = "benchmarks:\n" + "\n".join(f"  {k:10s} {v}" for k, v in BENCHMARK_HELP.items())
    parser.formatter_class = _Formatter
    parser.add_argument("benchmark", choices=sorted(BENCHMARKS) + ["compare"], help="benchmark to run (below), or "
                        "'compare' to compare two JSON results (flags a slowdown > 20 %%)")
    common = parser.add_argument_group("every benchmark")
    common.add_argument("--device", default=None, help="cpu or cuda:0 (default: CUDA if present, else the CPU)")
    common.add_argument("--json", default=None, help="write the result to this JSON file")
    common.add_argument("--n", type=int, nargs="+", default=[20000],
                        help="particle count (settle, scaling: several; drum)")
    common.add_argument("--steps", type=int, default=200, help="timed steps (settle, scaling, drum)")
    common.add_argument("--settle-time", type=float, default=SETTLE_TIME,
                        help="untimed settling [s] (metering, batch: the warm-up in which the factories fill)")
    settle = parser.add_argument_group("settle and scaling")
    settle.add_argument("--jitter", type=float, default=0.0,
                        help="random lattice offset in radii (0: the literal lattice, which settles into columns; "
                             "0.05 gives a dense random bed); the same as the peers' --jitter")
    settle.add_argument("--skin", type=float, default=None, help="neighbour skin [m] (default: the solver's)")
    settle.add_argument("--contact-slots", type=int, default=CONTACT_SLOTS, help="contact slots per sphere (settle)")
    settle.add_argument("--wall-slots", type=int, default=WALL_SLOTS, help="wall contact slots per sphere (settle)")
    settle.add_argument("--contact-layout", choices=["particle-major", "slot-major"], default=None,
                        help="contact slot layout (settle; default: slot-major on CUDA, particle-major on the CPU)")
    settle.add_argument("--threads", type=int, default=1,
                        help="CPU threads for the particle stages (settle; Solver(threads=…)); 1 on CUDA")
    settle.add_argument("--profile", type=int, default=0, metavar="STEPS",
                        help="also time each stage over STEPS un-captured steps (settle; metering and batch: also "
                             "every hook, device synchronised, and one frame write)")
    compare_group = parser.add_argument_group("compare")
    compare_group.add_argument("--baseline", default=None, help="previous JSON")
    compare_group.add_argument("--current", default=None, help="new JSON")
    compare_group.add_argument("--threshold", type=float, default=0.2, help="slowdown fraction to flag")
    _register_scene_flags(parser)  # --preset, --rpm, --sim-time, softening's


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default after its help (unless the help already says it); the epilog as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        value = " ".join(map(str, action.default)) if isinstance(action.default, list) else action.default
        return f"{text} (default: {value})"


def _register_scene_flags(parser: argparse.ArgumentParser) -> None:
    """The flags of these benchmarks that ``settle`` lacks (``--n``, ``--steps``, ``--settle-time``, ``--skin``,
    ``--device``, ``--json`` are :func:`register`'s)."""
    scenes = parser.add_argument_group("drum, metering and batch")
    scenes.add_argument("--preset", default=None,
                        help="(metering, batch; softening: default paper) metering scene preset tiny | small | paper "
                             "(default: tiny on the CPU, small on CUDA)")
    scenes.add_argument("--rpm", type=float, default=DEFAULT_RPM,
                        help=f"(drum) drum speed about its horizontal axis [r/min], in [0, {MAX_RPM:g}]")
    scenes.add_argument("--sim-time", type=float, default=DEFAULT_SIM_TIME,
                        help=f"(metering, batch) timed simulated time [s], in (0, {MAX_SIM_TIME:g}]")
    soft = parser.add_argument_group("softening")
    soft.add_argument("--stiffness", type=float, nargs="+", default=list(SOFTENING_SCALES),
                      help="fertilizer stiffness scales, in (0, 1]")
    soft.add_argument("--seeds", type=int, default=3, help="seeds per stiffness scale")
    soft.add_argument("--work", default="runs/softening",
                      help="folder of each scale's run (summary.json, checkpoints); reruns resume")
    soft.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="a metering parameter for every run")
    soft.add_argument("--checkpoint-every", type=float, default=None, metavar="SECONDS",
                      help="checkpoint each run every SECONDS of simulated time")
    soft.add_argument("--csv", default=None, help="also write the table as CSV")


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
            from warpdem.io.run_folder import write_text_safely

            if args.json:
                write_text_safely(args.json, json.dumps(table, indent=2))
            if args.csv:
                write_softening_csv(table, args.csv)

        return bench_softening(args.preset or "paper", args.device, args.stiffness, args.seeds, args.work, args.set,
                               args.checkpoint_every, on_scale=write)
    return SCENE_BENCHMARKS[args.benchmark](args.preset, args.device, args.settle_time, args.sim_time, args.profile)


def run(args) -> int:
    from warpdem.errors import ParameterError
    from warpdem.io.run_folder import check_output_file, write_text_safely

    if args.json:
        check_output_file(args.json, "--json", create=False)  # before the benchmark, not after it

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
        write_text_safely(args.json, json.dumps(result, indent=2))
    return 0
