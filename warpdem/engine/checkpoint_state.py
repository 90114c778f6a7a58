"""What a checkpoint saves of a stage or of the scene's outputs: declarations, and their data-only encoding.

Every stage of a model (``model.extensions``), the scene's outputs (``sim.outputs``) and every object they hold
whose state changes during a run declare that state with a method ``checkpoint_state()`` returning attribute
name -> one of

- :class:`WarpArray` ``(dtype, shape)`` / :class:`HostArray` ``(dtype, shape)``: a Warp array on the model's
  device / a NumPy array; ``None`` in ``shape`` is a length that grows during the run (a sensor's history).
  :func:`warp_arrays` / :func:`host_arrays` declare arrays the build made, with the dtype and shape it gave them;
- ``int``, ``float``, ``bool``, ``str``: a host value, and :class:`Maybe`, :class:`ListOf`, :class:`DictOf`,
  :class:`Row` and :class:`Record` of them (a record is rebuilt by the class its declaration names);
- :class:`Rows`: a list of samples (numbers and arrays of one shape), stored as one array per column;
- :class:`Rng`: a ``numpy.random.Generator`` (its bit generator's state: names and integers);
- :class:`Part`: an object that declares its own state (a factory, a sensor, the feeder, a stage held twice).

A dataclass (the scene's outputs) names the fields its build fixes in ``checkpoint_static``; a field neither
saved nor static is an error when the checkpoint is written, so a field added later cannot be forgotten.

Arrays go into the checkpoint's ``.npz`` under the attribute's path (``stage0.slot_normal``,
``outputs.factories[0]._queue``), everything else into its JSON manifest, with each array's dtype and shape.
Reading writes values only into the objects the rebuilt simulation already has (Warp arrays in place with
``assign``, lists refilled) and refuses, naming the field, a file that does not match the declarations: a
missing or extra array or field, another dtype or shape, a value of another type, an object of another class
or one this run does not have. Nothing in a file is code: no pickle, no class or module looked up by a name.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from warpdem.errors import WarpDEMError


class CheckpointError(WarpDEMError):
    """A checkpoint that cannot be used: missing, cut short, corrupt, from another run or an earlier format, or
    not what the rebuilt simulation's stages declare."""


def field_error(key: str, expected: str, found: str) -> CheckpointError:
    """The refusal of a file whose field ``key`` is not what this run declares."""
    return CheckpointError(f"checkpoint field {key}: expected {expected}, found {found}; the file does not match "
                           f"what this run declares, so it is not read (resume with the same scene, parameters, "
                           f"seeds and warpdem version, or start the run again)")


def _what(node) -> str:
    """A found JSON value, briefly (for messages)."""
    text = repr(node)
    return f"{type(node).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def _fits(shape, declared) -> bool:
    """``shape`` matches ``declared`` (None: any length)."""
    return len(shape) == len(declared) and all(d is None or int(s) == d for s, d in zip(shape, declared))


class _Writer:
    """What encoding collects: the arrays by key, and the key each object was first saved under."""

    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}
        self.seen: dict[int, str] = {}


class _Reader:
    """What decoding reads from (the file's arrays, those read so far) and where new arrays go (``device``)."""

    def __init__(self, entries: dict[str, np.ndarray], device):
        self.entries = entries
        self.device = device
        self.used: set[str] = set()
        self.restored: dict[int, str] = {}

    def array(self, key: str, node, dtype: np.dtype, shape: tuple) -> np.ndarray:
        """The file's array ``key``: its manifest entry ``node`` and the array itself of ``dtype`` and ``shape``."""
        expected = f"an array of dtype {dtype} and shape {tuple('any' if d is None else d for d in shape)}"
        if key not in self.entries:
            raise field_error(key, expected, "no such array")
        data = self.entries[key]
        if data.dtype != dtype or not _fits(data.shape, shape):
            raise field_error(key, expected, f"dtype {data.dtype}, shape {data.shape}")
        if node != {"dtype": str(dtype), "shape": list(data.shape)}:
            entry = {"dtype": str(dtype), "shape": list(data.shape)}
            raise field_error(key, f"its manifest entry {entry}", _what(node))
        self.used.add(key)
        return data


