"""The builder's public editing API (what effects and tools use instead of its private lists) and the scenes'
typed outputs."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from warpdem.engine.bodies import Kinematics, add_mesh_body
from warpdem.engine.builder import ModelBuilder
from warpdem.engine.clumps import Clump
from warpdem.errors import ParameterError
from warpdem.geometry.primitives import plate


def _builder(worlds=2):
    b = ModelBuilder(worlds)
    b.add_material("g", poisson_ratio=0.3, density=1500.0, youngs_modulus=1e7)
    b.add_material("wall", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e9)
    b.set_pair("g", "g", 0.4, 0.5, 0.1)
    b.set_pair("g", "wall", 0.5, 0.4, 0.1)
    return b


def test_sphere_views_are_per_world_and_write_the_builder():
    b = _builder()
    b.add_particles([(0, 0, 0.01), (0.01, 0, 0.01)], 1e-3, "g", world=0)
    b.add_particles([(0, 0, 0.02)], 2e-3, "g", world=1, velocities=[(1.0, 0, 0)])
    b.reserve(5, 3e-3, "g", world=1)
    v0, v1 = b.spheres(0), b.spheres(1)
    assert v0.index.tolist() == [0, 1] and v1.index.tolist() == [2]
    assert b.spheres(1, active=False).index.tolist() == [3, 4, 5, 6, 7]
    np.testing.assert_allclose(v1.velocity, [[1.0, 0, 0]])
    assert v1.material == ["g"] and len(v0) == 2
    v0.radius = [1.5e-3, 0.5e-3]
    np.testing.assert_allclose(b.spheres(0).radius, [1.5e-3, 0.5e-3])
    with pytest.raises(ParameterError, match="particle.radius"):
        v0.radius = -1.0
    with pytest.raises(ParameterError, match="world"):
        b.spheres(2)
    assert b.particle_material_names(1) == ["g"]


def test_plane_material_and_support():
    b = _builder()
    b.add_plane((0, 0, 0), (0, 0, 1), "g", world=1)
    b.add_plane((0, 0, 0.5), (0, 0, -1), "g", world=1)
    b.add_particle((0, 0, 0.002), 2e-3, "g", world=1)      # resting on the floor
    b.add_particle((0, 0, 0.2), 2e-3, "g", world=1)        # free
    floor, lid = b.world_planes(1)
    assert b.world_planes(0) == [] and floor.normal[2] == 1.0 and lid.point[2] == 0.5
    b.set_plane_material(floor.index, "wall")
    assert b.world_planes(1)[0].material == "wall"
    plane, gap = b.sphere_support(0)
    assert plane.index == floor.index and gap == pytest.approx(0.0, abs=1e-15)
    assert b.sphere_support(1) is None
    with pytest.raises(ParameterError, match="plane"):
        b.set_plane_material(7, "wall")
    assert b.pair("g", "wall", 1).restitution == 0.5


def test_sphere_to_clump_keeps_the_gap_to_its_support():
    """A sphere 0.1 mm above the floor becomes a clump whose lowest member is 0.1 mm above it, whatever its
    orientation; the sphere's slot stays, inactive."""
    b = _builder(1)
    b.add_plane((0, 0, 0), (0, 0, 1), "g")
    r = 2e-3
    b.add_particle((0, 0, r + 1e-4), r, "g", velocity=(0.3, 0, 0))
    c = Clump([(-1e-3, 0, 0), (1e-3, 0, 0)], [1.5e-3, 1.5e-3], density=1500.0)
    tilt = np.array([0.0, math.sin(0.3), 0.0, math.cos(0.3)])  # 34° about y: one member lower
    cid = b.replace_sphere_with_clump(0, c, orientation=tilt)
    model, state = b.finalize("cpu")
    q, radius = state.particle_q.numpy(), model.particle_radius.numpy()
    active = state.particle_active.numpy()
    assert cid == 0 and active.tolist() == [0, 1, 1]
    assert (q[1:, 2] - radius[1:]).min() == pytest.approx(1e-4, abs=1e-7)
    np.testing.assert_allclose(state.particle_qd.numpy()[1:], [[0.3, 0, 0]] * 2, atol=1e-7)
    with pytest.raises(ParameterError, match="active free sphere"):
        b.replace_sphere_with_clump(0, c)


