"""Per-world readings of a running simulation that several scenes take: the moving granules' mass-weighted
centre and motion (:func:`world_granules`) and the lowest point of the particles (:func:`world_lowest_point`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from warpdem.engine.clump_stage import ClumpStage


class Granules(NamedTuple):
    """Per world (rows [W]), its moving granules — active free spheres and clumps — from :func:`world_granules`."""

    centre: np.ndarray
    """Mass-weighted centre [W, 3] m (NaN where a world has none)."""
    velocity: np.ndarray
    """Mass-weighted velocity [W, 3] m/s."""
    angular_velocity: np.ndarray
    """Mass-weighted angular velocity [W, 3] rad/s (the members of a clump turn with it)."""
    count: np.ndarray
    """Number of granules [W] (a clump counts once)."""
    mass: np.ndarray
    """Their total mass [W] kg (a clump's once, not once per member)."""


def world_granules(model, state) -> Granules:
    """The granules of every world, whatever an effect replaced a scene's spheres with (:class:`Granules`)."""
    W = model.world_count
    free = (state.particle_active.numpy() != 0) & (model.particle_body.numpy() < 0)
    omega = state.particle_omega.numpy().astype(np.float64)
    parts = [(model.particle_world.numpy()[free], model.particle_mass.numpy()[free].astype(np.float64),
              state.particle_q.numpy()[free], state.particle_qd.numpy()[free], omega[free])]
    for clumps in (e for e in model.extensions if isinstance(e, ClumpStage)):
        on = clumps.clump_active.numpy() != 0
        first = clumps.clump_member_first.numpy()[on]
        parts.append((clumps.clump_world.numpy()[on], clumps.clump_mass[on], clumps.clump_position.numpy()[on],
                      clumps.clump_velocity.numpy()[on], omega[first]))
    world, mass, q, v, om = (np.concatenate([p[k] for p in parts]) for k in range(5))
    total = np.bincount(world, weights=mass, minlength=W)

    def mean(x):
        x = np.asarray(x, np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.stack([np.bincount(world, weights=mass * x[:, k], minlength=W) for k in range(3)], 1) / total[:, None]

    return Granules(mean(q), mean(v), mean(om), np.bincount(world, minlength=W), total)


def world_lowest_point(model, state) -> np.ndarray:
    """Per world, the lowest point z [W] m of its active particles (clump members included; NaN if none)."""
    active = state.particle_active.numpy() != 0
    z = (state.particle_q.numpy()[:, 2] - model.particle_radius.numpy()).astype(np.float64)
    out = np.full(model.world_count, np.inf)
    np.minimum.at(out, model.particle_world.numpy()[active], z[active])
    out[~np.isfinite(out)] = np.nan
    return out
