"""``warpdem demo``: at the metering scene's tiny preset (the hidden ``--preset tiny``; the real demo is
larger) it writes the summary, the cell and flow tables consistent with it, frames, and headless renders that are
not blank — the last frame, the wheel section (Fig. 14), one particle's path and speed (Fig. 15), a movie — and
prints where they are."""

import json
import os

import numpy as np
import pytest

from warpdem.io import frames as io, run_folder, tables
from warpdem.cli import main
from warpdem.cli import demo as demo_cli


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--out", str(out), "--device", "cpu", "--preset", "tiny"])
    assert code == 0
    return out


def test_demo_writes_summary_tables_and_frames(demo_dir, capsys):
    summary = json.loads((demo_dir / "summary.json").read_text())
    res = summary["results"]
    cells = tables.read_csv(demo_dir / "cell_masses.csv")
    np.testing.assert_allclose(cells["mass_g"], res["cell_masses_g"]["value"])
    assert cells["mass_g"].size == 5
    np.testing.assert_allclose(np.diff(cells["start_mm"]), summary["params"]["cell_length_mm"])
    flow = tables.read_csv(demo_dir / "mass_flow.csv")
    np.testing.assert_allclose(flow["mass_flow_g_per_s"], res["mass_flow_g_per_s"]["value"])
    assert flow["mass_flow_g_per_s"].max() > 0
    assert len(io.open_frames(demo_dir)) > 5
    assert summary["mass_balance"]["closed"]
    np.testing.assert_allclose(flow["shaft_torque_N_m"], res["shaft_torque_over_time_N_m"]["value"])
    assert "positive" in summary["conventions"]["shaft_torque_N_m"]
    assert None not in summary["params"].values()  # auto contact values and dt resolved
    assert (demo_dir / "run.log").is_file() and (demo_dir / run_folder.PARAVIEW_SCRIPT).is_file()


def test_flow_and_torque_plot_is_drawn(demo_dir):
    from PIL import Image

    img = np.asarray(Image.open(demo_dir / "mass_flow_torque.png").convert("RGB"), float)
    assert img.shape[0] > 400 and img.std() > 5.0


def test_demo_renders_are_not_blank(demo_dir):
    from PIL import Image

    renders = demo_dir / "renders"
    pngs = sorted(renders.glob("*.png"))
    names = {p.name.split("_")[0] for p in pngs}
    assert {"frame", "section", "trajectory"} <= names
    for p in pngs:
        img = np.asarray(Image.open(p).convert("RGB"), float)
        assert img.std() > 5.0, p.name  # more than a flat background
    assert list(renders.glob("movie.*"))
    assert list(renders.glob("trajectory_*.csv"))
    listed = json.loads((demo_dir / "summary.json").read_text())["outputs"]  # the pictures are listed too
    assert {"frame", "section", "movie"} <= set(listed) and all(os.path.isfile(p) for p in listed.values())


def test_demo_preset_is_the_centre_point():
    p = demo_cli.demo_params()
    assert (p["inscribed_diameter_mm"], p["grooves"], p["lead_angle_deg"], p["working_length_mm"],
            p["shaft_speed_rpm"], p["flap_angle_deg"]) == (38.0, 6, 65.0, 30.0, 35.0, 0.0)