class Spec:
    """A declared piece of state: ``encode`` it (a JSON node; arrays into the writer), ``decode`` a node into
    the value to set, reusing ``live`` (what the rebuilt simulation holds there) where it can."""

    def encode(self, value, key: str, out: _Writer):
        raise NotImplementedError

    def decode(self, node, key: str, live, src: _Reader):
        raise NotImplementedError

    def parts(self, value, key: str) -> list[tuple[str, object]]:
        """The objects declaring their own state that ``value`` holds, with their keys (only parts have any)."""
        return []


class _Scalar(Spec):
    """An ``int``, ``float``, ``bool`` or ``str`` (NumPy integers, float64 and bools are saved as Python values; a
    float32 is not a ``float`` here: restored as one, it would change the arithmetic that follows)."""

    def __init__(self, kind: type):
        self.kind = kind

    def encode(self, value, key, out):
        number = not isinstance(value, (bool, np.bool_))
        ok = {int: number and isinstance(value, (int, np.integer)),
              float: number and isinstance(value, (int, float, np.integer)),
              bool: isinstance(value, (bool, np.bool_)), str: isinstance(value, str)}[self.kind]
        if not ok:
            raise CheckpointError(f"{key} holds {_what(value)}, not the {self.kind.__name__} its declaration says")
        return self.kind(value)

    def decode(self, node, key, live, src):
        if type(node) is not self.kind:  # (a bool is no int here)
            raise field_error(key, {int: "an int", float: "a float", bool: "a bool", str: "a str"}[self.kind],
                              _what(node))
        return node


def as_spec(kind) -> Spec:
    """A declaration as written (``int``, ``float``, ``bool``, ``str`` or a :class:`Spec`) as a :class:`Spec`."""
    if isinstance(kind, Spec):
        return kind
    if kind in (int, float, bool, str):
        return _Scalar(kind)
    raise TypeError(f"{kind!r} is not a checkpoint declaration (int, float, bool, str or a checkpoint_state.Spec)")


class Maybe(Spec):
    """``kind`` or None."""

    def __init__(self, kind):
        self.kind = as_spec(kind)

    def encode(self, value, key, out):
        return None if value is None else self.kind.encode(value, key, out)

    def parts(self, value, key):
        return [] if value is None else self.kind.parts(value, key)

    def decode(self, node, key, live, src):
        if node is None:
            if isinstance(self.kind, Part) and live is not None:
                raise field_error(key, f"the state of this run's {type(live).__name__}", "none")
            return None
        return self.kind.decode(node, key, live, src)


class ListOf(Spec):
    """A list of ``kind``, refilled in place (a hook may hold the list); a list of parts has this run's length,
    and so has one of a fixed ``length``."""

    def __init__(self, kind, length: int | None = None):
        self.kind = as_spec(kind)
        self.length = length

    def encode(self, value, key, out):
        return [self.kind.encode(v, f"{key}[{i}]", out) for i, v in enumerate(value)]

    def parts(self, value, key):
        return [p for i, v in enumerate(value) for p in self.kind.parts(v, f"{key}[{i}]")]

    def decode(self, node, key, live, src):
        if not isinstance(node, list):
            raise field_error(key, "a list", _what(node))
        held = live if isinstance(live, (list, tuple)) else []
        if isinstance(self.kind, Part) and len(node) != len(held):
            raise field_error(key, f"{len(held)} entries (as this run has)", f"{len(node)}")
        if self.length is not None and len(node) != self.length:
            raise field_error(key, f"{self.length} entries", f"{len(node)}")
        items = [self.kind.decode(n, f"{key}[{i}]", held[i] if i < len(held) else None, src)
                 for i, n in enumerate(node)]
        if isinstance(live, list):
            live[:] = items
            return live
        return items


class DictOf(Spec):
    """A dict of str -> ``kind``; a dict of parts has this run's keys."""

    def __init__(self, kind):
        self.kind = as_spec(kind)

    def encode(self, value, key, out):
        if not all(isinstance(k, str) for k in value):
            raise CheckpointError(f"{key} has keys that are not strings: {sorted(map(repr, value))}")
        return {k: self.kind.encode(v, f"{key}[{k!r}]", out) for k, v in value.items()}

    def parts(self, value, key):
        return [p for k, v in value.items() for p in self.kind.parts(v, f"{key}[{k!r}]")]

    def decode(self, node, key, live, src):
        if not isinstance(node, dict):
            raise field_error(key, "a dict", _what(node))
        held = live if isinstance(live, dict) else {}
        if isinstance(self.kind, Part) and set(node) != set(held):
            raise field_error(key, f"the keys {sorted(held)} (as this run has)", f"{sorted(node)}")
        values = {k: self.kind.decode(n, f"{key}[{k!r}]", held.get(k), src) for k, n in node.items()}
        if isinstance(live, dict):
            live.clear()
            live.update(values)
            return live
        return values


