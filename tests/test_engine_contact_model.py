"""The contact model: the host class (damping mapping, contact time, time-step advice, bad input), the per-world
pair tables as the kernels read them, the layout rules of the contact kernels, and CUDA code generation."""

import ast
import enum
import math
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.contact_model import NORMAL_LAW_HOST, ROLLING_MODELS, ContactModel, hertz_damping_ratio, law_names
from warpdem.errors import ParameterError
from warpdem.kernels.contact_law import (LAWS, ROLLING_REACTIONS, CohesionLaw, NormalLaw, RollingLaw, TangentialLaw,
                                        check_registry)
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver

GLASS = Material("glass", poisson_ratio=0.2, density=2800.0, youngs_modulus=4.8e10)
KERNELS = Path(__file__).resolve().parents[1] / "kernels"
CONTACT_KERNELS = ("particle_contacts.py", "plane_contacts.py", "mesh_contacts.py")


def test_linear_damping_inverts_the_oscillator_restitution():
    """ζ(e) of the linear law is the exact inverse of e = exp(−ζπ / sqrt(1 − ζ²)) of a damped oscillator."""
    linear = ContactModel(normal="linear", normal_stiffness=1e5)
    for e in (0.05, 0.3, 0.7, 0.99):
        zeta = linear.damping(e)
        assert math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta)) == pytest.approx(e, rel=1e-12)
    assert linear.damping(1.0) == 0.0


def test_hertz_damping_is_the_clamped_law_mapping():
    """Hertz: |β| solves the clamped impact (the normal force never pulls: max(0, Fn)): EDEM's
    ln e / sqrt(ln² e + π²) near e = 1, twice as large at e = 0.1 (the clamp drops the attractive tail, so more
    damping is needed)."""
    hertz = ContactModel()
    assert hertz.damping(0.5) == hertz_damping_ratio(0.5)
    assert hertz.damping(1.0) == 0.0

    def edem(e):
        return abs(math.log(e)) / math.sqrt(math.log(e) ** 2 + math.pi**2)

    assert hertz.damping(0.99) == pytest.approx(edem(0.99), rel=0.01)
    assert hertz.damping(0.1) > 2.0 * edem(0.1)


def test_contact_time_of_each_law():
    """Linear: t_c = π sqrt(m*/k), whatever the speed; Hertz: 2.868 (m*² / (R* E*² v))^(1/5) (Johnson 1985)."""
    linear = ContactModel(normal="linear", normal_stiffness=2e5)
    assert linear.contact_time(0.01, 0.02, 1e9, 1.0) == pytest.approx(math.pi * math.sqrt(0.02 / 2e5))
    assert linear.contact_time(0.01, 0.02, 1e9, 9.0) == linear.contact_time(0.01, 0.02, 1e9, 1.0)
    hertz = ContactModel()
    t1, t32 = hertz.contact_time(0.01, 0.02, 1e9, 1.0), hertz.contact_time(0.01, 0.02, 1e9, 32.0)
    assert t1 == pytest.approx(2.868 * (0.02**2 / (0.01 * 1e18)) ** 0.2)
    assert t32 == pytest.approx(t1 / 2.0)  # v^(−1/5)


def _pair_on_plane(contact_model, world_count=1, restitution=(0.5,)):
    b = ModelBuilder(world_count)
    b.add_material(GLASS)
    b.gravity = (0.0, 0.0, 0.0)
    for w in range(world_count):
        b.set_pair("glass", "glass", restitution=restitution[w], sliding_friction=0.0, rolling_friction=0.0, world=w)
        b.add_plane((0, 0, 0), (0, 0, 1), "glass", world=w)
        b.add_particle((0, 0, 0.01 + 1e-6), 0.01, "glass", velocity=(0, 0, -1.0), world=w)
        b.add_particle((0.05, 0, 0.02), 0.005, "glass", world=w)
    return b.finalize("cpu", contact_model=contact_model)


