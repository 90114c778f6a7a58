"""Effect: granules are two-sphere clumps of the sphere's volume — seated on their support as the sphere was, or
placed by a host hook where a factory places a sphere."""

from __future__ import annotations

import math

import numpy as np

from warpdem.calibration.gap.effects.base import Effect, EffectParam
from warpdem.engine.checkpoint_state import host_arrays
from warpdem.engine.solver import Stage


def _axis_to_quaternion(axis: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of the shortest rotation taking +x to the unit vector ``axis``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, axis))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])
    v = np.cross(x, axis)
    q = np.array([v[0], v[1], v[2], 1.0 + c])
    return q / np.linalg.norm(q)


def two_sphere_clump(radius: float, aspect_ratio: float, density: float):
    """Two equal spheres on the body x axis, centres 2a(λ − 1) apart, scaled so that the union has the volume of
    a sphere of ``radius`` [m] (length / width = λ = ``aspect_ratio``)."""
    from warpdem.engine.clumps import Clump

    a, lam = radius, aspect_ratio
    trial = Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=density, resolution=96)
    a *= ((4.0 / 3.0) * math.pi * radius**3 * density / trial.mass) ** (1.0 / 3.0)
    return Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=density, resolution=96)


class ClumpFill(Stage):
    """Host hook that turns the spheres a world's factories activate into two-sphere clumps of their volume.

    Built by :class:`ClumpFillBuilder` (a stage of the model with no step work, so that checkpoints carry its
    progress); call it as a
    simulation hook after the factory feeder: every reserved sphere slot of the listed worlds that became
    active since the last call is deactivated before it took a step and a reserved clump takes its place —
    the template clump scaled to the sphere's radius (so of its volume and mass), centre of mass at the
    sphere's centre, its velocity, long axis vertical (the footprint stays inside the sphere's, so inside the
    factory's region), no spin.
    """

    def __init__(self, built: "ClumpFillBuilder", model, state):
        from warpdem.engine.clump_stage import ClumpStage

        self.clumps = next(e for e in model.extensions if isinstance(e, ClumpStage))
        self.sphere_slots = np.concatenate([np.asarray(s, np.int64) for s in built.sphere_slots])
        self.clump_ids = np.concatenate([np.asarray(c, np.int64) for c in built.clump_ids])
        self.template = [t for t, s in zip(built.templates, built.sphere_slots) for _ in s]
        self.template_radius = np.concatenate([np.full(len(s), r) for r, s in zip(built.radius, built.sphere_slots)])
        self.density = np.concatenate([np.full(len(s), d) for d, s in zip(built.density, built.sphere_slots)])
        self.converted = np.zeros(self.sphere_slots.size, bool)

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves: which factory spheres are clumps already (the clumps' own state is the clump
        stage's)."""
        return host_arrays(self, "converted")

    def __call__(self, sim) -> None:
        from warpdem.engine.clumps import rotation_to_quaternion
        from warpdem.engine.insertion import activate_particles
        from warpdem.engine.clumps import quaternion_to_matrix

        model, state, c = sim.model, sim.state, self.clumps
        vertical = quaternion_to_matrix(_axis_to_quaternion(np.array([0.0, 0.0, 1.0])))
        active = state.particle_active.numpy()
        new = np.flatnonzero(~self.converted & (active[self.sphere_slots] != 0))
        if new.size == 0:
            return
        slots = self.sphere_slots[new]
        q, qd, radius = (a.numpy()[slots].astype(np.float64) for a in (state.particle_q, state.particle_qd,
                                                                        model.particle_radius))
        first, offset_start = c.clump_member_first.numpy(), c.clump_offset_start.numpy()
        arrays = {name: getattr(c, name).numpy().copy() for name in (
            "clump_member_offset", "clump_inv_mass", "clump_inv_moments", "clump_position", "clump_orientation",
            "clump_velocity", "clump_angular_momentum", "clump_active")}
        members, member_q, member_v, member_r, member_m, member_i, dens = [], [], [], [], [], [], []
        for k, slot in enumerate(slots):
            j = new[k]
            cid, t = int(self.clump_ids[j]), self.template[j]
            scale = radius[k] / self.template_radius[j]
            mass, moments = t.mass * scale**3, t.principal_moments * scale**5
            rot = vertical @ quaternion_to_matrix(t.orientation)
            offsets = t.body_offsets * scale
            ids = first[cid] + np.arange(len(offsets))
            members.append(ids)
            member_q.append(q[k] + offsets @ rot.T)
            member_v.append(np.repeat(qd[k][None], len(offsets), 0))
            member_r.append(t.sphere_radii * scale)
            member_m.append(np.full(len(offsets), mass))
            member_i.append(np.full(len(offsets), moments.min()))
            dens.append(self.density[j])
            lo = offset_start[cid]
            arrays["clump_member_offset"][lo:lo + len(offsets)] = offsets
            arrays["clump_inv_mass"][cid] = 1.0 / mass
            arrays["clump_inv_moments"][cid] = 1.0 / moments
            arrays["clump_position"][cid] = q[k]
            arrays["clump_orientation"][cid] = rotation_to_quaternion(rot)
            arrays["clump_velocity"][cid] = qd[k]
            arrays["clump_angular_momentum"][cid] = 0.0
            arrays["clump_active"][cid] = 1
            c.clump_mass[cid] = mass
            c.clump_principal_moments[cid] = moments
        active[slots] = 0
        state.particle_active.assign(active)  # the spheres never took a step: no contact refers to them
        ids = np.concatenate(members)
        activate_particles(model, state, ids, np.concatenate(member_q), np.concatenate(member_v),
                           np.concatenate(member_r), float(dens[0]))
        mass = np.concatenate(member_m)
        for name, values in (("particle_mass", mass), ("particle_inv_mass", 1.0 / mass),
                             ("particle_inv_inertia", 1.0 / np.concatenate(member_i))):
            arr = getattr(model, name).numpy().copy()
            arr[ids] = values
            getattr(model, name).assign(arr)
        for name, values in arrays.items():
            getattr(c, name).assign(values)
        self.converted[new] = True


class ClumpFillBuilder:
    """Per world, the factory slots and the reserved clumps of :class:`ClumpFill` (one per builder)."""

    def __init__(self):
        self.sphere_slots, self.clump_ids, self.templates, self.radius, self.density = [], [], [], [], []

    def finalize(self, model, state) -> ClumpFill:
        return ClumpFill(self, model, state)


class ParticleShape(Effect):
    """Granules are not spheres: each sphere becomes a two-sphere clump of the same volume.

    Physics: the study's granules have sphericity 0.97 but are irregular; an elongated clump resists rolling by
    its shape (it must lift its centre to roll) instead of by a rolling-friction coefficient. Aspect ratio
    λ = length / width of the clump, λ ∈ [1.05, 1.6] (3-D scans of organic fertilizer granules); the two
    spheres keep the volume of the original sphere (warpdem.engine.clumps.Clump, exact union volume).
    A sphere a scene places (the incline's granule) becomes a clump at build time: resting on a plate, it lies
    on it (long axis in the plate, at an azimuth drawn per world) with the sphere's gap to it, so it starts
    neither overlapping nor hovering (ModelBuilder.replace_sphere_with_clump); a free sphere gets a random
    orientation. A factory fill (the repose pile) gets a clump for every sphere its factories place
    (:class:`ClumpFill`; the factory keeps the clumps' extra length apart). Moves: rolling distance down (an
    elongated body tumbles or rolls on a smaller radius), repose angle up (interlocking).
    """

    name = "particle_shape"
    title = "particle shape (two-sphere clumps)"
    order = 10
    params = (EffectParam("aspect_ratio", "-", 1.05, 1.6, "clump length / width"),)
    needs = ("rolling_rest",)
    observables = ("rolling_distance_mm", "repose_angle_deg")

    def before_finalize(self, builder, world, values):
        lam = values["aspect_ratio"]
        rng = np.random.default_rng(1000 + world)
        spheres = builder.spheres(world)
        cache = {}
        for index, r, material in zip(spheres.index, spheres.radius, spheres.material):
            key = (round(float(r), 9), material)
            if key not in cache:
                cache[key] = two_sphere_clump(float(r), lam, _density(builder, material))
            support = builder.sphere_support(index)
            if support is None:
                q = rng.normal(size=4)
            else:  # long axis in the support plane, at a random azimuth about its normal
                n = support[0].normal
                t = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
                t /= np.linalg.norm(t)
                phi = rng.uniform(0.0, 2.0 * math.pi)
                q = _axis_to_quaternion(math.cos(phi) * t + math.sin(phi) * np.cross(n, t))
            builder.replace_sphere_with_clump(index, cache[key], orientation=q / np.linalg.norm(q))
        if builder.world_factories(world):
            # a pack of two-sphere clumps: every member sphere touches both members of each neighbour (at
            # λ = 1.05 they nearly coincide), twice a sphere pack's contacts; 16 slots overflow in a pile
            builder.min_contact_slots = max(builder.min_contact_slots, 32)
            self._fill_with_clumps(builder, world, lam)

    @staticmethod
    def _fill_with_clumps(builder, world, lam):
        from warpdem.engine.clump_stage import add_clump

        reserved = builder.spheres(world, active=False)
        if len(reserved) == 0:
            return
        material, r = reserved.material[0], float(reserved.radius.max())
        density = _density(builder, material)
        template = two_sphere_clump(r, lam, density)
        ids = [add_clump(builder, template, (0.0, 0.0, 0.0), material=material, world=world, active=False)
               for _ in range(len(reserved))]
        half_length = float(np.abs(template.body_offsets).max() + template.sphere_radii.max())
        for factory in builder.world_factories(world):  # room for the clumps' length beyond the sphere's
            factory.gap = max(factory.gap, 2.0 * (half_length - r))
        fill = builder.find_stage(ClumpFillBuilder)
        if fill is None:
            fill = ClumpFillBuilder()
            builder.add_stage(fill)
        fill.sphere_slots.append(reserved.index)
        fill.clump_ids.append(ids)
        fill.templates.append(template)
        fill.radius.append(r)
        fill.density.append(density)

    def after_build(self, sim, values_by_world):
        sim.hooks += [e for e in sim.model.extensions if isinstance(e, ClumpFill)]


def _density(builder, material: str) -> float:
    return builder.materials.materials[builder.materials.index(material)].density
