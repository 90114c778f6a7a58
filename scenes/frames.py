"""One frame of a simulation for the run folder's series: its active particles, its mesh bodies and its analytic
planes (plates, the ground) drawn as patches (:mod:`warpdem.io.frames`, :mod:`warpdem.io.geometry`)."""

from __future__ import annotations

import numpy as np

from warpdem.io.frames import FrameWriter
from warpdem.io.geometry import BodyMesh, plane_patches
from warpdem.scenes.scene import Simulation

PLANE_MARGIN_RADII = 10.0
"""A drawn plane patch reaches this many particle radii beyond the farthest particle seen over it."""


def write_frame(sim: Simulation, frames: FrameWriter) -> None:
    """One frame of the particles and of the geometry: the scene's mesh bodies and its analytic planes (plates,
    the ground) as :func:`plane_bodies` patches, all in the bodies series."""
    s, m = sim.state, sim.model
    active = s.particle_active.numpy().astype(bool)
    idx = np.flatnonzero(active)
    position = s.particle_q.numpy()[idx]
    world = m.particle_world.numpy()[idx]
    bodies = (list(sim.bodies()) if sim.bodies is not None else []) + plane_bodies(sim, position, world)
    frames.write(
        s.time,
        position,
        s.particle_qd.numpy()[idx],
        m.particle_radius.numpy()[idx],
        material_id=m.particle_material.numpy()[idx],
        world_id=world,
        particle_id=idx,
        bodies=bodies or None,
    )


def plane_bodies(sim: Simulation, position: np.ndarray, world_id: np.ndarray) -> list[BodyMesh]:
    """The analytic planes of every world as :func:`warpdem.io.geometry.plane_patches` (``plane_<k>``, k
    counted per world), reaching :data:`PLANE_MARGIN_RADII` of the largest radius beyond the farthest particle
    seen over each so far (kept in ``sim.plane_reach``). ``position`` [m] (n, 3) and ``world_id`` (n,) are the
    frame's active particles."""
    m = sim.model
    start = m.world_plane_start.numpy()
    if start[-1] == 0:
        return []
    point = m.plane_point.numpy().astype(np.float64)
    normal = m.plane_normal.numpy().astype(np.float64)
    radius = m.particle_radius.numpy()
    margin = PLANE_MARGIN_RADII * (float(radius.max()) if radius.size else 1e-3)
    if sim.plane_reach is None or len(sim.plane_reach) != len(point):
        sim.plane_reach = np.zeros(len(point))
    return plane_patches(point, normal, start, position, world_id, sim.plane_reach, margin)
