"""The effect library: unmodelled physics that may explain a sim-to-real gap, each added to a scene unedited.

An effect has one or two parameters with physical prior ranges (:class:`EffectParam`) and acts through two
hooks, both per world so a prior sweep is one batched simulation:

- ``before_finalize(builder, world, values)`` — edits the scene's :class:`warpdem.builder.ModelBuilder` just
  before ``finalize`` (new materials, clumps instead of spheres, body kinematics), through
  :func:`warpdem.calibration.gap.hook.builder_hook`;
- ``after_build(sim, values_by_world)`` — adds a solver stage (air drag, shaft ripple, a delivery tube) or
  changes a per-world model array (cohesion) of the built :class:`warpdem.scenes.base.Simulation`.

:func:`build_with_effects` builds any Scene with a per-world choice of effects and magnitudes. The library
(:data:`EFFECTS`): particle shape, cohesion, size-distribution width, shaft-speed ripple, housing vibration,
delivery tube, ground bounce, air drag. Each class docstring states the physics and where the prior comes from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpdem.errors import ParameterError
from warpdem.params import did_you_mean
from warpdem.solver import Stage


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: SI ``unit``, prior range [lo, hi]."""

    name: str
    unit: str
    lo: float
    hi: float
    help: str = ""


class Effect:
    """Base class; subclasses set ``name``, ``title``, ``params`` and override one or both hooks."""

    name = ""
    title = ""
    params: tuple[EffectParam, ...] = ()
    scenes: tuple[str, ...] = ()
    """Scenes whose geometry the effect can act on (its mechanism needs e.g. a rotating body or a ground)."""
    observables: tuple[str, ...] = ()
    """Observables its physics says it moves (documentation, and the per-effect tests)."""

    @property
    def description(self) -> str:
        """One line: what the effect is (the first line of its class docstring)."""
        return (type(self).__doc__ or self.title).strip().splitlines()[0]

    def check(self, values: dict) -> dict:
        """Every parameter present and inside its prior; returns the values as floats."""
        out = {}
        for p in self.params:
            if p.name not in values:
                raise ParameterError(f"{self.name}.{p.name}", "missing", f"a value in [{p.lo:g}, {p.hi:g}] {p.unit}")
            v = float(values[p.name])
            if not (math.isfinite(v) and p.lo <= v <= p.hi):
                raise ParameterError(f"{self.name}.{p.name}", values[p.name], f"a value in [{p.lo:g}, {p.hi:g}] {p.unit}")
            out[p.name] = v
        extra = set(values) - {p.name for p in self.params}
        if extra:
            name = sorted(extra)[0]
            raise ParameterError(f"{self.name}.{name}", values[name], "one of " + ", ".join(p.name for p in self.params),
                                 did_you_mean(name, [p.name for p in self.params]))
        return out

    def prior_grid(self, count: int) -> list[dict]:
        """``count`` points spread over the prior (a line for one parameter, a Halton-like lattice for two)."""
        if len(self.params) == 1:
            p = self.params[0]
            return [{p.name: float(v)} for v in np.linspace(p.lo, p.hi, count)]
        golden = (math.sqrt(5.0) - 1.0) / 2.0
        out = []
        for k in range(count):
            u = (k + 0.5) / count
            w = (k * golden) % 1.0
            out.append({p.name: p.lo + s * (p.hi - p.lo) for p, s in zip(self.params, (u, w))})
        return out

    def before_finalize(self, builder, world: int, values: dict) -> None:
        pass

    def after_build(self, sim, values_by_world: dict[int, dict]) -> None:
        pass


# --------------------------------------------------------------------------------------------------------------
# helpers on a builder / model


def _particle_material_names(builder_or_model) -> set[str]:
    if hasattr(builder_or_model, "_material"):
        idx = np.unique(np.concatenate(builder_or_model._material)) if builder_or_model._material else []
    else:
        idx = np.unique(builder_or_model.particle_material.numpy())
    mats = builder_or_model.materials.materials
    return {mats[int(i)].name for i in idx}