class Row(Spec):
    """A tuple of fixed length, one kind per place (e.g. a frame entry: time [s], file name)."""

    def __init__(self, *kinds):
        self.kinds = [as_spec(k) for k in kinds]

    def encode(self, value, key, out):
        if len(value) != len(self.kinds):
            raise CheckpointError(f"{key} has {len(value)} entries, not the {len(self.kinds)} of its declaration")
        return [k.encode(v, f"{key}[{i}]", out) for i, (k, v) in enumerate(zip(self.kinds, value))]

    def decode(self, node, key, live, src):
        if not isinstance(node, list) or len(node) != len(self.kinds):
            raise field_error(key, f"a list of {len(self.kinds)}", _what(node))
        return tuple(k.decode(n, f"{key}[{i}]", None, src) for i, (k, n) in enumerate(zip(self.kinds, node)))


class Record(Spec):
    """Named ``fields`` (a dict, a dataclass or a named tuple), rebuilt as ``make(**fields)`` (the class the
    declaration names; None: a dict)."""

    def __init__(self, make=None, **fields):
        self.make = make
        self.fields = {name: as_spec(k) for name, k in fields.items()}

    def encode(self, value, key, out):
        get = value.get if isinstance(value, dict) else lambda name: getattr(value, name)
        return {name: k.encode(get(name), f"{key}.{name}", out) for name, k in self.fields.items()}

    def decode(self, node, key, live, src):
        if not isinstance(node, dict) or set(node) != set(self.fields):
            raise field_error(key, f"a record of {sorted(self.fields)}", _what(node))
        values = {name: k.decode(node[name], f"{key}.{name}", None, src) for name, k in self.fields.items()}
        return values if self.make is None else self.make(**values)


class HostArray(Spec):
    """A NumPy array of ``dtype`` and ``shape`` (None: a length that grows during the run); values of another
    dtype are saved in this one where that loses nothing."""

    def __init__(self, dtype, shape):
        self.dtype = np.dtype(dtype)
        self.shape = tuple(shape)

    def encode(self, value, key, out):
        a = np.asarray(value.numpy() if isinstance(value, wp.array) else value)
        if not np.can_cast(a.dtype, self.dtype, "safe") or not _fits(a.shape, self.shape):
            raise CheckpointError(f"{key} is an array {a.dtype}{a.shape}, not the {self.dtype}{self.shape} of its "
                                  f"declaration")
        out.arrays[key] = np.array(a, dtype=self.dtype, copy=True)
        return {"dtype": str(self.dtype), "shape": list(a.shape)}

    def decode(self, node, key, live, src):
        return np.array(src.array(key, node, self.dtype, self.shape), copy=True)


class WarpArray(Spec):
    """A Warp array of ``dtype`` (a Warp type: ``wp.vec3``, ``wp.int32`` ...) and ``shape`` (None: a length
    that grows), restored in place where this run's array has the file's shape (kernels keep their arguments)."""

    def __init__(self, dtype, shape):
        self.dtype = dtype
        self.shape = tuple(shape)
        self.stored_dtype = np.dtype(wp.dtype_to_numpy(getattr(dtype, "_wp_scalar_type_", dtype)))
        self.stored_shape = self.shape + tuple(getattr(dtype, "_shape_", ()))

    def encode(self, value, key, out):
        if not isinstance(value, wp.array) or value.dtype != self.dtype or not _fits(value.shape, self.shape):
            found = f"{value.dtype.__name__}{value.shape}" if isinstance(value, wp.array) else _what(value)
            raise CheckpointError(f"{key} is {found}, not the Warp array {self.dtype.__name__}{self.shape} of its "
                                  f"declaration")
        out.arrays[key] = np.array(value.numpy(), copy=True)  # on the CPU .numpy() is a live view
        return {"dtype": str(self.stored_dtype), "shape": list(out.arrays[key].shape)}

    def decode(self, node, key, live, src):
        data = src.array(key, node, self.stored_dtype, self.stored_shape)
        same = isinstance(live, wp.array) and live.dtype == self.dtype
        if same and tuple(live.shape) == data.shape[:len(self.shape)]:
            live.assign(data)
            return live
        return wp.array(data, dtype=self.dtype, device=live.device if isinstance(live, wp.array) else src.device)


