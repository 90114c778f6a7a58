"""Watchdog: an unstable run is stopped within one check interval with a message naming world, particle, time
and likely cause; in a batch only the unstable world fails and the others end exactly as without it."""

import json

import numpy as np
import pytest
from test_robust_helpers import box_sim

from warpdem.engine.accounting import mass_balance, start_accounting
from warpdem.engine.builder import ModelBuilder
from warpdem.errors import SimulationError
from warpdem.scenes.params import ParamSet, ParamSpec
from warpdem.scenes.run import RunOptions, advance, run_scene
from warpdem.scenes.scene import Measurement, Scene, Simulation
from warpdem.engine.solver import Solver
from warpdem.engine.watchdog import Watchdog, install_watchdog

T_R = 4.408e-5  # Rayleigh time of the 2 mm fertilizer sphere [s] (checked below against the solver's advice)


def _unphysical(sim, limit):
    v = sim.state.particle_qd.numpy()[sim.state.particle_active.numpy() != 0]
    return not np.all(np.isfinite(v)) or np.linalg.norm(v, axis=1).max() > limit


def test_dt_far_above_rayleigh_is_caught_within_one_check_interval():
    dt = 20 * T_R
    probe = box_sim(dt=dt, force_dt=True, factory=False)
    assert probe.solver.advice.rayleigh_time == pytest.approx(T_R, rel=1e-3)
    limit = Watchdog.default_speed_limit(probe.model, probe.state)
    first_bad = None
    for step in range(1, 200):  # without a watchdog: the first step at which the state is unphysical
        probe.solver.step(1)
        if _unphysical(probe, limit):
            first_bad = step
            break
    assert first_bad is not None
    every = 4
    sim = box_sim(dt=dt, force_dt=True, factory=False)
    install_watchdog(sim, check_every=every)
    with pytest.raises(SimulationError) as err:
        sim.solver.step(200)
    caught = -(-first_bad // every) * every  # the first check at or after the blow-up
    msg = str(err.value)
    assert f"(step {caught})" in msg and f"t = {caught * dt:.6g} s" in msg
    assert "world 0 failed" in msg and "particle " in msg
    assert "likely cause: time step" in msg and "20 × the Rayleigh time" in msg


def test_every_kind_of_check_names_what_it_saw():
    # speed: one free particle at 100 m/s in a large domain, no contact
    b = ModelBuilder()
    b.add_material("f", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    b.set_pair("f", "f", 0.5, 0.5, 0.0)
    b.add_particle((0, 0, 0), 1e-3, "f", velocity=(100.0, 0, 0))
    b.add_particle((0.5, 0, 0), 1e-3, "f")
    b.set_domain((-10, -10, -10), (10, 10, 10))
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    dog = install_watchdog(solver, check_every=1)
    assert dog.speed_limit == pytest.approx(2 * np.sqrt(2 * 9.81 * 20) + 200, rel=1e-6)  # v_b = 100 m/s
    dog.speed_limit = 50.0
    with pytest.raises(SimulationError, match=r"particle 0 moved at 100 m/s, above the physical bound 50 m/s"):
        solver.step(1)
    # non-finite: a NaN spin
    sim = box_sim(factory=False)
    install_watchdog(sim, check_every=1)
    w = sim.state.particle_omega.numpy().copy()
    w[5, 1] = np.nan
    sim.state.particle_omega.assign(w)
    with pytest.raises(SimulationError, match="particle 5 has a non-finite position, velocity or spin"):
        sim.solver.step(1)
    # overlap: two spheres inserted 0.8 of a radius into each other
    b = ModelBuilder()
    b.add_material("f", poisson_ratio=0.3, density=1000.0, youngs_modulus=1e7)
    b.set_pair("f", "f", 0.5, 0.5, 0.0)
    b.gravity = (0.0, 0.0, 0.0)
    b.add_particles([(0, 0, 0), (1.2e-3, 0, 0)], 1e-3, "f")
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    install_watchdog(solver, check_every=1)
    with pytest.raises(SimulationError, match=r"particle 0 overlaps particle 1 by 0\.[5-8]\d of the radius, above the limit 0.5.*"
                                              r"likely cause: inserted overlap"):
        solver.step(1)
    # energy: the unstable box with the speed and overlap checks off
    sim = box_sim(dt=20 * T_R, force_dt=True, factory=False)
    install_watchdog(sim, check_every=2, speed_limit=1e30, overlap_fraction=1e30, energy_speed=1.0)
    with pytest.raises(SimulationError, match=r"kinetic energy jumped from .* J to .* J in"):
        sim.solver.step(400)


def _batch(materials, **kw):
    sim = box_sim(materials=materials, dt=8e-6, force_dt=True, **kw)
    dog = install_watchdog(sim, log=[].append)
    start_accounting(sim)
    return sim, dog


def test_batch_fails_only_the_unstable_world():
    sim, dog = _batch(("f", "stiff", "f"))
    advance(sim)
    assert [f.world for f in dog.failures] == [1]
    msg = dog.failures[0].message
    assert msg.startswith("world 1 failed at t = ") and "likely cause: time step" in msg
    world = sim.model.particle_world.numpy()
    active = sim.state.particle_active.numpy()
    assert active[world == 1].sum() == 0 and active[world != 1].sum() == 2 * 26
    balance = mass_balance(sim)  # the failed world's particles are counted, so the balance closes
    w1 = balance["worlds"][1]  # blown out of the domain before the check, or deactivated by the watchdog
    assert w1["failed"] > 0 and w1["failed"] + w1["left_domain"] == w1["generated"] == 26
    # the healthy worlds end bitwise as in the same batch with a healthy world 1 ...
    ref, ref_dog = _batch(("f", "f", "f"))
    advance(ref)
    assert not ref_dog.failures
    q, q_ref = sim.state.particle_q.numpy(), ref.state.particle_q.numpy()
    for w in (0, 2):
        np.testing.assert_array_equal(q[world == w], q_ref[world == w])
    # ... and as each world run alone (float32 sums in another order: 1e-7 m)
    for w in (0, 2):
        alone, _ = _batch(("f",), world_ids=[w])
        advance(alone)
        np.testing.assert_allclose(q[world == w], alone.state.particle_q.numpy(), rtol=0, atol=1e-7)
    assert np.abs(q[world == 0] - q[world == 2]).max() > 1e-4  # the worlds differ from each other


PARAMS = ParamSet("robust_box", (ParamSpec("particle_material", "f", kind="choice", choices=("f", "stiff")),))


class BoxScene(Scene):
    name = "robust_box"
    params = PARAMS
    presets = {"tiny": {}}

    def build(self, worlds, seeds, device=None):
        return box_sim(materials=[p["particle_material"] for p in worlds], dt=8e-6, force_dt=True, duration=0.006)

    def measure(self, sim):
        q = sim.state.particle_q.numpy()[:, 2]
        world = sim.model.particle_world.numpy()
        return [{"mean_height": Measurement(float(q[world == w].mean()), "m")} for w in range(sim.model.world_count)]


def test_run_scene_summary_marks_the_failed_world(tmp_path):
    scene = BoxScene()
    worlds = [scene.resolve({"particle_material": m}, preset="tiny") for m in ("f", "stiff", "f")]
    results = run_scene(scene, worlds, device="cpu", options=RunOptions(out=tmp_path, checkpoint_every=0.002))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [w.get("status") for w in summary["worlds"]] == [None, "failed", None]
    assert "world 1 failed" in summary["worlds"][1]["failure"] and "failed" in results[1]
    w1 = summary["mass_balance"]["worlds"][1]
    assert summary["mass_balance"]["closed"] and w1["failed"] > 0 and w1["failed"] + w1["left_domain"] >= 18
    assert results[0]["mean_height"].value > 0


def test_a_failed_run_keeps_its_last_checkpoint(tmp_path):
    scene = BoxScene()

    class Late(BoxScene):  # stable until 3 ms, then world 0's contacts become 1e5 times stiffer
        def build(self, worlds, seeds, device=None):
            sim = super().build(worlds, seeds, device)
            youngs = sim.model.pair_youngs
            stiff = []

            def stiffen(s):
                if s.state.time > 3e-3 - 1e-9 and not stiff:
                    youngs.assign(youngs.numpy() * 1e5)
                    stiff.append(True)

            sim.hooks.append(stiffen)
            return sim

    worlds = [scene.resolve(preset="tiny")]
    with pytest.raises(SimulationError) as err:
        run_scene(Late(), worlds, device="cpu", options=RunOptions(out=tmp_path, checkpoint_every=0.001))
    msg = str(err.value)
    assert "world 0 failed" in msg and "likely cause: stiffness" in msg
    assert "the last checkpoint (t = 0.003 s) is kept at" in msg
    assert (tmp_path / "checkpoints" / "checkpoint_0000000375.npz").is_file()
