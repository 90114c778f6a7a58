"""Checkpoint and restart: the whole dynamic state of a simulation in one ``.npz``, written atomically, holding
data only.

A checkpoint holds
- ``state/<name>``: every array of :class:`warpdem.engine.types.State` (positions, velocities, spins, contact history
  of particle–particle and particle–wall slots, per-world domain-exit counts), its time and step count;
- ``model/<name>``: every per-particle / per-pair / per-plane array of the Model (a factory changes a reserved
  slot's radius and mass when it activates it, so these are state too);
- ``solver/overflow``: the solver's overflow counter;
- what every stage of the model and the scene's outputs declare as their state
  (:mod:`warpdem.engine.checkpoint_state`): their arrays under ``stage<k>.<name>`` and ``outputs.<name>…`` (mesh
  contact history and triangle lists, clump poses, the watchdog's flags, the device factory's placement, sensor
  histories), and in ``manifest`` (JSON) their host fields (counters, clocks, factory RNG states, sample times)
  with each array's dtype and shape, the run loop's position and the solver's check counter;
- ``meta``: JSON (format, warpdem version, device, particle/world counts, the stages' classes, dt, time, step,
  and the run's identity: scene, parameters of every world, seeds) checked before a restart;
- ``checksum``: SHA-256 over every other entry's name, dtype, shape and bytes.

The file is written to ``<name>.tmp`` in the same folder, flushed to disk and renamed over the final name
(``os.replace``, atomic on POSIX and Windows), so a kill leaves either the previous file or the new one. A file
that is nevertheless cut short or altered fails the zip or checksum test and is refused with
:class:`CheckpointError`, never loaded. The checksum finds accidents; anyone can recompute it. What makes a file
received from elsewhere safe to resume from is that it holds data only: it is read with
``numpy.load(allow_pickle=False)``, its manifest is JSON, and its values go only into the stages and outputs the
rebuilt simulation already has, checked against their declarations (a mismatch is refused naming the field);
no class or module is ever looked up from a name in the file.

Restoring needs a simulation rebuilt the same way (same scene, parameters, seeds, device kind): the static
arrays (meshes, kinematic laws) come from the build, the dynamic ones from the file. Warp object ids (``uint64``
arrays such as mesh ids) are process-specific and never saved. Files of the earlier format
(``warpdem-checkpoint-1``, whose host objects were a pickle) are refused unread, with how to start again.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from warpdem.engine.checkpoint_state import (CheckpointError, ListOf, Maybe, Part, Record, Row, WarpArray,
                                             declared_objects, decode_state, encode_state, field_error)
from warpdem.errors import ParameterError

FORMAT = "warpdem-checkpoint-2"
EARLIER_FORMATS = ("warpdem-checkpoint-1",)
"""Formats of earlier warpdem versions, refused unread (their host objects were a pickle, which runs code)."""
FILE_PATTERN = "checkpoint_{step:010d}.npz"
_FILE_RE = re.compile(r"^checkpoint_(\d{10})\.npz$")
CHECKPOINT_DIR = "checkpoints"

LOOP = Maybe(Record(start=float, next_frame=float, next_checkpoint=Maybe(float),
                    frames=Row(ListOf(Row(float, str)), ListOf(Row(float, str)))))
"""The run loop's position (:func:`warpdem.scenes.run.advance`): its start [s], next frame time [s], next
checkpoint time [s], and the frames written so far (time [s], file name), particles and bodies."""


# -- what a checkpoint holds -------------------------------------------------------------------------------------
SLOT_ARRAYS = ("contact_partner", "contact_tangential_spring", "contact_rolling_spring")
_SLOT_KEYS = tuple(f"state/{name}" for name in SLOT_ARRAYS)


def _core_arrays(sim) -> dict[str, wp.array]:
    """The arrays of the State, the Model and the solver's overflow counter by checkpoint key (not Warp object
    ids, ``uint64``, which are valid only in the process that made them)."""
    arrays = {f"state/{k}": v for k, v in vars(sim.state).items() if isinstance(v, wp.array)}
    arrays.update({f"model/{k}": v for k, v in vars(sim.model).items()
                   if isinstance(v, wp.array) and v.dtype != wp.uint64})
    arrays["solver/overflow"] = sim.solver.overflow
    return arrays


_CORE_SCALARS = ("state/time", "state/step_count")
_RECORDS = ("meta", "manifest", "checksum")


def _roots(sim) -> dict[str, object]:
    """The stages of ``sim`` and its outputs (None: none), by the key a checkpoint saves them under."""
    roots = {f"stage{k}": ext for k, ext in enumerate(sim.model.extensions)}
    roots["outputs"] = getattr(sim, "outputs", None)
    return roots


def _host_declarations(sim, loop) -> dict[str, tuple]:
    """The declared host-side state {name: (declaration, value)}: every stage, the outputs, the loop position."""
    values = {key: (Maybe(Part()), obj) for key, obj in _roots(sim).items()}
    values["loop"] = (LOOP, loop or None)
    values["solver_since_check"] = (int, sim.solver._since_check)
    return values


def saved_objects(sim) -> dict[str, object]:
    """Every object a checkpoint of ``sim`` saves (its stages, its outputs and the parts they hold), by key, each
    declaration checked (a :class:`CheckpointError` names the first object without one): run before a run that
    may write checkpoints, so it fails at the start, not at its first checkpoint."""
    return declared_objects(_roots(sim))


def snapshot(sim, run: dict | None = None, loop: dict | None = None) -> dict[str, np.ndarray]:
    """Every entry of a checkpoint of ``sim`` (an object with ``model``, ``state``, ``solver`` and ``outputs``)
    as NumPy arrays, checksum excluded. ``run`` identifies the run (scene, params, seeds), ``loop`` is the run
    loop's position; both are stored and handed back by :func:`restore`."""
    model, state, solver = sim.model, sim.state, sim.solver
    out: dict[str, np.ndarray] = {}
    for key, arr in _core_arrays(sim).items():
        values = arr.numpy()
        if key in _SLOT_KEYS:  # stored particle-major, so a checkpoint moves between devices
            values = model.contact_slot_table(values).reshape(values.shape)
        out[key] = np.array(values, copy=True)  # on the CPU .numpy() is a live view
    out["state/time"] = np.array(float(state.time))
    out["state/step_count"] = np.array(int(state.step_count), dtype=np.int64)
    manifest, arrays = encode_state(_host_declarations(sim, loop))
    out.update(arrays)
    out["manifest"] = _json_bytes(manifest)
    meta = {
        "format": FORMAT,
        "warpdem_version": _version(),
        "device": str(model.device),
        "particle_count": int(model.particle_count),
        "world_count": int(model.world_count),
        "stage_types": [type(ext).__name__ for ext in model.extensions],
        "dt": float(solver.dt),
        "time": float(state.time),
        "step_count": int(state.step_count),
        "run": run or {},
    }
    out["meta"] = _json_bytes(meta, default=_json_default)
    return out


