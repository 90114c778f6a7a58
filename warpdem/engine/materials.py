"""Materials and material pairs.

Per-material properties (Young's modulus, Poisson ratio, density) and per-pair properties (restitution, sliding
and rolling friction, cohesion energy density) are kept apart, as DEM-Engine does: a pair property belongs to the
contact, not to either body. Pair properties may differ between worlds so that every DOE row of a batch carries
its own contact parameters. What a contact law derives from them (effective moduli, damping) is the contact
model's (:mod:`warpdem.engine.contact_model`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from warpdem.errors import ParameterError, check_range


@dataclass(frozen=True)
class Material:
    """A bulk material.

    Give either ``youngs_modulus`` or ``shear_modulus`` (the other follows from E = 2 G (1 + ν)).
    """

    name: str
    poisson_ratio: float
    density: float
    youngs_modulus: float | None = None
    shear_modulus: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("material.name", self.name, "a non-empty string")
        check_range(f"material.{self.name}.poisson_ratio", self.poisson_ratio, 0.0, 0.5, hi_open=True)
        check_range(f"material.{self.name}.density", self.density, 0.0, None, lo_open=True)
        if (self.youngs_modulus is None) == (self.shear_modulus is None):
            raise ParameterError(
                f"material.{self.name}.youngs_modulus",
                self.youngs_modulus,
                "exactly one of youngs_modulus or shear_modulus",
            )
        if self.youngs_modulus is not None:
            check_range(f"material.{self.name}.youngs_modulus", self.youngs_modulus, 0.0, None, lo_open=True)
        else:
            check_range(f"material.{self.name}.shear_modulus", self.shear_modulus, 0.0, None, lo_open=True)

    @property
    def E(self) -> float:
        """Young's modulus [Pa]."""
        if self.youngs_modulus is not None:
            return float(self.youngs_modulus)
        return 2.0 * float(self.shear_modulus) * (1.0 + self.poisson_ratio)

    @property
    def G(self) -> float:
        """Shear modulus [Pa]."""
        if self.shear_modulus is not None:
            return float(self.shear_modulus)
        return float(self.youngs_modulus) / (2.0 * (1.0 + self.poisson_ratio))


PAIR_PROPERTIES = ("restitution", "sliding_friction", "rolling_friction", "cohesion_energy_density")


@dataclass
class PairProperties:
    """Contact properties of one material pair [dimensionless, except cohesion in J/m³]."""

    restitution: float
    sliding_friction: float
    rolling_friction: float
    cohesion_energy_density: float = 0.0

    def validate(self, where: str) -> "PairProperties":
        check_range(f"{where}.restitution", self.restitution, 0.0, 1.0, lo_open=True)
        check_range(f"{where}.sliding_friction", self.sliding_friction, 0.0, None)
        check_range(f"{where}.rolling_friction", self.rolling_friction, 0.0, None)
        check_range(f"{where}.cohesion_energy_density", self.cohesion_energy_density, 0.0, None)
        return self


@dataclass
class MaterialTable:
    """Materials by name and pair properties per (world, material a, material b), symmetric in a, b."""

    materials: list[Material] = field(default_factory=list)
    # (a, b) with a <= b -> default pair properties for every world
    pairs: dict[tuple[int, int], PairProperties] = field(default_factory=dict)
    # (world, a, b) with a <= b -> overrides for one world
    world_pairs: dict[tuple[int, int, int], PairProperties] = field(default_factory=dict)

    def add(self, material: Material) -> int:
        if any(m.name == material.name for m in self.materials):
            raise ParameterError("material.name", material.name, "a name not used before")
        self.materials.append(material)
        return len(self.materials) - 1

    def index(self, name: str | int) -> int:
        if isinstance(name, int) and not isinstance(name, bool):
            if 0 <= name < len(self.materials):
                return name
            raise ParameterError("material", name, f"an index in [0, {len(self.materials) - 1}]")
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        known = ", ".join(m.name for m in self.materials) or "none defined yet"
        raise ParameterError("material", name, f"one of the defined materials ({known})")

    def set_pair(self, a, b, props: PairProperties, world: int | None = None) -> None:
        ia, ib = sorted((self.index(a), self.index(b)))
        where = f"pair.{self.materials[ia].name}.{self.materials[ib].name}"
        props.validate(where if world is None else f"world[{world}].{where}")
        if world is None:
            self.pairs[(ia, ib)] = props
        else:
            self.world_pairs[(int(world), ia, ib)] = props

    def pair(self, a: int, b: int, world: int) -> PairProperties:
        ia, ib = sorted((a, b))
        p = self.world_pairs.get((world, ia, ib)) or self.pairs.get((ia, ib))
        if p is None:
            raise ParameterError(
                f"pair.{self.materials[ia].name}.{self.materials[ib].name}",
                None,
                "pair properties set with ModelBuilder.set_pair (every material pair that can touch needs them)",
            )
        return p
