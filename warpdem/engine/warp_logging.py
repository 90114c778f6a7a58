"""Warp's console output: quiet unless asked for (the CLI's ``--verbose``, ``WARPDEM_VERBOSE=1`` for Python use, a
worker process started by one).

Warp writes some of its messages from native code straight to the process's stderr file descriptor, past
Python's ``sys.stderr``: the "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver" line of its
initialisation on a machine without a GPU, and the C++ compiler's warnings (with the temporary paths of the
generated sources) when a kernel module is compiled on a cold cache. :class:`NativeStderr` captures what is
written to descriptor 2 while a block runs, so the CLI and :func:`init_warp` can show it only when verbose.
"""

from __future__ import annotations

import os
import sys
import tempfile

VERBOSE_ENV = "WARPDEM_VERBOSE"
"""Environment variable: set to 1 (or any value but 0 / empty), the library is as talkative as ``--verbose``."""

_STATE = {"verbose": None, "init_output": ""}
"""The verbosity last configured (None: never) and what Warp's initialisation wrote to the stderr descriptor."""


def env_verbose() -> bool:
    """Whether :data:`VERBOSE_ENV` asks for Warp's messages."""
    return os.environ.get(VERBOSE_ENV, "").strip() not in ("", "0", "false", "no")


def configure_warp_logging(verbose: bool = False) -> None:
    """Quiet by default: Warp's start-up banner and ``Module ... load ... took ... ms`` lines are informational
    messages, hidden unless ``verbose`` (warnings and errors always show). Warp >= 1.19 filters by
    ``wp.config.log_level``; older releases by ``wp.config.quiet``. Call before Warp initialises (the banner is
    printed then); :func:`init_warp` initialises it with its native output captured."""
    import warp as wp

    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_WARNING
    wp.config.quiet = not verbose
    _STATE["verbose"] = bool(verbose)


def init_warp() -> None:
    """Initialise Warp once (``wp.init()``), with what its native code writes to the stderr descriptor (the
    missing-CUDA-driver warning of a CPU machine) captured: shown only when verbose, else kept in
    :func:`warp_init_output`. Configures quiet logging first if nothing configured it (Python use:
    :data:`VERBOSE_ENV` decides). Cheap after the first call."""
    import warp as wp

    context = getattr(getattr(wp, "_src", None), "context", None)
    if context is not None and getattr(context, "runtime", None) is not None:
        return
    if _STATE["verbose"] is None:
        configure_warp_logging(env_verbose())
    if _STATE["verbose"]:
        wp.init()
        return
    with NativeStderr() as captured:
        wp.init()
    _STATE["init_output"] = captured.text


def warp_init_output() -> str:
    """What Warp's initialisation wrote to the stderr descriptor while :func:`init_warp` captured it."""
    return _STATE["init_output"]


def _fileno(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, OSError, ValueError):
        return None


class NativeStderr:
    """Capture what is written to file descriptor 2 (native code, child processes) while the block runs.

    Python's own ``sys.stderr`` keeps going where it went: if it writes to descriptor 2 (a terminal, a log
    file), it is pointed at a copy of the original descriptor for the block, so tracebacks, warnings and
    progress bars still show. ``text`` holds the captured output once the block has ended."""

    def __init__(self):
        self.text = ""

    def __enter__(self) -> "NativeStderr":
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = os.dup(2)
        self._python = sys.stderr
        if _fileno(sys.stderr) == 2:
            sys.stderr = open(self._saved, "w", buffering=1, closefd=False, encoding=getattr(self._python, "encoding",
                              None) or "utf-8", errors="backslashreplace")
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc) -> None:
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._saved, 2)
        if sys.stderr is not self._python:
            sys.stderr.close()
            sys.stderr = self._python
        os.close(self._saved)
        self._file.seek(0)
        self.text = self._file.read().decode("utf-8", "replace")
        self._file.close()
