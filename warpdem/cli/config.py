"""TOML scene/run files.

A run file names the scene and, optionally, its preset, device, seed, output folder, parameters and pair
properties::

    scene = "metering"
    preset = "tiny"            # tiny | small | paper
    device = "cpu"             # cpu | cuda | cuda:N
    seed = 1

    [params]
    grooves = 7
    shaft_speed_rpm = 28.0

    [pair.fertilizer.PA]       # any material pair, unordered
    restitution = 0.422
    rolling_friction = 0.156

:func:`load_run_config` reads and checks the file's structure (syntax, top-level keys, types);
:meth:`RunConfig.resolve` checks the parameters against the scene's :class:`~warpdem.scenes.params.ParamSet`.
Syntax errors are reported with the file name, line and column; every other error names the key, the value
and what is accepted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.params import ParamSet, ResolvedParams, did_you_mean, flatten_table

PRESETS = ("tiny", "small", "paper")

# Top-level keys of a run file: key -> (python types, accepted in words).
_TOP_LEVEL: dict[str, tuple[tuple[type, ...], str]] = {
    "scene": ((str,), "a scene name (string)"),
    "preset": ((str,), "one of " + ", ".join(repr(p) for p in PRESETS)),
    "device": ((str,), "'cpu', 'cuda' or 'cuda:N'"),
    "seed": ((int,), "a non-negative integer"),
    "out": ((str,), "an output folder (string)"),
    "params": ((dict,), "a table [params] of parameter = value"),
    "pair": ((dict,), "tables [pair.<material a>.<material b>] of property = value"),
}

_DEVICE = re.compile(r"^(cpu|cuda|cuda:\d+)$")


class ConfigError(WarpDEMError):
    """A run file that cannot be read or parsed (missing, not UTF-8, TOML syntax)."""


def toml_module():
    try:
        import tomllib  # Python >= 3.11
    except ImportError:  # pragma: no cover - Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise WarpDEMError("reading TOML on Python < 3.11 needs the package tomli (pip install tomli)") from None
    return tomllib


@dataclass
class RunConfig:
    """The checked contents of a run file.

    ``params`` is flat: scene parameter names and ``pair.<a>.<b>.<property>`` keys, as given in the file.
    """

    path: Path
    scene: str | None = None
    preset: str | None = None
    device: str | None = None
    seed: int | None = None
    out: str | None = None
    params: dict[str, Any] = field(default_factory=dict)

    def resolve(self, param_set: ParamSet, sets: Iterable[str] = ()) -> ResolvedParams:
        """Check the file's parameters against ``param_set``; ``--set`` strings ``sets`` override them.

        Errors from the file name it: the field reads ``run.toml: grooves``."""
        try:
            from_file = param_set.resolve(self.params)
        except ParameterError as err:
            named = ParameterError(f"{self.path.name}: {err.field}", err.value, err.accepted)
            named.args = (f"{self.path.name}: {err}",)  # keep the original hint
            raise named from None
        return param_set.resolve(from_file.as_dict(), sets)


def parse_run_config(text: str, name: str = "<string>") -> RunConfig:
    """Parse run-file text (``name`` is used in messages). See :func:`load_run_config`."""
    tomllib = toml_module()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(syntax_message(err, text, name)) from None
    return _check(data, Path(name))


def load_run_config(path: str | Path) -> RunConfig:
    """Read and check a TOML run file; the scene parameters are checked later by :meth:`RunConfig.resolve`."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"run file {str(path)!r} not found")
    if path.is_dir():
        raise ConfigError(f"run file {str(path)!r} is a directory, not a TOML file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"run file {str(path)!r} is not UTF-8 text (byte {err.start}): a TOML file is "
                          "UTF-8") from None
    config = parse_run_config(text, path.name)
    config.path = path
    return config


def syntax_message(err, text: str, name: str) -> str:
    message = str(err)
    line = getattr(err, "lineno", None)
    column = getattr(err, "colno", None)
    match = re.search(r"\(at line (\d+), column (\d+)\)", message)
    if match:
        line, column = int(match.group(1)), int(match.group(2))
    reason = re.sub(r"\s*\(at (line \d+, column \d+|end of document)\)", "", getattr(err, "msg", message))
    lines = text.splitlines()
    if line is None:  # "at end of document"
        line = max(len(lines), 1)
        column = len(lines[-1]) + 1 if lines else 1
    out = f"{name}, line {line}, column {column}: TOML syntax error: {reason}"
    if 1 <= line <= len(lines):
        out += f"\n    {lines[line - 1]}\n    {' ' * max(column - 1, 0)}^"
    return out


def _check(data: dict, path: Path) -> RunConfig:
    config = RunConfig(path=path)
    for key, value in data.items():
        if key not in _TOP_LEVEL:
            raise ParameterError(f"{path.name}: key", key, "a top-level key: " + ", ".join(_TOP_LEVEL),
                                 did_you_mean(key, _TOP_LEVEL) or "scene parameters go in the [params] table")
        types, accepted = _TOP_LEVEL[key]
        if isinstance(value, bool) or not isinstance(value, types):
            raise ParameterError(f"{path.name}: {key}", value, accepted,
                                 f"got a TOML {_toml_type(value)}")
    if "preset" in data and data["preset"] not in PRESETS:
        raise ParameterError(f"{path.name}: preset", data["preset"], _TOP_LEVEL["preset"][1],
                             did_you_mean(data["preset"], PRESETS))
    if "device" in data and not _DEVICE.match(data["device"]):
        raise ParameterError(f"{path.name}: device", data["device"], _TOP_LEVEL["device"][1])
    if "seed" in data and data["seed"] < 0:
        raise ParameterError(f"{path.name}: seed", data["seed"], _TOP_LEVEL["seed"][1])
    for key in ("scene", "preset", "device", "seed", "out"):
        setattr(config, key, data.get(key))
    flat: dict[str, Any] = {}
    flatten_table("", data.get("params", {}), flat)
    flatten_table("pair", data.get("pair", {}), flat)
    config.params = flat
    return config


def _toml_type(value) -> str:
    import datetime

    names = ((bool, "boolean"), (int, "integer"), (float, "float"), (str, "string"), (list, "array"),
             (dict, "table"), ((datetime.date, datetime.time), "date/time"))
    return next((name for types, name in names if isinstance(value, types)), type(value).__name__)


def load_campaign(path: str | Path):
    """Read a DOE campaign TOML file (:func:`warpdem.calibration.campaign.campaign_from_dict` gives its format); syntax errors name the file, line and column."""
    from warpdem.calibration.campaign import campaign_from_dict

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"campaign file {str(path)!r} not found")
    text = path.read_text(encoding="utf-8")
    tomllib = toml_module()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(syntax_message(err, text, path.name)) from None
    try:
        return campaign_from_dict(data, default_name=path.stem)
    except ParameterError as err:
        named = ParameterError(f"{path.name}: {err.field}", err.value, err.accepted)
        named.args = (f"{path.name}: {err}",)  # keep the original hint (a did-you-mean)
        raise named from None
