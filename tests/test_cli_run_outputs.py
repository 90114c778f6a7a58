"""A run folder as a new user meets it: output paths checked before the first step (exists as a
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

from warpdem.io import frames as io, run_folder
from warpdem.cli import configure_warp_logging, main
from warpdem.errors import OutputError
from warpdem.scenes import frames as scene_frames
from warpdem.scenes.scene import SCENES, Scene, Simulation, get_scene
from warpdem.scenes.progress import Progress
from warpdem.scenes.run import DEFAULT_FRAME_COUNT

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

    monkeypatch.setattr(run_folder.tempfile, "NamedTemporaryFile", denied)  # as for a non-root user in a 0555 folder
    assert main(DROP + ["--out", str(tmp_path / "ro")]) == 2
    _one_error_line(capsys, "--out", str(tmp_path / "ro"), "not writable", "Permission denied")


def test_out_without_space_fails_before_the_build(tmp_path, monkeypatch, capsys, no_build):
    full = shutil.disk_usage(tmp_path)._replace(free=3 * 2**20)
    monkeypatch.setattr(run_folder.shutil, "disk_usage", lambda path: full)
    assert main(DROP + ["--out", str(tmp_path / "full")]) == 2
    _one_error_line(capsys, "--out", "no space", "3.0 MiB free")


def test_check_output_file(tmp_path):
    assert run_folder.check_output_file(tmp_path / "new" / "store.sqlite", "--store") == tmp_path / "new" / "store.sqlite"
    assert (tmp_path / "new").is_dir()
    with pytest.raises(OutputError, match="--export .* is a folder, not a file"):
        run_folder.check_output_file(tmp_path / "new", "--export")


def test_summary_falls_back_when_it_cannot_be_written(tmp_path, capsys):
    (tmp_path / "gone").write_text("a file where the run folder was")
    path = run_folder.write_text_safely(tmp_path / "gone" / "summary.json", '{"results": 1}')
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
    assert len(frames) >= DEFAULT_FRAME_COUNT - 1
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
    script = drop_run / run_folder.PARAVIEW_SCRIPT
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
    for argv in (["--verbose", "run", "drop", "--list-params"], ["run", "drop", "--list-params", "--verbose"]):
        assert main(argv) == 0 and wp.config.log_level == wp.LOG_INFO, argv
        assert main(["run", "drop", "--list-params"]) == 0 and wp.config.log_level == wp.LOG_WARNING


def test_progress_shows_a_compile_phase_then_a_bar(capsys):
    bar = Progress("probe")
    for fraction in (0.05, 0.5, 1.0):
        bar(fraction)
    err = capsys.readouterr().err.splitlines()
    assert "compiling kernels" in err[0]
    assert "kernels ready after" in err[1] and "%" in err[1]
    assert err[-1].startswith("probe 100%")


def test_every_auto_parameter_of_every_scene_is_resolved():
    """No scene leaves a parameter auto that effective_params cannot fill: each auto-default is one of the
    shared ones or answered by the scene's auto_values (checked on the scenes' declarations, no run needed)."""
    from warpdem.engine.materials import PAIR_PROPERTIES

    shared = {"dt", "duration_s", *PAIR_PROPERTIES}
    for name in SCENES:
        scene = get_scene(name)
        auto = {spec.name for spec in scene.params if spec.default is None} - shared
        own = type(scene).auto_values is not Scene.auto_values
        assert not auto or own, f"scene {name}: {sorted(auto)} stay 'auto' in summary.json"


def test_plane_patches_meet_where_the_incline_meets_the_floor():
    """Incline rig: the floor z = 0 and a 30° incline through the origin (normal (sin 30°, 0, cos 30°)). Each
    patch keeps the part the other plane leaves open to particles: the floor from x = 0 on, the incline above
    z = 0; both reach beyond the particle by the margin."""
    import math

    from warpdem.engine.builder import ModelBuilder

    b = ModelBuilder()
    b.add_material("fertilizer", poisson_ratio=0.3, density=1500.0, youngs_modulus=1e7)
    b.set_pair("fertilizer", "fertilizer", restitution=0.5, sliding_friction=0.5, rolling_friction=0.1)
    th = math.radians(30.0)
    n = (math.sin(th), 0.0, math.cos(th))
    b.add_plane((0, 0, 0), (0, 0, 1), "fertilizer")
    b.add_plane((0, 0, 0), n, "fertilizer")
    b.add_particle((-0.1, 0.0, 0.06), 2e-3, "fertilizer")
    model, state = b.finalize("cpu")
    sim = Simulation(model, state, None, [], [], duration=1.0)
    floor, incline = scene_frames.plane_bodies(sim, state.particle_q.numpy(), np.zeros(1, dtype=int))
    assert (floor.name, incline.name) == ("plane_0", "plane_1")
    assert floor.vertices[:, 0].min() == pytest.approx(0.0, abs=1e-12) and np.allclose(floor.vertices[:, 2], 0.0)
    assert incline.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(incline.vertices @ np.array(n), 0.0, atol=1e-6)  # on the incline (float32 normal)
    margin = scene_frames.PLANE_MARGIN_RADII * 2e-3
    uphill = np.array([-math.cos(th), 0.0, math.sin(th)])  # in the incline, away from the floor
    reach = np.array([-0.1, 0.0, 0.06]) @ uphill
    assert (incline.vertices @ uphill).max() == pytest.approx(reach + margin, rel=1e-5)  # past it by the margin


def test_a_refused_build_writes_nothing(tmp_path, capsys):
    """An unstable --set dt is refused at the build, before the run folder or its run.log exists."""
    out = tmp_path / "runs" / "drop"
    assert main(DROP + ["--set", "dt=1e-3", "--out", str(out)]) == 2
    _one_error_line(capsys, "dt = 0.001", "--force-dt")
    assert list(tmp_path.iterdir()) == []


def test_a_resumed_series_keeps_only_frames_its_folder_holds(tmp_path):
    q = np.zeros((1, 3))
    first = io.FrameWriter(tmp_path / "a")
    first.write(0.0, q, q, np.ones(1))
    same = io.FrameWriter(tmp_path / "a")
    same.restore(first.particle_entries, first.body_entries)
    assert same.frame_count == 1 and same.write(0.1, q, q, np.ones(1)) == 1
    elsewhere = io.FrameWriter(tmp_path / "b")  # resumed into a new folder: its own series from frame 0
    elsewhere.restore(first.particle_entries, first.body_entries)
    assert elsewhere.frame_count == 0 and elsewhere.write(0.1, q, q, np.ones(1)) == 0
    assert len(io.open_frames(tmp_path / "b")) == 1