def test_mesh_kinematics_per_world_splits_an_all_world_body():
    b = _builder(3)
    add_mesh_body(b, plate(0.05, 0.05), "wall", name="housing")
    add_mesh_body(b, plate(0.05, 0.05), "wall", world=2, name="flap")
    spin = Kinematics.rotate((0, 0, 0), (0, 0, 1), 1.0)
    b.set_mesh_kinematics("housing", 1, spin)
    housing = [(x.world, x.kinematics.angular_speed) for x in b.mesh_bodies() if x.name == "housing"]
    assert housing == [(0, 0.0), (1, 1.0), (2, 0.0)]
    assert [x.name for x in b.mesh_bodies(2)] == ["housing", "flap"]
    with pytest.raises(ParameterError, match="a body of world 0: housing"):
        b.set_mesh_kinematics("flap", 0, spin)


def test_factories_are_listed_per_world():
    from warpdem.engine.particles import BoxRegion, Factory, paper_size_distribution

    b = _builder()
    sizes = paper_size_distribution()
    f = Factory(BoxRegion((0, 0, 0), (0.05, 0.05, 0.05)), sizes, 1500.0, total_mass=1e-3, world=1)
    slots = b.add_factory(f, 4, 0.5 * sizes.diameter_max, "g")
    assert b.world_factories(1) == [f] and b.world_factories(0) == []
    assert slots.tolist() == b.spheres(1, active=False).index.tolist()


def test_no_scene_effect_or_engine_module_uses_string_keyed_sim_data():
    root = Path(__file__).resolve().parents[1]
    hits = [f"{p.relative_to(root)}:{k + 1}" for folder in ("warpdem", "kernels", "scenes", "calibration", "tests")
            for p in sorted((root / folder).rglob("*.py")) if p.name != "test_builder_editing.py"
            for k, line in enumerate(p.read_text().splitlines()) if re.search(r"\bs(im)?\.data\b", line)]
    assert hits == []


def test_effects_touch_no_builder_private():
    root = Path(__file__).resolve().parents[1] / "calibration" / "gap" / "effects"
    private = re.compile(r"builder\._|\.planes\b|\.bodies\[|stage\.bodies|\b_(radius|material|world|active|body|q|qd|omega)\b")
    hits = [f"{p.name}:{k + 1}" for p in sorted(root.glob("*.py"))
            for k, line in enumerate(p.read_text().splitlines()) if private.search(line)]
    assert hits == []


def test_finalize_hook_edits_before_the_checks_nests_and_is_scoped():
    """A finalize_hook edit runs as finalize's first step (an edit that breaks the model is refused like the
    scene's own), outer block first; it holds only inside its block (undone on error too) and its thread."""
    import threading

    from warpdem.engine.builder import finalize_hook

    calls = []

    def outer(b):
        calls.append("outer")
        b.add_particle((0, 0, 0.05), 1e-3, "g", world=1)

    def inner(b):
        calls.append("inner")

    b = _builder()
    b.add_particle((0, 0, 0.01), 1e-3, "g", world=0)
    with finalize_hook(outer):
        with finalize_hook(inner):
            model, _ = b.finalize("cpu")
        assert calls == ["outer", "inner"] and model.particle_count == 2
    calls.clear()
    seen = []

    def in_thread():
        t = _builder()
        t.add_particle((0, 0, 0.01), 1e-3, "g")
        seen.append(t.finalize("cpu")[0].particle_count)

    with finalize_hook(outer):
        thread = threading.Thread(target=in_thread)
        thread.start()
        thread.join()
    assert seen[-1] == 1 and calls == []  # a thread started inside the block does not inherit the hook
    with pytest.raises(ParameterError, match="particle.radius"):
        with finalize_hook(lambda bb: bb.add_particle((0, 0, 0.1), -1.0, "g")):
            _builder().finalize("cpu")
    fresh = _builder()
    fresh.add_particle((0, 0, 0.01), 1e-3, "g")
    assert fresh.finalize("cpu")[0].particle_count == 1 and calls == []  # no block, no edit (undone on error)
    bad = _builder()
    bad.add_particle((0, 0, 0.01), 1e-3, "g")
    with pytest.raises(ParameterError, match="contact_slots"):
        with finalize_hook(lambda bb: setattr(bb, "min_contact_slots", 99)):
            bad.finalize("cpu")  # an edit is checked like the scene's own


def test_builder_and_contact_model_functions_are_short():
    """No function of the builder or the contact model over 80 lines: finalize reads as its steps."""
    import ast

    root = Path(__file__).resolve().parents[1] / "warpdem" / "engine"
    for name in ("builder.py", "contact_model.py"):
        for node in ast.walk(ast.parse((root / name).read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                assert length <= 80, f"{name}:{node.name} is {length} lines"