def test_advice_follows_the_contact_model():
    """dt advice = min(0.2 T_R, t_c/10) with the law's own contact time: the linear law's t_c = π sqrt(m*/k) of
    two of the smallest spheres (m* = m/2, shorter than against a wall), Hertz's from E*."""
    k = 2e5
    model, state = _pair_on_plane(ContactModel(normal="linear", normal_stiffness=k))
    advice = Solver(model, state).advice
    m_small = GLASS.density * 4 / 3 * math.pi * 0.005**3
    assert advice.contact_time == pytest.approx(math.pi * math.sqrt(m_small / 2 / k), rel=1e-6)
    t_r = math.pi * 0.005 * math.sqrt(GLASS.density / GLASS.G) / (0.1631 * GLASS.poisson_ratio + 0.8766)
    assert advice.rayleigh_time == pytest.approx(t_r, rel=1e-6)
    assert advice.default_dt == pytest.approx(min(0.2 * t_r, 0.1 * advice.contact_time))
    hertz_model, hertz_state = _pair_on_plane(ContactModel())
    hertz = Solver(hertz_model, hertz_state).advice
    e_star = ContactModel.effective_youngs_modulus(GLASS, GLASS)
    assert hertz.contact_time == pytest.approx(ContactModel().contact_time(0.0025, m_small / 2, e_star, 5.0), rel=1e-6)
    # a radius given (reserved slots carry the largest one): the advice is for that particle
    r = model.contact.advise(model, radius=0.0025)
    assert r.rayleigh_time == pytest.approx(t_r / 2, rel=1e-6)


def test_per_world_pair_tables_reach_the_law():
    """Two worlds with their own restitution under the linear law: each world's sphere rebounds from its plane
    with its own e = exp(−ζπ / sqrt(1 − ζ²)) (the pair parameters are read at [world, a, b])."""
    model, state = _pair_on_plane(ContactModel(normal="linear", normal_stiffness=2e5, rolling="none"), 2, (0.3, 0.8))
    solver = Solver(model, state, dt=2e-6)
    solver.step(1500)
    v = state.particle_qd.numpy()
    np.testing.assert_allclose(v[[0, 2], 2], [0.3, 0.8], rtol=5e-3)


