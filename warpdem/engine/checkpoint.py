"""Checkpoint and restart: the whole dynamic state of a simulation in one ``.npz``, written atomically.

A checkpoint holds
- ``state/<name>``: every array of :class:`warpdem.engine.types.State` (positions, velocities, spins, contact history
  of particle–particle and particle–wall slots, per-world domain-exit counts), its time and step count;
- ``model/<name>``: every per-particle / per-pair / per-plane array of the Model (a factory changes a reserved
  slot's radius and mass when it activates it, so these are state too);
- ``stage<k>/<name>``: the Warp arrays of every extra stage (clump poses and momenta, mesh-body step counter,
  mesh contact history, reaction impulses, the watchdog's per-world flags);
- ``solver/overflow``: the solver's overflow counter;
- ``host``: a pickle of the host-side objects — ``sim.outputs`` (sensors' histories, factories' RNG, queues and
  counters, particle accounting), the stages' host attributes (mesh-body samples, clocks) and the run loop's
  position (start time, next frame time, frames written);
- ``meta``: JSON (format, warpdem version, device, particle/world counts, dt, time, step, and the run's
  identity: scene, parameters of every world, seeds) checked before a restart;
- ``checksum``: SHA-256 over every other entry's name, dtype, shape and bytes.

The file is written to ``<name>.tmp`` in the same folder, flushed to disk and renamed over the final name
(``os.replace``, atomic on POSIX and Windows), so a kill leaves either the previous file or the new one. A file
that is nevertheless cut short or altered fails the zip or checksum test and is refused with
:class:`CheckpointError`, never loaded.

Restoring needs a simulation rebuilt the same way (same scene, parameters, seeds, device kind): the static
arrays (meshes, kinematic laws) come from the build, the dynamic ones from the file. Warp object ids (``uint64``
arrays such as mesh ids) are process-specific and never saved.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import types
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from warpdem.errors import ParameterError, WarpDEMError

FORMAT = "warpdem-checkpoint-1"
FILE_PATTERN = "checkpoint_{step:010d}.npz"
_FILE_RE = re.compile(r"^checkpoint_(\d{10})\.npz$")
CHECKPOINT_DIR = "checkpoints"


class CheckpointError(WarpDEMError):
    """A checkpoint that cannot be used: missing, cut short, corrupt, or from another run."""


# -- host object trees -------------------------------------------------------------------------------------------
# A captured object is a tree of tagged tuples so it can be written back into the objects of a rebuilt
# simulation in place (other objects may hold references to them).
_SKIP = ("skip",)


def _warp_dtype_name(dtype) -> str:
    return getattr(dtype, "__name__", str(dtype))


def _capture(value, seen: set, skip_ids: set, path: str, arrays: dict):
    if id(value) in skip_ids:
        return _SKIP
    if isinstance(value, wp.array):
        if value.dtype == wp.uint64:  # ids of Warp meshes / BVHs: valid only in the process that made them
            return _SKIP
        key = f"host/{len(arrays)}"
        arrays[key] = np.array(value.numpy(), copy=True)
        return ("wp", key, _warp_dtype_name(value.dtype))
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes, np.generic)):
        return ("value", value)
    if isinstance(value, np.ndarray):
        return ("value", np.array(value, copy=True))
    if isinstance(value, np.random.Generator):
        return ("rng", value.bit_generator.state)
    if isinstance(value, (wp.Mesh, wp.Device, types.FunctionType, types.MethodType,
                          types.BuiltinFunctionType, types.ModuleType, type)) or callable(value) and not hasattr(value, "__dict__"):
        return _SKIP
    if id(value) in seen:  # a shared object is restored where it is first met
        return _SKIP
    seen.add(id(value))
    if isinstance(value, dict):
        return ("dict", {k: _capture(v, seen, skip_ids, f"{path}[{k!r}]", arrays) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        items = [_capture(v, seen, skip_ids, f"{path}[{i}]", arrays) for i, v in enumerate(value)]
        if isinstance(value, list):
            return ("list", items)
        return ("tuple", items, type(value).__module__, type(value).__qualname__)  # keeps named tuples
    if hasattr(value, "state_dict") and hasattr(value, "load_state_dict"):
        return ("state_dict", _capture(value.state_dict(), seen, skip_ids, path, arrays))
    params = getattr(type(value), "__dataclass_params__", None)
    if params is not None and params.frozen:  # immutable: the rebuilt simulation has the same one
        return _SKIP
    if hasattr(value, "__dict__") and (type(value).__module__.startswith("warpdem") or params is not None):
        attrs = {k: _capture(v, seen, skip_ids, f"{path}.{k}", arrays) for k, v in vars(value).items()}
        return ("obj", attrs, type(value).__module__, type(value).__qualname__)
    try:  # a plain picklable object of another library (restored by value)
        pickle.dumps(value)
    except Exception:
        return _SKIP
    return ("value", value)


def _class(module: str, qualname: str) -> type:
    import importlib

    cls = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    return cls


def _restore(target, node, arrays, device):
    tag = node[0]
    if tag == "skip":
        return target
    if tag == "value":
        v = node[1]
        return np.array(v, copy=True) if isinstance(v, np.ndarray) else v
    if tag == "rng":
        rng = target if isinstance(target, np.random.Generator) else np.random.default_rng()
        rng.bit_generator.state = node[1]
        return rng
    if tag == "wp":
        data = arrays[node[1]]
        if isinstance(target, wp.array) and tuple(target.numpy().shape) == data.shape:
            target.assign(data)
            return target
        dtype = getattr(wp, node[2], None) or getattr(wp.types, node[2])
        return wp.array(data, dtype=dtype, device=getattr(target, "device", None) or device)
    if tag == "dict":
        out = target if isinstance(target, dict) else {}
        for k, sub in node[1].items():
            out[k] = _restore(out.get(k), sub, arrays, device)
        return out
    if tag in ("list", "tuple"):
        old = list(target) if isinstance(target, (list, tuple)) and len(target) == len(node[1]) else [None] * len(node[1])
        items = [_restore(t, sub, arrays, device) for t, sub in zip(old, node[1])]
        if tag == "tuple":
            cls = type(target) if isinstance(target, tuple) else _class(node[2], node[3])
            return cls(*items) if hasattr(cls, "_fields") else cls(items)
        if isinstance(target, list):
            target[:] = items  # keep the list object: a hook may hold it
            return target
        return items
    if tag == "state_dict":
        target.load_state_dict(_restore(None, node[1], arrays, device))
        return target
    if tag == "obj":
        if target is None:  # an object created during the run (e.g. a failure record): make it anew
            cls = _class(node[2], node[3])
            target = cls.__new__(cls)
        dev = getattr(target, "device", None) or device
        for k, sub in node[1].items():
            setattr(target, k, _restore(getattr(target, k, None), sub, arrays, dev))
        return target
    raise CheckpointError(f"unknown entry {tag!r} in the checkpoint's host objects")


# -- what a checkpoint holds -------------------------------------------------------------------------------------
def _model_arrays(model) -> dict[str, wp.array]:
    return {k: v for k, v in vars(model).items() if isinstance(v, wp.array) and v.dtype != wp.uint64}


SLOT_ARRAYS = ("contact_partner", "contact_tangential_spring", "contact_rolling_spring")


def _state_arrays(state) -> dict[str, wp.array]:
    return {k: v for k, v in vars(state).items() if isinstance(v, wp.array)}


def snapshot(sim, run: dict | None = None, loop: dict | None = None) -> dict[str, np.ndarray]:
    """Every entry of a checkpoint of ``sim`` (an object with ``model``, ``state``, ``solver`` and ``outputs``)
    as NumPy arrays, checksum excluded. ``run`` identifies the run (scene, params, seeds), ``loop`` is the run
    loop's position; both are stored and handed back by :func:`restore`."""
    model, state, solver = sim.model, sim.state, sim.solver
    out: dict[str, np.ndarray] = {}
    for name, arr in _state_arrays(state).items():
        values = arr.numpy()
        if name in SLOT_ARRAYS:  # stored particle-major, so a checkpoint moves between devices
            values = model.contact_slot_table(values).reshape(values.shape)
        out[f"state/{name}"] = np.array(values, copy=True)  # on the CPU .numpy() is a live view
    out["state/time"] = np.array(float(state.time))
    out["state/step_count"] = np.array(int(state.step_count), dtype=np.int64)
    for name, arr in _model_arrays(model).items():
        out[f"model/{name}"] = np.array(arr.numpy(), copy=True)
    out["solver/overflow"] = np.array(solver.overflow.numpy(), copy=True)
    skip = {id(model), id(state), id(solver), id(sim)}
    host_arrays: dict[str, np.ndarray] = {}
    seen: set = set()
    stages = [_capture(ext, seen, skip, f"stage{k}", host_arrays) for k, ext in enumerate(model.extensions)]
    outputs = _capture(getattr(sim, "outputs", None), seen, skip | {id(ext) for ext in model.extensions},
                       "outputs", host_arrays)
    host = {"stages": stages, "outputs": outputs, "loop": loop or {}, "solver_since_check": solver._since_check}
    out.update(host_arrays)
    out["host"] = np.frombuffer(pickle.dumps(host, protocol=pickle.HIGHEST_PROTOCOL), dtype=np.uint8)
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
    out["meta"] = np.frombuffer(json.dumps(meta, default=_json_default).encode(), dtype=np.uint8)
    return out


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
    """A verified checkpoint file: its entries and decoded metadata."""

    path: Path
    entries: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    @property
    def time(self) -> float:
        return float(self.meta["time"])

    @property
    def step_count(self) -> int:
        return int(self.meta["step_count"])


