"""Triangle-mesh walls on kinematic rigid bodies: motion laws, body specs and the particle–mesh stage.

Example (a fluted wheel turning at n = 30 r/min about the y axis, in every world)::

    from warpdem.engine.bodies import Kinematics, add_mesh_body
    bodies = add_mesh_body(builder, wheel_mesh, "PLA", name="wheel",
                           kinematics=Kinematics.rotate((0, 0, 0), (0, 1, 0), 30 * 2 * math.pi / 60, ramp_time=0.1))
    model, state = builder.finalize()
    solver = Solver(model, state)
    stage = bodies.stage
    solver.run(2.0, callback=stage.record, callback_interval=0.01)
    torque = stage.history("wheel")["torque_mean"][:, 1]      # shaft torque [N m] over each 10 ms

The pose of every body is computed on the device from a device step counter each step (no host work inside
a step, so the step stays CUDA-graph capturable); the BVH of each mesh is built once in the body frame and
particles are moved into it. Meshes used by several bodies or worlds are uploaded once. Each particle keeps a
list of the triangles within its radius + skin (:mod:`warpdem.kernels.mesh_contacts`), rebuilt only when it has
moved far enough in some body's frame, so a step tests a few listed triangles per particle near a wall and
none elsewhere; the contacts found are those of a test of every triangle.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np
import warp as wp

from warpdem.errors import CapacityError, ParameterError, check_range
from warpdem.geometry.mesh_io import warp_mesh_arrays
from warpdem.geometry.primitives import unit_vector, vector3
from warpdem.kernels.contact_law import ParticleResult
from warpdem.kernels.contact_slots import ContactSlots
from warpdem.kernels.kinematics import BodyKinematics, launch_update_body_poses
from warpdem.kernels.mesh_contacts import (CONTACT_THREADS, REBUILD_THREADS, MeshBodyModel, MeshBodyReaction,
                                           MeshBodyState, MeshCandidates, MeshWork, launch_find_mesh_work,
                                           launch_finish_mesh_step, launch_particle_mesh_contacts,
                                           launch_rebuild_mesh_candidates)
from warpdem.engine.checkpoint_state import HostArray, Rows, warp_arrays
from warpdem.engine.solver import Stage, warp_struct

ZERO3 = (0.0, 0.0, 0.0)


def _rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation [3, 3] by ``angle`` [rad] about the unit ``axis``."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


@dataclass(frozen=True)
class Kinematics:
    """Prescribed motion of a rigid body: x(t) = R(t) (X − c) + c + d(t) for a point X of the mesh as given.

    Build with :meth:`fixed`, :meth:`rotate`, :meth:`translate`, :meth:`translate_table`, :meth:`oscillate`, and
    compose with ``+`` (at most one rotation, one table and one oscillation; constant velocities add), e.g. a
    shaking wheel ``Kinematics.rotate(...) + Kinematics.oscillate(...)``.

    Fields: ``axis_point`` c [m], ``axis_direction`` a (unit; zero = no rotation), ``angular_speed`` ω [rad/s]
    (positive = right-handed about a), ``ramp_time`` T [s] of the linear start-up from rest, ``velocity`` [m/s],
    ``table_times`` [k] s (first 0, increasing) and ``table_velocities`` [k, 3] m/s of a piecewise-linear v(t)
    held at its last value, ``oscillation_amplitude`` A [m], ``oscillation_frequency`` f [Hz],
    ``oscillation_direction`` (unit), ``oscillation_phase`` φ [rad]; the oscillation is
    A (sin(2π f t + φ) − sin φ), so at t = 0 the mesh is where it was given.
    """

    axis_point: tuple = ZERO3
    axis_direction: tuple = ZERO3
    angular_speed: float = 0.0
    ramp_time: float = 0.0
    velocity: tuple = ZERO3
    table_times: tuple = ()
    table_velocities: tuple = ()
    oscillation_amplitude: float = 0.0
    oscillation_frequency: float = 0.0
    oscillation_direction: tuple = (0.0, 0.0, 1.0)
    oscillation_phase: float = 0.0

    # -- constructors ------------------------------------------------------------------------------------------
    @classmethod
    def fixed(cls) -> "Kinematics":
        """A body that does not move."""
        return cls()

    @classmethod
    def rotate(cls, axis_point, axis_direction, angular_speed: float, ramp_time: float = 0.0) -> "Kinematics":
        """Rotation about the axis through ``axis_point`` [m] along ``axis_direction`` at ``angular_speed``
        [rad/s] (a shaft speed n in r/min is n·2π/60), reached linearly from rest over ``ramp_time`` [s]."""
        return cls(
            axis_point=tuple(vector3("kinematics.axis_point", axis_point)),
            axis_direction=tuple(unit_vector("kinematics.axis_direction", axis_direction)),
            angular_speed=check_range("kinematics.angular_speed", angular_speed, -1e6, 1e6),
            ramp_time=check_range("kinematics.ramp_time", ramp_time, 0.0, 1e6),
        )

    @classmethod
    def translate(cls, velocity) -> "Kinematics":
        """Translation at the constant ``velocity`` [m/s], shape [3]."""
        return cls(velocity=tuple(vector3("kinematics.velocity", velocity)))

    @classmethod
    def translate_table(cls, times, velocities) -> "Kinematics":
        """Translation at a velocity v(t) interpolated linearly in the table (``times`` [k] s starting at 0 and
        strictly increasing, ``velocities`` [k, 3] m/s), held at the last value after the last time."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        try:
            v = np.asarray(velocities, dtype=np.float64).reshape(len(t), 3)
        except ValueError:
            raise ParameterError("kinematics.table_velocities", np.shape(velocities),
                                 f"shape [{len(t)}, 3] (one velocity per time)") from None
        if len(t) == 0 or not np.all(np.isfinite(t)) or t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ParameterError("kinematics.table_times", t.tolist(), "times [s] starting at 0, strictly increasing")
        if not np.all(np.isfinite(v)):
            raise ParameterError("kinematics.table_velocities", "non-finite value", "finite velocities [m/s]")
        return cls(table_times=tuple(t.tolist()), table_velocities=tuple(map(tuple, v.tolist())))

    @classmethod
    def oscillate(cls, amplitude: float, frequency: float, direction, phase: float = 0.0) -> "Kinematics":
        """Sinusoidal translation A (sin(2π f t + φ) − sin φ) along ``direction``: ``amplitude`` A [m] ≥ 0,
        ``frequency`` f [Hz] > 0, ``phase`` φ [rad]."""
        return cls(
            oscillation_amplitude=check_range("kinematics.amplitude", amplitude, 0.0, None),
            oscillation_frequency=check_range("kinematics.frequency", frequency, 0.0, 1e7, lo_open=True),
            oscillation_direction=tuple(unit_vector("kinematics.direction", direction)),
            oscillation_phase=check_range("kinematics.phase", phase, -1e6, 1e6),
        )

    def __add__(self, other: "Kinematics") -> "Kinematics":
        if not isinstance(other, Kinematics):
            return NotImplemented
        out = replace(self, velocity=tuple(np.add(self.velocity, other.velocity).tolist()))
        for part, fields in (("rotation", ("axis_point", "axis_direction", "angular_speed", "ramp_time")),
                             ("velocity table", ("table_times", "table_velocities")),
                             ("oscillation", ("oscillation_amplitude", "oscillation_frequency",
                                              "oscillation_direction", "oscillation_phase"))):
            if other._has(part):
                if self._has(part):
                    raise ParameterError("kinematics", f"two {part}s", f"at most one {part} in a composition")
                out = replace(out, **{f: getattr(other, f) for f in fields})
        return out

    def _has(self, part: str) -> bool:
        if part == "rotation":
            return any(self.axis_direction)
        if part == "velocity table":
            return len(self.table_times) > 0
        return self.oscillation_frequency > 0.0

    # -- host evaluation (the device kernel kinematics.update_body_poses computes the same) ----------------------
    def angle(self, t: float) -> float:
        """Rotation angle θ(t) [rad] (unreduced)."""
        w, ramp = self.angular_speed, self.ramp_time
        if t < ramp:
            return w * t * t / (2.0 * ramp)
        return w * (t - ramp / 2.0)

    def angular_velocity(self, t: float) -> np.ndarray:
        """ω(t) a [rad/s], shape [3]."""
        rate = self.angular_speed * (min(t / self.ramp_time, 1.0) if self.ramp_time > 0 else 1.0)
        return rate * np.asarray(self.axis_direction, float)

    def translation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Displacement d(t) [m] and velocity d'(t) [m/s] of the body, shapes [3]."""
        d = np.asarray(self.velocity, float) * t
        v = np.asarray(self.velocity, float).copy()
        if self.table_times:
            tt = np.asarray(self.table_times)
            vv = np.asarray(self.table_velocities)
            k = int(np.searchsorted(tt, t, side="right") - 1)
            knots = self.table_displacements()
            tau = t - tt[k]
            slope = (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k]) if k + 1 < len(tt) else np.zeros(3)
            d = d + knots[k] + vv[k] * tau + 0.5 * slope * tau * tau
            v = v + vv[k] + slope * tau
        if self.oscillation_frequency > 0:
            a = self.oscillation_amplitude * np.asarray(self.oscillation_direction, float)
            arg = 2 * math.pi * self.oscillation_frequency * t + self.oscillation_phase
            d = d + a * (math.sin(arg) - math.sin(self.oscillation_phase))
            v = v + a * 2 * math.pi * self.oscillation_frequency * math.cos(arg)
        return d, v

    def table_displacements(self) -> np.ndarray:
        """∫₀^{t_k} v dt [m] at the table's knots (trapezoids of the linear velocity), shape [k, 3]."""
        tt = np.asarray(self.table_times)
        vv = np.asarray(self.table_velocities).reshape(-1, 3)
        if len(tt) == 0:
            return np.zeros((0, 3))
        return np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)[:, None], 0)])

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R [3, 3], s [3] m) with x = R X + s for a body point X given at t = 0."""
        c = np.asarray(self.axis_point, float)
        rot = _rotation_matrix(np.asarray(self.axis_direction, float), self.angle(t)) if self._has("rotation") \
            else np.eye(3)
        d, _ = self.translation(t)
        return rot, c + d - rot @ c

    def point_velocity(self, x, t: float) -> np.ndarray:
        """Velocity [m/s] of the body point that is at world position ``x`` [m] at time t, shape [3]."""
        d, v = self.translation(t)
        return v + np.cross(self.angular_velocity(t), np.asarray(x, float) - np.asarray(self.axis_point) - d)


@dataclass
class MeshBody:
    """One mesh wall: ``mesh`` (a trimesh.Trimesh, or (vertices [V, 3] m, faces [T, 3]) arrays), its
    ``material`` name, ``world`` (None = every world), ``kinematics``, ``name`` and ``reference_point`` [m]
    (body frame, i.e. at t = 0) about which the reaction torque is reported; by default the rotation axis point."""

    mesh: object
    material: str
    world: int | None = None
    kinematics: Kinematics = field(default_factory=Kinematics)
    name: str = ""
    reference_point: tuple | None = None


def _mesh_arrays(mesh, field_name: str) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        try:
            verts = np.asarray(mesh[0], dtype=np.float64).reshape(-1, 3)
            faces = np.asarray(mesh[1], dtype=np.int64).reshape(-1, 3)
        except ValueError:
            raise ParameterError(field_name, "arrays of the wrong shape", "(vertices [V, 3], faces [T, 3])") from None
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise ParameterError(field_name, f"face index {int(faces.max())}", f"indices in [0, {len(verts) - 1}]")
        mesh = SimpleNamespace(vertices=verts, faces=faces)
    elif not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
        raise ParameterError(field_name, type(mesh).__name__, "a trimesh.Trimesh or (vertices, faces) arrays")
    return warp_mesh_arrays(mesh, field=field_name)


class MeshBodies:
    """Stage builder of mesh walls; register with ``builder.add_stage(bodies)`` (or use :func:`add_mesh_body`).

    ``merge_angle_deg``: survivors of one body whose normals differ by less than this are one contact (a
    tessellated smooth concave wall); more is a crease or corner with a contact per wall.
    ``slot_count``: history slots per particle for mesh contacts (all bodies together).
    ``candidate_capacity``: triangles each particle's list may hold (all bodies of its world together): the
    triangles within R + skin of it (:mod:`warpdem.kernels.mesh_contacts`); more is an error naming this option.
    The default 64 leaves room over the metering scene's worst case (up to ~30 listed near the blocking wheel's
    fine facets at ``tiny``). ``skin`` [m]: that margin; a particle's list is rebuilt once it has moved skin / 2 in
    a body's frame (up to R + skin / 2 where no triangle is near). Default (None): the solver's neighbour skin.
    The contacts found and the particles' motion do not depend on it (the bodies' reaction sums, to rounding).
    After ``builder.finalize`` the stage is ``bodies.stage`` (a :class:`MeshBodiesStage`).
    """

    def __init__(self, merge_angle_deg: float = 15.0, slot_count: int = 8, candidate_capacity: int = 64,
                 skin: float | None = None):
        self.merge_angle_deg = check_range("merge_angle_deg", merge_angle_deg, 0.0, 90.0, lo_open=True, hi_open=True)
        if isinstance(slot_count, bool) or not isinstance(slot_count, int) or not 1 <= slot_count <= 32:
            raise ParameterError("slot_count", slot_count, "an integer in [1, 32]")
        if isinstance(candidate_capacity, bool) or not isinstance(candidate_capacity, int) \
                or not 1 <= candidate_capacity <= 4096:
            raise ParameterError("candidate_capacity", candidate_capacity, "an integer in [1, 4096]")
        self.slot_count = slot_count
        self.candidate_capacity = candidate_capacity
        self.skin = None if skin is None else check_range("skin", skin, 0.0, 1.0)
        self.bodies: list[MeshBody] = []
        self.stage: MeshBodiesStage | None = None

    def add(self, mesh, material: str, world: int | None = None, kinematics: Kinematics | None = None,
            name: str | None = None, reference_point=None) -> str:
        """Add a mesh body (see :class:`MeshBody`); returns its name (default ``body<k>``)."""
        kin = Kinematics() if kinematics is None else kinematics
        if not isinstance(kin, Kinematics):
            raise ParameterError("kinematics", type(kin).__name__, "a warpdem.engine.bodies.Kinematics")
        name = f"body{len(self.bodies)}" if name is None else str(name)
        if world is not None and (isinstance(world, bool) or not isinstance(world, (int, np.integer)) or world < 0):
            raise ParameterError("world", world, "None (every world) or an integer ≥ 0")
        taken = {(b.name, b.world) for b in self.bodies}
        if any(n == name and (w is None or world is None or w == world) for n, w in taken):
            raise ParameterError("name", name, "a body name not used before in the same world")
        ref = None if reference_point is None else tuple(vector3("reference_point", reference_point))
        _mesh_arrays(mesh, f"mesh ({name})")  # checked now, so the error points at the call that added it
        self.bodies.append(MeshBody(mesh, material, None if world is None else int(world), kin, name, ref))
        return name

    def finalize(self, model, state) -> "MeshBodiesStage":
        self.stage = MeshBodiesStage(model, state, self.bodies, self.merge_angle_deg, self.slot_count,
                                     self.candidate_capacity, self.skin)
        return self.stage


def add_mesh_body(builder, mesh, material: str, world: int | None = None, kinematics: Kinematics | None = None,
                  name: str | None = None, reference_point=None, **stage_options) -> MeshBodies:
    """Add a mesh body to ``builder`` (a :class:`warpdem.engine.builder.ModelBuilder`), registering a
    :class:`MeshBodies` stage on first use; returns that stage builder (its ``stage`` after finalize).
    ``stage_options`` (merge_angle_deg, slot_count, candidate_capacity, skin) apply when the stage is created."""
    bodies = next((s for s in builder.stages if isinstance(s, MeshBodies)), None)
    if bodies is None:
        bodies = MeshBodies(**stage_options)
        builder.add_stage(bodies)
    bodies.add(mesh, material, world, kinematics, name, reference_point)
    return bodies


def _mesh_key(vertices: np.ndarray, indices: np.ndarray) -> str:
    return hashlib.sha1(vertices.tobytes() + indices.tobytes()).hexdigest()


class MeshBodiesStage(Stage):
    """The particle–mesh stage of one model: body arrays, pose kernel, contact kernel, reaction outputs.

    Per-body arrays (index order: by world, then in the order added; see :meth:`index`):
    ``body_force`` / ``body_torque`` — reaction of the particles on each body in the last step [N], [N m] about
    its reference point (world axes), shape [body_count], vec3; ``body_impulse`` / ``body_angular_impulse`` —
    their time integrals since the start [N s], [N m s], vec3d, for means over any interval (:meth:`record`).
    """

    def __init__(self, model, state, specs: list[MeshBody], merge_angle_deg: float, slot_count: int,
                 candidate_capacity: int = 64, skin: float | None = None):
        entries = self._place_bodies(model, specs)
        self.model = model
        self.device = model.device
        self.specs = specs
        self.body_count = len(entries)
        self.body_world = np.array([e[0] for e in entries], np.int32)
        self.body_names = [specs[e[1]].name for e in entries]
        self.kinematics = [specs[e[1]].kinematics for e in entries]
        self.merge_cos = math.cos(math.radians(merge_angle_deg))
        self.slot_count = slot_count
        self.candidate_capacity = int(candidate_capacity)
        self.skin = skin
        """Margin of the triangle lists [m] (None: the solver's skin, read at the first step)."""
        counts = np.bincount(self.body_world, minlength=model.world_count) if entries else \
            np.zeros(model.world_count, int)
        self._upload_meshes(entries, counts)
        self._upload_kinematics()
        self._allocate_body_state()
        self._allocate_particle_lists(model.particle_count, counts)
        self._launch_args = None  # (solver, the kernels' structs), built at the first step of a solver
        self.step_counter = wp.array([int(state.step_count)], dtype=wp.int32, device=self.device)
        self.step_count = int(state.step_count)
        """Host mirror of the device step counter."""
        self._samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._sample_origin = (float(state.time), np.zeros((self._rows, 3)), np.zeros((self._rows, 3)))

    # -- construction, in named steps --------------------------------------------------------------------------
    @staticmethod
    def _place_bodies(model, specs: list[MeshBody]) -> list[tuple[int, int, int]]:
        """(world, spec index, material) of every body, by world then in the order added; a body of every world
        is one entry per world. A world index out of range, or a pair missing between the body's material and a
        particle material of its world, is a ParameterError naming it."""
        W = model.world_count
        particle_world = model.particle_world.numpy()
        particle_material = model.particle_material.numpy()
        entries = []
        for k, spec in enumerate(specs):
            mat = model.materials.index(spec.material)
            if spec.world is not None and spec.world >= W:
                raise ParameterError(f"world ({spec.name})", spec.world, f"an integer in [0, {W - 1}]")
            for w in range(W) if spec.world is None else [spec.world]:
                for m in np.unique(particle_material[particle_world == w]):
                    model.materials.pair(int(m), mat, w)  # a missing pair is a ParameterError naming it
                entries.append((w, k, mat))
        entries.sort(key=lambda e: (e[0], e[1]))
        return entries

    def _vec(self, rows) -> wp.array:
        return wp.array(np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)

    def _f32(self, rows) -> wp.array:
        return wp.array(np.asarray(rows, np.float32).reshape(-1), dtype=float, device=self.device)

    def _upload_meshes(self, entries: list[tuple[int, int, int]], counts: np.ndarray) -> None:
        """The static body arrays (:class:`MeshBodyModel`): one wp.Mesh per distinct geometry, shared by every body
        and world that uses it, each body's bounding sphere, material and reference point, and each world's first
        body."""
        device, specs = self.device, self.specs
        self.meshes: dict[str, wp.Mesh] = {}
        mesh_ids, centers, radii = [], [], []
        for w, k, _ in entries:
            v, idx = _mesh_arrays(specs[k].mesh, f"mesh ({specs[k].name})")
            key = _mesh_key(v, idx)
            if key not in self.meshes:
                # the SAH tree is built on the host for every device, so CPU and CUDA query the same tree (the
                # CUDA default, an LBVH built on the GPU, hung the metering scene's wheel queries on an H100)
                self.meshes[key] = wp.Mesh(points=wp.array(v, dtype=wp.vec3, device=device),
                                           indices=wp.array(idx, dtype=wp.int32, device=device),
                                           bvh_constructor="sah")
            mesh_ids.append(self.meshes[key].id)
            lo, hi = v.min(axis=0).astype(np.float64), v.max(axis=0).astype(np.float64)
            centers.append((lo + hi) / 2)
            radii.append(float(np.linalg.norm(v - (lo + hi) / 2, axis=1).max()) * (1 + 1e-5) + 1e-9)
        self.world_body_start = wp.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), dtype=wp.int32,
                                         device=device)
        self.body_mesh = wp.array(np.array(mesh_ids, np.uint64), dtype=wp.uint64, device=device)
        self.body_material = wp.array(np.array([e[2] for e in entries], np.int32), dtype=wp.int32, device=device)
        self.body_bound_center = self._vec(centers)
        self.body_bound_radius = self._f32(radii)
        refs = [specs[e[1]].reference_point or specs[e[1]].kinematics.axis_point for e in entries]
        self.body_reference_point = self._vec(refs)
        self.body_stride = max(int(counts.max()) if len(counts) else 0, 1)
        """The most bodies any world has."""

    def _upload_kinematics(self) -> None:
        """The motion law of every body (:class:`warpdem.kernels.kinematics.BodyKinematics`): axis, speeds, ramp,
        oscillation, and the velocity tables of all bodies concatenated."""
        kin = self.kinematics
        table_start, times, vels, disps = [0], [], [], []
        for k in kin:
            times += list(k.table_times)
            vels += list(k.table_velocities)
            disps += k.table_displacements().tolist()
            table_start.append(table_start[-1] + len(k.table_times))
        self.body_axis_point = self._vec([k.axis_point for k in kin])
        self.body_axis_direction = self._vec([k.axis_direction for k in kin])
        self.body_angular_speed = self._f32([k.angular_speed for k in kin])
        self.body_ramp_time = self._f32([k.ramp_time for k in kin])
        self.body_velocity = self._vec([k.velocity for k in kin])
        self.body_oscillation_amplitude = self._vec([np.multiply(k.oscillation_amplitude, k.oscillation_direction)
                                                     for k in kin])
        self.body_oscillation_frequency = self._f32([k.oscillation_frequency for k in kin])
        self.body_oscillation_phase = self._f32([k.oscillation_phase for k in kin])
        self.body_table_start = wp.array(np.array(table_start, np.int32), dtype=wp.int32, device=self.device)
        self.table_time = self._f32(times if times else [0.0])
        self.table_velocity = self._vec(vels if vels else [ZERO3])
        self.table_displacement = self._vec(disps if disps else [ZERO3])

    def _allocate_body_state(self) -> None:
        """Pose and twist of each body this step (:class:`MeshBodyState`) and the particles' reaction on it
        (:class:`MeshBodyReaction`), one row per body (at least one)."""
        device = self.device
        self._rows = B = max(self.body_count, 1)
        self.body_transform = wp.zeros(B, dtype=wp.transform, device=device)
        self.body_center = wp.zeros(B, dtype=wp.vec3, device=device)
        self.body_linear_velocity = wp.zeros(B, dtype=wp.vec3, device=device)
        self.body_angular_velocity = wp.zeros(B, dtype=wp.vec3, device=device)
        self.body_force = wp.zeros(B, dtype=wp.vec3, device=device)
        self.body_torque = wp.zeros(B, dtype=wp.vec3, device=device)
        self.body_impulse = wp.zeros(B, dtype=wp.vec3d, device=device)
        self.body_angular_impulse = wp.zeros(B, dtype=wp.vec3d, device=device)

    def _allocate_particle_lists(self, n: int, counts: np.ndarray) -> None:
        """Per particle: the mesh contact slots (keyed by body, with the contact normal), the triangle list
        (kernels.mesh_contacts.MeshCandidates: faces, each body's end, and the body-frame reference position and
        allowance per body of its world, w < 0: none yet) and the step's work lists (MeshWork)."""
        device, slot_count = self.device, self.slot_count
        self.slot_body = wp.full(n * slot_count, -1, dtype=wp.int32, device=device)
        self.slot_normal = wp.zeros(n * slot_count, dtype=wp.vec3, device=device)
        self.slot_tangential_spring = wp.zeros(n * slot_count, dtype=wp.vec3, device=device)
        self.slot_rolling_spring = wp.zeros(n * slot_count, dtype=wp.vec3, device=device)
        self.overflow = wp.zeros(1, dtype=wp.int32, device=device)
        self.candidate_face = wp.zeros(n * self.candidate_capacity, dtype=wp.int32, device=device)
        self.candidate_end = wp.zeros(n * self.body_stride, dtype=wp.int32, device=device)
        self.candidate_reference = wp.full(n * self.body_stride, wp.vec4(0.0, 0.0, 0.0, -1.0), dtype=wp.vec4,
                                           device=device)
        self.candidate_overflow = wp.zeros(1, dtype=wp.int32, device=device)
        self.work_count = wp.zeros(2, dtype=wp.int32, device=device)
        self.work_rebuild = wp.zeros(n, dtype=wp.int32, device=device)
        self.work_contact = wp.zeros(n, dtype=wp.int32, device=device)
        self.work_tally = wp.zeros(2, dtype=wp.int64, device=device)
        """Rebuilt lists and particle-steps with a list, summed since the start, shape [2] (:meth:`work_done`)."""

    # -- stage protocol -------------------------------------------------------------------------------------------
    def _structs(self, solver) -> SimpleNamespace:
        """The kernels' structs (label, bodies, kinematics, body_state, reaction, slots, candidates, work, and the
        particles' contact result of the solver's state: particle_result), built
        once per solver; the label prefixes this stage's launches in the solver's profile ("mesh_contacts"; a
        second mesh stage of the model: "mesh2_contacts")."""
        if self._launch_args is None or self._launch_args[0] is not solver:
            same = [e for e in solver.model.extensions if isinstance(e, MeshBodiesStage)]
            k = next((j for j, e in enumerate(same) if e is self), len(same))
            n = self.model.particle_count
            skin = solver.skin if self.skin is None else self.skin
            structs = SimpleNamespace(
                label="mesh" + (str(k + 1) if k else ""),
                bodies=warp_struct(MeshBodyModel, world_body_start=self.world_body_start, mesh=self.body_mesh,
                                   material=self.body_material, bound_center=self.body_bound_center,
                                   bound_radius=self.body_bound_radius, reference_point=self.body_reference_point,
                                   merge_cos=self.merge_cos),
                kinematics=warp_struct(BodyKinematics, axis_point=self.body_axis_point,
                                       axis_direction=self.body_axis_direction, angular_speed=self.body_angular_speed,
                                       ramp_time=self.body_ramp_time, velocity=self.body_velocity,
                                       oscillation_amplitude=self.body_oscillation_amplitude,
                                       oscillation_frequency=self.body_oscillation_frequency,
                                       oscillation_phase=self.body_oscillation_phase,
                                       table_start=self.body_table_start, table_time=self.table_time,
                                       table_velocity=self.table_velocity, table_displacement=self.table_displacement),
                body_state=warp_struct(MeshBodyState, transform=self.body_transform, center=self.body_center,
                                       linear_velocity=self.body_linear_velocity,
                                       angular_velocity=self.body_angular_velocity),
                reaction=warp_struct(MeshBodyReaction, force=self.body_force, torque=self.body_torque,
                                     impulse=self.body_impulse, angular_impulse=self.body_angular_impulse),
                particle_result=warp_struct(ParticleResult, force=solver.state.particle_force,
                                            torque=solver.state.particle_torque,
                                            contact_count=solver.state.particle_contact_count),
                slots=warp_struct(ContactSlots, count=self.slot_count, particle_stride=self.slot_count, slot_stride=1,
                                  key=self.slot_body, tangential_spring=self.slot_tangential_spring,
                                  rolling_spring=self.slot_rolling_spring),
                candidates=warp_struct(MeshCandidates, capacity=self.candidate_capacity, body_stride=self.body_stride,
                                       particle_count=n, skin=float(skin), face=self.candidate_face,
                                       end=self.candidate_end, reference=self.candidate_reference),
                # the rebuild and contact launches stride over the work lists with at most this many threads
                work=warp_struct(MeshWork, count=self.work_count, rebuild=self.work_rebuild, contact=self.work_contact,
                                 tally=self.work_tally, rebuild_threads=min(n, REBUILD_THREADS),
                                 contact_threads=min(n, CONTACT_THREADS)),
            )
            self._launch_args = (solver, structs)
        return self._launch_args[1]

    def before_contacts(self, solver) -> None:
        self._dt = solver.dt
        if self.body_count == 0:
            return
        k = self._structs(solver)
        launch_update_body_poses(solver, f"{k.label}_poses", dt=solver.dt, kinematics=k.kinematics,
                                 step_counter_in=self.step_counter, body_state_out=k.body_state,
                                 reaction_out=k.reaction)

    def contacts(self, solver) -> None:
        """The work of the step (stale lists, particles with a list), the rebuilds, then the contacts; here
        rather than in ``before_contacts`` so the lists see the poses as every stage left them (a gap effect may
        turn a body after the poses)."""
        if self.body_count == 0:
            return
        k = self._structs(solver)
        launch_find_mesh_work(solver, f"{k.label}_work", particles=solver.particle_model, bodies=k.bodies,
                              particle_state_in=solver.particle_state, body_state_in=k.body_state,
                              candidates=k.candidates, slots=k.slots, work_out=k.work)
        launch_rebuild_mesh_candidates(solver, f"{k.label}_rebuild", particles=solver.particle_model, bodies=k.bodies,
                                       particle_state_in=solver.particle_state, body_state_in=k.body_state,
                                       candidates=k.candidates, slots=k.slots, work_out=k.work,
                                       overflow_out=self.candidate_overflow)
        launch_particle_mesh_contacts(solver, f"{k.label}_contacts", particles=solver.particle_model,
                                      contact=solver.contact_tables, bodies=k.bodies,
                                      particle_state_in=solver.particle_state, body_state_in=k.body_state,
                                      candidates=k.candidates, work=k.work, slots=k.slots,
                                      slot_normal_out=self.slot_normal, particle_result_out=k.particle_result,
                                      reaction_out=k.reaction, overflow_out=self.overflow)

    def after_integrate(self, solver) -> None:
        k = self._structs(solver)
        launch_finish_mesh_step(solver, f"{k.label}_finish", step_counter_out=self.step_counter, work=k.work)

    def advance_clock(self, solver, steps: int) -> None:
        self.step_count += steps

    def check(self, solver) -> None:
        listed = int(self.candidate_overflow.numpy()[0])
        if listed:
            raise CapacityError(
                f"particle-mesh triangle lists overflowed {listed} times by t = {solver.state.time:.6g} s: a "
                f"particle had more than candidate_capacity = {self.candidate_capacity} triangles within its radius "
                f"+ skin ({self._structs(solver).candidates.skin:.3g} m) on the bodies of its world; raise "
                f"MeshBodies(candidate_capacity=...) (add_mesh_body(..., candidate_capacity=...)) or lower its "
                f"skin, or check the mesh (a broken tree: more than 4096 triangles met by one query)"
            )
        overflow = int(self.overflow.numpy()[0])
        if overflow:
            raise CapacityError(
                f"particle-mesh contacts overflowed {overflow} times by t = {solver.state.time:.6g} s: a particle "
                f"touched more than {self.slot_count} mesh surfaces (slot_count) or more than 8 distinct surfaces "
                f"of one body; raise MeshBodies(slot_count=...), or check for particles pushed through a wall"
            )

    def listed_triangles(self) -> np.ndarray:
        """Triangles in each particle's list now (all bodies of its world), shape [particle_count]."""
        ends = self.candidate_end.numpy().reshape(self.body_stride, self.model.particle_count)
        return ends.max(axis=0)  # each body's end is where the next one starts: the largest is the total

    def work_done(self) -> tuple[int, int]:
        """(triangle lists rebuilt, particle-steps with a list) since the start: per particle and step, the
        rebuild rate and the share of particles whose mesh contacts are computed."""
        rebuilt, listed = self.work_tally.numpy()
        return int(rebuilt), int(listed)

    def wall_materials(self, model) -> set[tuple[int, int]]:
        """(world, material) of every body, for the time-step advice (``ContactModel.advise``)."""
        return {(int(w), int(mat)) for w, mat in zip(self.body_world, self.body_material.numpy())}

    # -- user outputs ---------------------------------------------------------------------------------------------
    def index(self, name: str, world: int = 0) -> int:
        """Index of the body called ``name`` in ``world``."""
        for b, (n, w) in enumerate(zip(self.body_names, self.body_world)):
            if n == name and w == world:
                return b
        known = sorted({f"{n} (world {w})" for n, w in zip(self.body_names, self.body_world)})
        raise ParameterError("body", f"{name} (world {world})", "one of " + ", ".join(known))

    def _body(self, body) -> int:
        if isinstance(body, str):
            return self.index(body)
        if isinstance(body, tuple):
            return self.index(*body)
        if not isinstance(body, (int, np.integer)) or not 0 <= body < self.body_count:
            raise ParameterError("body", body, f"a name, (name, world) or an index in [0, {self.body_count - 1}]")
        return int(body)

    def force(self, body) -> np.ndarray:
        """Reaction force on the body in the last step [N], shape [3]."""
        return self.body_force.numpy()[self._body(body)].astype(np.float64)

    def torque(self, body) -> np.ndarray:
        """Reaction torque on the body about its reference point in the last step [N m], shape [3]."""
        return self.body_torque.numpy()[self._body(body)].astype(np.float64)

    def pose(self, body, time: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(R [3, 3], s [3] m) of the body at ``time`` [s] (default: the stage clock, host side)."""
        b = self._body(body)
        t = self.step_count * self._dt if time is None else float(time)
        return self.kinematics[b].pose(t)

    def record(self, solver) -> None:
        """Sample the reactions (a ``Solver.run`` callback: ``callback=stage.record``): device copies, no host read;
        :meth:`history` reads them."""
        self._samples.append((solver.state.time, wp.clone(self.body_impulse), wp.clone(self.body_angular_impulse),
                              wp.clone(self.body_force), wp.clone(self.body_torque)))

    def _host_samples(self) -> list:
        """The samples with their arrays on the host (float64), converted once."""
        for k, s in enumerate(self._samples):
            if isinstance(s[1], wp.array):
                self._samples[k] = (s[0], *(a.numpy().astype(np.float64) for a in s[1:]))
        return self._samples

    def history(self, body) -> dict[str, np.ndarray]:
        """Time history of the samples taken by :meth:`record` for one body: ``time`` [k] s, ``force_mean`` [k, 3]
        N and ``torque_mean`` [k, 3] N m averaged over each interval since the previous sample (from the
        time integrals, so no step is missed), ``force_last`` / ``torque_last`` [k, 3] of the sampled step."""
        b = self._body(body)
        t0, i0, a0 = self._sample_origin
        samples = self._host_samples()
        times = np.array([t0] + [s[0] for s in samples])
        imp = np.stack([i0[b]] + [s[1][b] for s in samples])
        ang = np.stack([a0[b]] + [s[2][b] for s in samples])
        span = np.diff(times)[:, None]
        span[span <= 0] = np.nan
        return dict(time=times[1:], force_mean=np.diff(imp, axis=0) / span, torque_mean=np.diff(ang, axis=0) / span,
                    force_last=np.array([s[3][b] for s in samples]).reshape(-1, 3),
                    torque_last=np.array([s[4][b] for s in samples]).reshape(-1, 3))

    _dt = 0.0

    def sync_clock(self, state) -> None:
        """Set the device clock to ``state.step_count`` (after restoring a checkpoint into ``state``)."""
        self.step_count = int(state.step_count)
        self.step_counter.assign(np.array([self.step_count], np.int32))

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the poses, reactions and their
        integrals, the contact slots, the particles' triangle lists and the work counters, the clocks and the
        reaction samples of :meth:`record` (time [s]; impulse, angular impulse, force, torque [B, 3]). The meshes and
        kinematic laws are the build's."""
        per_body = HostArray(np.float64, (max(self.body_count, 1), 3))
        return {**warp_arrays(self, "body_transform", "body_center", "body_linear_velocity", "body_angular_velocity",
                              "body_force", "body_torque", "body_impulse", "body_angular_impulse", "slot_body",
                              "slot_normal", "slot_tangential_spring", "slot_rolling_spring", "overflow",
                              "candidate_face", "candidate_end", "candidate_reference", "candidate_overflow",
                              "work_count", "work_rebuild", "work_contact", "work_tally", "step_counter"),
                "step_count": int, "_dt": float, "_samples": Rows(float, per_body, per_body, per_body, per_body)}


__all__ = ["Kinematics", "MeshBody", "MeshBodies", "MeshBodiesStage", "add_mesh_body"]