def _world_spheres(builder, world: int) -> list[tuple[int, int]]:
    """(block, row) of every active free sphere of ``world`` in the builder's lists."""
    out = []
    for k, (w, a, b) in enumerate(zip(builder._world, builder._active, builder._body)):
        for i in np.flatnonzero((w == world) & (a == 1) & (b < 0)):
            out.append((k, int(i)))
    return out


def _set_pair_array(model, name: str, world: int, a: int, b: int, value: float) -> None:
    arr = getattr(model, name).numpy()
    arr[model.pair_index(world, a, b)] = value
    arr[model.pair_index(world, b, a)] = value
    getattr(model, name).assign(arr)


def mesh_stage(model):
    """The model's :class:`warpdem.bodies.MeshBodiesStage`, or None."""
    from warpdem.bodies import MeshBodiesStage

    return next((e for e in model.extensions if isinstance(e, MeshBodiesStage)), None)


# --------------------------------------------------------------------------------------------------------------
# the effects


class Cohesion(Effect):
    """Cohesion between granules and against walls (moisture bridges, fines): simplified JKR.

    Physics: an attractive normal force F_c = k A with A the contact area and k the cohesion energy density
    (EDEM "JKR cohesion" simplified; kernels/cohesion_sjkr.py). It adds to every pair of a particle material
    with any material. A granule at rest on a flat wall has A ≈ 2 R δ ≈ 1e-7 m², so k ≈ 2.5 kJ/m³ makes F_c
    equal to its weight; damp organic fertilizer reaches a few such weights. Prior: k ∈ [0, 12] kJ/m³.
    Moves: repose angle up (granules hold steeper flanks), restitution down at low impact speed (adhesion
    energy is a larger share of a small kinetic energy), mass flow down and CVFU up in the metering device.
    """

    name = "cohesion"
    title = "cohesion (simplified JKR)"
    params = (EffectParam("cohesion_energy_density", "J/m^3", 0.0, 12000.0, "cohesion energy density k"),)
    scenes = ("drop", "incline", "repose", "metering")
    observables = ("repose_angle_deg", "restitution", "mass_flow_g_per_s", "cvfu_pct")

    def after_build(self, sim, values_by_world):
        m = sim.model
        names = {mat.name: i for i, mat in enumerate(m.materials.materials)}
        particle_mats = [names[n] for n in _particle_material_names(m)]
        arr = m.pair_cohesion.numpy()
        for w, values in values_by_world.items():
            k = values["cohesion_energy_density"]
            for a in particle_mats:
                for b in range(m.material_count):
                    arr[m.pair_index(w, a, b)] = k
                    arr[m.pair_index(w, b, a)] = k
        m.pair_cohesion.assign(arr)


class GroundBounce(Effect):
    """The ground the granules land on is soil, not the rigid surface of the simulation.

    Physics: the lowest upward-facing plane of each world (the ground under the outlet, the plate of the drop
    test) gets its own material "soil" (E = 20 MPa, ν = 0.3, ρ = 1500 kg/m³: a loose tilled loam) and a
    fertilizer–soil contact with restitution e_s and sliding friction μ_s. Soil impacts of granules measure
    e ≈ 0.1–0.4 (plastic deformation of the surface) and μ ≈ 0.4–0.8. Prior: e_s ∈ [0.1, 0.4], μ_s ∈ [0.3, 0.8].
    Moves: rebound height and restitution on the ground (down), scatter of granules along the strip (down), so
    the cell masses and CVFU in the metering scene (bouncing granules leave their cell).
    """

    name = "ground_bounce"
    title = "ground bounce (soil contact)"
    params = (EffectParam("soil_restitution", "-", 0.1, 0.4, "restitution of fertilizer on soil"),
              EffectParam("soil_friction", "-", 0.3, 0.8, "sliding friction of fertilizer on soil"))
    scenes = ("drop", "metering")
    observables = ("restitution", "rebound_height_mm", "cell_masses_g", "cvfu_pct")
    SOIL = dict(poisson_ratio=0.3, density=1500.0, youngs_modulus=2.0e7)

    def check(self, values):
        return super().check({"soil_friction": 0.5, **values})

    def before_finalize(self, builder, world, values):
        from warpdem.materials import Material

        names = [m.name for m in builder.materials.materials]
        if "soil" not in names:
            builder.add_material(Material("soil", **self.SOIL))
        ups = [i for i, p in enumerate(builder.planes) if p["world"] == world and p["normal"][2] > 0.99]
        if not ups:
            raise ParameterError("ground_bounce", f"world {world}", "a scene with an upward-facing ground plane")
        ground = min(ups, key=lambda i: builder.planes[i]["point"][2])
        builder.planes[ground]["material"] = builder.materials.index("soil")
        for mat in _particle_material_names(builder):
            builder.set_pair(mat, "soil", restitution=values["soil_restitution"],
                             sliding_friction=values["soil_friction"], rolling_friction=0.3, world=world)


