"""The study's materials and contact parameters (paper Table 13) — the one place they are written down.

Source: fluted-wheel EDEM study, Table 13 "Discrete element parameters". The fertilizer's Young's modulus is
given; for PA, PC and PLA the shear modulus is given (E follows from E = 2 G (1 + ν)). Pairs between two
machine materials never touch in the scenes and carry no properties.
"""

from __future__ import annotations

from dataclasses import replace

from warpdem.engine.builder import ModelBuilder
from warpdem.engine.materials import Material
from warpdem.scenes.params import ResolvedParams

FERTILIZER = "fertilizer"
MACHINE_MATERIALS = ("PA", "PC", "PLA")
MATERIAL_NAMES = (FERTILIZER,) + MACHINE_MATERIALS

# Table 13
MATERIALS = {
    "fertilizer": Material("fertilizer", poisson_ratio=0.314, density=1580.0, youngs_modulus=9.8e7),
    "PA": Material("PA", poisson_ratio=0.34, density=1130.0, shear_modulus=9.7e8),
    "PC": Material("PC", poisson_ratio=0.39, density=1200.0, shear_modulus=8.62e8),
    "PLA": Material("PLA", poisson_ratio=0.43, density=1240.0, shear_modulus=1.3e9),
}

# Table 13: (restitution, static friction, rolling friction) of fertilizer against each material
PAIRS = {
    ("fertilizer", "fertilizer"): (0.421, 0.413, 0.181),
    ("fertilizer", "PA"): (0.422, 0.276, 0.156),
    ("fertilizer", "PC"): (0.436, 0.266, 0.154),
    ("fertilizer", "PLA"): (0.426, 0.173, 0.157),
}

# Fertilizer particles (paper: equivalent diameter 4.29 mm, sphericity 0.97)
EQUIVALENT_DIAMETER = 4.29e-3

# The ground under the metering device. NOT in the paper (its EDEM "ground surface" has no stated material): our
# choice of a firm soil surface, E = 100 MPa, nu = 0.3, 1600 kg/m^3; fertilizer on soil bounces little
# (e = 0.2), grips (mu_s = 0.6) and rolls badly (mu_r = 0.3). The metering scene records where a particle
# first touches the ground, so these only shape what happens after landing.
GROUND = "ground"
GROUND_MATERIAL = Material(GROUND, poisson_ratio=0.3, density=1600.0, youngs_modulus=1.0e8)
GROUND_PAIR = (0.2, 0.6, 0.3)


def pair_defaults(a: str, b: str) -> dict[str, float]:
    """Table 13 properties of the pair (a, b) as a dict of pair-property names."""
    key = (a, b) if (a, b) in PAIRS else (b, a)
    e, mu_s, mu_r = PAIRS[key]
    return {"restitution": e, "sliding_friction": mu_s, "rolling_friction": mu_r, "cohesion_energy_density": 0.0}


def softened_fertilizer(stiffness_scale: float) -> Material:
    """The study's fertilizer (Table 13) with its Young's modulus times ``stiffness_scale`` (the shear modulus
    follows from E and ν): the scenes' one way of running a softer, faster material."""
    base = MATERIALS[FERTILIZER]
    return replace(base, youngs_modulus=base.E * stiffness_scale, shear_modulus=None)


def add_paper_materials(builder: ModelBuilder, params: ResolvedParams, world: int, main: str | None = None) -> None:
    """Add the four materials (once) and set every fertilizer pair of ``world`` from Table 13, overridden by
    the scene's main-pair keys (``restitution``, ``sliding_friction``, ``rolling_friction`` apply to fertilizer
    against ``main``; None keeps Table 13) and by any ``pair.<a>.<b>.<property>`` keys."""
    for name in MATERIAL_NAMES:
        if name not in [m.name for m in builder.materials.materials]:
            builder.add_material(MATERIALS[name])
    for a, b in PAIRS:
        props = pair_defaults(a, b)
        if main is not None and {a, b} == {FERTILIZER, main}:
            for key in ("restitution", "sliding_friction", "rolling_friction"):
                if key in params and params[key] is not None:
                    props[key] = params[key]
        for key in props:
            props[key] = params.pair(a, b, key, props[key])
        builder.set_pair(a, b, world=world, **props)


def add_ground_material(builder: ModelBuilder, params: ResolvedParams, world: int) -> None:
    """Add the ground material (once) and set the fertilizer-ground pair of ``world`` (:data:`GROUND_PAIR`,
    overridden by ``pair.fertilizer.ground.<property>`` keys)."""
    if GROUND not in [m.name for m in builder.materials.materials]:
        builder.add_material(GROUND_MATERIAL)
    e, mu_s, mu_r = GROUND_PAIR
    props = {"restitution": e, "sliding_friction": mu_s, "rolling_friction": mu_r, "cohesion_energy_density": 0.0}
    builder.set_pair(FERTILIZER, GROUND, world=world,
                     **{key: params.pair(FERTILIZER, GROUND, key, value) for key, value in props.items()})
