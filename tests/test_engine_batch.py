"""Batch equals separate: worlds with different pair parameters that overlap in space give the same
trajectories as separate runs (what lets a DOE table of n rows run as one simulation of n worlds)."""

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.solver import Solver

PAIRS = [(0.3, 0.2, 0.05), (0.5, 0.4, 0.1), (0.7, 0.6, 0.2), (0.9, 0.1, 0.0)]


def _positions():
    g = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 4.6e-3
    rng = np.random.default_rng(3)
    return g + rng.uniform(-2e-4, 2e-4, g.shape) + np.array([0.0, 0.0, 3e-3])


def _run(rows, steps=3000):
    b = ModelBuilder(len(rows))
    b.add_material("f", poisson_ratio=0.314, density=1580.0, youngs_modulus=9.8e7)
    b.add_box((-0.004, -0.004, 0.0), (0.014, 0.014, 0.05), "f")
    for w, (e, mu, mur) in enumerate(rows):
        b.set_pair("f", "f", restitution=e, sliding_friction=mu, rolling_friction=mur, world=w)
        b.add_particles(_positions(), 2.145e-3, "f", world=w)
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=5e-6)
    solver.step(steps)
    return state.particle_q.numpy().reshape(len(rows), -1, 3), state.particle_omega.numpy().reshape(len(rows), -1, 3)


def test_batch_equals_separate_runs():
    q_batch, w_batch = _run(PAIRS)
    for w, row in enumerate(PAIRS):
        q_one, w_one = _run([row])
        np.testing.assert_allclose(q_batch[w], q_one[0], rtol=0, atol=1e-7)
        np.testing.assert_allclose(w_batch[w], w_one[0], rtol=1e-5, atol=1e-4)
    # and the worlds really differ from each other
    assert np.abs(q_batch[0] - q_batch[2]).max() > 1e-4
