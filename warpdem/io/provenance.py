"""What produced a result file: the command line, the versions of warpdem, Warp, NumPy and Python, the device.

One helper for every JSON output (``summary.json`` of a run, ``verify.json``, ``rigs.json``, a gap ``report.json``,
``selftest.json``), so each says how to make it again and with what."""

from __future__ import annotations

import platform
import shlex
import sys
from pathlib import Path

import numpy as np
import warp as wp

import warpdem


def command_line(argv: list[str] | None = None) -> str:
    """The command as a shell would take it: ``warpdem`` and ``argv`` (default: this process's arguments, the
    console script's path shortened to ``warpdem``)."""
    if argv is not None:
        return shlex.join(["warpdem", *argv])
    args = list(sys.argv) or ["python"]
    if Path(args[0]).name in ("warpdem", "__main__.py"):
        args[0] = "warpdem"
    return shlex.join(args)


def versions() -> dict[str, str]:
    """Versions of what produced a result: warpdem, Warp, NumPy, Python."""
    return {"warpdem": warpdem.__version__, "warp": wp.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def device_name(device) -> str:
    """The card's name for a CUDA device (e.g. ``NVIDIA H100 80GB HBM3``), the processor's model for the CPU."""
    d = wp.get_device(device)
    if d.is_cuda:
        return d.name
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or d.name


def provenance(command: str | None = None) -> dict:
    """``{"command": ..., "versions": {...}}`` for a JSON output; ``command`` default: :func:`command_line`."""
    return {"command": command or command_line(), "versions": versions()}


def provenance_line(content: dict) -> str:
    """One line for a markdown report: the versions of ``content["versions"]`` (if any)."""
    v = content.get("versions") or {}
    return ", ".join(f"{k} {x}" for k, x in v.items())