class AirDrag(Effect):
    """Air drag on the granules (the simulation runs in vacuum).

    Physics: F = −½ ρ_air C_d π R² |v| v (kernels/drag.py), ρ_air = 1.2 kg/m³. Granules of 4.3 mm at 1–3 m/s
    have Re ≈ 300–900, C_d ≈ 0.5 for a sphere and up to ≈ 1.2 for irregular shapes. Prior C_d ∈ [0.4, 1.2].
    Moves: free-fall time up and impact speed down (1–3 % over 0.1–0.5 m), so rebound height and the delay
    between outlet and ground; the free-fall stage of the metering device.
    """

    name = "air_drag"
    title = "air drag"
    params = (EffectParam("drag_coefficient", "-", 0.4, 1.2, "drag coefficient C_d of a granule"),)
    scenes = ("drop", "incline", "repose", "metering")
    observables = ("rebound_height_mm", "fall_time_s")
    AIR_DENSITY = 1.2

    def after_build(self, sim, values_by_world):
        cd = np.zeros(sim.model.world_count, np.float32)
        for w, values in values_by_world.items():
            cd[w] = values["drag_coefficient"]
        sim.model.extensions.append(DragStage(sim.model, cd, self.AIR_DENSITY))


class DragStage(Stage):
    """Adds air drag (kernels/drag.py) to the particle forces, after the contacts."""

    def __init__(self, model, drag_coefficient: np.ndarray, air_density: float):
        self.world_drag_coefficient = wp.array(drag_coefficient, dtype=float, device=model.device)
        self.air_density = float(air_density)

    def contacts(self, solver):
        from warpdem.kernels.drag import add_air_drag

        m, s = solver.model, solver.state
        wp.launch(add_air_drag, m.particle_count,
                  inputs=[m.particle_radius, m.particle_world, self.world_drag_coefficient, self.air_density,
                          s.particle_qd, s.particle_active, s.particle_force], device=solver.device)


class ParticleShape(Effect):
    """Granules are not spheres: each sphere becomes a two-sphere clump of the same volume.

    Physics: the study's granules have sphericity 0.97 but are irregular; an elongated clump resists rolling by
    its shape (it must lift its centre to roll) instead of by a rolling-friction coefficient. Aspect ratio
    λ = length / width of the clump, λ ∈ [1.05, 1.6] (3-D scans of organic fertilizer granules); the two
    spheres keep the volume of the original sphere (warpdem.clumps.Clump, exact union volume). Applies to the
    spheres a scene creates at build time (piles, single granules), oriented at random (seeded per world).
    Moves: rolling distance down, repose angle up, restitution of the centre down (impact energy goes to spin).
    """

    name = "particle_shape"
    title = "particle shape (two-sphere clumps)"
    params = (EffectParam("aspect_ratio", "-", 1.05, 1.6, "clump length / width"),)
    scenes = ("incline", "repose")
    observables = ("rolling_distance_mm", "repose_angle_deg")

    def before_finalize(self, builder, world, values):
        from warpdem.clump_stage import add_clump
        from warpdem.clumps import Clump

        lam = values["aspect_ratio"]
        rng = np.random.default_rng(1000 + world)
        spheres = _world_spheres(builder, world)
        cache: dict[tuple, Clump] = {}
        for k, i in spheres:
            r = float(builder._radius[k][i])
            mat = builder.materials.materials[int(builder._material[k][i])]
            key = (round(r, 9), mat.name)
            if key not in cache:
                # two spheres of radius a, centres 2a(λ − 1) apart, scaled so the union volume is the sphere's
                a = r
                c = Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=mat.density, resolution=96)
                scale = ((4.0 / 3.0) * math.pi * r**3 * mat.density / c.mass) ** (1.0 / 3.0)
                a *= scale
                cache[key] = Clump([(-a * (lam - 1), 0, 0), (a * (lam - 1), 0, 0)], [a, a], density=mat.density,
                                   resolution=96)
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            add_clump(builder, cache[key], builder._q[k][i], orientation=q, velocity=builder._qd[k][i],
                      material=mat.name, world=world)
            builder._active[k][i] = 0  # the sphere's slot stays (indices of the scene are kept), inactive


