"""Multi-sphere clumps in a simulation: ``add_clump`` on the builder, and the stage that integrates them.

A clump (:class:`warpdem.engine.clumps.Clump`) enters the model as its member spheres (``add_particles(...,
body=clump_id)``): the contact kernels see the members as spheres (members of one clump never touch each
other), ``integrate_spheres`` leaves them alone, and :class:`ClumpStage` — after the integration of the free
spheres — sums the member forces and torques, integrates the rigid body and puts the members back in place
with their rigid-body velocities (scheme and reference in :mod:`warpdem.kernels.clump_dynamics`).

Contact parameters of members: the effective mass of a member contact is the clump's mass (as multi-sphere
particles in EDEM and LIGGGHTS do), and the inertia the rolling laws see is the clump's smallest principal
moment (so that the standard rolling torque cap, |τ| ≤ |ω| I / dt, never over-brakes the body). Both replace
the member's own sphere values in ``Model.particle_mass`` / ``particle_inv_mass`` / ``particle_inv_inertia``.

Example::

    b = ModelBuilder()
    b.add_material("grain", poisson_ratio=0.3, density=1500.0, youngs_modulus=1e7)
    b.set_pair("grain", "grain", restitution=0.3, sliding_friction=0.5, rolling_friction=0.05)
    b.add_plane((0, 0, 0), (0, 0, 1), "grain")
    c = Clump([(0, 0, 0), (0.002, 0, 0)], [0.0015, 0.0015], density=1500.0)
    add_clump(b, c, position=(0, 0, 0.01), material="grain")
    model, state = b.finalize("cpu")
    solver = Solver(model, state)
    solver.run(0.2)
    clumps = clump_stage(model)          # the ClumpStage: positions, orientations, ... per clump
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpdem.engine.clumps import Clump, rotation_to_quaternion
from warpdem.errors import ParameterError
from warpdem.engine.clumps import quaternion_to_matrix
from warpdem.kernels.clump_dynamics import ClumpModel, ClumpState, launch_integrate_clumps
from warpdem.engine.checkpoint_state import host_arrays, warp_arrays
from warpdem.engine.solver import Stage, warp_struct


def _vector(field: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(field, value, "3 finite numbers") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ParameterError(field, value, "3 finite numbers")
    return v


class _ClumpSetBuilder:
    """Host lists of every clump added to one ModelBuilder; ``finalize`` makes the :class:`ClumpStage`."""

    def __init__(self):
        self.member_first: list[int] = []
        self.member_offsets: list[np.ndarray] = []
        self.mass: list[float] = []
        self.moments: list[np.ndarray] = []
        self.world: list[int] = []
        self.position: list[np.ndarray] = []
        self.orientation: list[np.ndarray] = []
        self.velocity: list[np.ndarray] = []
        self.momentum: list[np.ndarray] = []
        self.active: list[int] = []

    @property
    def clump_count(self) -> int:
        return len(self.mass)

    def finalize(self, model, state) -> "ClumpStage":
        members = np.concatenate(
            [first + np.arange(len(off)) for first, off in zip(self.member_first, self.member_offsets)]
        )
        counts = np.array([len(off) for off in self.member_offsets])
        mass = np.repeat(np.asarray(self.mass), counts)
        smallest_moment = np.repeat(np.array([m.min() for m in self.moments]), counts)
        for name, values in (("particle_mass", mass), ("particle_inv_mass", 1.0 / mass),
                             ("particle_inv_inertia", 1.0 / smallest_moment)):
            arr = getattr(model, name).numpy()
            arr[members] = values
            getattr(model, name).assign(arr)
        return ClumpStage(self, model.device)


class ClumpStage(Stage):
    """Integrates the rigid clumps of a model after the free spheres (see :mod:`warpdem.engine.clump_stage`).

    Model arrays (C = clump_count): ``clump_member_first`` [C] int32 (index of the first member particle),
    ``clump_offset_start`` [C + 1] int32 (members of c are ``clump_offset_start[c+1] - clump_offset_start[c]``
    contiguous particles; their body-frame offsets start at ``clump_offset_start[c]``), ``clump_member_offset``
    [members] vec3 m (member centres in the principal body frame), ``clump_inv_mass`` [C] 1/kg,
    ``clump_inv_moments`` [C] vec3 1/(kg m²) (inverse principal moments), ``clump_world`` [C] int32.
    State arrays (:meth:`state_arrays`): ``clump_position`` [C] vec3 m (centre of mass), ``clump_orientation``
    [C] quat (x, y, z, w), rotation principal body frame → world, ``clump_velocity`` [C] vec3 m/s,
    ``clump_angular_momentum`` [C] vec3 kg m²/s (in the body frame), ``clump_active`` [C] int32.
    Host copies: ``clump_mass`` [C] kg, ``clump_principal_moments`` [C, 3] kg m².
    """

    def __init__(self, built: _ClumpSetBuilder, device):
        self.device = device
        self.clump_count = built.clump_count
        self.clump_mass = np.asarray(built.mass, dtype=float)
        self.clump_principal_moments = np.asarray(built.moments, dtype=float).reshape(-1, 3)
        counts = np.array([len(o) for o in built.member_offsets])
        starts = np.concatenate([[0], np.cumsum(counts)])

        def vec(rows):
            return wp.array(np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)

        def i32(values):
            return wp.array(np.asarray(values, np.int32), dtype=wp.int32, device=device)

        self.clump_member_first = i32(built.member_first)
        self.clump_offset_start = i32(starts)
        self.clump_member_offset = vec(np.concatenate(built.member_offsets))
        self.clump_inv_mass = wp.array((1.0 / self.clump_mass).astype(np.float32), dtype=float, device=device)
        self.clump_inv_moments = vec(1.0 / self.clump_principal_moments)
        self.clump_world = i32(built.world)
        self.clump_position = vec(built.position)
        self.clump_orientation = wp.array(np.asarray(built.orientation, np.float32).reshape(-1, 4),
                                          dtype=wp.quat, device=device)
        self.clump_velocity = vec(built.velocity)
        self.clump_angular_momentum = vec(built.momentum)
        self.clump_active = i32(built.active)
        self._model_struct = warp_struct(ClumpModel, member_first=self.clump_member_first,
                                         offset_start=self.clump_offset_start, member_offset=self.clump_member_offset,
                                         inv_mass=self.clump_inv_mass, inv_moments=self.clump_inv_moments,
                                         world=self.clump_world)
        self._state_struct = warp_struct(ClumpState, position=self.clump_position,
                                         orientation=self.clump_orientation, velocity=self.clump_velocity,
                                         angular_momentum=self.clump_angular_momentum, active=self.clump_active)

    # -- the step ----------------------------------------------------------------------------------------------
    def after_integrate(self, solver) -> None:
        m, s = solver.model, solver.state
        launch_integrate_clumps(solver, "clumps", clumps=self._model_struct, gravity=m.gravity,
                                domain_lower=m.domain_lower, domain_upper=m.domain_upper, dt=solver.dt,
                                particle_force_in=s.particle_force, particle_torque_in=s.particle_torque,
                                clump_state_out=self._state_struct, member_state_out=solver.particle_state,
                                world_left_domain_out=s.world_left_domain)

    # -- state -------------------------------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, wp.array]:
        """The dynamic clump arrays (for checkpoints): write them back with ``wp.array.assign`` to restart."""
        return {
            "clump_position": self.clump_position,
            "clump_orientation": self.clump_orientation,
            "clump_velocity": self.clump_velocity,
            "clump_angular_momentum": self.clump_angular_momentum,
            "clump_active": self.clump_active,
        }

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the clumps' state
        (:meth:`state_arrays`) and what a host hook sets when it places a reserved clump during the run (member
        offsets, inverse mass and moments on the device, mass and moments on the host)."""
        return {**warp_arrays(self, *self.state_arrays(), "clump_member_offset", "clump_inv_mass",
                              "clump_inv_moments"),
                **host_arrays(self, "clump_mass", "clump_principal_moments")}

    def rotation_matrices(self) -> np.ndarray:
        """R(q) body → world of every clump, shape [C, 3, 3] (host)."""
        return np.array([quaternion_to_matrix(q) for q in self.clump_orientation.numpy().astype(float)])

    def angular_velocity(self) -> np.ndarray:
        """World angular velocity ω = R I⁻¹ π [rad/s], shape [C, 3] (host)."""
        omega_body = self.clump_angular_momentum.numpy() / self.clump_principal_moments
        return np.einsum("cij,cj->ci", self.rotation_matrices(), omega_body)

    def angular_momentum(self) -> np.ndarray:
        """World angular momentum about each centre of mass R π [kg m²/s], shape [C, 3] (host)."""
        return np.einsum("cij,cj->ci", self.rotation_matrices(), self.clump_angular_momentum.numpy())

    def kinetic_energy(self) -> np.ndarray:
        """½ M |v|² + Σ_k π_k² / (2 I_k) [J], shape [C] (host)."""
        v = self.clump_velocity.numpy().astype(float)
        pi = self.clump_angular_momentum.numpy().astype(float)
        return 0.5 * self.clump_mass * (v * v).sum(1) + 0.5 * (pi * pi / self.clump_principal_moments).sum(1)