def _json_bytes(value, default=None) -> np.ndarray:
    return np.frombuffer(json.dumps(value, default=default).encode(), dtype=np.uint8)


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return str(v)


def _version() -> str:
    import warpdem

    return warpdem.__version__


def _checksum(entries: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(entries):
        a = np.ascontiguousarray(entries[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_checkpoint(path, entries: dict[str, np.ndarray]) -> Path:
    """Write ``entries`` with their checksum to ``path`` atomically (temporary file, fsync, ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    entries = dict(entries)
    entries["checksum"] = np.frombuffer(_checksum(entries).encode(), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **entries)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def save_checkpoint(sim, path, run: dict | None = None, loop: dict | None = None) -> Path:
    """Checkpoint ``sim`` to ``path`` (atomic). Returns the path."""
    return write_checkpoint(path, snapshot(sim, run, loop))


@dataclass
class Checkpoint:
    """A verified checkpoint file: its entries, decoded metadata and manifest."""

    path: Path
    entries: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)

    @property
    def time(self) -> float:
        return float(self.meta["time"])

    @property
    def step_count(self) -> int:
        return int(self.meta["step_count"])


def _read_entries(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a checkpoint file, read as data only (object arrays, which need a pickle, are refused)."""
    advice = ("it was probably cut short while being written (a killed run) or altered; it is not loaded — "
              "resume from an earlier checkpoint")
    try:
        with np.load(io.BytesIO(path.read_bytes()), allow_pickle=False) as npz:
            entries = {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, zipfile.LargeZipFile) as err:
        raise CheckpointError(f"checkpoint {str(path)!r} is incomplete or corrupt ({type(err).__name__}: {err}): "
                              f"{advice}") from None
    if "checksum" not in entries or "meta" not in entries:
        raise CheckpointError(f"checkpoint {str(path)!r} has no checksum or metadata (not a complete warpdem "
                              f"checkpoint): {advice}")
    stored = entries.pop("checksum")
    if stored.dtype != np.uint8 or bytes(stored).decode(errors="replace") != _checksum(entries):
        raise CheckpointError(f"checkpoint {str(path)!r} fails its checksum: {advice}")
    return entries


def _json_entry(path: Path, entries: dict, name: str):
    try:
        if entries[name].dtype != np.uint8:
            raise ValueError(f"dtype {entries[name].dtype}")
        return json.loads(bytes(entries[name]).decode())
    except (ValueError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint {str(path)!r}: its {name} is not JSON ({err}); it is not read") from None


def load_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint: a missing, truncated or altered file, or one of an earlier format, is a
    :class:`CheckpointError`. Nothing in the file is unpickled or imported."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} not found")
    entries = _read_entries(path)
    meta = _json_entry(path, entries, "meta")
    found = meta.get("format") if isinstance(meta, dict) else None
    if found in EARLIER_FORMATS or "host" in entries:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was written by an earlier warpdem (format {found!r}: its host objects are a "
            f"pickle, which would run code when read), so it is not read. Start the run again without --resume "
            f"after removing {str(path.parent)!r} (a DOE campaign's stopped batch: remove that folder and run the "
            f"same command; the batch starts again from t = 0)")
    if found != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} has format {found!r}: accepted {FORMAT!r}")
    for name, kind in (("time", float), ("step_count", int), ("run", dict), ("stage_types", list)):
        if type(meta.get(name)) is not kind:
            raise field_error(f"meta.{name}", f"a {kind.__name__}", repr(meta.get(name))[:60])
    if "manifest" not in entries:
        raise CheckpointError(f"checkpoint {str(path)!r} has no manifest (not a complete warpdem checkpoint)")
    return Checkpoint(path, entries, meta, _json_entry(path, entries, "manifest"))


def _mismatch(field: str, here, there, path) -> CheckpointError:
    return CheckpointError(f"cannot resume from {str(path)!r}: {field} = {here!r} in this run but {there!r} in "
                           f"the checkpoint; resume with the same scene, parameters, seeds and dt")


def _check_identity(sim, ck: Checkpoint, run: dict | None) -> None:
    """The checkpoint is of this run: ``run`` (scene, params, seeds, where given), particle and world counts, the
    stages' classes and dt as this rebuilt simulation has them."""
    meta = ck.meta
    for key, value in (run or {}).items():
        stored = meta["run"].get(key)
        if json.loads(json.dumps(value, default=_json_default)) != stored:
            if key == "params" and isinstance(stored, list):
                for w, (a, b) in enumerate(zip(value, stored)):
                    for name in sorted(set(a) | set(b)):
                        if json.loads(json.dumps(a.get(name), default=_json_default)) != b.get(name):
                            raise _mismatch(f"world {w} parameter {name}", a.get(name), b.get(name), ck.path)
            raise _mismatch(key, value, stored, ck.path)
    model = sim.model
    for name, here in (("particle_count", model.particle_count), ("world_count", model.world_count),
                       ("stage_types", [type(x).__name__ for x in model.extensions]), ("dt", float(sim.solver.dt))):
        if meta.get(name) != here:
            raise _mismatch(name, here, meta.get(name), ck.path)


def _check_core(core: dict[str, wp.array], entries: dict[str, np.ndarray]) -> None:
    """Every State / Model / solver array of this run is in the file with its dtype and shape, and no other."""
    for key, arr in core.items():
        spec = WarpArray(arr.dtype, arr.shape)
        data = entries.get(key)
        if data is None or data.dtype != spec.stored_dtype or data.shape != spec.stored_shape:
            found = "no such array" if data is None else f"dtype {data.dtype}, shape {data.shape}"
            raise field_error(key, f"an array of dtype {spec.stored_dtype} and shape {spec.stored_shape}", found)
    for key in _CORE_SCALARS:
        if key not in entries or entries[key].shape != ():
            raise field_error(key, "a number", "no such entry" if key not in entries else f"shape {entries[key].shape}")
    extra = sorted(k for k in entries if k.split("/")[0] in ("state", "model", "solver") and k not in core
                   and k not in _CORE_SCALARS)
    if extra:
        raise field_error(extra[0], "no array (this run has none there)", "an extra array")


def restore(sim, checkpoint: Checkpoint | str | Path, run: dict | None = None) -> dict:
    """Write a checkpoint back into ``sim`` (rebuilt the same way). ``run`` (scene, params, seeds) must equal
    the checkpoint's where given; every array and field must be what the rebuilt simulation declares. Returns the
    stored run-loop position."""
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    model, state, e = sim.model, sim.state, ck.entries
    _check_identity(sim, ck, run)
    core = _core_arrays(sim)
    _check_core(core, e)
    host = {k: v for k, v in e.items() if k not in core and k not in _CORE_SCALARS and k not in _RECORDS}
    decoded = decode_state(ck.manifest, _host_declarations(sim, None), host, model.device)
    for key, arr in core.items():
        values = e[key]
        if key in _SLOT_KEYS:
            values = model.contact_slot_values(values.reshape((model.particle_count, model.contact_slot_count)
                                                              + values.shape[1:]))
        arr.assign(values)
    state.time = float(e["state/time"])
    state.step_count = int(e["state/step_count"])
    sim.solver._since_check = decoded["solver_since_check"]
    return decoded["loop"] or {}


# -- checkpoint folders ------------------------------------------------------------------------------------------
def checkpoint_files(directory) -> list[Path]:
    """Checkpoint files of a folder (or of its ``checkpoints/`` subfolder), newest step first."""
    d = Path(directory)
    if (d / CHECKPOINT_DIR).is_dir():
        d = d / CHECKPOINT_DIR
    if not d.is_dir():
        return []
    files = [p for p in d.iterdir() if _FILE_RE.match(p.name)]
    return sorted(files, key=lambda p: int(_FILE_RE.match(p.name).group(1)), reverse=True)


def latest_checkpoint(path, warn=None) -> Checkpoint:
    """The checkpoint to resume from: ``path`` itself if it is a file (refused if invalid), else the newest
    valid checkpoint of the folder; invalid newer files are skipped with ``warn(message)``."""
    p = Path(path)
    if p.is_file():
        return load_checkpoint(p)
    files = checkpoint_files(p)
    if not files:
        raise ParameterError("--resume", str(path), "a checkpoint file or a run folder with checkpoints/"
                             "checkpoint_*.npz (written by --checkpoint-every)")
    errors = []
    for f in files:
        try:
            return load_checkpoint(f)
        except CheckpointError as err:
            errors.append(str(err))
            if warn is not None:
                warn(f"skipping {f.name}: {err}")
    raise CheckpointError(f"no valid checkpoint in {str(path)!r}: " + "; ".join(errors))


class Checkpointer:
    """Writes a checkpoint of a running scene every ``every`` seconds of simulated time into ``directory``
    (``checkpoint_<step>.npz``), keeping the newest ``keep``; used by :func:`warpdem.scenes.base.advance`.

    ``run`` identifies the run (scene, params, seeds) so a restart with other inputs is refused.
    ``resume_from`` (a :class:`Checkpoint`) is restored into the simulation by :meth:`resume`.
    """

    def __init__(self, directory=None, every: float | None = None, run: dict | None = None, keep: int = 2,
                 resume_from: Checkpoint | None = None):
        if every is not None:
            from warpdem.errors import check_range

            check_range("--checkpoint-every", every, 0.0, None, lo_open=True)
            if directory is None:
                raise ParameterError("--checkpoint-every", every, "a value together with an output folder (--out)")
        if not isinstance(keep, int) or keep < 1:
            raise ParameterError("checkpoint keep", keep, "an integer ≥ 1")
        self.directory = None if directory is None else Path(directory)
        self.every = every
        self.run = run or {}
        self.keep = keep
        self.resume_from = resume_from
        self.last_path: Path | None = None
        self.last_time: float | None = None
        self._next = None

    def resume(self, sim) -> dict | None:
        """Check that what a checkpoint saves is declared (when checkpoints may be written) and restore the
        checkpoint given as ``resume_from`` (if any); returns the loop position or None."""
        if self.directory is not None:
            saved_objects(sim)
        if self.resume_from is None:
            return None
        loop = restore(sim, self.resume_from, self.run)
        self.last_path, self.last_time = self.resume_from.path, self.resume_from.time
        self._next = loop.get("next_checkpoint")
        return loop

    def after_interval(self, sim, loop: dict) -> None:
        """Write a checkpoint if one is due at the simulation's current time."""
        if self.every is None:
            return
        dt = sim.solver.dt
        t = sim.state.time
        if self._next is None:
            self._next = loop.get("start", 0.0) + self.every
        if t < self._next - 0.5 * dt:
            return
        while self._next <= t + 0.5 * dt:
            self._next += self.every
        self.save(sim, loop)

    def save(self, sim, loop: dict) -> Path:
        """Write a checkpoint now (the periodic ones, and the one a wall-time limit asks for) and drop all but
        the newest ``keep``; returns its path."""
        if self.directory is None:
            raise ParameterError("checkpoint folder", None, "an output folder (--out) to write checkpoints into")
        loop = dict(loop, next_checkpoint=self._next)
        path = self.directory / FILE_PATTERN.format(step=sim.state.step_count)
        save_checkpoint(sim, path, self.run, loop)
        self.last_path, self.last_time = path, sim.state.time
        for old in checkpoint_files(self.directory)[self.keep:]:
            old.unlink(missing_ok=True)
        return path

    def describe_last(self) -> str:
        """'the last checkpoint, t = … s, is kept at PATH' (or that there is none)."""
        if self.last_path is None:
            return "no checkpoint was written" + ("" if self.every else " (use --checkpoint-every)")
        return f"the last checkpoint (t = {self.last_time:.6g} s) is kept at {self.last_path}"


__all__ = [
    "Checkpoint",
    "CheckpointError",
    "Checkpointer",
    "checkpoint_files",
    "latest_checkpoint",
    "load_checkpoint",
    "restore",
    "save_checkpoint",
    "saved_objects",
    "snapshot",
    "write_checkpoint",
]
