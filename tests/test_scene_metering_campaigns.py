"""The shipped GPU campaigns of the metering device (calibration/campaigns/*.toml): the study's structural and operating
Box–Behnken designs at the `paper` preset, each 17 rows (12 edge midpoints + 5 centre points with their own seeds)
as one batch, at the levels of Tables 14 and 15 (the project's copy, calibration/data). Nothing is run here."""

from pathlib import Path

import numpy as np
import pytest

from warpdem.calibration.audit import load_table
from warpdem.cli.config import load_campaign
from warpdem.scenes.metering import SCENE

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, table", [("metering_structural_bbd_paper.toml", 14),
                                         ("metering_operating_bbd_paper.toml", 15)])
def test_campaign_is_the_studys_design_as_one_paper_batch(name, table):
    campaign = load_campaign(ROOT / "calibration" / "campaigns" / name)
    assert campaign.scene == "metering" and campaign.preset == "paper" and campaign.batch_size == 17
    tasks = campaign.tasks()
    assert len(tasks) == 17 and len({t.seed for t in tasks}) == 17  # replicated centres differ by seed
    levels = {r["name"]: r for r in load_table("table14_table15_factor_levels.csv") if r["table"] == str(table)}
    for factor in campaign.factors:
        # the table names the factor without its unit suffix
        row = levels[factor.name.rsplit("_", 1)[0] if factor.name.endswith(("_mm", "_deg", "_rpm")) else factor.name]
        values = sorted({t.params[factor.name] for t in tasks})
        np.testing.assert_allclose(values, [float(row["low"]), float(row["center"]), float(row["high"])])
    centre = [t for t in tasks if all(t.params[f.name] == float(levels[k]["center"])
                                      for f, k in zip(campaign.factors, levels))]
    assert len(centre) == 5
    # every row resolves at the preset (names and ranges accepted)
    for t in tasks:
        SCENE.resolve(t.params, preset=campaign.preset)


def test_a_campaign_may_use_the_scenes_own_presets():
    """A DOE campaign accepts every preset its scene declares (the reduced paper-soft-* ones too) and refuses
    another by name, listing the scene's presets."""
    from warpdem.calibration.campaign import campaign_from_dict
    from warpdem.errors import ParameterError

    base = {"scene": "metering", "design": {"kind": "bbd", "center_points": 1}, "responses": ["cvfu_pct"],
            "factors": [{"name": "grooves", "levels": [5, 6, 7], "integer": True},
                        {"name": "lead_angle_deg", "low": 60.0, "high": 70.0},
                        {"name": "shaft_speed_rpm", "low": 25.0, "high": 45.0}]}
    for preset in SCENE.presets:
        assert campaign_from_dict({**base, "preset": preset}).preset == preset
    with pytest.raises(ParameterError, match="preset.*paper-soft-0.1"):
        campaign_from_dict({**base, "preset": "paper-soft"})
