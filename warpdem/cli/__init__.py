"""The ``warpdem`` command line.

Each sub-command lives in its own module, imported only when it runs, so ``warpdem --help`` stays fast and
importing one command never pulls in another's dependencies (pyvista, scipy, ...). A command module provides
``register(parser)`` (adds its arguments to an ``argparse`` sub-parser) and ``run(args) -> int`` (the exit code).
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys

from warpdem.engine.warp_logging import configure_warp_logging  # noqa: F401 (re-exported)
from warpdem.errors import WarpDEMError

# name -> (module, one-line help). Order is the order of ``warpdem --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("warpdem.cli.demo", "run the fluted-wheel metering device at a CPU-friendly preset"),
    "run": ("warpdem.cli.run", "run a scene (drop, incline, repose, metering)"),
    "render": ("warpdem.cli.render", "off-screen renders of a run directory"),
    "verify": ("warpdem.cli.verify", "verification against closed-form solutions"),
    "bench": ("warpdem.cli.bench", "benchmarks writing JSON"),
    "doe": ("warpdem.cli.doe", "run a DOE campaign as batched worlds"),
    "calibrate": ("warpdem.cli.calibrate", "the study's calibration pipeline end to end"),
    "audit": ("warpdem.cli.audit", "recompute the study's published regressions"),
    "gap": ("warpdem.cli.gap", "sim-to-real gap diagnosis"),
}


def _available() -> dict[str, tuple[str, str]]:
    """Commands whose module is installed (a command is listed only once its module exists)."""
    out = {}
    for name, (module, text) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, text)
    return out


VERBOSE_HELP = "show Warp's start-up banner and its kernel-compile and module-load lines"


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    """The ``warpdem`` parser with every installed command, and command name -> its module."""
    parser = argparse.ArgumentParser(prog="warpdem", description="DEM on NVIDIA Warp")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    available = _available()
    modules = {}
    for name, (module, text) in available.items():
        p = sub.add_parser(name, help=text, description=text)
        mod = importlib.import_module(module)
        mod.register(p)
        # also after the command (``warpdem run drop --verbose``); SUPPRESS keeps the top-level value otherwise
        p.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
        modules[name] = mod
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as typed (resume lines repeat it)
    if args.version:
        from warpdem import __version__

        print(__version__)
        return 0
    if args.command is None:
        parser.print_help()
        return 2
    configure_warp_logging(args.verbose)
    # what run records (summary.json, run.log) name as the command, also when main() is called from Python
    args.command_line = "warpdem " + shlex.join(sys.argv[1:] if argv is None else list(argv))
    try:
        return int(modules[args.command].run(args) or 0)
    except WarpDEMError as err:
        # A user error: one clear message, no traceback, exit code 2.
        print(f"warpdem {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        # A file the command had to read or write (a full disk, a folder made read-only mid-run): one line
        # naming the path and the problem; the commands check their outputs before they start, so this is rare.
        where = f"{err.filename}: " if err.filename else ""
        print(f"warpdem {args.command}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130

