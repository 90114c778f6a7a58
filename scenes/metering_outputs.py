"""The files a metering run writes into its folder beside ``summary.json`` (``warpdem run metering --out DIR``
and ``warpdem demo``): ``cell_masses.csv``, ``mass_flow.csv`` and ``mass_flow_torque.png``.

With several worlds (``--seeds N``) every table gets ``world`` and ``seed`` columns and the plot one line per
world. Torque sign: :data:`TORQUE_CONVENTION`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from warpdem.io.tables import write_csv

TORQUE_CONVENTION = (
    "shaft_torque_N_m is the torque the shaft supplies to the fluted and blocking wheels about the wheel axis, "
    "taken in the direction of rotation (right-handed about the axis the shaft speed turns the wheel): "
    "positive = the shaft drives the wheels against the fertilizer's resistance; negative = the fertilizer "
    "pushes the wheels round (e.g. the weight of filled grooves on the descending side)."
)


def _world_columns(results, seeds) -> list[tuple[int, int, dict]]:
    """(world, seed, result) of the worlds that finished."""
    return [(w, s, r) for w, (s, r) in enumerate(zip(seeds, results)) if "failed" not in r]


def write_tables(out, results, worlds, seeds) -> dict[str, Path]:
    """``cell_masses.csv`` (cell, start and end along the strip [mm], mass [g]) and ``mass_flow.csv`` (window
    centre [s], outlet flow [g/s], shaft torque [N m]) of every finished world; with more than one world both
    start with ``world`` and ``seed`` columns. Returns ``{"cells": path, "flow": path}``."""
    out = Path(out)
    rows = _world_columns(results, seeds)
    many = len(worlds) > 1
    cells_cols: dict[str, list] = {k: [] for k in (["world", "seed"] if many else []) + ["cell", "start_mm",
                                                                                      "end_mm", "mass_g"]}
    flow_cols: dict[str, list] = {k: [] for k in (["world", "seed"] if many else []) + ["time_s",
                                                                                     "mass_flow_g_per_s",
                                                                                     "shaft_torque_N_m"]}
    for w, seed, r in rows:
        cells = np.asarray(r["cell_masses_g"].value, float)
        edges = np.arange(cells.size + 1) * float(worlds[w]["cell_length_mm"])
        t, flow, torque = _flow_series(r)
        if many:
            cells_cols["world"] += [w] * cells.size
            cells_cols["seed"] += [seed] * cells.size
            flow_cols["world"] += [w] * t.size
            flow_cols["seed"] += [seed] * t.size
        cells_cols["cell"] += list(range(1, cells.size + 1))
        cells_cols["start_mm"] += list(edges[:-1])
        cells_cols["end_mm"] += list(edges[1:])
        cells_cols["mass_g"] += list(cells)
        flow_cols["time_s"] += list(t)
        flow_cols["mass_flow_g_per_s"] += list(flow)
        flow_cols["shaft_torque_N_m"] += list(torque)
    return {"cells": write_csv(out / "cell_masses.csv", {k: np.asarray(v) for k, v in cells_cols.items()}),
            "flow": write_csv(out / "mass_flow.csv", {k: np.asarray(v) for k, v in flow_cols.items()})}


def _flow_series(result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(window centres [s], outlet flow [g/s], shaft torque [N m]) of one world, cut to a common length."""
    t = np.asarray(result["flow_time_s"].value, float)
    flow = np.asarray(result["mass_flow_g_per_s"].value, float)
    torque = np.asarray(result["shaft_torque_over_time_N_m"].value, float)
    k = min(t.size, flow.size, torque.size)
    return t[:k], flow[:k], torque[:k]


def plot_flow_and_torque(path, results, seeds) -> Path:
    """PNG of the outlet mass flow [g/s] (top) and the shaft torque [mN m] (bottom, sign convention in the
    caption) over time, one line per finished world. matplotlib without pyplot (no GUI backend)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 5.2), dpi=130)
    top, bottom = fig.subplots(2, 1, sharex=True)
    for w, seed, r in _world_columns(results, seeds):
        t, flow, torque = _flow_series(r)
        label = f"seed {seed}" if len(results) > 1 else None
        top.plot(t, flow, lw=1.4, label=label)
        bottom.plot(t, 1e3 * torque, lw=1.4, label=label)
    top.set_ylabel("outlet mass flow [g/s]")
    bottom.set_ylabel("shaft torque [mN m]")
    bottom.set_xlabel("time [s]")
    bottom.axhline(0.0, color="0.5", lw=0.8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    if len(results) > 1:
        top.legend(fontsize=8)
    top.set_title("fluted-wheel metering device: outlet flow and shaft torque")
    fig.text(0.01, 0.005, "torque > 0: the shaft drives the wheels against the fertilizer; < 0: the fertilizer "
                          "pushes them round", fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path = Path(path)
    fig.savefig(path)
    return path


def write_outputs(out, results, worlds, seeds) -> dict[str, Path]:
    """The tables of :func:`write_tables` and, where matplotlib is installed, ``mass_flow_torque.png``."""
    paths = write_tables(out, results, worlds, seeds)
    try:
        paths["flow_plot"] = plot_flow_and_torque(Path(out) / "mass_flow_torque.png", results, seeds)
    except ImportError as err:
        print(f"warpdem: no mass_flow_torque.png ({err}); install matplotlib", file=sys.stderr)
    return paths
