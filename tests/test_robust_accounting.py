"""Particle accounting (generated = active + left the domain + removed + failed, per world, to the particle)
and determinism (same seed and device: bitwise the same run on the CPU)."""

import numpy as np
import pytest
from test_robust_helpers import assert_same_state, box_sim, state_of

from warpdem.engine.accounting import AccountingError, mass_balance, remove_particles, start_accounting
from warpdem.engine.builder import ModelBuilder
from warpdem.engine.clump_stage import add_clump
from warpdem.engine.clumps import Clump
from warpdem.errors import ParameterError
from warpdem.scenes.run import advance
from warpdem.scenes.scene import Simulation
from warpdem.engine.solver import Solver


def _run(**kw):
    sim = box_sim(**kw)
    start_accounting(sim)
    advance(sim)
    return sim


def test_balance_counts_insertion_and_domain_exit():
    sim = _run(materials=("f", "f"), launch_one=True)
    balance = mass_balance(sim)
    assert balance["closed"]
    for row in balance["worlds"]:
        # 18 initial + 8 from the factory; the sphere shot up at 3 m/s rises 0.46 m and leaves the 0.06 m domain
        assert (row["initial"], row["inserted"], row["left_domain"], row["active"]) == (18, 8, 1, 25)
    mass = sim.model.particle_mass.numpy()[sim.state.particle_active.numpy() != 0].sum()
    assert sum(r["active_mass_kg"] for r in balance["worlds"]) == pytest.approx(mass, rel=1e-6)


def test_removal_on_purpose_is_counted():
    sim = _run(materials=("f", "f"))
    removed = remove_particles(sim, [0, 1, 2, 30, 30])  # 30 lies in world 1; a repeat counts once
    assert removed.tolist() == [3, 1]
    assert remove_particles(sim, [0]).tolist() == [0, 0]  # already removed: not counted twice
    rows = mass_balance(sim)["worlds"]
    assert [r["removed"] for r in rows] == [3, 1] and [r["active"] for r in rows] == [23, 25]
    with pytest.raises(ParameterError, match=r"remove_particles.indices = 999 .*\[0, 59\]"):
        remove_particles(sim, [999])


def test_an_open_balance_fails_loudly():
    sim = _run()
    active = sim.state.particle_active.numpy().copy()
    active[4] = 0  # a particle lost without being counted
    sim.state.particle_active.assign(active)
    with pytest.raises(AccountingError, match=r"world 0: generated 26 .*!= active 25 .*\(\+1 unaccounted\)"):
        mass_balance(sim)
    assert mass_balance(sim, check=False)["closed"] is False
    # and a factory that reports a particle it never activated
    sim = _run()
    sim.outputs.factories[0].delivered_count += 1
    with pytest.raises(AccountingError, match=r"generated 27 \(initial 18 \+ inserted 9\)"):
        mass_balance(sim)
    with pytest.raises(AccountingError, match="start_accounting"):
        mass_balance(box_sim(factory=False))


def test_a_clump_counts_once():
    b = ModelBuilder()
    b.add_material("f", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    b.set_pair("f", "f", 0.5, 0.5, 0.0)
    b.add_plane((0, 0, 0), (0, 0, 1), "f")
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1))
    dumbbell = Clump([(-1e-3, 0, 0), (1e-3, 0, 0)], [1.5e-3, 1.5e-3], 1000.0, resolution=64)
    add_clump(b, dumbbell, (0, 0, 0.01), material="f")
    add_clump(b, dumbbell, (0, 0, 0.05), velocity=(5.0, 0, 0), material="f")  # leaves through x = 0.1 m
    b.add_particle((0.02, 0, 0.01), 1e-3, "f")
    model, state = b.finalize("cpu")
    sim = Simulation(model, state, Solver(model, state), [], [], duration=0.05)
    start_accounting(sim)
    assert mass_balance(sim)["worlds"][0]["generated"] == 3  # two clumps of two spheres and one sphere
    advance(sim)
    row = mass_balance(sim)["worlds"][0]
    assert (row["active"], row["left_domain"], row["unaccounted"]) == (2, 1, 0)


def test_same_seed_same_result_bitwise():
    a, b = _run(seed=3), _run(seed=3)
    assert_same_state(state_of(a), state_of(b))
    c = _run(seed=4)
    assert not np.array_equal(state_of(a)["state.particle_q"], state_of(c)["state.particle_q"])
