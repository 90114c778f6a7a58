"""The import paths that code written before the split of scenes/base.py and io/frames.py used keep working: the
old modules re-export every name they held, as the same objects as in their new homes, and the public
``warpdem.run_scene`` still takes the run options as keywords."""

import importlib

import pytest

import warpdem
from warpdem.io import frames
from warpdem.scenes import base, run

BASE_NAMES = ("Measurement", "Scene", "SceneOutputs", "Simulation", "SCENES", "get_scene", "PRESETS", "advance",
              "run_scene", "WallLimitReached", "Interrupted", "StopRequest", "wall_deadline", "resume_message",
              "Progress", "BAR_FORMAT", "DEFAULT_FRAME_COUNT", "RUN_LOG", "write_frame", "plane_bodies",
              "PLANE_MARGIN_RADII", "device_name", "effective_params", "run_summary", "world_granules",
              "world_lowest_point", "Granules", "check_shared", "softened_fertilizer")
FRAMES_NAMES = ("PARTICLES_PREFIX", "BODIES_PREFIX", "FRAMES_DIR", "RENDERS_DIR", "ENCODINGS", "MIN_FREE_BYTES",
                "check_output_dir", "check_output_file", "RUN_FOLDERS", "clear_previous_run", "fallback_path",
                "write_text_safely", "RunLog", "write_vtp", "write_particles_vtp", "BodyMesh", "write_bodies_vtp",
                "write_pvd", "FrameWriter", "PolyData", "read_vtp", "read_pvd", "Frames", "open_frames",
                "PARAVIEW_SCRIPT", "series_top_speed", "write_frame_npz", "read_frame_npz", "write_csv",
                "read_csv")


@pytest.mark.parametrize("module, names", [(base, BASE_NAMES), (frames, FRAMES_NAMES)])
def test_old_module_still_offers_its_names(module, names):
    missing = [n for n in names if not hasattr(module, n)]
    assert not missing, f"{module.__name__} no longer offers {missing}"
    assert set(names) - {"run_scene"} <= set(module.__all__)


def test_re_exports_are_the_objects_of_their_homes():
    for name in base.__all__:
        obj = getattr(base, name)
        home = getattr(obj, "__module__", None)
        if name == "run_scene":  # the public keyword form, warpdem.run_scene
            assert obj is warpdem.run_scene
        elif home and home.startswith("warpdem.") and callable(obj):
            assert getattr(importlib.import_module(home), name) is obj, name


def test_public_run_scene_takes_the_options_as_keywords(monkeypatch):
    seen = {}
    monkeypatch.setattr(run, "run_scene", lambda scene, worlds, seeds, device, options: seen.update(
        options=options) or [])
    warpdem.run_scene(None, [], out="folder", preset="tiny", frame_interval=0.1)
    assert seen["options"] == run.RunOptions(out="folder", preset="tiny", frame_interval=0.1)
    with pytest.raises(TypeError):
        warpdem.run_scene(None, [], frames=0.1)  # not a field of RunOptions
