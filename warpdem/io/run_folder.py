"""The run folder: its layout, output paths checked before a run starts, a fallback when writing still fails at
the end, and its ``run.log``.

Run-directory layout (what every scene writes and ``warpdem render DIR`` reads)::

    DIR/summary.json                 headline numbers of the run (written by the scene)
    DIR/frames/particles.pvd         series index of the particle frames: one entry per frame, timestep = t [s]
    DIR/frames/particles_000000.vtp  particles of frame 0 (:mod:`warpdem.io.frames`)
    DIR/frames/bodies.pvd            series index of the body frames (same times as the particles)
    DIR/frames/bodies_000000.vtp     all rigid bodies of frame 0 as one triangle mesh (:mod:`warpdem.io.geometry`)
    DIR/renders/                     PNG/MP4/GIF/CSV written by warpdem.io.render
    DIR/paraview_state.py            opens the frames in ParaView (:mod:`warpdem.io.paraview`)
    DIR/run.log                      what the run did: command line, versions, device, dt, phases, files
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time as _time
from pathlib import Path

from warpdem.engine.checkpoint import CHECKPOINT_DIR
from warpdem.errors import OutputError

PARTICLES_PREFIX = "particles"
BODIES_PREFIX = "bodies"
FRAMES_DIR = "frames"
RENDERS_DIR = "renders"
PARAVIEW_SCRIPT = "paraview_state.py"
RUN_LOG = "run.log"

MIN_FREE_BYTES = 20 * 2**20
"""Free space an output folder must have before a run starts [bytes] (a summary, a log and a few frames)."""


def _first_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output_dir(path, field: str = "--out", min_free_bytes: int = MIN_FREE_BYTES, create: bool = True) -> Path:
    """Check that a run can write into the folder ``path``: not a file, nothing in its way, writable, at least
    ``min_free_bytes`` free; with ``create`` (default) the folder and its parents are made. Raises
    :class:`OutputError` naming ``field``, the path and the problem, so a command fails before its first step
    instead of after the work. ``create=False`` checks the nearest existing folder instead and makes nothing, so
    a command can check its outputs first and write only once every other check has passed. Returns ``path``."""
    path = Path(path)
    base = _first_existing(path)
    if not base.is_dir():
        what = "exists and is a file, not a folder" if base == path else f"cannot be made: {base} is a file"
        raise OutputError(f"{field} {path}: {what}")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{field} {path}: cannot create the folder ({err.strerror or err})") from None
    where = path if create else base
    try:
        with tempfile.NamedTemporaryFile(dir=where, prefix=".warpdem-write-test-"):
            pass
    except OSError as err:
        what = "the folder is not writable" if where == path else f"cannot be made: {where} is not writable"
        raise OutputError(f"{field} {path}: {what} ({err.strerror or err})") from None
    free = shutil.disk_usage(where).free
    if free < min_free_bytes:
        raise OutputError(f"{field} {path}: no space: {free / 2**20:.1f} MiB free, at least "
                          f"{min_free_bytes / 2**20:.0f} MiB needed")
    return path


def check_output_file(path, field: str, min_free_bytes: int = MIN_FREE_BYTES, create: bool = True) -> Path:
    """Check that the file ``path`` can be written (its folder checked, and made with ``create``, by
    :func:`check_output_dir`; not a folder itself; writable if it exists). Raises :class:`OutputError`; returns
    ``path``."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{field} {path}: is a folder, not a file")
    base = _first_existing(path.parent)
    if not base.is_dir():
        raise OutputError(f"{field} {path}: cannot be made: {base} is a file")
    check_output_dir(path.parent, field, min_free_bytes, create)
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{field} {path}: the file exists and is not writable")
    return path


RUN_FOLDERS = (FRAMES_DIR, RENDERS_DIR, CHECKPOINT_DIR)
"""The sub-folders of a run folder that hold one run's series (frames, renders and movie, checkpoints)."""


def clear_previous_run(out) -> list[str]:
    """Remove an earlier run's series from the run folder ``out`` before a new run (not a resumed one) writes
    there, so ParaView's series and the renders never mix two runs: :data:`RUN_FOLDERS`, the earlier
    ``summary.json`` and the files it lists as outputs inside ``out``. Only a warpdem run folder (it holds a
    ``summary.json``, ``run.log`` or ``frames/particles.pvd``) is touched; ``run.log`` is kept (it appends).
    Returns the names removed (for the console)."""
    out = Path(out)
    if not any((out / name).exists() for name in ("summary.json", RUN_LOG, f"{FRAMES_DIR}/{PARTICLES_PREFIX}.pvd")):
        return []
    removed = []
    summary = out / "summary.json"
    listed = []
    if summary.is_file():
        try:
            listed = [Path(p) for p in json.loads(summary.read_text()).get("outputs", {}).values()]
        except (OSError, ValueError, AttributeError):
            listed = []
        listed.append(summary)
    for name in RUN_FOLDERS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)
            removed.append(name + "/")
    root = out.resolve()
    for path in listed:
        path = path if path.is_absolute() else Path.cwd() / path
        if path.is_file() and path.resolve().parent == root:
            path.unlink()
            removed.append(path.name)
    return removed


def fallback_path(path) -> Path:
    """Where :func:`write_text_safely` puts a file it could not write at ``path``: the system's temporary folder,
    the name prefixed ``warpdem-`` and stamped with the time, so no earlier fallback is overwritten."""
    path = Path(path)
    stamp = _time.strftime("%Y%m%d-%H%M%S")
    return Path(tempfile.gettempdir()) / f"warpdem-{path.stem}-{stamp}-{os.getpid()}{path.suffix}"


def write_text_safely(path, text: str) -> Path:
    """Write ``text`` to ``path``; if that fails (the disk filled up, the folder was removed or made read-only
    during the run), write it to :func:`fallback_path` instead and say so on stderr, so a run's results are never
    lost. Returns the path written."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    except OSError as err:
        spare = fallback_path(path)
        spare.write_text(text)
        print(f"warpdem: could not write {path} ({err.strerror or err}); wrote {spare} instead", file=sys.stderr)
        return spare


class RunLog:
    """``run.log`` of a run folder: one line per event, stamped with the UTC time, appended (a re-run in the same
    folder keeps the earlier runs' lines). A line that cannot be written is dropped after one warning."""

    def __init__(self, path):
        self.path = Path(path)
        self.broken = False

    def line(self, text: str) -> None:
        if self.broken:
            return
        stamp = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
        try:
            with open(self.path, "a") as f:
                f.write(f"{stamp}  {text}\n")
        except OSError as err:
            self.broken = True
            print(f"warpdem: {self.path}: {err.strerror or err}; the run log stops here", file=sys.stderr)
