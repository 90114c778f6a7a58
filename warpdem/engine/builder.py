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
from warpdem.engine.types import Model, State


_FINALIZE_HOOKS: contextvars.ContextVar = contextvars.ContextVar("warpdem_finalize_hooks", default=())


@contextmanager
def finalize_hook(fn):
    """Inside the block, every :meth:`ModelBuilder.finalize` first calls ``fn(builder)``: how an effect (gap
    diagnosis) edits a scene as it is built — add a stage, a material, change kinematics — without editing the
    scene. Hooks nest and are undone on exit."""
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
        contact_slots: int = 16,
        wall_slots: int = 8,
        cell_size: float | None = None,
        contact_layout: str | None = None,
        contact_model: ContactModel | None = None,
    ) -> tuple[Model, State]:
        """Build the device arrays. ``contact_model``: the contact laws (default Hertz–Mindlin with EPSD
        rolling); ``rolling_model`` ('none', 'standard' or 'epsd') and ``rolling_damping`` are the short form for
        Hertz–Mindlin with that rolling law. ``contact_layout``: 'particle-major' or 'slot-major' contact slots
        (default: slot-major on CUDA, particle-major on the CPU; see :attr:`Model.contact_slot_major`; results
        are the same either way)."""
        for hook in _FINALIZE_HOOKS.get():
            hook(self)
        device = resolve_device(device)
        if contact_model is None:
            contact_model = ContactModel(rolling=rolling_model or "epsd",
                                         rolling_damping=0.3 if rolling_damping is None else rolling_damping)
        elif rolling_model is not None or rolling_damping is not None:
            raise ParameterError("rolling_model", rolling_model, "None when contact_model is given",
                                 "set the rolling law in the ContactModel")
        if contact_layout not in (None, "particle-major", "slot-major"):
            raise ParameterError("contact_layout", contact_layout, "'particle-major', 'slot-major' or None")
        for name, value, hi in (("contact_slots", contact_slots, 32), ("wall_slots", wall_slots, 32),
                                ("min_contact_slots", self.min_contact_slots, 32)):
            if not isinstance(value, int) or not 1 <= value <= hi:
                raise ParameterError(name, value, f"an integer in [1, {hi}]")
        contact_slots = max(contact_slots, self.min_contact_slots)
        n = self.particle_count
        if n == 0:
            raise ParameterError("particles", 0, "at least one particle (or reserved slot)")
        M = len(self.materials.materials)
        W = self.world_count

        q = np.concatenate(self._q)
        radius = np.concatenate(self._radius)
        material = np.concatenate(self._material)
        world = np.concatenate(self._world)
        density = np.array([m.density for m in self.materials.materials])[material]
        mass = density * (4.0 / 3.0) * math.pi * radius**3
        inertia = 0.4 * mass * radius**2

        # pair tables: every pair of materials that exist in a world must have properties
        shape = (W, M, M)
        tables = {k: np.zeros(shape) for k in ("youngs", "shear", "damping", "sliding", "rolling", "cohesion")}
        plane_mats = {(p["world"], p["material"]) for p in self.planes}
        used = {(int(w), int(m)) for w, m in zip(world, material)}
        for w in range(W):
            for a in range(M):
                for b in range(M):
                    ma, mb = self.materials.materials[a], self.materials.materials[b]
                    tables["youngs"][w, a, b] = contact_model.effective_youngs_modulus(ma, mb)
                    tables["shear"][w, a, b] = contact_model.effective_shear_modulus(ma, mb)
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

        # planes sorted by world so each world's planes are contiguous
        order = sorted(range(len(self.planes)), key=lambda i: self.planes[i]["world"])
        planes = [self.planes[i] for i in order]
        counts = np.bincount([p["world"] for p in planes], minlength=W) if planes else np.zeros(W, int)
        world_plane_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

        def vec(rows):
            return wp.array(np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)

        if self.domain_lower is None:
            active = np.concatenate(self._active).astype(bool)
            pts = q[active] if active.any() else q
            span = max(float(np.ptp(pts, axis=0).max()), 1.0)
            lo = tuple((pts.min(axis=0) - 10.0 * span).tolist())
            hi = tuple((pts.max(axis=0) + 10.0 * span).tolist())
        else:
            lo, hi = self.domain_lower, self.domain_upper
        f32 = lambda a: wp.array(np.asarray(a, np.float32).ravel(), dtype=float, device=device)  # noqa: E731
        i32 = lambda a: wp.array(np.asarray(a, np.int32).ravel(), dtype=wp.int32, device=device)  # noqa: E731
        max_radius = float(radius.max())
        if cell_size is None:
            cell_size = 2.0 * max_radius
        elif cell_size < 2.0 * max_radius:
            raise ParameterError("cell_size", cell_size, f"≥ 2 × largest radius = {2 * max_radius:g} m")
        model = Model(
            device=device,
            particle_count=n,
            world_count=W,
            material_count=M,
            materials=self.materials,
            contact=contact_model,
            particle_radius=f32(radius),
            particle_mass=f32(mass),
            particle_inv_mass=f32(1.0 / mass),
            particle_inv_inertia=f32(1.0 / inertia),
            particle_material=i32(material),
            particle_world=i32(world),
            particle_body=i32(np.concatenate(self._body)),
            pair_youngs=f32(tables["youngs"]),
            pair_shear=f32(tables["shear"]),
            pair_damping=f32(tables["damping"]),
            pair_sliding=f32(tables["sliding"]),
            pair_rolling=f32(tables["rolling"]),
            pair_cohesion=f32(tables["cohesion"]),
            world_plane_start=i32(world_plane_start),
            plane_point=vec([p["point"] for p in planes]),
            plane_normal=vec([p["normal"] for p in planes]),
            plane_velocity=vec([p["velocity"] for p in planes]),
            plane_material=i32([p["material"] for p in planes]),
            plane_world=np.array([p["world"] for p in planes], np.int32),
            gravity=tuple(float(g) for g in self.gravity),
            domain_lower=lo,
            domain_upper=hi,
            cell_size=float(cell_size),
            contact_slot_count=contact_slots,
            wall_slot_count=wall_slots,
            contact_slot_major=(device.is_cuda if contact_layout is None else contact_layout == "slot-major"),
        )
        zeros3 = lambda k: wp.zeros(k, dtype=wp.vec3, device=device)  # noqa: E731
        state = State(
            particle_q=vec(q),
            particle_qd=vec(np.concatenate(self._qd)),
            particle_omega=vec(np.concatenate(self._omega)),
            particle_active=i32(np.concatenate(self._active)),
            particle_force=zeros3(n),
            particle_torque=zeros3(n),
            particle_contact_count=wp.zeros(n, dtype=wp.int32, device=device),
            contact_partner=wp.full(n * contact_slots, -1, dtype=wp.int32, device=device),
            contact_tangential_spring=zeros3(n * contact_slots),
            contact_rolling_spring=zeros3(n * contact_slots),
            wall_key=wp.full(n * wall_slots, -1, dtype=wp.int32, device=device),
            wall_tangential_spring=zeros3(n * wall_slots),
            wall_rolling_spring=zeros3(n * wall_slots),
            world_left_domain=wp.zeros(W, dtype=wp.int32, device=device),
            neighbor_reference_q=wp.full(n, wp.vec3(np.inf, np.inf, np.inf), dtype=wp.vec3, device=device),
        )
        for stage_builder in self.stages:
            model.extensions.append(stage_builder.finalize(model, state))
        return model, state

    def add_stage(self, stage_builder) -> None:
        """Register a stage builder (meshes, clumps, effects) to be finalized with the model, after those
        registered before it (so its ``finalize`` finds their stages in ``model.extensions``)."""
        self.stages.append(stage_builder)

    def find_stage(self, cls):
        """The first registered stage builder of type ``cls``, or None."""
        return next((s for s in self.stages if isinstance(s, cls)), None)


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
