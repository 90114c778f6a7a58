"""Real-data loader, ledger rows and localisation (the ranking on closed forms: test_gap_stats.py)."""

import math

import numpy as np
import pytest

from warpdem.calibration.gap.data import parse_real_data, study_data, to_csv
from warpdem.calibration.gap.ledger import SimStats, entry, flatten_results
from warpdem.calibration.gap.locate import band_of, localise, stage_of
from warpdem.errors import ParameterError
from warpdem.scenes.base import Measurement

CSV = """# comment
scene,observable,replicate,value,unit,drop_height_mm,condition
drop,restitution,1,0.40,-,20,{"material": "PA"}
drop,restitution,2,0.42,-,20,{"material": "PA"}
drop,restitution,3,0.44,-,20,{"material": "PA"}
drop,restitution,mean,0.30,-,50,{"material": "PA"}
"""


def test_loader_groups_conditions_and_reads_back():
    d = parse_real_data(CSV, "t.csv")
    assert len(d.conditions()) == 2
    o = next(o for o in d.observations.values() if o.condition["drop_height_mm"] == 20)
    assert o.condition == {"drop_height_mm": 20, "material": "PA"}
    assert o.stats() == pytest.approx((0.42, 0.02, 3))
    again = parse_real_data(to_csv(d))
    assert {k: v.stats() for k, v in again.observations.items()} == {k: v.stats() for k, v in d.observations.items()}


@pytest.mark.parametrize("text, field", [
    ("scene,observable,value,unit\n", "header"),
    ("scene,observable,replicate,value,unit\ndrop,restitution,1,abc,-\n", "line 2 value"),
    ("scene,observable,replicate,value,unit,condition\ndrop,restitution,1,1,-,[1]\n", "line 2 condition"),
    ("scene,observable,replicate,value,unit\n# c\ndrop,restitution,1,1,-\ndrop,restitution,2,1,mm\n", "line 4 unit"),
])
def test_loader_errors_name_the_field(text, field):
    with pytest.raises(ParameterError, match=field):
        parse_real_data(text, "bad.csv")


HEAD = "scene,observable,replicate,value,unit,shaft_speed_rpm\n"


@pytest.mark.parametrize("row, message", [
    # an unknown observable: the accepted names with units and the closest one
    ("metering,cell_mass_g[1],1,20,g,35", r"line 2 observable = 'cell_mass_g\[1\]' .*cell_masses_g\[k\] \[g\], "
     r"cvfu_pct \[%\].*did you mean 'cell_masses_g\[1\]'"),
    ("metering,cell_masses_g[6],1,20,g,35", r"cell_masses_g\[k\] with k in \[1, 5\] \(cell_count = 5\)"),
    ("metering,cell_masses_g,1,20,g,35", r"cell_masses_g\[k\] with k in \[1, 5\]"),
    ("metering,cvfu_pct[1],1,20,%,35", "cvfu_pct without"),
    # the unit the scene reports the observable in
    ("metering,cell_masses_g[1],1,0.02,kg,35", "line 2 unit = 'kg' .*accepted 'g', the unit scene 'metering' reports"),
    ("drop,restitution,1,0.4,mm,", "unit = 'mm' .*accepted '-'"),
    # condition parameters: names and values against the scene's
    ("metering,cvfu_pct,1,8,%,900", r"line 2 condition shaft_speed_rpm = 900 .*\[0, 300\] rpm"),
    ("metrng,cvfu_pct,1,8,%,35", "line 2 scene = 'metrng' .*did you mean 'metering'"),
])
def test_loader_checks_rows_against_the_scene(row, message):
    with pytest.raises(ParameterError, match=message):
        parse_real_data(HEAD + row + "\n", "bad.csv")


def test_loader_names_an_unknown_condition_parameter_and_the_accepted_ones():
    text = 'scene,observable,replicate,value,unit,condition\nmetering,cvfu_pct,1,8,%,"{""shaft_speed"": 35}"\n'
    with pytest.raises(ParameterError, match="line 2 condition parameter = 'shaft_speed'") as err:
        parse_real_data(text, "bad.csv")
    assert "shaft_speed_rpm, flap_angle_deg" in str(err.value) and "did you mean 'shaft_speed_rpm'" in str(err.value)
    # dimensionless: '-' and an empty unit are the same; the doubled-quote JSON of the docstring reads
    ok = parse_real_data('scene,observable,replicate,value,unit,condition\n'
                         'metering,cvfu_pct,1,8.48,%,"{""shaft_speed_rpm"": 35, ""grooves"": 7}"\n'
                         'drop,restitution,1,0.4,,\n', "ok.csv")
    assert ok.conditions() == [("metering", {"shaft_speed_rpm": 35, "grooves": 7}), ("drop", {})]


def test_study_data_ships_tables_2_20_and_the_repose_angle():
    d = study_data()
    assert set(d.scenes()) == {"incline", "repose", "metering"}
    cells = [o for o in d.observations.values() if o.observable.startswith("cell_masses_g")]
    assert len(cells) == 5 and all(len(o.values) == 5 for o in cells)
    assert cells[0].stats()[0] == pytest.approx(np.mean([25.13, 22.03, 20.78, 21.57, 20.69]))  # Table 20 grid 1
    rep = next(o for o in d.observations.values() if o.observable == "cone_angle_deg")
    assert rep.stats() == (22.57, None, 5)


def test_ledger_row_is_a_welch_test_with_its_degrees_of_freedom():
    sim = SimStats(np.array([1.0, 1.2, 0.8, 1.1, 0.9]))  # mean 1, sd 0.158
    e = entry("c", "x", sim, 0.5, 0.1, 4)
    a, b = sim.sd**2 / 5, 0.1**2 / 4
    assert e.se == pytest.approx(math.sqrt(a + b)) and e.z == pytest.approx(0.5 / e.se)
    assert e.dof == pytest.approx((a + b) ** 2 / (a**2 / 4 + b**2 / 3))  # Welch–Satterthwaite
    assert e.p < 0.01 and e.significant
    assert not entry("c", "x", sim, 0.9, 0.1, 4).significant
    # an exact simulation against a noisy measurement: the replicates' one-sample t (ν = 3)
    exact = entry("c", "x", SimStats(np.full(5, 1.0)), 0.95, 0.1, 4)
    assert exact.dof == pytest.approx(3.0) and not exact.significant and "one-sample" in exact.note
    assert flatten_results({"c": Measurement([1.0, 2.0], "g"), "s": Measurement(True)}) == {"c[1]": (1.0, "g"),
                                                                                          "c[2]": (2.0, "g")}


def test_localisation_shares_and_stages():
    where = localise(["a", "a", "b"], ["cvfu_pct", "flow_harmonics_g_per_s[2]", "cvfu_pct"],
                     np.array([3.0, 4.0, 0.0]), "metering")
    assert where["condition"][0] == {"group": "a", "share": 1.0, "rms_z": pytest.approx(math.sqrt(12.5)), "rows": 2}
    assert {g["group"]: g["share"] for g in where["stage"]} == {"outlet": pytest.approx(16 / 25),
                                                                 "ground": pytest.approx(9 / 25)}
    # the stage is the one the scene declares for the observable; none declared is 'other'
    assert stage_of("cvfu_pct", "metering") == "ground" and stage_of("flow_harmonics_g_per_s[1]") == "outlet"
    assert stage_of("lateral_offset_mm", "incline") == "other" and stage_of("no_such_result") == "other"
    assert band_of("flow_harmonics_g_per_s[2]") == "2 x Z n/60" and band_of("cvfu_pct") is None