def load_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint. A missing, truncated or altered file is a :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} not found")
    advice = ("it was probably cut short while being written (a killed run) or altered; it is not loaded — "
              "resume from an earlier checkpoint")
    try:
        raw = path.read_bytes()
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            entries = {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, zipfile.LargeZipFile) as err:
        raise CheckpointError(f"checkpoint {str(path)!r} is incomplete or corrupt ({type(err).__name__}: {err}): "
                              f"{advice}") from None
    stored = entries.pop("checksum", None)
    if stored is None or "meta" not in entries or "host" not in entries:
        raise CheckpointError(f"checkpoint {str(path)!r} has no checksum or metadata (not a complete warpdem "
                              f"checkpoint): {advice}")
    if bytes(stored).decode(errors="replace") != _checksum(entries):
        raise CheckpointError(f"checkpoint {str(path)!r} fails its checksum: {advice}")
    meta = json.loads(bytes(entries["meta"]).decode())
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} has format {meta.get('format')!r}: accepted {FORMAT!r}")
    return Checkpoint(path, entries, meta)


def _mismatch(field: str, here, there, path) -> CheckpointError:
    return CheckpointError(f"cannot resume from {str(path)!r}: {field} = {here!r} in this run but {there!r} in "
                           f"the checkpoint; resume with the same scene, parameters, seeds and dt")