class Rows(Spec):
    """A list of samples, each a tuple of ``columns`` (the value itself for one column): ``float``, ``int`` or a
    :class:`HostArray` of fixed shape (a Warp array in a sample is saved as its values), stored as one array per
    column [samples, ...] and restored as NumPy values into the list the run holds."""

    def __init__(self, *columns):
        kinds = {float: HostArray(np.float64, ()), int: HostArray(np.int64, ())}
        self.columns = [kinds.get(c, c) for c in columns]
        if not all(isinstance(c, HostArray) and None not in c.shape for c in self.columns):
            raise TypeError("Rows columns are float, int or HostArray of a fixed shape")

    def encode(self, value, key, out):
        rows = [(r,) if len(self.columns) == 1 else tuple(r) for r in value]
        for j, col in enumerate(self.columns):
            stack = [np.asarray(r[j].numpy() if isinstance(r[j], wp.array) else r[j]) for r in rows]
            data = np.stack(stack) if stack else np.zeros((0,) + col.shape, col.dtype)
            HostArray(col.dtype, (len(rows),) + col.shape).encode(data, f"{key}.column{j}", out)
        return {"rows": len(rows)}

    def decode(self, node, key, live, src):
        if not isinstance(node, dict) or set(node) != {"rows"} or type(node["rows"]) is not int:
            raise field_error(key, "{'rows': count}", _what(node))
        k = node["rows"]
        columns = []
        for j, col in enumerate(self.columns):
            name = f"{key}.column{j}"
            data = src.array(name, {"dtype": str(col.dtype), "shape": [k, *col.shape]}, col.dtype, (k,) + col.shape)
            columns.append([d.item() if not col.shape else d.copy() for d in data])
        rows = columns[0] if len(columns) == 1 else list(zip(*columns))
        if isinstance(live, list):
            live[:] = rows
            return live
        return rows


class Rng(Spec):
    """A ``numpy.random.Generator``: the state of its bit generator, written back into this run's generator."""

    def encode(self, value, key, out):
        if not isinstance(value, np.random.Generator):
            raise CheckpointError(f"{key} holds {_what(value)}, not the numpy.random.Generator its declaration says")
        return value.bit_generator.state

    def decode(self, node, key, live, src):
        if not isinstance(live, np.random.Generator):
            raise field_error(key, "nothing (this run has no generator there)", "a generator's state")
        kind = live.bit_generator.state["bit_generator"]
        if not isinstance(node, dict) or node.get("bit_generator") != kind:
            raise field_error(key, f"the state of a {kind} generator", _what(node))
        try:
            live.bit_generator.state = node
        except (TypeError, ValueError, KeyError, OverflowError) as err:
            raise field_error(key, f"the state of a {kind} generator", f"{_what(node)} ({err})") from None
        return live


class Part(Spec):
    """An object that declares its own state (``checkpoint_state()``), restored in place into the one this run
    has (of the same class); one held in two places is saved once, the second place naming the first."""

    def parts(self, value, key):
        return [(key, value)]

    def encode(self, value, key, out):
        if id(value) in out.seen:
            return {"same_as": out.seen[id(value)]}
        out.seen[id(value)] = key
        return {"type": type(value).__name__,
                "fields": {name: k.encode(getattr(value, name), f"{key}.{name}", out)
                           for name, k in declared(value, key).items()}}

    def decode(self, node, key, live, src):
        if live is None:
            raise field_error(key, "nothing (this run has no such stage or part)", _what(node))
        first = src.restored.get(id(live))
        if first is not None or (isinstance(node, dict) and "same_as" in node):
            if node != {"same_as": first}:
                raise field_error(key, f"a reference to {first}" if first else f"a {type(live).__name__}", _what(node))
            return live
        name = type(live).__name__
        if not isinstance(node, dict) or set(node) != {"type", "fields"} or not isinstance(node["fields"], dict):
            raise field_error(key, f"a {name} ({{'type', 'fields'}})", _what(node))
        if node["type"] != name:
            raise field_error(key, f"a {name} (as this run has)", f"a {_what(node['type'])}")
        src.restored[id(live)] = key
        spec, fields = declared(live, key), node["fields"]
        extra, missing = sorted(set(fields) - set(spec)), sorted(set(spec) - set(fields))
        if extra:
            raise field_error(f"{key}.{extra[0]}", f"only the fields a {name} declares", "an extra field")
        if missing:
            raise field_error(f"{key}.{missing[0]}", "its saved state", "nothing (a missing field)")
        for field_name, kind in spec.items():
            setattr(live, field_name, kind.decode(fields[field_name], f"{key}.{field_name}",
                                                  getattr(live, field_name, None), src))
        return live


