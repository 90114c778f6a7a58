"""Bad input through the user-facing entry point (``warpdem run`` via warpdem.cli.main): every case gives one
clear message naming the field, the value and what is accepted, exit code 2 and no Python traceback, and
writes nothing (every check runs before anything is written).

Configs, parameters, time step and devices go through the drop scene. Meshes, geometry, pairs and capacities go
through ``probe``, a scene defined here and registered for the test only, whose build calls the same library
functions the device scenes call (load_mesh, hopper, tube, set_pair, finalize, Solver)."""

import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.cli import main
from warpdem.geometry import hopper, load_mesh, tube
from warpdem.scenes.params import ParamSet, ParamSpec
from warpdem.scenes.scene import SCENES, Measurement, Scene, Simulation
from warpdem.engine.solver import Solver

PROBE = ParamSet("probe", (
    ParamSpec("mesh_path", "", kind="str", help="a wall mesh to load"),
    ParamSpec("mesh_units", "mm", kind="str", help="its units, handed to load_mesh unchecked"),
    ParamSpec("mesh_closed", False, kind="bool"),
    ParamSpec("hopper_outlet_mm", 0.0, "mm", help="0: no hopper"),
    ParamSpec("tube_wall_mm", 3.0, "mm"),
    ParamSpec("missing_pair", False, kind="bool"),
    ParamSpec("contact_slots", 16, kind="int"),
    ParamSpec("reserve", 0, kind="int"),
))


class ProbeScene(Scene):
    name = "probe"
    params = PROBE
    presets = {"tiny": {}, "small": {}}

    def build(self, worlds, seeds, device=None):
        p = worlds[0]
        if p["mesh_path"]:
            load_mesh(p["mesh_path"], p["mesh_units"], require_closed=p["mesh_closed"], field="mesh_path")
        if p["hopper_outlet_mm"]:
            hopper(0.1, 0.1, 1e-3 * p["hopper_outlet_mm"], 0.02, 0.1)
        tube(0.1, 0.2, 1e-3 * p["tube_wall_mm"])
        b = ModelBuilder()
        b.add_material("fertilizer", poisson_ratio=0.314, density=1580.0, youngs_modulus=9.8e7)
        b.add_material("PA", poisson_ratio=0.34, density=1130.0, shear_modulus=9.7e8)
        b.set_pair("fertilizer", "fertilizer", restitution=0.421, sliding_friction=0.413, rolling_friction=0.181)
        if not p["missing_pair"]:
            b.set_pair("fertilizer", "PA", restitution=0.422, sliding_friction=0.276, rolling_friction=0.156)
        b.add_plane((0, 0, 0), (0, 0, 1), "PA")
        # three spheres in a row, each overlapping the next by 5 % of the radius
        b.add_particles([(0, 0, 2e-3), (3.9e-3, 0, 2e-3), (7.8e-3, 0, 2e-3)], 2e-3, "fertilizer")
        b.reserve(p["reserve"], 2e-3, "fertilizer")
        model, state = b.finalize(device, contact_slots=p["contact_slots"])
        solver = Solver(model, state)
        return Simulation(model, state, solver, list(worlds), list(seeds), duration=200 * solver.dt)

    def measure(self, sim):
        return [{"steps": Measurement(sim.state.step_count)}]


SCENE = ProbeScene()

STL = "solid t\n{}endsolid t\n"
FACET = "facet normal 0 0 0\n outer loop\n{} endloop\nendfacet\n"


def _stl(*triangles):
    return STL.format("".join(FACET.format("".join(f"  vertex {x} {y} {z}\n" for x, y, z in t)) for t in triangles))


TRIANGLE = ((0, 0, 0), (10, 0, 0), (0, 10, 0))
# three triangles on one edge (a fin): non-manifold
FIN = (TRIANGLE, ((0, 0, 0), (10, 0, 0), (0, 0, 10)), ((0, 0, 0), (10, 0, 0), (0, -10, 0)))
TETRA = (((0, 0, 0), (0, 10, 0), (10, 0, 0)), ((0, 0, 0), (10, 0, 0), (0, 0, 10)),
         ((0, 0, 0), (0, 0, 10), (0, 10, 0)), ((10, 0, 0), (0, 10, 0), (0, 0, 10)))