def add_clump(
    builder,
    clump: Clump,
    position,
    orientation=None,
    velocity=(0.0, 0.0, 0.0),
    angular_velocity=(0.0, 0.0, 0.0),
    *,
    material,
    world: int = 0,
    active: bool = True,
) -> int:
    """Add a rigid clump to a :class:`warpdem.engine.builder.ModelBuilder`; returns its clump id.

    ``position`` [3] m: where its centre of mass goes. ``orientation`` (x, y, z, w): rotation applied to the
    clump as it was defined (its input frame), None = as defined. ``velocity`` [3] m/s of the centre of mass,
    ``angular_velocity`` [3] rad/s in the world frame. ``material``: a material of the builder whose density
    equals the clump's. ``active=False`` reserves the clump (its members inactive slots) for a host hook that
    places it during the run. The first call registers the one :class:`ClumpStage` of the builder.
    """
    if not isinstance(clump, Clump):
        raise ParameterError("clump", type(clump).__name__, "a warpdem.engine.clumps.Clump")
    x = _vector("clump.position", position)
    v = _vector("clump.velocity", velocity)
    w = _vector("clump.angular_velocity", angular_velocity)
    mat = builder.materials.index(material)
    density = builder.materials.materials[mat].density
    if not np.isclose(density, clump.density, rtol=1e-9, atol=0.0):
        raise ParameterError("clump.density", clump.density,
                             f"the density of material {material!r}, {density:g} kg/m³")
    turn = np.eye(3) if orientation is None else quaternion_to_matrix(orientation)
    body_to_world = turn @ quaternion_to_matrix(clump.orientation)
    q = rotation_to_quaternion(body_to_world)
    rot = quaternion_to_matrix(q)
    lever = clump.body_offsets @ rot.T
    members = builder.add_particles(x + lever, clump.sphere_radii, material,
                                    velocities=v + np.cross(w, lever), angular_velocities=w,
                                    world=world, active=active, body=_next_clump_id(builder))
    built = _clump_set(builder)
    built.member_first.append(int(members[0]))
    built.member_offsets.append(np.array(clump.body_offsets))
    built.mass.append(float(clump.mass))
    built.moments.append(np.array(clump.principal_moments))
    built.world.append(int(world))
    built.position.append(x)
    built.orientation.append(q)
    built.velocity.append(v)
    built.momentum.append(clump.principal_moments * (rot.T @ w))
    built.active.append(1 if active else 0)
    return built.clump_count - 1


def _next_clump_id(builder) -> int:
    for stage in builder.stages:
        if isinstance(stage, _ClumpSetBuilder):
            return stage.clump_count
    return 0


def _clump_set(builder) -> _ClumpSetBuilder:
    """The builder's clump set, registered as a stage on first use (after the first clump's spheres exist, so
    a refused first clump leaves no empty stage behind)."""
    for stage in builder.stages:
        if isinstance(stage, _ClumpSetBuilder):
            return stage
    stage = _ClumpSetBuilder()
    builder.add_stage(stage)
    return stage


def clump_stage(model) -> ClumpStage:
    """The :class:`ClumpStage` of a finalized model (a clear error when the model has no clumps)."""
    for ext in model.extensions:
        if isinstance(ext, ClumpStage):
            return ext
    raise ParameterError("model", "no clumps", "a model built with add_clump")


__all__ = ["ClumpStage", "add_clump", "clump_stage"]