def restore(sim, checkpoint: Checkpoint | str | Path, run: dict | None = None) -> dict:
    """Write a checkpoint back into ``sim`` (rebuilt the same way). ``run`` (scene, params, seeds) must equal
    the checkpoint's where given. Returns the stored run-loop position."""
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    model, state, solver = sim.model, sim.state, sim.solver
    meta, e = ck.meta, ck.entries
    for key, value in (run or {}).items():
        stored = meta["run"].get(key)
        if json.loads(json.dumps(value, default=_json_default)) != stored:
            if key == "params" and isinstance(stored, list):
                for w, (a, b) in enumerate(zip(value, stored)):
                    for name in sorted(set(a) | set(b)):
                        if json.loads(json.dumps(a.get(name), default=_json_default)) != b.get(name):
                            raise _mismatch(f"world {w} parameter {name}", a.get(name), b.get(name), ck.path)
            raise _mismatch(key, value, stored, ck.path)
    for name, here in (("particle_count", model.particle_count), ("world_count", model.world_count),
                       ("stage_types", [type(x).__name__ for x in model.extensions]), ("dt", float(solver.dt))):
        if meta[name] != here:
            raise _mismatch(name, here, meta[name], ck.path)
    for name, arr in _state_arrays(state).items():
        values = e[f"state/{name}"]
        if name in SLOT_ARRAYS:
            values = model.contact_slot_values(values.reshape((model.particle_count, model.contact_slot_count)
                                                              + values.shape[1:]))
        arr.assign(values)
    state.time = float(e["state/time"])
    state.step_count = int(e["state/step_count"])
    for name, arr in _model_arrays(model).items():
        arr.assign(e[f"model/{name}"])
    solver.overflow.assign(e["solver/overflow"])
    host = pickle.loads(bytes(e["host"]))
    for ext, node in zip(model.extensions, host["stages"]):
        _restore(ext, node, e, model.device)
    if getattr(sim, "outputs", None) is not None:
        _restore(sim.outputs, host["outputs"], e, model.device)
    solver._since_check = int(host["solver_since_check"])
    return host["loop"]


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
        """Restore the checkpoint given as ``resume_from`` (if any); returns the loop position or None."""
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
    "snapshot",
    "write_checkpoint",
]