FILES = {
    "unterminated.toml": 'scene = "drop"\npreset = "tiny\n',
    "table.toml": 'scene = "drop"\n[params\ndrop_height_mm = 30\n',
    "duplicate.toml": 'scene = "drop"\nseed = 1\nseed = 2\n',
    "top_key.toml": 'scene = "drop"\npresett = "tiny"\n',
    "param_key.toml": 'scene = "drop"\n[params]\ndrop_hieght_mm = 30\n',
    "pair_prop.toml": 'scene = "drop"\n[pair.fertilizer.PA]\nrestitutoin = 0.4\n',
    "pair_mat.toml": 'scene = "drop"\n[pair.fertiliser.PA]\nrestitution = 0.4\n',
    "pair_e.toml": 'scene = "drop"\n[pair.fertilizer.PA]\nrestitution = 1.2\n',
    "seed_type.toml": 'scene = "drop"\nseed = "one"\n',
    "preset_type.toml": 'scene = "drop"\npreset = 3\n',
    "height_type.toml": 'scene = "drop"\n[params]\ndrop_height_mm = "high"\n',
    "material_type.toml": 'scene = "drop"\n[params]\nmaterial = 5\n',
    "device.toml": 'scene = "drop"\ndevice = "gpu"\n',
    "seed_neg.toml": 'scene = "drop"\nseed = -1\n',
    "no_scene.toml": 'preset = "tiny"\n',
    "bad_scene.toml": 'scene = "dorp"\n',
    "params_table.toml": 'scene = "drop"\nparams = 3\n',
    "empty.stl": "",
    "degenerate.stl": _stl(((0, 0, 0), (10, 0, 0), (20, 0, 0))),
    "fin.stl": _stl(*FIN),
    "open.stl": _stl(TRIANGLE),
    "tetra.stl": _stl(*TETRA),
    "notes.txt": "not a mesh",
}

DROP = ["drop", "--preset", "tiny", "--device", "cpu", "--no-render"]
PROBE_RUN = ["probe", "--preset", "tiny", "--device", "cpu", "--no-render"]

