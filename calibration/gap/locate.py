"""Where the gap lies: by observable, by condition, by stage of the granules' path, by frequency band.

Every ledger row has a standardised gap z; a group's share is its Σ z² over the total Σ z², and its rms z
says whether the group alone is beyond noise. The stage of an observable is its gate's for the metering
scene's stage results (:data:`PATH_STAGE`), else read from its name (the metering device's path: groove
filling → conveying → outlet → free fall → ground); a flow-harmonic row ``…harmonic…[k]`` belongs to the band
k·Z n/60.
"""

from __future__ import annotations

import re

import numpy as np

STAGES = (
    ("groove filling", ("fill", "groove", "torque")),
    ("conveying", ("convey", "wheel")),
    ("outlet", ("outlet", "flow", "harmonic", "spectrum")),
    ("free fall", ("fall", "drag", "impact")),
    ("ground", ("cell", "cvfu", "ground", "landing", "rebound", "restitution", "rolling", "repose")),
)


PATH_STAGE = {"wheel": "conveying", "outlet": "outlet", "tube_exit": "free fall", "cells": "ground"}
"""The path stage of each of the metering scene's stage gates (:data:`warpdem.scenes.metering.STAGES`): the
grooves' discharge ends the conveying, a delivery tube's exit ends the fall."""


def _stage_results() -> dict[str, str]:
    from warpdem.scenes.metering import STAGES as GATES

    return {key: PATH_STAGE[name] for name, mass, flow, _ in GATES for key in (mass, flow)}


def stage_of(observable: str) -> str:
    """The path stage an observable measures: the stage of its gate for the metering scene's stage results
    (``cells_flow_g_per_s`` is ground, not outlet), else read from its name (see STAGES); 'other' if none."""
    name = observable.lower()
    by_gate = _stage_results().get(name.split("[")[0])
    if by_gate is not None:
        return by_gate
    for stage, words in STAGES:
        if any(w in name for w in words):
            return stage
    return "other"


def band_of(observable: str) -> str | None:
    """'k × Z n/60' for the k-th flow harmonic row, else None."""
    m = re.search(r"harmonic\w*\[(\d+)\]", observable)
    return f"{m.group(1)} x Z n/60" if m else None


def localise(labels: list[str], observables: list[str], z: np.ndarray) -> dict[str, list[dict]]:
    """Shares of Σ z² grouped by observable, condition, stage and band.

    ``labels`` [rows] condition label of each row, ``observables`` [rows], ``z`` [rows]. Returns
    {grouping: [{group, share, rms_z, rows}] sorted by share}."""
    z = np.asarray(z, float)
    total = float((z**2).sum()) or 1.0
    keys = {
        "observable": [o.split("[")[0] for o in observables],
        "condition": list(labels),
        "stage": [stage_of(o) for o in observables],
        "frequency band": [band_of(o) or "" for o in observables],
    }
    out = {}
    for grouping, names in keys.items():
        groups = {}
        for i, g in enumerate(names):
            if g:
                groups.setdefault(g, []).append(i)
        rows = [{"group": g, "share": float((z[idx] ** 2).sum() / total), "rms_z": float(np.sqrt(np.mean(z[idx] ** 2))),
                 "rows": len(idx)} for g, idx in groups.items()]
        out[grouping] = sorted(rows, key=lambda r: -r["share"])
    return out
