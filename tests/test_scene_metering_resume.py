"""The metering scene with its device-side factory and sensors restarts from a checkpoint bitwise (CPU): a
checkpoint taken while the factory is still placing (its region over the wheel is full, so it defers) restores
the device queue, the placement streams, the landings and the gate's device history, and the restarted run ends
in the straight run's state with the same cell masses, flow and generated mass."""

import numpy as np
from test_robust_helpers import assert_same_state, state_of

from warpdem.engine.accounting import start_accounting
from warpdem.engine.checkpoint import Checkpointer, checkpoint_files, load_checkpoint
from warpdem.scenes import metering
from warpdem.scenes.run import advance

# a short strip (5 × 10 mm from 0.1 s) so the run is 0.25 s
SHORT = {"sampling_start_s": 0.1, "cell_length_mm": 10.0}


def _sim():
    scene = metering.SCENE
    sim = scene.build([scene.resolve(SHORT, preset="tiny")], [5], "cpu")
    start_accounting(sim)
    return sim


def test_metering_restart_equals_straight_run_bitwise(tmp_path):
    a = _sim()
    advance(a, control=Checkpointer(tmp_path / "a", every=0.02, keep=20))
    files = checkpoint_files(tmp_path / "a")
    first = load_checkpoint(files[-1])  # t = 0.02 s: the factory is still placing
    assert abs(first.time - 0.02) < 1e-3  # the first hook interval ending after 0.02 s
    assert first.entries["state/particle_active"].sum() < a.state.particle_active.numpy().sum()
    b = _sim()
    advance(b, control=Checkpointer(tmp_path / "b", every=0.02, keep=20, resume_from=first))
    assert_same_state(state_of(a), state_of(b))
    ra, rb = metering.SCENE.measure(a)[0], metering.SCENE.measure(b)[0]
    for key in ("cell_masses_g", "generated_g", "mean_mass_flow_g_per_s", "mass_flow_g_per_s", "on_ground_g"):
        np.testing.assert_array_equal(np.asarray(ra[key].value), np.asarray(rb[key].value), err_msg=key)