CASES = [
    # -- run files: syntax -------------------------------------------------------------------------------------
    ("toml-unterminated-string", ["{unterminated.toml}"], ["unterminated.toml, line 2", "TOML syntax error"]),
    ("toml-unclosed-table", ["{table.toml}"], ["table.toml, line 2", "TOML syntax error"]),
    ("toml-duplicate-key", ["{duplicate.toml}"], ["duplicate.toml, line 3", "TOML syntax error"]),
    # -- unknown keys with a "did you mean" --------------------------------------------------------------------
    ("toml-unknown-top-key", ["{top_key.toml}"], ["'presett'", "a top-level key", "did you mean 'preset'?"]),
    ("toml-unknown-param", ["{param_key.toml}"], ["'drop_hieght_mm'", "did you mean 'drop_height_mm'?"]),
    ("toml-unknown-pair-property", ["{pair_prop.toml}"], ["'restitutoin'", "a pair property",
                                                           "did you mean 'restitution'?"]),
    ("toml-unknown-material", ["{pair_mat.toml}"], ["'fertiliser'", "did you mean 'fertilizer'?"]),
    ("set-unknown-param", DROP + ["--set", "drop_heigth_mm=30"], ["'drop_heigth_mm'", "did you mean 'drop_height_mm'?"]),
    ("unknown-scene", ["dorp"], ["scene = 'dorp'", "did you mean 'drop'?"]),
    ("toml-unknown-scene", ["{bad_scene.toml}"], ["scene = 'dorp'", "did you mean 'drop'?"]),
    ("unknown-preset", DROP + ["--preset", "tiyn"], ["preset = 'tiyn'", "tiny | small | paper", "did you mean 'tiny'?"]),
    # -- wrong types ---------------------------------------------------------------------------------------------
    ("toml-seed-string", ["{seed_type.toml}"], ["seed = 'one'", "a non-negative integer", "TOML string"]),
    ("toml-preset-integer", ["{preset_type.toml}"], ["preset = 3", "'tiny', 'small', 'paper'"]),
    ("toml-height-string", ["{height_type.toml}"], ["drop_height_mm = 'high'", "a number in [1, 5000] mm"]),
    ("toml-material-integer", ["{material_type.toml}"], ["material = 5", "one of 'fertilizer', 'PA', 'PC', 'PLA'"]),
    ("toml-params-not-table", ["{params_table.toml}"], ["params = 3", "a table [params]"]),
    ("set-not-an-assignment", DROP + ["--set", "drop_height_mm"], ["--set = 'drop_height_mm'", "key=value"]),
    ("set-bad-pair-key", DROP + ["--set", "pair.fertilizer.PA=0.3"], ["pair.fertilizer.PA", "pair.<material a>.<material b>.<property>"]),
    ("set-bool", PROBE_RUN + ["--set", "missing_pair=maybe"], ["missing_pair = 'maybe'", "true or false"]),
    # -- units -------------------------------------------------------------------------------------------------
    ("set-number-with-unit", DROP + ["--set", "drop_height_mm=20mm"], ["'20mm'", "give a plain number", "mm"]),
    ("set-metres-for-mm", DROP + ["--set", "particle_diameter_mm=0.00429"], ["0.00429", "[0.1, 100] mm",
                                                                            "given in metres?"]),
    # -- out-of-range parameters ---------------------------------------------------------------------------------
    ("height-zero", DROP + ["--set", "drop_height_mm=0"], ["drop_height_mm = '0'", "[1, 5000] mm"]),
    ("height-nan", DROP + ["--set", "drop_height_mm=nan"], ["drop_height_mm = 'nan'", "not a finite number"]),
    ("restitution-above-one", DROP + ["--set", "restitution=1.5"], ["restitution = '1.5'", "(0, 1]"]),
    ("restitution-zero", DROP + ["--set", "restitution=0"], ["restitution = '0'", "(0, 1]"]),
    ("friction-negative", DROP + ["--set", "sliding_friction=-0.1"], ["sliding_friction = '-0.1'", "[0, inf)"]),
    ("pair-rolling-negative", DROP + ["--set", "pair.fertilizer.PA.rolling_friction=-1"],
     ["pair.fertilizer.PA.rolling_friction = '-1'", "[0, inf)"]),
    ("toml-pair-e-above-one", ["{pair_e.toml}"], ["pair.fertilizer.PA.restitution = 1.2", "(0, 1]"]),
    ("material-unknown", DROP + ["--set", "material=steel"], ["material = 'steel'", "one of 'fertilizer'"]),
    ("toml-device-name", ["{device.toml}"], ["device = 'gpu'", "'cpu', 'cuda' or 'cuda:N'"]),
    ("toml-seed-negative", ["{seed_neg.toml}"], ["seed = -1", "a non-negative integer"]),
    ("seeds-zero", DROP + ["--seeds", "0"], ["--seeds = 0", "an integer ≥ 1"]),
    # -- time step -----------------------------------------------------------------------------------------------
    ("dt-negative", DROP + ["--set", "dt=-1e-6"], ["dt = '-1e-6'", "(0, inf) s"]),
    ("dt-zero", DROP + ["--set", "dt=0"], ["dt = '0'", "(0, inf) s"]),
    ("dt-too-large", DROP + ["--set", "dt=1e-3"], ["dt = 0.001", "at most", "0.4 T_R", "--force-dt"]),
    # -- devices -------------------------------------------------------------------------------------------------
    ("cuda-without-gpu", DROP + ["--device", "cuda:0"], ["device = 'cuda:0'", "no CUDA device is available"]),
    ("device-unknown", DROP + ["--device", "tpu"], ["device = 'tpu'", "one of: cpu"]),
    # -- run files -----------------------------------------------------------------------------------------------
    ("toml-missing-file", ["{missing.toml}"], ["missing.toml", "not found"]),
    ("toml-no-scene", ["{no_scene.toml}"], ["no_scene.toml: scene", "a scene name"]),
    # -- meshes --------------------------------------------------------------------------------------------------
    ("mesh-missing-file", PROBE_RUN + ["--set", "mesh_path={nowhere.stl}"], ["mesh_path", "nowhere.stl", "an existing mesh file", "file not found"]),
    ("mesh-wrong-suffix", PROBE_RUN + ["--set", "mesh_path={notes.txt}"], ["mesh_path", "notes.txt", "a file ending in .stl, .obj, .ply"]),
    ("mesh-empty", PROBE_RUN + ["--set", "mesh_path={empty.stl}"], ["mesh_path", "empty.stl", "triangle"]),
    ("mesh-degenerate", PROBE_RUN + ["--set", "mesh_path={degenerate.stl}"], ["mesh_path", "1 degenerate (zero-area) triangles, first #0", "triangles of non-zero area"]),
    ("mesh-non-manifold", PROBE_RUN + ["--set", "mesh_path={fin.stl}", "--set", "mesh_closed=true"], ["mesh_path", "1 non-manifold edges", "a closed manifold mesh"]),
    ("mesh-open", PROBE_RUN + ["--set", "mesh_path={open.stl}", "--set", "mesh_closed=true"], ["mesh_path", "3 open edges", "a closed manifold mesh"]),
    ("mesh-unknown-units", PROBE_RUN + ["--set", "mesh_path={tetra.stl}", "--set", "mesh_units=furlong"], ["units = 'furlong'", '"m", "mm", "cm", "in"']),
    # -- impossible geometry -------------------------------------------------------------------------------------
    ("hopper-outlet-wider-than-top", PROBE_RUN + ["--set", "hopper_outlet_mm=150"], ["outlet_size_x = 0.15", "(0, 0.1]"]),
    ("tube-negative-wall", PROBE_RUN + ["--set", "tube_wall_mm=-2"], ["wall_thickness = -0.002", "[0, inf)"]),
    # -- materials and pairs -------------------------------------------------------------------------------------
    ("pair-missing", PROBE_RUN + ["--set", "missing_pair=true"], ["fertilizer", "PA", "pair"]),
    # -- capacities ----------------------------------------------------------------------------------------------
    ("contact-slots-too-many", PROBE_RUN + ["--set", "contact_slots=64"], ["contact_slots = 64", "an integer in [1, 32]"]),
    ("reserve-negative", PROBE_RUN + ["--set", "reserve=-5"], ["reserve.count = -5", "an integer ≥ 0"]),
    ("contact-slots-overflow", PROBE_RUN + ["--set", "contact_slots=1"], ["contact slots overflowed", "contact_slots = 1", "raise them"]),
    # -- output paths and frames: refused before the build -------------------------------------------------------
    ("out-is-a-file", DROP + ["--out", "{notes.txt}"], ["--out", "notes.txt", "exists and is a file, not a folder"]),
    ("out-under-a-file", DROP + ["--out", "{notes.txt}/run"], ["--out", "notes.txt/run", "cannot be made",
                                                               "notes.txt is a file"]),
    ("frames-negative", DROP + ["--frames", "-1"], ["--frames = -1.0", "(0, inf)"]),
    ("frames-zero", DROP + ["--frames", "0"], ["--frames = 0.0", "(0, inf)"]),
    ("checkpoint-every-zero", DROP + ["--checkpoint-every", "0"], ["--checkpoint-every = 0.0", "(0, inf)"]),
]


@pytest.fixture
def probe_scene(monkeypatch):
    monkeypatch.setitem(SCENES, "probe", __name__)


def _expand(items, tmp_path):
    out = []
    for item in items:
        for k in (*FILES, "missing.toml", "nowhere.stl"):
            item = item.replace("{" + k + "}", str(tmp_path / k))
        out.append(item)
    return out


def test_suite_has_at_least_40_cases():
    assert len(CASES) >= 40 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("name,argv,fragments", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_clear_message(name, argv, fragments, tmp_path, capsys, probe_scene):
    for file, text in FILES.items():
        (tmp_path / file).write_text(text)
    args = _expand(argv, tmp_path)
    if args[0].endswith(".toml"):
        args = [args[0], "--device", "cpu", "--no-render"]
    before = sorted(tmp_path.rglob("*"))
    rc = main(["run", *args])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert sorted(tmp_path.rglob("*")) == before, "a refused run wrote files"  # every check before any write
    assert "Traceback" not in err
    message = [line for line in err.splitlines() if line.startswith("warpdem run: error:")]
    assert len(message) == 1, err
    text = err[err.index("warpdem run: error:"):]
    for fragment in fragments:
        assert fragment in text, f"{fragment!r} not in {text!r}"