def declared(obj, key: str) -> dict[str, Spec]:
    """The checkpoint declaration of ``obj`` (saved at ``key``), checked: it has one, and a dataclass declares
    every field as saved or static."""
    method = getattr(obj, "checkpoint_state", None)
    if not callable(method):
        raise CheckpointError(f"{key}: a {type(obj).__name__} declares no checkpoint state; give it a "
                              f"checkpoint_state() method (warpdem.engine.checkpoint_state)")
    spec = {name: as_spec(kind) for name, kind in method().items()}
    if dataclasses.is_dataclass(obj):
        static = set(getattr(obj, "checkpoint_static", ()))
        for f in dataclasses.fields(obj):
            if f.name not in spec and f.name not in static:
                raise CheckpointError(f"{key}.{f.name}: a field of {type(obj).__name__} neither saved nor static; "
                                      f"declare it in its checkpoint_state() or checkpoint_static")
    return spec


def declared_objects(roots: dict[str, object]) -> dict[str, object]:
    """Every object a checkpoint of ``roots`` {key: object} saves, by the key it is saved under (an object held
    in two places once, under the first), each declaration checked (:func:`declared`)."""
    found, todo = {}, list(roots.items())
    while todo:
        key, obj = todo.pop(0)
        if obj is None or any(o is obj for o in found.values()):
            continue
        found[key] = obj
        todo[0:0] = [p for name, kind in declared(obj, key).items() for p in kind.parts(getattr(obj, name),
                                                                                          f"{key}.{name}")]
    return found


def encode_state(values: dict[str, tuple]) -> tuple[dict, dict[str, np.ndarray]]:
    """Encode named ``values`` {name: (declaration, value)}: the JSON manifest {name: node} and the arrays {key:
    array}."""
    out = _Writer()
    manifest = {name: as_spec(kind).encode(value, name, out) for name, (kind, value) in values.items()}
    return manifest, out.arrays


def decode_state(manifest, values: dict[str, tuple], entries: dict[str, np.ndarray], device) -> dict:
    """Decode a manifest into the live ``values`` {name: (declaration, what this run holds)}, reading arrays from
    ``entries`` (new Warp arrays on ``device``); returns {name: decoded value}. A name or an array of the file
    that this run does not declare, or one it declares that the file lacks, is refused."""
    if not isinstance(manifest, dict):
        raise field_error("manifest", "a dict", _what(manifest))
    extra, missing = sorted(set(manifest) - set(values)), sorted(set(values) - set(manifest))
    if extra:
        raise field_error(extra[0], "nothing (this run has no such stage or part)", _what(manifest[extra[0]]))
    if missing:
        raise field_error(missing[0], "its saved state", "nothing (a missing stage or part)")
    src = _Reader(entries, device)
    decoded = {name: as_spec(kind).decode(manifest[name], name, live, src) for name, (kind, live) in values.items()}
    unread = sorted(set(entries) - src.used)
    if unread:
        raise field_error(unread[0], "no array (this run declares none there)", "an extra array")
    return decoded


def warp_arrays(obj, *names: str) -> dict[str, WarpArray]:
    """Declarations of ``obj``'s Warp arrays ``names`` with the dtype and shape the build gave them."""
    return {name: WarpArray(getattr(obj, name).dtype, getattr(obj, name).shape) for name in names}


def host_arrays(obj, *names: str) -> dict[str, HostArray]:
    """Declarations of ``obj``'s NumPy arrays ``names`` with the dtype and shape the build gave them."""
    return {name: HostArray(getattr(obj, name).dtype, getattr(obj, name).shape) for name in names}


__all__ = ["CheckpointError", "DictOf", "HostArray", "ListOf", "Maybe", "Part", "Record", "Rng", "Row", "Rows",
           "Spec", "WarpArray", "as_spec", "declared", "declared_objects", "decode_state", "encode_state",
           "field_error", "host_arrays", "warp_arrays"]
