"""User-facing errors: every message names the field, the value and what is accepted."""

from __future__ import annotations


class WarpDEMError(Exception):
    """Base class of the errors a user can fix (bad input, overflow, unstable run). The CLI prints them
    without a traceback and exits with code 2."""


class ParameterError(WarpDEMError, ValueError):
    """An input value outside its accepted range or of the wrong type."""

    def __init__(self, field: str, value, accepted: str, hint: str = ""):
        self.field = field
        self.value = value
        self.accepted = accepted
        msg = f"{field} = {value!r} is invalid: accepted {accepted}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class OutputError(WarpDEMError):
    """An output path that cannot be written (a file where a folder is needed, no write permission, no space);
    the message names the path and the problem. Raised before a run starts, so no work is lost."""


class CapacityError(WarpDEMError, RuntimeError):
    """A pre-allocated capacity (particles, contact slots) was exceeded. Never a silent drop."""


class SimulationError(WarpDEMError, RuntimeError):
    """The state became invalid (NaN, blow-up); the message names world, particle, time and likely cause."""


def check_range(field: str, value, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    """Return ``value`` as float if it lies in the interval, else raise :class:`ParameterError`.

    ``lo_open``/``hi_open`` exclude the bound. ``None`` means unbounded on that side.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(field, value, "a number") from None
    ok = v == v  # NaN fails every range
    if lo is not None:
        ok = ok and (v > lo if lo_open else v >= lo)
    if hi is not None:
        ok = ok and (v < hi if hi_open else v <= hi)
    if not ok:
        left = "(" if lo_open or lo is None else "["
        right = ")" if hi_open or hi is None else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ParameterError(field, value, f"a value in {left}{lo_s}, {hi_s}{right}")
    return v
