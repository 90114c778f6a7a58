"""Contact-slot layout (Model.contact_slot_major): slot-major, CUDA's default, gives the same trajectories as
particle-major, the CPU's, on a settling bed with planes, rolling history and a newly activated particle; the
host views (contact_slot_table) agree; a checkpoint taken in one layout restores into the other."""

import types

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.checkpoint import restore, snapshot, write_checkpoint
from warpdem.errors import ParameterError
from warpdem.engine.insertion import activate_particles
from warpdem.engine.solver import Solver


def _bed(layout, newton3):
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 4.4e-3
    rng = np.random.default_rng(7)
    b = ModelBuilder(2)
    b.add_material("f", poisson_ratio=0.314, density=1580.0, youngs_modulus=9.8e7)
    b.add_box((-0.004, -0.004, 0.0), (0.02, 0.02, 0.06), "f")
    for w in range(2):
        b.set_pair("f", "f", restitution=0.4 + 0.2 * w, sliding_friction=0.4, rolling_friction=0.15, world=w)
        b.add_particles(g + rng.uniform(-3e-4, 3e-4, g.shape) + [0.0, 0.0, 3e-3], 2.145e-3, "f", world=w)
    reserved = b.reserve(1, 2.145e-3, "f", world=1)
    model, state = b.finalize("cpu", contact_layout=layout)
    solver = Solver(model, state, dt=5e-6, newton3=newton3)
    solver.reserved = reserved
    return model, state, solver


@pytest.mark.parametrize("newton3", [True, False])
def test_slot_major_equals_particle_major(newton3):
    runs = {}
    for layout in ("particle-major", "slot-major"):
        model, state, solver = _bed(layout, newton3)
        assert model.contact_slot_major == (layout == "slot-major")
        solver.step(750)
        activate_particles(model, state, solver.reserved, [[0.008, 0.008, 0.021]], [0.0, 0.0, -0.5], 2.145e-3,
                           1580.0)
        solver.step(750)
        partner = model.contact_slot_table(state.contact_partner.numpy())
        spring = model.contact_slot_table(state.contact_tangential_spring.numpy())
        runs[layout] = (state.particle_q.numpy().copy(), state.particle_omega.numpy().copy(), partner, spring)
    a, b = runs["particle-major"], runs["slot-major"]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    np.testing.assert_array_equal(a[3], b[3])
    assert (a[2] >= 0).sum() > 50 and np.abs(a[3]).max() > 0  # contacts with history were there to compare


def test_table_round_trip_and_bad_layout():
    model, state, _ = _bed("slot-major", True)
    values = np.arange(model.particle_count * model.contact_slot_count, dtype=np.int32)
    table = model.contact_slot_table(values)
    assert table.shape == (model.particle_count, model.contact_slot_count)
    assert table[1, 0] == 1 and table[0, 1] == model.particle_count  # slot-major: slot s of i at s·n + i
    np.testing.assert_array_equal(model.contact_slot_values(table), values)
    with pytest.raises(ParameterError, match="contact_layout"):
        ModelBuilder(1).finalize("cpu", contact_layout="by-row")


def test_checkpoint_moves_between_layouts(tmp_path):
    model_a, state_a, solver_a = _bed("slot-major", True)
    solver_a.step(1000)
    sim_a = types.SimpleNamespace(model=model_a, state=state_a, solver=solver_a, outputs=None)
    path = write_checkpoint(tmp_path / "ck.npz", snapshot(sim_a))
    model_b, state_b, solver_b = _bed("particle-major", True)
    sim_b = types.SimpleNamespace(model=model_b, state=state_b, solver=solver_b, outputs=None)
    restore(sim_b, path)
    np.testing.assert_array_equal(model_a.contact_slot_table(state_a.contact_partner.numpy()),
                                  model_b.contact_slot_table(state_b.contact_partner.numpy()))
    solver_a.step(500)
    solver_b.step(500)
    np.testing.assert_array_equal(state_a.particle_q.numpy(), state_b.particle_q.numpy())


def test_cpu_threads_split_the_particles_deterministically():
    """threads=3 runs the particle stages in three index ranges at once (the cuts fall inside the worlds, so
    pairs cross ranges): the same trajectories as one thread to float rounding over a short run (before a dense
    bed's chaos amplifies rounding), and bit-identical between two runs (no race, nothing depends on timing)."""
    runs = []
    for threads in (1, 3, 3):
        model, state, _ = _bed("particle-major", True)
        solver = Solver(model, state, dt=5e-6, threads=threads)
        assert len(solver._ranges) == threads
        solver.step(800)
        runs.append((state.particle_q.numpy().copy(), state.particle_omega.numpy().copy()))
        partner = model.contact_slot_table(state.contact_partner.numpy())
        cuts = [r[0] for r in solver._ranges[1:]]
        side = np.searchsorted(cuts, np.arange(model.particle_count), side="right")
        i, s = np.nonzero(partner >= 0)
        if threads > 1:
            assert np.any(side[i] != side[partner[i, s]])  # some pairs cross ranges
    np.testing.assert_allclose(runs[1][0], runs[0][0], rtol=0, atol=2e-6)  # < 0.1 % of the radius
    np.testing.assert_allclose(runs[1][1], runs[0][1], rtol=1e-3, atol=2e-2)  # spins reach 200 rad/s
    np.testing.assert_array_equal(runs[1][0], runs[2][0])
    np.testing.assert_array_equal(runs[1][1], runs[2][1])
    with pytest.raises(ParameterError, match="threads"):
        Solver(model, state, dt=5e-6, threads=0)
