"""Invalid input gives a clear error naming the field, the value and the accepted range."""

import math

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder, resolve_device
from warpdem.errors import CapacityError, ParameterError, SimulationError
from warpdem.engine.materials import Material
from warpdem.engine.solver import Solver


def _builder():
    b = ModelBuilder()
    b.add_material("f", poisson_ratio=0.314, density=1580.0, youngs_modulus=9.8e7)
    b.set_pair("f", "f", restitution=0.421, sliding_friction=0.413, rolling_friction=0.181)
    return b


@pytest.mark.parametrize("kwargs,field,text", [
    (dict(youngs_modulus=0.0), "youngs_modulus", "(0, inf)"),
    (dict(youngs_modulus=-5.0), "youngs_modulus", "(0, inf)"),
    (dict(shear_modulus=-1.0, youngs_modulus=None), "shear_modulus", "(0, inf)"),
    (dict(poisson_ratio=0.5), "poisson_ratio", "[0, 0.5)"),
    (dict(poisson_ratio=-0.1), "poisson_ratio", "[0, 0.5)"),
    (dict(density=0.0), "density", "(0, inf)"),
])
def test_bad_material(kwargs, field, text):
    args = dict(poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    args.update(kwargs)
    with pytest.raises(ParameterError) as err:
        Material("x", **args)
    assert field in str(err.value) and text in str(err.value)


@pytest.mark.parametrize("kwargs,field,text", [
    (dict(restitution=0.0), "restitution", "(0, 1]"),
    (dict(restitution=1.2), "restitution", "(0, 1]"),
    (dict(sliding_friction=-0.1), "sliding_friction", "[0, inf)"),
    (dict(rolling_friction=-0.01), "rolling_friction", "[0, inf)"),
    (dict(restitution=math.nan), "restitution", "(0, 1]"),
])
def test_bad_pair(kwargs, field, text):
    b = _builder()
    args = dict(restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
    args.update(kwargs)
    with pytest.raises(ParameterError) as err:
        b.set_pair("f", "f", **args)
    assert f"pair.f.f.{field}" in str(err.value) and text in str(err.value)


def test_unknown_material():
    b = _builder()
    with pytest.raises(ParameterError, match=r"material = 'steel'.*one of the defined materials \(f\)"):
        b.add_particle((0, 0, 0), 0.001, "steel")


def test_missing_pair():
    b = _builder()
    b.add_material("PA", poisson_ratio=0.34, density=1130.0, shear_modulus=9.7e8)
    b.add_plane((0, 0, 0), (0, 0, 1), "PA")
    b.add_particle((0, 0, 0.01), 0.002, "f")
    with pytest.raises(ParameterError, match=r"pair\.f\.PA"):
        b.finalize("cpu")


def test_bad_radius_and_world():
    b = _builder()
    with pytest.raises(ParameterError, match=r"particle.radius.*> 0"):
        b.add_particle((0, 0, 0), 0.0, "f")
    with pytest.raises(ParameterError, match=r"world = 3.*\[0, 0\]"):
        b.add_particle((0, 0, 0), 0.001, "f", world=3)


def test_time_step_refused_unless_forced():
    b = _builder()
    b.add_particle((0, 0, 0), 0.002, "f")
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    t_r = solver.advice.rayleigh_time
    assert solver.dt == pytest.approx(min(0.2 * t_r, solver.advice.hertz_time / 10))
    with pytest.raises(ParameterError, match=r"dt = .* at most .*0\.4 T_R"):
        Solver(model, state, dt=0.5 * t_r)
    with pytest.raises(ParameterError, match=r"dt = -1"):
        Solver(model, state, dt=-1.0)
    assert Solver(model, state, dt=0.5 * t_r, force_dt=True).dt == 0.5 * t_r


def test_contact_slot_overflow_is_an_error():
    b = _builder()
    rng = np.random.default_rng(0)
    b.add_particles(rng.uniform(-1e-3, 1e-3, (20, 3)), 2e-3, "f")  # a crushed clump: everyone touches everyone
    model, state = b.finalize("cpu", contact_slots=4)
    solver = Solver(model, state, dt=1e-7)
    with pytest.raises(CapacityError, match=r"contact slots overflowed .* contact_slots = 4"):
        solver.step(solver.check_every)


def test_nan_state_is_an_error_naming_particle_and_world():
    b = _builder()
    b.add_particle((0, 0, 0), 0.002, "f")
    b.add_particle((0.1, 0, 0), 0.002, "f", velocity=(math.nan, 0, 0))
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    with pytest.raises(SimulationError, match=r"particle 1 of world 0 .*non-finite"):
        solver.step(solver.check_every)


def test_cuda_without_a_gpu_is_a_clear_error():
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ParameterError, match=r"device = 'cuda:0'.*no CUDA device"):
        resolve_device("cuda:0")


def test_bad_slots_and_rolling_model():
    b = _builder()
    b.add_particle((0, 0, 0), 0.002, "f")
    with pytest.raises(ParameterError, match=r"rolling_model = 'typeB'"):
        b.finalize("cpu", rolling_model="typeB")
    with pytest.raises(ParameterError, match=r"contact_slots = 0.*\[1, 32\]"):
        b.finalize("cpu", contact_slots=0)