class SizeWidth(Effect):
    """The real size distribution is wider (or narrower) than the simulated one.

    Physics: every build-time sphere of the world has its diameter moved away from the world's mass-weighted
    mean diameter d̄ by the factor s: d' = d̄ + s (d − d̄), then all are rescaled so the total mass is kept.
    Sieve analyses of granular organic fertilizer give a coefficient of variation of d of 10–25 %, against the
    study's three classes. Prior s ∈ [0.5, 2.0]. Moves: packing and flank of piles (repose angle), scatter of
    rolling distances, the variability of cell masses (a CVFU contribution).
    """

    name = "size_width"
    title = "size-distribution width"
    params = (EffectParam("width_factor", "-", 0.5, 2.0, "spread factor s of the diameters about the mean"),)
    scenes = ("repose",)
    observables = ("repose_angle_deg", "cvfu_pct")

    def before_finalize(self, builder, world, values):
        s = values["width_factor"]
        spheres = _world_spheres(builder, world)
        if len(spheres) < 2:
            return
        r = np.array([builder._radius[k][i] for k, i in spheres])
        d = 2.0 * r
        dbar = float((d**4).sum() / (d**3).sum())
        d_new = np.maximum(dbar + s * (d - dbar), 0.2 * d.min())
        d_new *= ((d**3).sum() / (d_new**3).sum()) ** (1.0 / 3.0)
        for (k, i), dn in zip(spheres, d_new):
            builder._radius[k][i] = 0.5 * dn


def _rotating(kin) -> bool:
    return float(np.linalg.norm(kin.axis_direction)) > 0.0 and kin.angular_speed != 0.0


class HousingVibration(Effect):
    """The housing and hopper shake (tractor engine, soil-bin carriage): a vertical sinusoidal vibration.

    Physics: every mesh body that does not rotate is given x(t) += A (sin 2π f t) ẑ (warpdem.bodies.Kinematics
    oscillate). Measured frame vibration on tractor-mounted seeders: A ≈ 0.05–0.5 mm at f ≈ 10–40 Hz
    (peak accelerations up to ~2 g). Prior A ∈ [0, 0.5] mm, f ∈ [10, 40] Hz. Moves: the outlet mass-flow
    spectrum at f (a line of its own), the packing in the grooves (cell masses).
    """

    name = "housing_vibration"
    title = "housing vibration"
    params = (EffectParam("amplitude_m", "m", 0.0, 5e-4, "vertical vibration amplitude A"),
              EffectParam("frequency_hz", "Hz", 10.0, 40.0, "vibration frequency f"))
    scenes = ("metering",)
    observables = ("flow_harmonics", "cell_masses_g")

    def before_finalize(self, builder, world, values):
        from warpdem.bodies import Kinematics, MeshBodies

        stage = next((s for s in builder.stages if isinstance(s, MeshBodies)), None)
        if stage is None:
            raise ParameterError("housing_vibration", "a scene without mesh bodies", "a scene with a housing mesh")
        shake = Kinematics.oscillate(values["amplitude_m"], values["frequency_hz"], (0.0, 0.0, 1.0))
        new = []
        for body in stage.bodies:
            if _rotating(body.kinematics) or body.kinematics.oscillation_frequency > 0.0:
                new.append(body)
                continue
            if body.world is None:  # split an all-worlds body: this world shakes, the others keep it still
                others = [w for w in range(builder.world_count) if w != world]
                new += [type(body)(body.mesh, body.material, w, body.kinematics, body.name, body.reference_point)
                        for w in others]
                new.append(type(body)(body.mesh, body.material, world, body.kinematics + shake, body.name,
                                      body.reference_point))
            elif body.world == world:
                new.append(type(body)(body.mesh, body.material, world, body.kinematics + shake, body.name,
                                      body.reference_point))
            else:
                new.append(body)
        stage.bodies[:] = new


