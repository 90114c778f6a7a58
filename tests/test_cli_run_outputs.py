"""A run folder as a new user meets it (issue 15): output paths checked before the first step (exists as a
file, not writable, no space: one line naming the path, exit code 2, nothing built), a fallback file when the
summary still cannot be written, frames that stop without ending the run; ``summary.json`` with the values
used (no null for auto), command line, versions, device name and dt; ``run.log``; the geometry (plates) as its
own frame series; a ParaView state script; ``--list-params --preset P`` with P's values; quiet Warp."""

import json
import shutil
import sys
import types

import numpy as np
import pytest

from warpdem import io
from warpdem.cli import configure_warp_logging, main
from warpdem.errors import OutputError
from warpdem.scenes import base

DROP = ["run", "drop", "--preset", "tiny", "--device", "cpu", "--no-render"]


@pytest.fixture
def no_build(monkeypatch):
    """Fail the test if a scene is built: output errors must come before any work."""
    def refuse(*args, **kwargs):
        raise AssertionError("the scene was built before the output path was checked")

    from warpdem.scenes.drop import SCENE

    monkeypatch.setattr(SCENE, "build", refuse)


def _one_error_line(capsys, *fragments):
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def test_out_not_writable_fails_before_the_build(tmp_path, monkeypatch, capsys, no_build):
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(io.tempfile, "NamedTemporaryFile", denied)  # as for a non-root user in a 0555 folder
    assert main(DROP + ["--out", str(tmp_path / "ro")]) == 2
    _one_error_line(capsys, "--out", str(tmp_path / "ro"), "not writable", "Permission denied")


def test_out_without_space_fails_before_the_build(tmp_path, monkeypatch, capsys, no_build):
    full = shutil.disk_usage(tmp_path)._replace(free=3 * 2**20)
    monkeypatch.setattr(io.shutil, "disk_usage", lambda path: full)
    assert main(DROP + ["--out", str(tmp_path / "full")]) == 2
    _one_error_line(capsys, "--out", "no space", "3.0 MiB free")


def test_check_output_file(tmp_path):
    assert io.check_output_file(tmp_path / "new" / "store.sqlite", "--store") == tmp_path / "new" / "store.sqlite"
    assert (tmp_path / "new").is_dir()
    with pytest.raises(OutputError, match="--export .* is a folder, not a file"):
        io.check_output_file(tmp_path / "new", "--export")


def test_summary_falls_back_when_it_cannot_be_written(tmp_path, capsys):
    (tmp_path / "gone").write_text("a file where the run folder was")
    path = io.write_text_safely(tmp_path / "gone" / "summary.json", '{"results": 1}')
    assert path != tmp_path / "gone" / "summary.json" and json.loads(path.read_text()) == {"results": 1}
    err = capsys.readouterr().err
    assert f"wrote {path} instead" in err
    path.unlink()


def test_frames_that_fail_mid_run_stop_with_one_warning(tmp_path, monkeypatch, capsys):
    writer = io.FrameWriter(tmp_path)
    q = np.zeros((1, 3))
    assert writer.write(0.0, q, q, np.ones(1)) == 0

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", "particles_000001.vtp")

    monkeypatch.setattr(io, "write_particles_vtp", full)
    assert writer.write(0.1, q, q, np.ones(1)) == -1
    assert writer.write(0.2, q, q, np.ones(1)) == -1
    assert writer.frame_count == 1 and "No space left" in writer.failure
    assert capsys.readouterr().err.count("frames stopped") == 1


@pytest.fixture(scope="module")
def drop_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("drop") / "runs" / "drop"  # missing parents are created
    assert main(DROP + ["--out", str(out)]) == 0
    return out


def test_summary_says_what_the_run_used(drop_run):
    import warp as wp

    summary = json.loads((drop_run / "summary.json").read_text())
    params = summary["params"]
    assert None not in params.values(), params
    assert set(summary["auto_params"]) == {"dt", "restitution", "sliding_friction", "rolling_friction"}
    assert params["dt"] == summary["dt"] > 0
    # the main pair (fertilizer on PA) is Table 13's, read back from the model's pair table
    from warpdem.scenes.materials import pair_defaults

    table13 = pair_defaults("fertilizer", "PA")
    for key in ("restitution", "sliding_friction", "rolling_friction"):
        assert params[key] == pytest.approx(table13[key])
    assert summary["command"] == "warpdem " + " ".join(DROP + ["--out", str(drop_run)])
    assert summary["versions"]["warp"] == wp.__version__ and summary["versions"]["numpy"] == np.__version__
    assert summary["device"] == "cpu" and summary["device_name"]
    log = (drop_run / "run.log").read_text()
    assert "command:" in log and "dt " in log and "mass balance closed" in log


