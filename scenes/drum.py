"""A rotating drum: N monodisperse fertilizer spheres (R 2.145 mm, Table 13 fertilizer, EPSD rolling) in a closed
drum of PC (Table 13) turning about its horizontal axis (+x) at ``rpm``. The bore is
:func:`warpdem.geometry.drum` (a :func:`~warpdem.geometry.tube` bore closed by two plates), one kinematic mesh
body; length = half the diameter, the diameter chosen so that the spheres at a packing of 0.6 fill
:data:`DRUM_FILL` of the drum. The spheres start on a simple-cubic lattice of spacing 2.2 R (the settle
benchmark's) in the lowest part of the bore. Used by ``warpdem bench drum`` (:mod:`warpdem.tools.bench_scenes`).
"""

from __future__ import annotations

import math

import numpy as np

from warpdem.engine.builder import ModelBuilder
from warpdem.geometry import drum

DRUM_RADIUS = 2.145e-3
"""Sphere radius of the drum [m] (the study's equivalent diameter 4.29 mm, as ``settle``)."""
DRUM_FILL = 0.35
"""Share of the drum's volume the bed fills at DRUM_PACKING [-]."""
DRUM_PACKING = 0.6
"""Solid fraction assumed for sizing the drum [-]."""
DRUM_LENGTH_OVER_DIAMETER = 0.5
"""Drum length over its inner diameter [-]."""
DRUM_SEGMENTS = 64
"""Facets of the drum's bore [-]."""
DRUM_LATTICE_SPACING = 2.2
"""Spacing of the start lattice in radii [-] (the settle benchmark's)."""
DRUM_WALL = "PC"
"""Drum material (Table 13)."""
DEFAULT_RPM = 30.0
"""Default drum speed [r/min]."""
MAX_RPM = 300.0
"""Highest accepted drum speed [r/min] (the metering scene's shaft-speed bound)."""


def drum_size(n: int, radius: float = DRUM_RADIUS) -> tuple[float, float]:
    """(inner diameter, length) [m] of the drum whose volume the bed of ``n`` spheres fills to DRUM_FILL."""
    solid = n * 4.0 / 3.0 * math.pi * radius**3
    volume = solid / (DRUM_PACKING * DRUM_FILL)  # = pi D^2 L / 4 with L = k D
    d = (4.0 * volume / (math.pi * DRUM_LENGTH_OVER_DIAMETER)) ** (1.0 / 3.0)
    return d, DRUM_LENGTH_OVER_DIAMETER * d


def drum_positions(n: int, inner_diameter: float, length: float, radius: float = DRUM_RADIUS):
    """The ``n`` lowest sites of the settle lattice (spacing 2.2 R) that lie inside the bore with a gap of
    0.1 R to every wall, shape [n, 3] m; None if fewer fit."""
    a = DRUM_LATTICE_SPACING * radius
    clear = 1.1 * radius  # centre to wall
    r_max = 0.5 * inner_diameter - clear
    xs = np.arange(clear, length - clear + 1e-12, a)
    ys = a * np.arange(-math.floor(r_max / a), math.floor(r_max / a) + 1)  # symmetric about the axis
    grid = np.stack(np.meshgrid(xs, ys, ys, indexing="ij"), axis=-1).reshape(-1, 3)
    sites = grid[np.hypot(grid[:, 1], grid[:, 2]) <= r_max]
    if r_max < 0 or len(sites) < n:
        return None
    order = np.lexsort((sites[:, 0], sites[:, 1], sites[:, 2]))  # lowest layers first
    return sites[order[:n]]


def drum_layout(n: int) -> tuple[float, float, np.ndarray]:
    """(inner diameter [m], length [m], start positions [n, 3] m) of the drum of ``n`` spheres: :func:`drum_size`,
    grown by 10 % steps while the walls' clearance leaves too few lattice sites (a drum of a few spheres)."""
    d, length = drum_size(n)
    pos = drum_positions(n, d, length)
    while pos is None:
        d, length = 1.1 * d, 1.1 * length
        pos = drum_positions(n, d, length)
    return d, length, pos


def build_drum(n: int, rpm: float = DEFAULT_RPM, device=None):
    """The drum (module docstring): returns (model, state, drum dict: diameter, length [m], rpm,
    triangles)."""
    from warpdem.engine.bodies import Kinematics, add_mesh_body
    from warpdem.scenes.materials import FERTILIZER, MATERIALS, pair_defaults

    d, length, pos = drum_layout(n)
    b = ModelBuilder(1)
    for name in (FERTILIZER, DRUM_WALL):
        b.add_material(MATERIALS[name])
        b.set_pair(FERTILIZER, name, **pair_defaults(FERTILIZER, name))
    b.add_particles(pos, DRUM_RADIUS, FERTILIZER)
    mesh = drum(d, length, DRUM_SEGMENTS)
    omega = rpm * 2.0 * math.pi / 60.0
    add_mesh_body(b, mesh, DRUM_WALL, kinematics=Kinematics.rotate((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), omega),
                  name="drum")
    r = 0.5 * d + 0.02
    b.set_domain((-0.02, -r, -r), (length + 0.02, r, r))
    model, state = b.finalize(device, rolling_model="epsd")
    return model, state, {"drum_diameter_m": d, "drum_length_m": length, "rpm": rpm, "triangles": len(mesh[1])}