class ShaftRipple(Effect):
    """The metering shaft does not turn at a constant speed: ω(t) = ω₀ (1 + ε cos 2π f t).

    Physics: DC drive commutation, a chain or gear drive's polygon effect, or shaft eccentricity modulate the
    speed once (or a few times) per revolution; ε is the relative ripple. Prior ε ∈ [0, 0.3], the ripple
    frequency as a multiple of the shaft frequency, f = h n/60 with h ∈ [1, 3]. Applies to every rotating mesh
    body (kernels/shaft_ripple.py). Moves: the outlet mass-flow spectrum at f = h n/60 and its sidebands around
    the groove-passing frequency Z n/60; the cell masses (uneven delivery along the strip), so CVFU.
    """

    name = "shaft_ripple"
    title = "shaft-speed ripple"
    params = (EffectParam("ripple_amplitude", "-", 0.0, 0.3, "relative speed ripple ε"),
              EffectParam("ripple_order", "-", 1.0, 3.0, "ripple frequency / shaft frequency"))
    scenes = ("metering",)
    observables = ("flow_harmonics", "cell_masses_g", "cvfu_pct")

    def check(self, values):
        return super().check({"ripple_order": 1.0, **values})

    def after_build(self, sim, values_by_world):
        bodies = mesh_stage(sim.model)
        if bodies is None:
            raise ParameterError("shaft_ripple", "a scene without mesh bodies", "a scene with a rotating body")
        amp = np.zeros(max(bodies.body_count, 1), np.float32)
        freq = np.zeros_like(amp)
        for b in range(bodies.body_count):
            kin, w = bodies.kinematics[b], int(bodies.body_world[b])
            if w in values_by_world and _rotating(kin):
                shaft_hz = abs(kin.angular_speed) / (2.0 * math.pi)
                amp[b] = values_by_world[w]["ripple_amplitude"]
                freq[b] = values_by_world[w]["ripple_order"] * shaft_hz
        sim.model.extensions.append(RippleStage(bodies, amp, freq))


class RippleStage(Stage):
    """Applies the shaft ripple to the poses of the mesh stage (runs after it every step)."""

    def __init__(self, bodies, amplitude: np.ndarray, frequency: np.ndarray):
        self.bodies = bodies
        self.amplitude = wp.array(amplitude, dtype=float, device=bodies.device)
        self.frequency = wp.array(frequency, dtype=float, device=bodies.device)

    def before_contacts(self, solver):
        from warpdem.kernels.shaft_ripple import apply_shaft_ripple

        b = self.bodies
        if b.body_count == 0:
            return
        wp.launch(apply_shaft_ripple, b.body_count,
                  inputs=[wp.float64(solver.dt), b.body_axis_direction, b.body_angular_speed, self.amplitude,
                          self.frequency, b.step_counter, b.body_center, b.body_transform, b.body_angular_velocity],
                  device=solver.device)