def test_run_writes_frames_with_the_plate(drop_run):
    frames = io.open_frames(drop_run)
    assert len(frames) >= base.DEFAULT_FRAME_COUNT - 1
    plate = frames.read_bodies("last")
    assert plate.field_data["body_name"] == ["plane_0"]
    # the plate z = 0 under the particle, wider than the drop height
    assert np.allclose(plate.points[:, 2], 0.0)
    assert np.ptp(plate.points[:, 0]) > 0.02 and plate.triangles.shape == (2, 3)


def test_paraview_script_glyphs_radius_and_colours_speed(drop_run, monkeypatch):
    calls = []

    class Proxy(types.SimpleNamespace):
        def __init__(self, kind, **kw):
            super().__init__(kind=kind, **kw)
            self.GlyphType = types.SimpleNamespace() if kind == "Glyph" else kw.get("GlyphType")
            calls.append(self)

        def SetScalarBarVisibility(self, view, on):
            self.scalar_bar = on

        def ApplyPreset(self, name, keep):
            self.preset = name

        def RescaleTransferFunction(self, lo, hi):
            self.range = (lo, hi)

        def UpdateAnimationUsingDataTimeSteps(self):
            pass

        def ResetCamera(self):
            pass

    simple = types.ModuleType("paraview.simple")
    simple.PVDReader = lambda **kw: Proxy("PVDReader", **kw)
    simple.Glyph = lambda **kw: Proxy("Glyph", **kw)
    simple.Show = lambda source, view: Proxy("Display", source=source)
    simple.Hide = lambda source, view: None
    simple.ColorBy = lambda display, value: setattr(display, "colour", value)
    simple.GetActiveViewOrCreate = lambda name: Proxy("View")
    lut = Proxy("LUT")
    simple.GetColorTransferFunction = lambda name: lut
    simple.GetAnimationScene = lambda: Proxy("Animation")
    simple.Render = lambda: None
    monkeypatch.setitem(sys.modules, "paraview", types.ModuleType("paraview"))
    monkeypatch.setitem(sys.modules, "paraview.simple", simple)
    script = drop_run / io.PARAVIEW_SCRIPT
    exec(compile(script.read_text(), str(script), "exec"), {"__file__": str(script), "__name__": "__main__"})
    readers = {c.registrationName: c for c in calls if c.kind == "PVDReader"}
    assert readers["particles"].FileName == str(drop_run / "frames" / "particles.pvd")
    assert readers["geometry"].FileName == str(drop_run / "frames" / "bodies.pvd")
    glyph = next(c for c in calls if c.kind == "Glyph")
    assert glyph.ScaleArray == ["POINTS", "radius"] and glyph.ScaleFactor == 2.0 and glyph.GlyphType.PhiResolution
    shown = next(c for c in calls if c.kind == "Display" and c.source is glyph)
    assert shown.colour == ("POINTS", "speed") and shown.scalar_bar
    assert lut.range == (0.0, pytest.approx(io.series_top_speed(io.open_frames(drop_run))))


def test_series_top_speed_is_the_top_over_all_frames(tmp_path):
    writer = io.FrameWriter(tmp_path)
    q = np.zeros((2, 3))
    for t, v in ((0.0, 0.5), (0.1, 2.0), (0.2, 0.01)):
        writer.write(t, q, np.array([[v, 0, 0], [0, 0, 0]]), np.ones(2))
    assert io.series_top_speed(io.open_frames(tmp_path)) == pytest.approx(2.0)


def test_list_params_shows_the_presets_values(capsys):
    assert main(["run", "drop", "--list-params", "--preset", "tiny"]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("drop_height_mm"))
    from warpdem.scenes.drop import SCENE

    tiny = SCENE.presets["tiny"]["drop_height_mm"]
    default = SCENE.params.specs["drop_height_mm"].default
    assert tiny != default and row.split()[1] == f"{tiny:g}" and f"(default {default:g})" in row
    assert "preset tiny" in text
    assert main(["run", "drop", "--list-params", "--preset", "small", "--set", "drop_height_mm=33"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("drop_height_mm"))
    assert row.split()[1] == "33"


def test_warp_is_quiet_unless_verbose():
    import warp as wp

    configure_warp_logging(False)
    assert wp.config.log_level == wp.LOG_WARNING
    configure_warp_logging(True)
    assert wp.config.log_level == wp.LOG_INFO
    configure_warp_logging(False)


def test_progress_shows_a_compile_phase_then_a_bar(capsys):
    bar = base.Progress("probe")
    for fraction in (0.05, 0.5, 1.0):
        bar(fraction)
    err = capsys.readouterr().err.splitlines()
    assert "compiling kernels" in err[0]
    assert "kernels ready after" in err[1] and "%" in err[1]
    assert err[-1].startswith("probe 100%")
