"""The metering scene's 17-row Box–Behnken designs at the ``tiny`` preset, as the calibration pipeline runs them (one
batch of 17 worlds): on the structural factors (D, Z, θ: Table 14) and on the operating factors (L, n, α: Table 15,
with the plan's settings for the study's shaft speeds), every row puts fertilizer into all five sampling cells, so
every CVFU (eqs. 9–11) is defined and the design can be fitted. Slow: minutes on a CPU."""

import math

import numpy as np
import pytest

from warpdem.calibration import campaign as cp
from warpdem.calibration.pipeline import OPERATING, PLANS, STRUCTURAL
from warpdem.scenes.base import advance, get_scene


@pytest.mark.slow
@pytest.mark.parametrize("name, spec, fixed", [("structural", STRUCTURAL, {}),
                                               ("operating", OPERATING, PLANS["tiny"].study_speed_fixed)])
def test_bbd_at_tiny_fills_every_cell(name, spec, fixed):
    c = cp.campaign_from_dict({
        "name": f"metering-{name}-tiny", "scene": "metering", "preset": "tiny", "device": "cpu",
        "responses": ["cvfu_pct"], "design": {"kind": "bbd", "center_points": 5}, "fixed": dict(fixed),
        "factors": [{"name": n, "low": lo, "high": hi, "integer": integer} for n, lo, hi, integer in spec],
    })
    tasks = c.tasks()
    assert len(tasks) == 17
    scene = get_scene("metering")
    sim = scene.build([scene.resolve(t.params, preset="tiny") for t in tasks], [t.seed for t in tasks], "cpu")
    advance(sim)
    for t, r in zip(tasks, scene.measure(sim)):
        cells = np.array(r["cell_masses_g"].value)
        assert np.all(cells > 0.0), (t.params, cells.tolist())
        assert math.isfinite(r["cvfu_pct"].value)
