"""The metering scene's 17-row Box–Behnken designs at the ``tiny`` preset, as the calibration pipeline runs them (one
batch of 17 worlds). Structural factors (D, Z, θ: Table 14): the batch equals the rows run one by one, exactly (a
world's neighbour searches are timed by its own particles only, so its float operations do not depend on the other
worlds), and every row puts fertilizer into all five sampling cells. Operating factors (L, n, α: Table 15, with the
plan's settings for the study's shaft speeds): every cell of every row receives fertilizer too, so every CVFU
(eqs. 9–11) is defined and both designs can be fitted. Slow: 5–20 minutes each on a CPU core."""

import math

import numpy as np
import pytest

from warpdem.calibration import campaign as cp
from warpdem.calibration.pipeline import OPERATING, PLANS, STRUCTURAL


def metering_bbd(name, spec, fixed):
    return cp.campaign_from_dict({
        "name": f"metering-{name}-tiny", "scene": "metering", "preset": "tiny", "device": "cpu",
        "responses": ["cvfu_pct", "mean_cell_mass_g"], "design": {"kind": "bbd", "center_points": 5},
        "fixed": dict(fixed),
        "factors": [{"name": n, "low": lo, "high": hi, "integer": integer} for n, lo, hi, integer in spec],
    })


def assert_every_cell_filled(params, responses):
    assert responses["mean_cell_mass_g"] > 0.0 and math.isfinite(responses["cvfu_pct"]), (params, responses)


@pytest.mark.slow
def test_structural_bbd_is_one_batch_equal_to_rows_one_by_one(tmp_path):
    c = metering_bbd("structural", STRUCTURAL, {})
    result = cp.run_campaign(c, tmp_path / "s.sqlite")
    assert result.complete and len(result.rows) == 17
    assert all(r.provenance["batch_worlds"] == 17 for r in result.rows), "17 rows on the CPU are one batch"
    for stored, task in zip(result.rows, c.tasks()):
        assert (stored.row, stored.seed) == (task.row, task.seed)
        assert_every_cell_filled(task.params, stored.responses)
        row, seed, alone, prov = cp.run_batch(c.spec(), [task], "cpu")[0]
        assert prov["batch_worlds"] == 1
        assert alone == stored.responses, (task.params, alone, stored.responses)  # exactly: the same floats


@pytest.mark.slow
def test_operating_bbd_at_tiny_fills_every_cell():
    c = metering_bbd("operating", OPERATING, PLANS["tiny"].study_speed_fixed)
    tasks = c.tasks()
    assert len(tasks) == 17
    batch = cp.run_batch(c.spec(), tasks, "cpu")
    for task, (_, _, responses, _) in zip(tasks, batch):
        assert_every_cell_filled(task.params, responses)
    cvfu = np.array([b[2]["cvfu_pct"] for b in batch])
    assert np.all(cvfu > 0.0)
