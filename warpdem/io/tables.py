"""CSV tables of results, one column per quantity, the unit in the column's name (``time_s``, ``mass_g``)."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from warpdem.errors import ParameterError, WarpDEMError


def write_csv(path, columns: Mapping[str, Sequence]) -> Path:
    """Write a table, one column per entry (the name carries its unit, e.g. ``time_s``), all of equal length.

    Floats are written with ``repr`` precision so a read-back is exact."""
    names = list(columns)
    values = [np.asarray(columns[k]).reshape(-1) for k in names]
    lengths = {len(v) for v in values}
    if len(lengths) > 1:
        raise ParameterError("columns", {k: len(v) for k, v in zip(names, values)}, "columns of equal length")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for row in zip(*values):
            writer.writerow([repr(v.item()) if isinstance(v, np.floating) else v for v in row])
    return path


def read_csv(path) -> dict[str, np.ndarray]:
    """Columns of a CSV written by :func:`write_csv`, numeric where every entry parses as a number."""
    with open(Path(path), newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise WarpDEMError(f"{path} is empty")
    out = {}
    for j, name in enumerate(rows[0]):
        column = [r[j] for r in rows[1:]]
        try:
            out[name] = np.array([float(c) for c in column])
        except ValueError:
            out[name] = np.array(column)
    return out
