"""Launches by name: the solver's stages pass their kernels' arguments as {parameter: value}, ordered by the
kernel's signature; a missing or unknown name is an error naming it, before anything runs."""

import pytest

from warpdem.engine.solver import kernel_arguments
from warpdem.kernels.integrate import find_invalid_particles

NAMES = dict(particle_q_in=1, particle_qd_in=2, particle_omega_in=3, particle_active_in=4, first_invalid_out=5)


def test_arguments_follow_the_kernel_order_whatever_the_order_given():
    assert kernel_arguments(find_invalid_particles, dict(reversed(list(NAMES.items())))) == [1, 2, 3, 4, 5]
    assert kernel_arguments(find_invalid_particles, {k: NAMES[k] for k in list(NAMES)[:3]}, leave_out=2) == [1, 2, 3]


def test_a_missing_or_unknown_name_is_refused_by_name():
    with pytest.raises(TypeError, match=r"find_invalid_particles.*missing first_invalid_out"):
        kernel_arguments(find_invalid_particles, {k: v for k, v in NAMES.items() if k != "first_invalid_out"})
    with pytest.raises(TypeError, match=r"no parameter particle_q\b"):
        kernel_arguments(find_invalid_particles, dict(NAMES, particle_q=0))
