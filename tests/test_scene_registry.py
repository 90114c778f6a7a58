"""Every registered scene against its own declarations, and every effect against the mechanisms: the checks a new
scene (its module and its line in SCENES) or a new effect (its module) passes with no other file edited.

Parametrised over the registries (:data:`warpdem.scenes.scene.SCENES`, :data:`warpdem.calibration.gap.effects.
EFFECTS`, :data:`warpdem.scenes.diagnosis.MECHANISMS`), never over lists of names; the cheap checks read the
declarations, the others build each scene at ``tiny`` (and run one world of it to its end)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpdem.calibration.gap.effects import EFFECTS, effects_for_scene
from warpdem.calibration.gap.observables import declaration, declared_scenes, scene_observables
from warpdem.calibration.gap.parameters import catalogue, offered_hypotheses
from warpdem.calibration.gap.selftest import cases
from warpdem.scenes.diagnosis import MECHANISMS, PATH_STAGES
from warpdem.scenes.params import scene_params
from warpdem.scenes.run import advance
from warpdem.scenes.scene import PRESETS, SCENES, get_scene

ROOT = Path(__file__).resolve().parents[1]
DECLARED = declared_scenes()
SELFTESTS = [name for name in DECLARED if declaration(name).selftest is not None]


@pytest.mark.parametrize("name", list(SCENES))
def test_a_registered_scene_is_its_module_object_under_its_own_name(name):
    scene = get_scene(name)
    assert scene.name == name and scene.params.scene == name and scene_params(name) is scene.params
    assert set(PRESETS) <= set(scene.presets)
    for preset in PRESETS:
        scene.resolve({}, preset=preset)  # every preset's overrides are parameters of the scene, in range


@pytest.mark.parametrize("name", DECLARED)
def test_the_declaration_agrees_with_the_scene_parameters(name):
    d = declaration(name)
    assert d.problems(get_scene(name).params) == []
    assert all(o.stage in (None, *PATH_STAGES) for o in d.observables)


@pytest.mark.parametrize("name", DECLARED)
def test_its_hypotheses_and_effects_are_offered_at_its_selftest_conditions(name):
    """The re-fits, shared factors and set-up values the scene declares come out as candidates named by the
    keys ``--set`` takes, each with observables of the scene; the effects it supports need only its mechanisms."""
    scene, d = get_scene(name), declaration(name)
    case = d.selftest
    conditions = case.at_preset("tiny").conditions if case else [{}]
    offered = offered_hypotheses(scene, "tiny", conditions, {"dt": case.dt} if case and case.dt else None)
    observables = set(scene_observables(name))
    for key, cand in offered.items():
        assert set(cand.observables) <= observables, key
        base = key.split(".")[0]
        if base == "pair":
            scene.resolve({key: cand.value}, preset="tiny")  # a re-fit is the scene's own parameter
        assert base in ("pair", "stiffness_scale", "shared", "setup"), key
    assert ("stiffness_scale" in offered) == (d.contacts.stiffness is not None)
    for effect in effects_for_scene(name):
        assert set(EFFECTS[effect].needs) <= d.mechanisms


@pytest.mark.parametrize("name", SELFTESTS)
def test_the_selftest_case_names_candidates_the_scene_offers(name):
    case = cases()[name]
    assert case.scene == name and cases()[name] is case  # filled in once, the same object after
    scene = get_scene(name)
    offered = effects_for_scene(name)
    assert set(case.effects) <= set(offered) and set(case.excluded) <= set(offered) - set(case.effects)
    for preset in PRESETS:
        cfg = case.at_preset(preset)
        overrides = {"dt": cfg.dt} if cfg.dt else None
        cat = catalogue(scene, preset, cfg.conditions, cfg.effects, cfg.parameters, overrides)
        hidden = catalogue(scene, preset, cfg.conditions, [], cfg.hidden_parameters + cfg.hidden_setup, overrides)
        assert set(cfg.effects) <= set(cat) and set(hidden) == set(cfg.hidden_parameters + cfg.hidden_setup)


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_an_effect_needs_declared_mechanisms_only(name):
    effect = EFFECTS[name]
    assert set(effect.needs) <= set(MECHANISMS), effect.needs
    assert effect.scenes == tuple(s for s in SCENES if effect.supports(s))
    assert not effect.supports("no such scene")


@pytest.mark.parametrize("name", DECLARED)
def test_the_mechanisms_it_declares_are_in_what_it_publishes(name):
    scene = get_scene(name)
    sim = scene.build([scene.resolve({}, preset="tiny")], [0], "cpu")
    for m in declaration(name).mechanisms:
        check = MECHANISMS[m].published
        assert check is None or check(sim.outputs), f"scene {name!r} declares {m!r} but its outputs lack it"


@pytest.mark.parametrize("name", DECLARED)
def test_it_reports_every_observable_it_declares_in_its_unit(name):
    """The declaration cannot drift from ``measure``: each observable is a result of the scene (or derived from
    its results), in the declared unit, a vector of the declared length; the headline results are results too.
    One world at tiny, run to its end."""
    from warpdem.calibration.gap.observables import derived, same_unit

    scene = get_scene(name)
    sim = scene.build([scene.resolve({}, preset="tiny")], [0], "cpu")
    advance(sim)
    params, result = sim.worlds[0], scene.measure(sim)[0]
    result = {**result, **derived(name, params, result)}
    for o in declaration(name).observables:
        if (o.derive is not None or o.only_with) and o.name not in result:
            continue  # a derived result the run is too short for (flow harmonics need 4 periods), or a gate's
        assert o.name in result, f"scene {name!r} declares {o.name!r} but does not report it"
        m = result[o.name]
        assert same_unit(m.unit, o.unit), (o.name, m.unit, o.unit)
        if o.count is None:
            assert np.ndim(m.value) == 0, o.name
        else:
            n = o.count if isinstance(o.count, int) else int(params[o.count])
            assert (len(m.value) <= n) if o.derive is not None else (len(m.value) == n), o.name
    assert set(scene.headline) <= set(result), "a headline result the scene does not report"


# --- a new scene: a copy of the drop test under another name -------------------------------------------------

COPY = "drop_copy"
REGISTER = f"""
import sys
sys.path.insert(0, sys.argv[1])
from warpdem.scenes.scene import SCENES
SCENES[{COPY!r}] = {COPY!r}  # the one registration line: scenes/scene.py's SCENES gets it
"""


def _copy_of_drop(folder) -> None:
    """scenes/drop.py renamed: its NAME, the one place its name is written (the scene and its parameters)."""
    from warpdem.scenes import drop

    source = Path(drop.__file__).read_text()
    assert source.count(f'NAME = "{drop.NAME}"') == 1
    (folder / f"{COPY}.py").write_text(source.replace(f'NAME = "{drop.NAME}"', f'NAME = "{COPY}"'))


def _python(folder, code: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", REGISTER + code, str(folder)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_a_scene_copied_from_the_drop_test_passes_the_registry_checks(tmp_path):
    """The copy is its module and one registration line: every check of this file and the effect library's
    build test pick it up by the registry (the parametrised ids name it), and they pass."""
    _copy_of_drop(tmp_path)
    run = _python(tmp_path, "import pytest\nsys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', '-k', "
                  f"{COPY!r}, 'tests/test_scene_registry.py', 'tests/test_gap_effects_scenes.py']))", 600)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-4000:]
    passed = int(re.search(r"(\d+) passed", out).group(1))
    assert passed >= 7, out[-2000:]  # 6 checks here, the effect library's build test


@pytest.mark.slow
def test_a_scene_copied_from_the_drop_test_runs_its_selftest(tmp_path):
    """``warpdem gap selftest --scene drop_copy --preset tiny``: the copy's declared case, diagnosed blind, meets
    the targets as the drop test's does (tiny, CPU: about 4 min on 2 busy cores)."""
    _copy_of_drop(tmp_path)
    out = tmp_path / "selftest.json"
    run = _python(tmp_path, "from warpdem.cli import main\nsys.exit(main(['gap', 'selftest', '--scene', "
                  f"{COPY!r}, '--preset', 'tiny', '--device', 'cpu', '--json', {str(out)!r}]))", 1800)
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    result = json.loads(out.read_text())
    assert result["scene"] == COPY and len([c for c in result["cases"] if c["label"] == "null"]) >= 20
    assert all(t["met"] for t in result["targets"].values() if t["measured"] is not None)


def test_the_gap_diagnosis_names_no_scene():
    """calibration/gap reads every scene's declaration: no string in its code is a scene's name (docstrings and
    comments aside), so a scene is never a row of a table there."""
    import ast

    names = set(SCENES)
    found = []
    for path in sorted((ROOT / "calibration" / "gap").rglob("*.py")):
        tree = ast.parse(path.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef)) and n.body
                and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        found += [f"{path.relative_to(ROOT)}:{n.lineno} {n.value!r}" for n in ast.walk(tree)
                  if isinstance(n, ast.Constant) and n.value in names and id(n) not in docs]
    assert not found, found
