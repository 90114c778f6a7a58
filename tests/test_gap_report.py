"""The gap CLI's help and checks before any run, condition numbering, and the markdown / JSON report's wording."""

import argparse
import json

import pytest

from warpdem.calibration.gap import attribution, cli
from warpdem.calibration.gap.observables import selected
from warpdem.errors import ParameterError, WarpDEMError


def _parse(argv):
    parser = argparse.ArgumentParser()
    cli.register(parser)
    return parser.parse_args(argv)


def _no_simulation(*args, **kwargs):
    raise AssertionError("a simulation started before the input was checked")


def test_diagnose_help_says_defaults_and_outputs(capsys):
    with pytest.raises(SystemExit):
        _parse(["diagnose", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for part in ("(default: small)", "default: 4", "(default: gap-report)", "report.md", "report.json",
                 "waterfall.png", "--no-plot do not draw", "--device DEVICE Warp device", "in file order"):
        assert part in text


def test_observables_command_lists_names_and_units(capsys):
    assert cli.run(_parse(["observables", "metering"])) == 0
    out = capsys.readouterr().out
    assert "cell_masses_g[k]" in out and "k = 1 … cell_count (default 5)" in out
    assert any(line.split()[:2] == ["cvfu_pct", "%"] for line in out.splitlines())
    with pytest.raises(ParameterError, match="did you mean 'metering'"):
        cli.run(_parse(["observables", "meterin"]))


def test_simulated_units_are_checked_against_the_list():
    assert selected("drop", {"restitution": (0.4, ""), "drop_height_mm": (20.0, "mm")}) == {"restitution": (0.4, "")}
    with pytest.raises(WarpDEMError, match="reports restitution in 'mm'"):
        selected("drop", {"restitution": (0.4, "mm")})


@pytest.mark.parametrize("row, extra, message", [
    ("metering,cell_mass_g[1],1,20,g", [], "did you mean 'cell_masses_g\\[1\\]'"),
    ("metering,cvfu_pct,1,8,rpm", [], "unit = 'rpm'"),
    ("metering,cvfu_pct,1,8,%", ["--heldout", "1"], "at most 0 of the 1 conditions"),
    ("metering,cvfu_pct,1,8,%", ["--heldout", "x"], "--heldout = 'x'"),
    ("metering,cvfu_pct,1,8,%", ["--effects", "cohesoin"], "did you mean 'cohesion'"),
    ("metering,cvfu_pct,1,8,%", ["--preset", "smal"], "did you mean 'small'"),
    ("metering,cvfu_pct,1,8,%", ["--predict", "shaft_sped_rpm=30"], "shaft_sped_rpm"),
])
def test_diagnose_rejects_bad_input_before_any_simulation(tmp_path, monkeypatch, row, extra, message):
    monkeypatch.setattr(attribution, "simulate", _no_simulation)
    path = tmp_path / "real.csv"
    path.write_text("scene,observable,replicate,value,unit\n" + row + "\n")
    with pytest.raises(ParameterError, match=message):
        cli.run(_parse(["diagnose", "--real", str(path), "--no-plot", "--out", str(tmp_path / "rep"), *extra]))
