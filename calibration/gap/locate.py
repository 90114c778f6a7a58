"""Where the gap lies: by observable, by condition, by stage of the granules' path, by frequency band.

Every ledger row has a standardised gap z; a group's share is its Σ z² over the total Σ z², and its rms z
says whether the group alone is beyond noise. The stage of an observable is the path stage its scene declares
for it (:attr:`warpdem.scenes.diagnosis.Observable.stage`, one of :data:`STAGES`: the metering device's path,
groove filling → conveying → outlet → free fall → ground), 'other' where it declares none; a flow-harmonic row
``…harmonic…[k]`` belongs to the band k·Z n/60.
"""

from __future__ import annotations

import re

import numpy as np

from warpdem.scenes.diagnosis import PATH_STAGES as STAGES

__all__ = ["STAGES", "band_of", "localise", "stage_of"]


def stage_of(observable: str, scene_name: str | None = None) -> str:
    """The path stage ``observable`` (``name`` or ``name[k]``) of ``scene_name`` measures, as the scene declares
    it (None: the first declared scene that has the observable); 'other' if none."""
    from warpdem.calibration.gap.observables import find_observable

    o = find_observable(observable, scene_name)
    return o.stage if o is not None and o.stage is not None else "other"


def band_of(observable: str) -> str | None:
    """'k × Z n/60' for the k-th flow harmonic row, else None."""
    m = re.search(r"harmonic\w*\[(\d+)\]", observable)
    return f"{m.group(1)} x Z n/60" if m else None


def localise(labels: list[str], observables: list[str], z: np.ndarray, scene_name: str | None = None
             ) -> dict[str, list[dict]]:
    """Shares of Σ z² grouped by observable, condition, stage and band.

    ``labels`` [rows] condition label of each row, ``observables`` [rows] of ``scene_name`` (see
    :func:`stage_of`), ``z`` [rows]. Returns {grouping: [{group, share, rms_z, rows}] sorted by share}."""
    z = np.asarray(z, float)
    total = float((z**2).sum()) or 1.0
    keys = {
        "observable": [o.split("[")[0] for o in observables],
        "condition": list(labels),
        "stage": [stage_of(o, scene_name) for o in observables],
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
