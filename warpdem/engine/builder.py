"""ModelBuilder: materials, pairs, particles, analytic walls and worlds on the host, then ``finalize`` to arrays."""

from __future__ import annotations

import contextvars
import math
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import warp as wp

from warpdem.errors import CapacityError, ParameterError, check_range
from warpdem.engine.contact_model import ContactModel
from warpdem.engine.materials import Material, MaterialTable, PairProperties
from warpdem.engine.warp_logging import init_warp
from warpdem.engine.types import CONTACT_SLOTS, WALL_SLOTS, Model, State
from warpdem.kernels.contact_slots import SLOT_LIMIT


_FINALIZE_HOOKS: contextvars.ContextVar = contextvars.ContextVar("warpdem_finalize_hooks", default=())
"""The edits of the enclosing :func:`finalize_hook` blocks, outermost first."""


@contextmanager
def finalize_hook(fn):
    """Inside the block, every :meth:`ModelBuilder.finalize` first calls ``fn(builder)``: how an effect (gap
    diagnosis, :func:`warpdem.calibration.gap.effects.build_with_effects`) edits a scene as it is built — add a
    stage, a material, change kinematics — through the builder's public editing API, without editing the scene.

    Why a scoped hook and not an argument: a scene's ``build(worlds, seeds, device)`` makes its own builder, so
    the caller never holds it; passing the edit in would change the Scene protocol and every scene's ``build``.
    The hook is explicit where it acts (the first step of ``finalize``, before any check, so the edits are
    checked like the scene's own) and bounded: a context variable, not a module global, so it holds only inside
    the ``with`` block, in that thread or asyncio task (a thread started inside does not inherit it), and is
    undone on exit, also on error. Blocks nest; the outer block's edit runs first. Tested in
    tests/test_builder_editing.py."""
    token = _FINALIZE_HOOKS.set(_FINALIZE_HOOKS.get() + (fn,))
    try:
        yield
    finally:
        _FINALIZE_HOOKS.reset(token)


def resolve_device(device=None) -> wp.context.Device:
    """The user's device, or CUDA when present, else the CPU. Asking for CUDA without one is a clear error.
    Initialises Warp quietly on first use (:func:`warpdem.engine.warp_logging.init_warp`)."""
    init_warp()
    if device is None:
        return wp.get_device("cuda:0") if wp.is_cuda_available() else wp.get_device("cpu")
    name = str(device)
    if name.startswith("cuda") and not wp.is_cuda_available():
        raise ParameterError("device", name, "'cpu' (no CUDA device is available on this machine)")
    try:
        return wp.get_device(name)
    except Exception:
        known = ", ".join(d.alias for d in wp.get_devices())
        raise ParameterError("device", name, f"one of: {known}") from None


