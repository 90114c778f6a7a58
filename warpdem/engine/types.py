"""Model (static arrays and per-world parameters) and State (dynamic arrays) of a simulation.

Struct of arrays, SI units, float32. ``particle_count`` is the pre-allocated capacity: factories activate
inactive slots. All arrays live on ``Model.device``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from warpdem.engine.contact_model import ContactModel
from warpdem.engine.materials import MaterialTable
from warpdem.kernels.contact_slots import ContactSlots
from warpdem.kernels.plane_contacts import Planes

CONTACT_SLOTS = 16
"""Default particle–particle contact slots per particle (``ModelBuilder.finalize(contact_slots=…)``): a dense
sphere pack has about 6–12 contacts, with the neighbour skin a few more."""
WALL_SLOTS = 8
"""Default particle–wall contact slots per particle (planes and mesh surfaces together)."""


@dataclass
class Model:
    device: wp.context.Device
    particle_count: int
    """Particle capacity (active and inactive slots)."""
    world_count: int
    material_count: int
    materials: MaterialTable
    """Host-side materials and pair properties (the source of the pair arrays)."""
    contact: ContactModel
    """The contact laws (normal, tangential, rolling) and what follows from them: damping, contact time, dt."""

    particle_radius: wp.array
    """Particle radius [m], shape [particle_count], float32."""
    particle_mass: wp.array
    """Particle mass [kg], shape [particle_count]."""
    particle_inv_mass: wp.array
    """Inverse particle mass [1/kg], shape [particle_count]."""
    particle_inv_inertia: wp.array
    """Inverse moment of inertia of the sphere, 1 / (2/5 m R²) [1/(kg m²)], shape [particle_count]."""
    particle_material: wp.array
    """Material index, shape [particle_count], int32."""
    particle_world: wp.array
    """World index, shape [particle_count], int32."""
    particle_body: wp.array
    """Clump (rigid body of spheres) each sphere belongs to, −1 for a free sphere, shape [particle_count], int32.
    Spheres of one clump never contact each other; the clump stage integrates them, not ``integrate_spheres``."""

    pair_youngs: wp.array
    """Effective Young's modulus E* [Pa], shape [world_count * material_count²], index (w·M + a)·M + b
    (:meth:`pair_index`; on the device ``pair_index`` of :mod:`warpdem.kernels.contact_law`)."""
    pair_shear: wp.array
    """Effective shear modulus G* [Pa], same shape and index."""
    pair_damping: wp.array
    """Damping of the normal law from the pair restitution, ``contact.damping(e)``: |β| for Hertz, ζ for the
    linear law [-], same shape and index."""
    pair_sliding: wp.array
    """Sliding (static) friction μ_s [-], same shape and index."""
    pair_rolling: wp.array
    """Rolling friction μ_r [-], same shape and index."""
    pair_cohesion: wp.array
    """Cohesion energy density of the simplified JKR law [J/m³], same shape and index (0 = off)."""

    world_plane_start: wp.array
    """Planes of world w are world_plane_start[w] .. world_plane_start[w+1]-1, shape [world_count + 1], int32."""
    plane_point: wp.array
    """A point on each plane [m], shape [plane_count], vec3."""
    plane_normal: wp.array
    """Unit normal pointing to the side where particles are, shape [plane_count], vec3."""
    plane_velocity: wp.array
    """Velocity of the plane's surface [m/s] (a conveyor or moving ground), shape [plane_count], vec3."""
    plane_material: wp.array
    """Material index of each plane, shape [plane_count], int32."""
    plane_world: np.ndarray
    """World of each plane (host copy), shape [plane_count]."""

    gravity: tuple
    """Gravity [m/s²]."""
    domain_lower: tuple
    """Lower corner of the domain box [m]; particles leaving it are deactivated and counted."""
    domain_upper: tuple
    """Upper corner of the domain box [m]."""
    cell_size: float = 0.0
    """Broad-phase cell edge [m] (≥ the largest contact distance)."""
    contact_slot_count: int = CONTACT_SLOTS
    """Particle–particle contact slots per particle."""
    wall_slot_count: int = WALL_SLOTS
    """Particle–wall contact slots per particle."""
    contact_slot_major: bool = False
    """Layout of the particle–particle slot arrays: False, particle-major (slot s of particle i at
    i · slots + s: on the CPU one particle's slots share cache lines); True, slot-major (at s · n + i: on CUDA
    the threads of a warp read slot s of consecutive particles in one transaction). Set by finalize from the
    device; kernels index through :attr:`contact_strides`, host code through :meth:`contact_slot_table`."""
    extensions: list = field(default_factory=list)
    """Extra contact / force stages (meshes, clumps, effects) added after finalize."""

    @property
    def plane_count(self) -> int:
        return self.plane_point.shape[0]

    @property
    def rolling_model(self) -> str:
        """The rolling law's name (:data:`warpdem.engine.contact_model.ROLLING_MODELS`): ``contact.rolling``.
        Set it before a Solver is built (the solver reads the contact model once)."""
        return self.contact.rolling.name.lower()

    @rolling_model.setter
    def rolling_model(self, value: str) -> None:
        self.contact = replace(self.contact, rolling=value)

    @property
    def rolling_damping(self) -> float:
        """Viscous damping ratio η_r of the EPSD rolling law [-]: ``contact.rolling_damping``."""
        return self.contact.rolling_damping

    @property
    def contact_strides(self) -> tuple[int, int]:
        """(particle stride, slot stride) of the slot arrays: slot s of particle i is at i·ps + s·ss."""
        n = self.particle_radius.shape[0]
        return (1, n) if self.contact_slot_major else (self.contact_slot_count, 1)

    def contact_slot_table(self, values: np.ndarray) -> np.ndarray:
        """The host values of a slot array (``state.contact_partner.numpy()`` …) as [particle, slot(, 3)],
        whatever the layout."""
        n = self.particle_radius.shape[0]
        values = np.asarray(values)
        if self.contact_slot_major:
            return np.swapaxes(values.reshape((self.contact_slot_count, n) + values.shape[1:]), 0, 1)
        return values.reshape((n, self.contact_slot_count) + values.shape[1:])

    def contact_slots(self, state: "State") -> ContactSlots:
        """The particle–particle contact slots of ``state`` (keyed by partner) as the kernels index them."""
        slots = ContactSlots()
        slots.count = self.contact_slot_count
        slots.particle_stride, slots.slot_stride = self.contact_strides
        slots.key = state.contact_partner
        slots.tangential_spring = state.contact_tangential_spring
        slots.rolling_spring = state.contact_rolling_spring
        return slots

    def wall_slots(self, state: "State") -> ContactSlots:
        """The particle–plane contact slots of ``state`` (keyed by plane index), particle-major."""
        slots = ContactSlots()
        slots.count = slots.particle_stride = self.wall_slot_count
        slots.slot_stride = 1
        slots.key = state.wall_key
        slots.tangential_spring = state.wall_tangential_spring
        slots.rolling_spring = state.wall_rolling_spring
        return slots

    def planes(self) -> Planes:
        """The analytic planes as the kernels read them."""
        planes = Planes()
        planes.world_plane_start = self.world_plane_start
        planes.point = self.plane_point
        planes.normal = self.plane_normal
        planes.velocity = self.plane_velocity
        planes.material = self.plane_material
        return planes

    def contact_slot_values(self, table: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`contact_slot_table`: a [particle, slot(, 3)] table as the flat array values."""
        table = np.asarray(table)
        flat = np.swapaxes(table, 0, 1) if self.contact_slot_major else table
        return np.ascontiguousarray(flat).reshape((-1,) + table.shape[2:])

    def pair_index(self, world: int, a: int, b: int) -> int:
        return (world * self.material_count + a) * self.material_count + b


@dataclass
class State:
    """The dynamic arrays; everything needed to restart a run."""

    particle_q: wp.array
    """Particle position [m], shape [particle_count], vec3."""
    particle_qd: wp.array
    """Particle velocity [m/s], shape [particle_count], vec3."""
    particle_omega: wp.array
    """Particle angular velocity [rad/s], shape [particle_count], vec3."""
    particle_active: wp.array
    """1 where the slot holds a particle in the domain, shape [particle_count], int32."""
    particle_force: wp.array
    """Contact force of the last step [N], shape [particle_count], vec3."""
    particle_torque: wp.array
    """Contact torque about the centre of the last step [N m], shape [particle_count], vec3."""
    particle_contact_count: wp.array
    """Contacts (particles and walls) of each particle in the last step, shape [particle_count], int32."""
    contact_partner: wp.array
    """Partner particle of each contact slot, −1 = free, shape [particle_count · contact_slot_count], int32;
    packed: a particle's partners fill its first slots (:mod:`warpdem.kernels.contact_slots`)."""
    contact_tangential_spring: wp.array
    """Tangential spring ξ of each slot [m], same shape, vec3."""
    contact_rolling_spring: wp.array
    """EPSD rolling spring torque of each slot [N m], same shape, vec3."""
    wall_key: wp.array
    """Wall feature of each wall-contact slot (plane index), −1 = free, shape [particle_count · wall_slot_count];
    packed like :attr:`contact_partner`."""
    wall_tangential_spring: wp.array
    """Tangential spring of each wall slot [m], same shape, vec3."""
    wall_rolling_spring: wp.array
    """Rolling spring torque of each wall slot [N m], same shape, vec3."""
    world_left_domain: wp.array
    """Particles that left the domain, per world, shape [world_count], int32."""
    neighbor_reference_q: wp.array
    """Position of each particle when the contact candidates were last searched [m] (+inf: search at the next
    step), shape [particle_count], vec3. With a neighbour skin the search runs again once any particle has moved
    more than half the skin from here."""
    time: float = 0.0
    """Simulated time [s]."""
    step_count: int = 0
    """Steps taken."""

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies of every array (for checkpoints, output and tests)."""
        out = {}
        for name, value in self.__dict__.items():
            if isinstance(value, wp.array):
                out[name] = np.array(value.numpy(), copy=True)  # on the CPU .numpy() is a live view
        out["time"] = np.array(self.time)
        out["step_count"] = np.array(self.step_count)
        return out


def array_bytes(*objects) -> int:
    """Bytes held by the Warp arrays that are attributes of ``objects`` (a Model, State, Solver, stage) [B]:
    each array's allocation (its capacity; its element count times element size where it has none)."""
    total = 0
    for obj in objects:
        for v in vars(obj).values():
            if isinstance(v, wp.array):
                capacity = getattr(v, "capacity", None)
                total += capacity if capacity is not None else v.size * wp.types.type_size_in_bytes(v.dtype)
    return total