def test_bad_contact_model_is_refused_by_name():
    with pytest.raises(ParameterError, match="contact_model.normal_stiffness"):
        ContactModel(normal="linear")
    with pytest.raises(ParameterError, match="contact_model.normal_stiffness"):
        ContactModel(normal="linear", normal_stiffness=-1.0)
    with pytest.raises(ParameterError, match="contact_model.normal_stiffness"):
        ContactModel(normal_stiffness=1e5)  # Hertz takes its stiffness from E*
    with pytest.raises(ParameterError, match="contact_model.normal.*'hertz', 'linear'"):
        ContactModel(normal="hooke")
    with pytest.raises(ParameterError, match="rolling_model"):
        ContactModel(rolling="type-c")
    with pytest.raises(ParameterError, match="rolling_damping"):
        ContactModel(rolling_damping=-0.1)
    b = ModelBuilder(1)
    b.add_material(GLASS)
    b.set_pair("glass", "glass", restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
    b.add_particle((0, 0, 0), 0.01, "glass")
    with pytest.raises(ParameterError, match="rolling_model"):
        b.finalize("cpu", rolling_model="standard", contact_model=ContactModel())


def test_selectors_are_defined_once_with_their_defaults():
    assert ContactModel().tangential == TangentialLaw.MINDLIN
    assert ContactModel(normal="linear", normal_stiffness=1.0).tangential == TangentialLaw.LINEAR
    assert ContactModel(normal=NormalLaw.LINEAR, normal_stiffness=1.0, tangential="mindlin").tangential == 0
    model, _ = _pair_on_plane(ContactModel())
    model.rolling_model = "standard"  # the short form sets the contact model's rolling law
    assert model.contact.rolling == RollingLaw.STANDARD and model.rolling_model == "standard"


def _law_model(normal=NormalLaw.HERTZ, **kwargs) -> ContactModel:
    """A contact model with ``normal``, given the stiffness k_n = 2e5 N/m when that law takes one."""
    k = 2e5 if NORMAL_LAW_HOST[normal].takes_stiffness else None
    return ContactModel(normal=normal, normal_stiffness=k, rolling="none", **kwargs)


def _plane_impact(contact_model, restitution, velocity=(0.0, 0.0, -1.0), radius=0.01):
    """One glass sphere–plane impact at dt = t_c / 400 of the law's own contact time: (duration [s], velocity and
    spin after it, t_c)."""
    from warpdem.tools.verify import _impact, _sphere_on_plane

    model, state = _sphere_on_plane(GLASS, GLASS, radius, velocity, (0, 0, 0), restitution, 0.3, device="cpu",
                                    contact_model=contact_model)
    m = float(model.particle_mass.numpy()[0])
    e_star = ContactModel.effective_youngs_modulus(GLASS, GLASS)
    t_c = contact_model.contact_time(radius, m, e_star, abs(velocity[2]))
    solver = Solver(model, state, dt=t_c / 400, force_dt=True)
    _, _, duration = _impact(solver, lambda: radius - float(state.particle_q.numpy()[0, 2]), 40000)
    return duration, state.particle_qd.numpy()[0], state.particle_omega.numpy()[0], t_c


@pytest.mark.parametrize("law", list(NormalLaw))
def test_every_normal_law_keeps_its_contact_time_and_restitution(law):
    """Under each normal law an elastic impact lasts the law's ``contact_time`` (the time-step advice rests on
    it), and with the damping its ``NORMAL_LAW_HOST`` entry maps e = 0.5 to, the sphere rebounds at 0.5 v."""
    duration, _, _, t_c = _plane_impact(_law_model(law), 1.0)
    assert duration == pytest.approx(t_c, rel=0.01)
    _, v, _, _ = _plane_impact(_law_model(law), 0.5)
    assert v[2] == pytest.approx(0.5, rel=0.01)


@pytest.mark.parametrize("law", list(TangentialLaw))
def test_every_tangential_law_slides_at_the_coulomb_limit(law):
    """An oblique impact that slides throughout (v_t / v_n = 3 > 7/2 μ (1 + e)) gets the Coulomb impulse
    μ (1 + e) m v_n whatever the tangential spring: rebound spin 5 μ (1 + e) v_n / (2 R), tangential speed
    v_t − μ (1 + e) v_n (Chung & Ooi 2011, test 4)."""
    r, v_n, e, mu = 0.01, 1.0, 0.5, 0.3
    _, v, w, _ = _plane_impact(_law_model(tangential=law), e, (3.0 * v_n, 0.0, -v_n), r)
    assert w[1] == pytest.approx(5 * mu * (1 + e) * v_n / (2 * r), rel=0.02)
    assert v[0] == pytest.approx(3.0 * v_n - mu * (1 + e) * v_n, rel=0.02)


def test_law_tests_run_over_the_enums():
    """The law tests above take their cases from the enums, not from lists of names."""
    for test, kind in ((test_every_normal_law_keeps_its_contact_time_and_restitution, NormalLaw),
                       (test_every_tangential_law_slides_at_the_coulomb_limit, TangentialLaw)):
        (mark,) = [m for m in test.pytestmark if m.name == "parametrize"]
        assert list(mark.args[1]) == list(kind), test.__name__


def test_law_registry_enums_host_and_choices_agree():
    """One registry: every member of every law enum has its device adapter (LAWS), a rolling law its reaction,
    a normal law its host side; the names users give are the enum's, and the scenes offer exactly those."""
    from warpdem.scenes.scene import SCENES, get_scene

    assert set(LAWS) == {NormalLaw, TangentialLaw, RollingLaw, CohesionLaw}
    for kind, table in LAWS.items():
        assert list(table) == list(kind), kind.__name__
    assert list(ROLLING_REACTIONS) == list(RollingLaw) and list(NORMAL_LAW_HOST) == list(NormalLaw)
    assert ROLLING_MODELS == law_names(RollingLaw) == ("none", "standard", "epsd")
    offering = [name for name in SCENES if "rolling_model" in get_scene(name).params]
    assert offering  # every scene that lets the user choose a rolling law offers exactly the enum's
    for name in offering:
        assert get_scene(name).params.specs["rolling_model"].choices == ROLLING_MODELS
    for name in ROLLING_MODELS:
        assert ContactModel(rolling=name).rolling.name.lower() == name


def test_a_law_without_its_entries_stops_the_import():
    """A new enum member without an adapter (or reaction, host side, closed-form case) is refused by name, as
    the modules do on import for every table of the registry."""
    extended = enum.IntEnum("RollingLaw", {**{m.name: int(m) for m in RollingLaw}, "SPRING": len(RollingLaw)})
    table = {extended[m.name]: LAWS[RollingLaw][m] for m in RollingLaw}
    with pytest.raises(TypeError, match="no entry for SPRING"):
        check_registry(extended, table, "the law adapters")
    with pytest.raises(TypeError, match="not a member"):
        check_registry(RollingLaw, {**LAWS[RollingLaw], "spring": None}, "the law adapters")
    check_registry(RollingLaw, LAWS[RollingLaw], "the law adapters")


def _kernel_defs():
    for name in CONTACT_KERNELS + ("contact_law.py", "contact_slots.py"):
        tree = ast.parse((KERNELS / name).read_text())
        for node in tree.body:
            if isinstance(node, ast.FunctionDef):
                yield name, node


def test_contact_kernels_are_short_and_take_grouped_parameters():
    """No kernel function over 120 lines; no kernel with more than 20 parameters (grouped in Warp structs)."""
    for name, fn in _kernel_defs():
        assert fn.end_lineno - fn.lineno + 1 <= 120, f"{name}:{fn.name} is {fn.end_lineno - fn.lineno + 1} lines"
        if any(getattr(d, "attr", None) == "kernel" for d in fn.decorator_list):
            assert len(fn.args.args) <= 20, f"{name}:{fn.name} takes {len(fn.args.args)} parameters"


def test_parameter_blocks_use_one_set_of_headings():
    allowed = ("# Model", "# State in", "# State out", "# Contacts in/out")
    for name in CONTACT_KERNELS:
        lines = (KERNELS / name).read_text().splitlines()
        for _, fn in [d for d in _kernel_defs() if d[0] == name]:
            if not any(getattr(d, "attr", None) == "kernel" for d in fn.decorator_list):
                continue
            header = lines[fn.lineno - 1:fn.args.args[-1].end_lineno]
            headings = [s.strip() for s in header if s.strip().startswith("#")]
            assert headings and all(h.startswith(allowed) for h in headings), (name, fn.name, headings)


@pytest.mark.skipif(90 not in wp.get_cuda_supported_archs(), reason="this Warp has no NVRTC for sm_90")
def test_contact_kernels_generate_cuda_code(tmp_path):
    """The structs and funcs of the contact model, and every other stage's kernels with their structs, compile for
    CUDA (sm_90 PTX through NVRTC; no GPU needed)."""
    from warpdem.kernels import (clump_dynamics, drag, insertion, kinematics, mesh_contacts, particle_contacts,
                                 plane_contacts, sensors, shaft_ripple, watchdog)

    for module in (particle_contacts, plane_contacts, mesh_contacts, kinematics, watchdog, clump_dynamics, drag,
                   shaft_ripple, insertion, sensors):
        paths = wp.compile_aot_module(module, arch=90, use_ptx=True, module_dir=tmp_path)
        assert paths and all(Path(p).stat().st_size > 0 for p in paths)


def test_a_contact_law_costs_the_files_the_readme_names():
    """The README's Architecture row for a contact law names the files a new law touches, and no other module
    names a law member (a branch on a law elsewhere would be a file the row does not count)."""
    import re

    root = KERNELS.parent
    row = next(line for line in (root / "README.md").read_text().splitlines() if line.startswith("| a contact law"))
    named = set(re.findall(r"`((?:kernels|warpdem)/[\w/<>.]+\.py)`", row))
    touched = {"kernels/contact_law.py", "warpdem/engine/contact_model.py", "warpdem/tools/verify.py"}
    assert named == touched | {"kernels/<kind>_<name>.py"}
    assert all((root / path).is_file() for path in touched)
    member = re.compile(r"\b(?:NormalLaw|TangentialLaw|RollingLaw|CohesionLaw)\.[A-Z]")
    naming = {str(path.relative_to(root)) for folder in ("warpdem", "kernels", "scenes", "calibration")
              for path in (root / folder).rglob("*.py") if member.search(path.read_text())}
    assert naming <= touched, naming - touched
