"""The ``warpdem`` command line.

Each sub-command lives in its own module, imported only when it runs, so ``warpdem --help`` stays fast and
importing one command never pulls in another's dependencies (pyvista, scipy, ...). A command module provides
``register(parser)`` (adds its arguments to an ``argparse`` sub-parser) and ``run(args) -> int`` (the exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from warpdem.errors import WarpDEMError

# name -> (module, one-line help). Order is the order of ``warpdem --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("warpdem.scenes.demo_cli", "run the fluted-wheel metering device at a CPU-friendly preset"),
    "run": ("warpdem.scenes.run_cli", "run a scene (drop, incline, repose, metering)"),
    "render": ("warpdem.render_cli", "off-screen renders of a run directory"),
    "verify": ("warpdem.verify", "verification against closed-form solutions"),
    "bench": ("warpdem.bench", "benchmarks writing JSON"),
    "doe": ("warpdem.calibration.campaign_cli", "run a DOE campaign as batched worlds"),
    "calibrate": ("warpdem.calibration.pipeline_cli", "the study's calibration pipeline end to end"),
    "audit": ("warpdem.calibration.audit_cli", "recompute the study's published regressions"),
    "gap": ("warpdem.calibration.gap.cli", "sim-to-real gap diagnosis"),
}


def _available() -> dict[str, tuple[str, str]]:
    """Commands whose module is installed (a command is listed only once its module exists)."""
    out = {}
    for name, (module, text) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, text)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="warpdem", description="DEM on NVIDIA Warp")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    available = _available()
    modules = {}
    for name, (module, text) in available.items():
        p = sub.add_parser(name, help=text, description=text)
        mod = importlib.import_module(module)
        mod.register(p)
        modules[name] = mod
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as typed (resume lines repeat it)
    if args.version:
        from warpdem import __version__

        print(__version__)
        return 0
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(modules[args.command].run(args) or 0)
    except WarpDEMError as err:
        # A user error: one clear message, no traceback, exit code 2.
        print(f"warpdem {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
