"""The broad phase and contact detection find exactly the brute-force set of touching pairs: polydisperse
clouds, negative coordinates, far-apart particles, several worlds sharing the same space."""

import numpy as np
import pytest

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.solver import Solver
from warpdem.kernels.contact_law import RollingLaw


def _cloud(seed, n, worlds):
    rng = np.random.default_rng(seed)
    b = ModelBuilder(worlds)
    b.add_material("m", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    b.set_pair("m", "m", restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
    pos, rad, wid = [], [], []
    for w in range(worlds):
        # a dense blob around the origin (negative coordinates too) and a few far-away strays
        p = rng.uniform(-0.02, 0.02, size=(n, 3))
        p[: n // 10] += rng.uniform(-50.0, 50.0, size=(n // 10, 3))
        r = rng.uniform(0.5e-3, 3e-3, size=n)
        b.add_particles(p, r, "m", world=w)
        pos.append(p), rad.append(r), wid.append(np.full(n, w))
    model, state = b.finalize("cpu", contact_slots=32)
    return model, state, np.concatenate(pos), np.concatenate(rad), np.concatenate(wid)


def _brute_force_pairs(pos, rad, wid):
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    touching = (d < rad[:, None] + rad[None, :]) & (wid[:, None] == wid[None, :])
    np.fill_diagonal(touching, False)
    return {(i, j) for i, j in zip(*np.nonzero(touching))}


@pytest.mark.parametrize("seed,n,worlds", [(0, 300, 1), (1, 200, 3), (2, 150, 4)])
def test_contacts_equal_brute_force(seed, n, worlds):
    model, state, pos, rad, wid = _cloud(seed, n, worlds)
    solver = Solver(model, state, dt=1e-6, skin=0.0)  # no skin: the slots hold exactly the touching pairs
    solver._broad_phase()
    solver._contact_search()
    solver._particle_forces()
    partner = model.contact_slot_table(state.contact_partner.numpy())
    found = {(i, int(j)) for i in range(model.particle_count) for j in partner[i] if j >= 0}
    expected = _brute_force_pairs(pos, rad, wid)
    assert len(expected) > n // 2  # the cloud really is dense
    assert found == expected
    counts = state.particle_contact_count.numpy()
    assert counts.sum() == len(expected)
    assert int(solver.overflow.numpy()[0]) == 0


def test_worlds_in_the_same_place_never_touch():
    b = ModelBuilder(2)
    b.add_material("m", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    b.set_pair("m", "m", restitution=0.5, sliding_friction=0.3, rolling_friction=0.1)
    b.add_particle((0, 0, 0), 0.01, "m", world=0)
    b.add_particle((0.005, 0, 0), 0.01, "m", world=1)  # deep overlap, but another world
    model, state = b.finalize("cpu")
    solver = Solver(model, state, dt=1e-6)
    solver.step()
    assert np.all(state.particle_contact_count.numpy() == 0)
    assert np.all(state.particle_force.numpy() == 0.0)


def test_skin_keeps_near_pairs_and_gives_the_same_motion():
    """With a neighbour skin the slots also hold pairs closer than R_i + R_j + skin, the grid search runs only
    when a particle moved more than skin / 2, and the motion equals the every-step search to float rounding."""
    from warpdem.tools.bench import build_settle

    finals, searches, slots_used = [], [], []
    for skin in (0.0, 5e-4):
        model, state = build_settle(400, "cpu", jitter=0.05)
        solver = Solver(model, state, dt=1e-5, impact_speed=2.0, skin=skin)
        count = [0]
        search = solver._contact_search

        def counted():
            count[0] += 1
            search()

        solver._contact_search = counted
        solver.step(3000)  # 30 ms: the bed lands and packs
        finals.append(state.particle_q.numpy().copy())
        searches.append(count[0])
        slots_used.append(int((state.contact_partner.numpy() >= 0).sum()))
    assert searches[0] == 3000
    assert 1 <= searches[1] < 1000  # the skin saves most searches
    assert slots_used[1] >= slots_used[0] > 0  # near pairs are kept as well as the touching ones
    np.testing.assert_allclose(finals[1], finals[0], atol=2e-6)


@pytest.mark.parametrize("rolling", list(RollingLaw))
def test_pairs_computed_once_equal_pairs_gathered_twice(rolling):
    """newton3 (each pair once, reaction added to the partner; the CPU default) gives the motion of the gather
    form (each particle computes its own contacts) to float rounding, for every rolling law (the reaction's
    rolling torque follows the law's RollingReaction)."""
    from warpdem.tools.bench import build_settle

    finals = []
    for newton3 in (False, True):
        model, state = build_settle(300, "cpu", jitter=0.05)
        model.rolling_model = rolling.name.lower()
        solver = Solver(model, state, dt=1e-5, impact_speed=2.0, newton3=newton3)
        solver.step(3000)
        finals.append((state.particle_q.numpy().copy(), state.particle_omega.numpy().copy()))
    np.testing.assert_allclose(finals[1][0], finals[0][0], atol=2e-6)
    np.testing.assert_allclose(finals[1][1], finals[0][1], atol=0.05 * np.abs(finals[0][1]).max() + 1e-3)


def test_the_newton3_test_runs_every_rolling_law():
    (mark,) = [m for m in test_pairs_computed_once_equal_pairs_gathered_twice.pytestmark if m.name == "parametrize"]
    assert list(mark.args[1]) == list(RollingLaw)