class DeliveryTube(Effect):
    """A delivery tube between the outlet and the ground (the soil-bin rig has one; the simulation does not).

    Physics: granules leaving the outlet fall through a vertical tube of inner diameter D_t (open surface,
    material PC), hitting its wall; the wall contacts spread their arrival times and damp the groove-passing
    pulsation before the ground. The tube hangs below the outlet opening [m] that the scene
    publishes (``outlets`` / ``ground_z`` per world, as the metering scene does), down to 10 mm above the ground.
    Prior D_t ∈ [20, 40] mm (the study's rig: a corrugated tube of ~25–35 mm). Moves: the flow harmonics at
    Z n/60 (down), the cell-mass scatter (down), CVFU (down).
    """

    name = "delivery_tube"
    title = "delivery tube"
    params = (EffectParam("tube_diameter_m", "m", 0.02, 0.04, "inner diameter of the tube"),)
    scenes = ("metering",)
    observables = ("flow_harmonics", "cvfu_pct")

    def after_build(self, sim, values_by_world):
        from warpdem.bodies import MeshBodies
        from warpdem.geometry.primitives import tube

        d = sim.data
        if "outlets" in d and "ground_z" in d:  # the metering scene: per-world outlet openings and ground heights
            tops = [np.asarray(o.center, float) for o in d["outlets"]]
            grounds = [float(z) for z in d["ground_z"]]
        elif "outlet_point" in d and "ground_height" in d:
            tops = [np.asarray(d["outlet_point"], float)] * sim.model.world_count
            grounds = [float(d["ground_height"])] * sim.model.world_count
        else:
            raise ParameterError("delivery_tube", "a scene without an outlet and a ground in sim.data",
                                 "a scene that publishes 'outlets' and 'ground_z' (or 'outlet_point', 'ground_height')")
        bodies = MeshBodies()
        for w, values in values_by_world.items():
            top, bottom = tops[w], grounds[w] + 0.01
            mesh = tube(inner_diameter=values["tube_diameter_m"], height=top[2] - bottom, wall_thickness=0.0,
                        segments=32, base_center=(top[0], top[1], bottom))
            bodies.add(mesh, "PC", world=w, name="delivery_tube")
        sim.model.extensions.append(bodies.finalize(sim.model, sim.state))


EFFECTS: dict[str, Effect] = {e.name: e for e in (
    ParticleShape(), Cohesion(), SizeWidth(), ShaftRipple(), HousingVibration(), DeliveryTube(), GroundBounce(),
    AirDrag())}


def get_effect(name: str) -> Effect:
    if name not in EFFECTS:
        raise ParameterError("effect", name, " | ".join(EFFECTS), did_you_mean(name, EFFECTS))
    return EFFECTS[name]


def effects_for_scene(scene_name: str) -> list[str]:
    """Names of the effects whose mechanism the scene ``scene_name`` offers."""
    return [n for n, e in EFFECTS.items() if scene_name in e.scenes]


def build_with_effects(scene, worlds, seeds, device=None, settings=None):
    """``scene.build(worlds, seeds, device)`` with effects switched on per world.

    ``settings``: one entry per world, each None (no effect) or a dict {effect name: {parameter: value}}.
    Returns the Simulation; the scene's own code is not touched (see :mod:`warpdem.calibration.gap.hook`).
    """
    from warpdem.calibration.gap.hook import builder_hook

    settings = [None] * len(worlds) if settings is None else list(settings)
    if len(settings) != len(worlds):
        raise ParameterError("settings", len(settings), f"one entry per world ({len(worlds)})")
    by_effect: dict[str, dict[int, dict]] = {}
    for w, s in enumerate(settings):
        for name, values in (s or {}).items():
            effect = get_effect(name)
            if effect.scenes and scene.name not in effect.scenes:
                raise ParameterError("effect", name, "an effect of scene " + repr(scene.name) + ": "
                                     + ", ".join(effects_for_scene(scene.name)))
            by_effect.setdefault(name, {})[w] = effect.check(values)

    def before(builder):
        for name, per_world in by_effect.items():
            for w, values in per_world.items():
                EFFECTS[name].before_finalize(builder, w, values)

    with builder_hook(before):
        sim = scene.build(list(worlds), list(seeds), device)
    for name, per_world in by_effect.items():
        EFFECTS[name].after_build(sim, per_world)
    sim.data["effects"] = settings
    return sim