class ModelBuilder:
    """Collects a scene on the host.

    Example::

        b = ModelBuilder()
        b.add_material(Material("fertilizer", poisson_ratio=0.314, density=1580, youngs_modulus=9.8e7))
        b.set_pair("fertilizer", "fertilizer", restitution=0.421, sliding_friction=0.413, rolling_friction=0.181)
        b.add_plane((0, 0, 0), (0, 0, 1), "fertilizer")
        b.add_particle((0, 0, 0.01), 0.002, "fertilizer")
        model, state = b.finalize(device="cpu")
    """

    def __init__(self, world_count: int = 1):
        if not isinstance(world_count, int) or world_count < 1:
            raise ParameterError("world_count", world_count, "an integer ≥ 1")
        self.world_count = world_count
        self.materials = MaterialTable()
        self._q: list[np.ndarray] = []
        self._qd: list[np.ndarray] = []
        self._omega: list[np.ndarray] = []
        self._radius: list[np.ndarray] = []
        self._material: list[np.ndarray] = []
        self._world: list[np.ndarray] = []
        self._active: list[np.ndarray] = []
        self._body: list[np.ndarray] = []
        self.planes: list[dict] = []
        self._factories: list = []
        self.stages: list = []
        """Builders of extra stages (mesh bodies, clumps, effects): objects with ``finalize(model, state)``
        returning the stage object that the solver calls (see :class:`warpdem.engine.solver.Stage`)."""
        self.gravity = (0.0, 0.0, -9.81)
        self.domain_lower = None
        self.domain_upper = None
        self.min_contact_slots = 1
        """Floor on ``finalize(contact_slots=…)``: what a model change needs whatever the scene asked for (the
        spheres of multi-sphere clumps touch a neighbour granule once per member, so a pack of clumps needs
        about twice a sphere pack's slots)."""

    # -- materials ---------------------------------------------------------------------------------------------
    def add_material(self, material: Material | str, **kwargs) -> int:
        """Add a material (a :class:`Material`, or its name and keyword fields). Returns its index."""
        if isinstance(material, str):
            material = Material(material, **kwargs)
        return self.materials.add(material)

    def set_pair(
        self,
        a,
        b,
        restitution: float,
        sliding_friction: float,
        rolling_friction: float,
        cohesion_energy_density: float = 0.0,
        world: int | None = None,
    ) -> None:
        """Contact properties of materials a and b (symmetric), for every world or for one ``world``."""
        if world is not None:
            self._check_world(world)
        self.materials.set_pair(
            a, b, PairProperties(restitution, sliding_friction, rolling_friction, cohesion_energy_density), world
        )

    # -- particles ---------------------------------------------------------------------------------------------
    def _check_world(self, world) -> int:
        if not isinstance(world, (int, np.integer)) or not 0 <= int(world) < self.world_count:
            raise ParameterError("world", world, f"an integer in [0, {self.world_count - 1}]")
        return int(world)

    def add_particles(
        self,
        positions,
        radii,
        material,
        velocities=None,
        angular_velocities=None,
        world: int = 0,
        active: bool = True,
        body: int = -1,
    ) -> np.ndarray:
        """Add spheres (positions [n, 3] m, radii [n] or scalar m). Returns their indices.

        ``active=False`` reserves capacity for a factory: the slots exist but take no part until activated.
        ``body`` ≥ 0 marks the spheres as members of that clump (see the clump stage).
        """
        q = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = q.shape[0]
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,)).copy()
        if n and (not np.all(np.isfinite(q))):
            raise ParameterError("particle.position", "non-finite value", "finite coordinates [m]")
        if n and (not np.all(np.isfinite(r)) or r.min() <= 0.0):
            raise ParameterError("particle.radius", float(r.min()), "a radius > 0 [m]")
        mat = self.materials.index(material)
        w = self._check_world(world)
        qd = np.zeros((n, 3)) if velocities is None else np.broadcast_to(np.asarray(velocities, float), (n, 3))
        om = (
            np.zeros((n, 3))
            if angular_velocities is None
            else np.broadcast_to(np.asarray(angular_velocities, float), (n, 3))
        )
        start = self.particle_count
        self._q.append(q)
        self._qd.append(np.array(qd))
        self._omega.append(np.array(om))
        self._radius.append(r)
        self._material.append(np.full(n, mat, np.int32))
        self._world.append(np.full(n, w, np.int32))
        self._active.append(np.full(n, 1 if active else 0, np.int32))
        self._body.append(np.full(n, int(body), np.int32))
        return np.arange(start, start + n)

    def add_particle(self, position, radius, material, velocity=(0, 0, 0), angular_velocity=(0, 0, 0), world=0):
        """Add one sphere; returns its index."""
        return int(self.add_particles([position], [radius], material, [velocity], [angular_velocity], world)[0])

    def reserve(self, count: int, radius: float, material, world: int = 0) -> np.ndarray:
        """Reserve ``count`` inactive slots (for a factory) of up to ``radius`` [m] in ``world``."""
        if not isinstance(count, (int, np.integer)) or count < 0:
            raise ParameterError("reserve.count", count, "an integer ≥ 0")
        return self.add_particles(np.zeros((count, 3)), radius, material, world=world, active=False)

    def add_factory(self, factory, count: int, radius: float, material) -> np.ndarray:
        """Reserve ``count`` inactive slots of ``radius`` [m] (the largest the factory draws) and ``material``
        in the world of ``factory`` (a :class:`warpdem.engine.particles.Factory`, which fills them during the run, see
        :class:`warpdem.engine.insertion.FactoryFeeder`). The factory is listed (:meth:`world_factories`), so that an
        effect sees the fill a scene asks for. Returns the slot indices."""
        slots = self.reserve(count, radius, material, world=self._check_world(factory.world))
        self._factories.append(factory)
        return slots

    def world_factories(self, world: int) -> list:
        """The factories :meth:`add_factory` registered in ``world`` (edit their size distribution, not their
        slots)."""
        w = self._check_world(world)
        return [f for f in self._factories if int(f.world) == w]

    @property
    def particle_count(self) -> int:
        return int(sum(len(r) for r in self._radius))

    # -- walls -------------------------------------------------------------------------------------------------
    def add_plane(self, point, normal, material, world: int | None = None, velocity=(0.0, 0.0, 0.0)) -> list[int]:
        """An infinite plane through ``point`` [m] with ``normal`` pointing to the particles' side.
        ``world=None`` adds it to every world. Returns the plane indices (one per world)."""
        n = np.asarray(normal, dtype=np.float64)
        length = float(np.linalg.norm(n))
        if not np.isfinite(length) or length < 1e-12:
            raise ParameterError("plane.normal", tuple(n.tolist()), "a non-zero vector")
        mat = self.materials.index(material)
        worlds = range(self.world_count) if world is None else [self._check_world(world)]
        out = []
        for w in worlds:
            self.planes.append(
                dict(point=np.asarray(point, float), normal=n / length, material=mat, world=w,
                     velocity=np.asarray(velocity, float))
            )
            out.append(len(self.planes) - 1)
        return out

    def add_box(self, lower, upper, material, world: int | None = None, open_top: bool = True) -> list[int]:
        """A box of inward-facing planes from ``lower`` to ``upper`` [m] (z up); no lid when ``open_top``."""
        lo = np.asarray(lower, float)
        hi = np.asarray(upper, float)
        if np.any(hi <= lo):
            raise ParameterError("box.upper", tuple(hi.tolist()), f"every coordinate above lower {tuple(lo.tolist())}")
        out = []
        for axis in range(3):
            e = np.zeros(3)
            e[axis] = 1.0
            out += self.add_plane(lo, e, material, world)
            if not (open_top and axis == 2):
                out += self.add_plane(hi, -e, material, world)
        return out

    def set_domain(self, lower, upper) -> None:
        """Particles whose centre leaves this box [m] are deactivated and counted per world."""
        lo = np.asarray(lower, float)
        hi = np.asarray(upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise ParameterError("domain", (tuple(lo.tolist()), tuple(hi.tolist())), "lower < upper, 3 coordinates each")
        self.domain_lower, self.domain_upper = tuple(lo), tuple(hi)

    # -- editing what a scene added (the public API of effects and tools) ----------------------------------------
    def _locate(self, index) -> tuple[int, int]:
        """(block, row) of particle ``index`` in the host lists."""
        i = int(index)
        if not 0 <= i < self.particle_count:
            raise ParameterError("particle index", index, f"an integer in [0, {self.particle_count - 1}]")
        for k, r in enumerate(self._radius):
            if i < len(r):
                return k, i
            i -= len(r)
        raise AssertionError("unreachable")

    def spheres(self, world: int, active: bool = True) -> "SphereView":
        """The free spheres (not clump members) of ``world``: the active ones (``active=True``: what a scene
        placed), or the reserved inactive slots of its factories (``active=False``). A view: writing its
        ``radius`` writes the builder."""
        w = self._check_world(world)
        index = [np.flatnonzero((wd == w) & ((a == 1) == active) & (b < 0)) + start
                 for wd, a, b, start in zip(self._world, self._active, self._body, self._block_starts())]
        return SphereView(self, np.concatenate(index) if index else np.zeros(0, int))

    def _block_starts(self) -> list[int]:
        return list(np.cumsum([0] + [len(r) for r in self._radius])[:-1])

    def particle_material_names(self, world: int | None = None) -> list[str]:
        """Names of the materials of the particles (every slot, reserved ones too) of ``world`` (None: all)."""
        if not self._material:
            return []
        mat = np.concatenate(self._material)
        if world is not None:
            mat = mat[np.concatenate(self._world) == self._check_world(world)]
        return [self.materials.materials[int(i)].name for i in np.unique(mat)]

    def pair(self, a, b, world: int) -> PairProperties:
        """Contact properties of materials ``a`` and ``b`` in ``world`` (ParameterError when not set)."""
        return self.materials.pair(self.materials.index(a), self.materials.index(b), self._check_world(world))

    def world_planes(self, world: int) -> list["PlaneView"]:
        """The analytic planes of ``world``, in the order they were added."""
        w = self._check_world(world)
        return [PlaneView(self, i) for i, p in enumerate(self.planes) if p["world"] == w]

    def set_plane_material(self, plane: int, material) -> None:
        """Give plane ``plane`` (an index from :meth:`add_plane` or :attr:`PlaneView.index`) another material."""
        if not isinstance(plane, (int, np.integer)) or not 0 <= int(plane) < len(self.planes):
            raise ParameterError("plane", plane, f"a plane index in [0, {len(self.planes) - 1}]")
        self.planes[int(plane)]["material"] = self.materials.index(material)

    def sphere_support(self, index) -> tuple["PlaneView", float] | None:
        """The plane a free sphere rests on or near (its world's plane with the smallest gap, if that gap is
        below one radius) and the gap [m] between the sphere and it (≥ 0 resting, < 0 overlapping); None if no
        plane is that close."""
        k, i = self._locate(index)
        q, r = self._q[k][i], float(self._radius[k][i])
        best = None
        for plane in self.world_planes(int(self._world[k][i])):
            gap = float(np.dot(q - plane.point, plane.normal)) - r
            if gap < r and (best is None or gap < best[1]):
                best = (plane, gap)
        return best

    def replace_sphere_with_clump(self, index, clump, orientation=None) -> int:
        """Replace the free sphere ``index`` by ``clump`` (a :class:`warpdem.engine.clumps.Clump` of the sphere's
        material density) with its centre of mass where the sphere's centre was, the sphere's velocity and
        angular velocity, and ``orientation`` (x, y, z, w; None = as defined). Seated like the sphere: if the
        sphere rests on a plane (:meth:`sphere_support`), the clump is moved along that plane's normal so that
        its lowest member has the sphere's gap to it (neither overlapping the support nor hovering above it).
        The sphere's slot stays, inactive (indices the scene keeps stay valid). Returns the clump id."""
        from warpdem.engine.clump_stage import add_clump
        from warpdem.engine.clumps import quaternion_to_matrix

        k, i = self._locate(index)
        if self._body[k][i] >= 0 or not self._active[k][i]:
            raise ParameterError("particle index", index, "an active free sphere (not a clump member, not reserved)")
        position = np.array(self._q[k][i], float)
        support = self.sphere_support(index)
        if support is not None:
            plane, gap = support
            turn = np.eye(3) if orientation is None else quaternion_to_matrix(orientation)
            lever = clump.body_offsets @ (turn @ quaternion_to_matrix(clump.orientation)).T
            member_gap = (position + lever - plane.point) @ plane.normal - clump.sphere_radii
            position = position + (gap - float(member_gap.min())) * plane.normal
        material = self.materials.materials[int(self._material[k][i])].name
        cid = add_clump(self, clump, position, orientation=orientation, velocity=self._qd[k][i],
                        angular_velocity=self._omega[k][i], material=material, world=int(self._world[k][i]))
        self._active[k][i] = 0
        return cid

    def mesh_bodies(self, world: int | None = None) -> list:
        """The mesh bodies (:class:`warpdem.engine.bodies.MeshBody`, read-only: edit with :meth:`set_mesh_kinematics`)
        that ``world`` sees (None: every body as added)."""
        from warpdem.engine.bodies import MeshBodies

        stage = self.find_stage(MeshBodies)
        bodies = [] if stage is None else list(stage.bodies)
        if world is None:
            return bodies
        w = self._check_world(world)
        return [b for b in bodies if b.world is None or b.world == w]

    def set_mesh_kinematics(self, name: str, world: int, kinematics) -> None:
        """Give mesh body ``name`` other kinematics in ``world`` only: a body of every world is split into one
        per world first, so the other worlds keep what they had."""
        from warpdem.engine.bodies import MeshBodies

        w = self._check_world(world)
        stage = self.find_stage(MeshBodies)
        hit = [] if stage is None else [k for k, b in enumerate(stage.bodies)
                                        if b.name == name and (b.world is None or b.world == w)]
        if not hit:
            names = sorted({b.name for b in self.mesh_bodies(w)})
            raise ParameterError("mesh body", name, f"a body of world {w}: " + (", ".join(names) or "none"))
        k = hit[0]
        body = stage.bodies[k]
        if body.world is None:
            stage.bodies[k:k + 1] = [replace(body, world=v) for v in range(self.world_count)]
            k += w
        stage.bodies[k] = replace(stage.bodies[k], kinematics=kinematics)

    # -- finalize ----------------------------------------------------------------------------------------------
    def finalize(
        self,
        device=None,
        rolling_model: str | None = None,
        rolling_damping: float | None = None,
        contact_slots: int = CONTACT_SLOTS,
        wall_slots: int = WALL_SLOTS,
        cell_size: float | None = None,
        contact_layout: str | None = None,
        contact_model: ContactModel | None = None,
    ) -> tuple[Model, State]:
        """Build the device arrays. ``contact_model``: the contact laws (default :class:`ContactModel`'s,
        Hertz–Mindlin with EPSD rolling); ``rolling_model`` (a name of
        :data:`warpdem.engine.contact_model.ROLLING_MODELS`) and ``rolling_damping`` are the short form for the
        default contact model with that rolling law. ``contact_layout``: 'particle-major' or 'slot-major' contact
        slots (default: slot-major on CUDA, particle-major on the CPU; see :attr:`Model.contact_slot_major`;
        results are the same either way).

        The steps: the edits of the enclosing :func:`finalize_hook` blocks, the options checked, then the particle
        arrays, the per-world pair tables, the planes and the domain, the Model and State, and last the stages
        (:meth:`add_stage`), each finding the ones before it in ``model.extensions``."""
        for hook in _FINALIZE_HOOKS.get():
            hook(self)
        device = resolve_device(device)
        contact_model = _contact_model(contact_model, rolling_model, rolling_damping)
        contact_slots = self._check_options(contact_slots, wall_slots, contact_layout)
        particles = self._particle_arrays()
        cell_size = _cell_size(cell_size, float(particles["radius"].max()))
        pairs = self._pair_tables(contact_model, particles)
        planes, world_plane_start = self._planes_by_world()
        lower, upper = self._domain(particles["q"])
        arrays = _DeviceArrays(device)
        model = Model(
            device=device,
            particle_count=self.particle_count,
            world_count=self.world_count,
            material_count=len(self.materials.materials),
            materials=self.materials,
            contact=contact_model,
            particle_radius=arrays.f32(particles["radius"]),
            particle_mass=arrays.f32(particles["mass"]),
            particle_inv_mass=arrays.f32(1.0 / particles["mass"]),
            particle_inv_inertia=arrays.f32(1.0 / particles["inertia"]),
            particle_material=arrays.i32(particles["material"]),
            particle_world=arrays.i32(particles["world"]),
            particle_body=arrays.i32(np.concatenate(self._body)),
            pair_youngs=arrays.f32(pairs["youngs"]),
            pair_shear=arrays.f32(pairs["shear"]),
            pair_damping=arrays.f32(pairs["damping"]),
            pair_sliding=arrays.f32(pairs["sliding"]),
            pair_rolling=arrays.f32(pairs["rolling"]),
            pair_cohesion=arrays.f32(pairs["cohesion"]),
            world_plane_start=arrays.i32(world_plane_start),
            plane_point=arrays.vec3([p["point"] for p in planes]),
            plane_normal=arrays.vec3([p["normal"] for p in planes]),
            plane_velocity=arrays.vec3([p["velocity"] for p in planes]),
            plane_material=arrays.i32([p["material"] for p in planes]),
            plane_world=np.array([p["world"] for p in planes], np.int32),
            gravity=tuple(float(g) for g in self.gravity),
            domain_lower=lower,
            domain_upper=upper,
            cell_size=float(cell_size),
            contact_slot_count=contact_slots,
            wall_slot_count=wall_slots,
            contact_slot_major=(device.is_cuda if contact_layout is None else contact_layout == "slot-major"),
        )
        state = self._state(arrays, particles["q"], contact_slots, wall_slots)
        for stage_builder in self.stages:
            model.extensions.append(stage_builder.finalize(model, state))
        return model, state

    def _check_options(self, contact_slots, wall_slots, contact_layout) -> int:
        """Refuse bad slot counts and layouts and an empty model (naming the field). Returns the contact slots
        raised to :attr:`min_contact_slots`."""
        if contact_layout not in (None, "particle-major", "slot-major"):
            raise ParameterError("contact_layout", contact_layout, "'particle-major', 'slot-major' or None")
        for name, value in (("contact_slots", contact_slots), ("wall_slots", wall_slots),
                            ("min_contact_slots", self.min_contact_slots)):
            if not isinstance(value, int) or not 1 <= value <= SLOT_LIMIT:
                raise ParameterError(name, value, f"an integer in [1, {SLOT_LIMIT}]")
        if self.particle_count == 0:
            raise ParameterError("particles", 0, "at least one particle (or reserved slot)")
        return max(contact_slots, self.min_contact_slots)

    def _particle_arrays(self) -> dict[str, np.ndarray]:
        """The particles on the host, [particle_count] each ([particle_count, 3] for ``q``): position, radius,
        material, world, and the solid sphere's mass m = ρ 4/3 π R³ [kg] and inertia 2/5 m R² [kg m²]."""
        radius = np.concatenate(self._radius)
        material = np.concatenate(self._material)
        density = np.array([m.density for m in self.materials.materials])[material]
        mass = density * (4.0 / 3.0) * math.pi * radius**3
        return dict(q=np.concatenate(self._q), radius=radius, material=material, world=np.concatenate(self._world),
                    mass=mass, inertia=0.4 * mass * radius**2)

    def _pair_tables(self, contact_model: ContactModel, particles: dict) -> dict[str, np.ndarray]:
        """The per-world pair tables [W, M, M] (the ``pair_*`` arrays of :class:`Model`): every pair of materials
        that meet in a world (particle–particle or particle–plane) must have properties; the others stay 0."""
        materials = self.materials.materials
        M = len(materials)
        tables = {k: np.zeros((self.world_count, M, M)) for k in ("youngs", "shear", "damping", "sliding", "rolling",
                                                                  "cohesion")}
        plane_mats = {(p["world"], p["material"]) for p in self.planes}
        used = {(int(w), int(m)) for w, m in zip(particles["world"], particles["material"])}
        for w in range(self.world_count):
            for a in range(M):
                for b in range(M):
                    tables["youngs"][w, a, b] = contact_model.effective_youngs_modulus(materials[a], materials[b])
                    tables["shear"][w, a, b] = contact_model.effective_shear_modulus(materials[a], materials[b])
                    needed = (w, a) in used and ((w, b) in used or (w, b) in plane_mats)
                    try:
                        p = self.materials.pair(a, b, w)
                    except ParameterError:
                        if needed:
                            raise
                        continue
                    tables["damping"][w, a, b] = contact_model.damping(p.restitution)
                    tables["sliding"][w, a, b] = p.sliding_friction
                    tables["rolling"][w, a, b] = p.rolling_friction
                    tables["cohesion"][w, a, b] = p.cohesion_energy_density
        return tables

    def _planes_by_world(self) -> tuple[list[dict], np.ndarray]:
        """The planes sorted by world (each world's planes contiguous) and world_plane_start [W + 1]."""
        order = sorted(range(len(self.planes)), key=lambda i: self.planes[i]["world"])
        planes = [self.planes[i] for i in order]
        W = self.world_count
        counts = np.bincount([p["world"] for p in planes], minlength=W) if planes else np.zeros(W, int)
        return planes, np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

    def _domain(self, q: np.ndarray) -> tuple[tuple, tuple]:
        """(lower, upper) of the domain [m]: :meth:`set_domain`'s, else the active particles' box grown by ten
        times its largest side (at least 1 m) every way."""
        if self.domain_lower is not None:
            return self.domain_lower, self.domain_upper
        active = np.concatenate(self._active).astype(bool)
        pts = q[active] if active.any() else q
        span = max(float(np.ptp(pts, axis=0).max()), 1.0)
        return tuple((pts.min(axis=0) - 10.0 * span).tolist()), tuple((pts.max(axis=0) + 10.0 * span).tolist())

    def _state(self, arrays: "_DeviceArrays", q: np.ndarray, contact_slots: int, wall_slots: int) -> State:
        """The initial State: the particles as added, no forces, every contact slot free with zero history."""
        n, device = self.particle_count, arrays.device
        zeros3 = lambda k: wp.zeros(k, dtype=wp.vec3, device=device)  # noqa: E731
        return State(
            particle_q=arrays.vec3(q),
            particle_qd=arrays.vec3(np.concatenate(self._qd)),
            particle_omega=arrays.vec3(np.concatenate(self._omega)),
            particle_active=arrays.i32(np.concatenate(self._active)),
            particle_force=zeros3(n),
            particle_torque=zeros3(n),
            particle_contact_count=wp.zeros(n, dtype=wp.int32, device=device),
            contact_partner=wp.full(n * contact_slots, -1, dtype=wp.int32, device=device),
            contact_tangential_spring=zeros3(n * contact_slots),
            contact_rolling_spring=zeros3(n * contact_slots),
            wall_key=wp.full(n * wall_slots, -1, dtype=wp.int32, device=device),
            wall_tangential_spring=zeros3(n * wall_slots),
            wall_rolling_spring=zeros3(n * wall_slots),
            world_left_domain=wp.zeros(self.world_count, dtype=wp.int32, device=device),
            neighbor_reference_q=wp.full(n, wp.vec3(np.inf, np.inf, np.inf), dtype=wp.vec3, device=device),
        )

    def add_stage(self, stage_builder) -> None:
        """Register a stage builder (meshes, clumps, effects) to be finalized with the model, after those
        registered before it (so its ``finalize`` finds their stages in ``model.extensions``)."""
        self.stages.append(stage_builder)

    def find_stage(self, cls):
        """The first registered stage builder of type ``cls``, or None."""
        return next((s for s in self.stages if isinstance(s, cls)), None)


def _contact_model(contact_model: ContactModel | None, rolling_model, rolling_damping) -> ContactModel:
    """``contact_model``, or the default :class:`ContactModel` with the short form's rolling law and damping
    (only those given: the defaults are ContactModel's)."""
    if contact_model is not None:
        if rolling_model is not None or rolling_damping is not None:
            raise ParameterError("rolling_model", rolling_model, "None when contact_model is given",
                                 "set the rolling law in the ContactModel")
        return contact_model
    short = {"rolling": rolling_model, "rolling_damping": rolling_damping}
    return ContactModel(**{k: v for k, v in short.items() if v is not None})


def _cell_size(cell_size: float | None, max_radius: float) -> float:
    """The broad-phase cell edge [m]: the largest contact distance 2 R_max by default, never below it."""
    if cell_size is None:
        return 2.0 * max_radius
    if cell_size < 2.0 * max_radius:
        raise ParameterError("cell_size", cell_size, f"≥ 2 × largest radius = {2 * max_radius:g} m")
    return cell_size


class _DeviceArrays:
    """Host values to float32 / int32 / vec3 Warp arrays on one device (flattened; vec3 from [n, 3])."""

    def __init__(self, device):
        self.device = device

    def f32(self, values) -> wp.array:
        return wp.array(np.asarray(values, np.float32).ravel(), dtype=float, device=self.device)

    def i32(self, values) -> wp.array:
        return wp.array(np.asarray(values, np.int32).ravel(), dtype=wp.int32, device=self.device)

    def vec3(self, rows) -> wp.array:
        return wp.array(np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)


class SphereView:
    """Free spheres of one world of a :class:`ModelBuilder` (from :meth:`ModelBuilder.spheres`).

    ``index`` [n] int: their particle indices. ``radius`` [n] m (settable, a copy when read), ``position``
    [n, 3] m, ``velocity`` [n, 3] m/s, ``material`` [n] material names; ``len(view)`` is n."""

    def __init__(self, builder: ModelBuilder, index: np.ndarray):
        self.builder = builder
        self.index = np.asarray(index, int)
        self._rows = [builder._locate(i) for i in self.index]

    def __len__(self) -> int:
        return len(self.index)

    def _gather(self, lists) -> np.ndarray:
        return np.array([lists[k][i] for k, i in self._rows])

    @property
    def radius(self) -> np.ndarray:
        return self._gather(self.builder._radius).reshape(-1)

    @radius.setter
    def radius(self, values) -> None:
        r = np.broadcast_to(np.asarray(values, float), (len(self),))
        if len(self) and (not np.all(np.isfinite(r)) or r.min() <= 0.0):
            raise ParameterError("particle.radius", float(np.min(r)), "a radius > 0 [m]")
        for (k, i), v in zip(self._rows, r):
            self.builder._radius[k][i] = v

    @property
    def position(self) -> np.ndarray:
        return self._gather(self.builder._q).reshape(-1, 3)

    @property
    def velocity(self) -> np.ndarray:
        return self._gather(self.builder._qd).reshape(-1, 3)

    @property
    def material(self) -> list[str]:
        names = [m.name for m in self.builder.materials.materials]
        return [names[int(m)] for m in self._gather(self.builder._material)]


class PlaneView:
    """One analytic plane of a :class:`ModelBuilder` (from :meth:`ModelBuilder.world_planes`): ``index``,
    ``point`` [3] m, unit ``normal`` [3], ``material`` name, ``world``. Read-only; change the material with
    :meth:`ModelBuilder.set_plane_material`."""

    def __init__(self, builder: ModelBuilder, index: int):
        p = builder.planes[index]
        self.index = int(index)
        self.point = np.array(p["point"], float)
        self.normal = np.array(p["normal"], float)
        self.material = builder.materials.materials[int(p["material"])].name
        self.world = int(p["world"])


__all__ = ["ModelBuilder", "SphereView", "PlaneView", "resolve_device", "CapacityError"]
