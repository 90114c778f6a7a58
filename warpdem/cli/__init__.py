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

from warpdem.engine.warp_logging import NativeStderr, configure_warp_logging, init_warp
from warpdem.errors import WarpDEMError

# name -> (module, one-line help). Order is the order of ``warpdem --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("warpdem.cli.demo", "run the fluted-wheel metering device at a CPU-friendly preset (90-200 s on a "
                                 "2-core CPU)"),
    "run": ("warpdem.cli.run", "run a scene (drop, incline, repose, metering)"),
    "render": ("warpdem.cli.render", "off-screen renders of a run directory (seconds a picture; a 50-frame movie "
                                     "about 30 s on a CPU)"),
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


VERBOSE_HELP = ("show Warp's start-up banner, its kernel-compile and module-load lines, what native code writes to "
                "stderr (the compiler's warnings, CUDA's) and every Python warning in full")


class Parser(argparse.ArgumentParser):
    """argparse with a "did you mean" for a mistyped choice (a command, ``calibrate rig``, ``--executor``)."""

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            from warpdem.scenes.params import did_you_mean

            choices = [str(c) for c in action.choices]
            hint = did_you_mean(str(value), choices)
            raise argparse.ArgumentError(action, f"invalid choice: {value!r} (choose from {', '.join(choices)})"
                                         + (f"; {hint}" if hint else ""))


def _add_verbose(parser: argparse.ArgumentParser) -> None:
    """``--verbose`` also after the command and after each of its sub-commands (``warpdem gap effects
    --verbose``); SUPPRESS keeps the top-level value where it is not given."""
    parser.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                _add_verbose(sub)


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    """The ``warpdem`` parser with every installed command, and command name -> its module."""
    parser = Parser(prog="warpdem", description="DEM on NVIDIA Warp")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    available = _available()
    modules = {}
    for name, (module, text) in available.items():
        p = sub.add_parser(name, help=text, description=text)
        mod = importlib.import_module(module)
        mod.register(p)
        _add_verbose(p)
        modules[name] = mod
    return parser, modules


class _Warnings:
    """Python warnings as one line each (``warpdem: warning: ...``, no source file and line); of one category only
    the first is shown and the rest counted (a batch's factories each warn once). ``--verbose``: Python's own
    format, every one."""

    def __init__(self):
        self.counts: dict[type, int] = {}

    def __call__(self, message, category, filename, lineno, file=None, line=None):
        n = self.counts[category] = self.counts.get(category, 0) + 1
        if n == 1:
            print(f"warpdem: warning: {message}", file=sys.stderr)

    def close(self) -> None:
        for category, n in self.counts.items():
            if n > 1:
                print(f"warpdem: {n - 1} more {category.__name__}(s) like it (--verbose shows each)", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """The ``warpdem`` command: parse, configure Warp's output, run, and turn a user error into one line.

    Quiet unless ``--verbose``: what native code writes to the stderr descriptor while the command runs (Warp's
    missing-CUDA-driver line, the C++ compiler's warnings on a cold kernel cache) is captured and dropped, or
    shown if the command ends in an unexpected error; Python warnings are one line each."""
    import warnings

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
    if args.verbose:
        return _run(modules[args.command], args)
    shown = _Warnings()
    native = NativeStderr()
    try:
        with warnings.catch_warnings(), native:
            warnings.showwarning = shown
            init_warp()
            try:
                return _run(modules[args.command], args)
            finally:
                shown.close()
    except BaseException:
        # an unexpected error (a traceback follows): what native code said may explain it
        if native.text.strip():
            print(native.text.rstrip(), file=sys.stderr)
        raise


def _run(module, args) -> int:
    """Run one command; a user error is one line (exit code 2), Ctrl-C exit code 130."""
    try:
        return int(module.run(args) or 0)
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
        print(f"warpdem {args.command}: interrupted", file=sys.stderr)
        return 130
