"""warpdem: discrete element method on NVIDIA Warp.

Public API (one canonical import path each)::

    from warpdem import ModelBuilder, Material, Solver
    from warpdem import run_scene, get_scene

Importing warpdem imports Warp and NumPy only; trimesh, scipy, pyvista and matplotlib load lazily where used.
"""

__version__ = "0.1.0"

from warpdem.engine.warp_logging import configure_warp_logging as _configure_warp_logging, env_verbose as _env_verbose

_configure_warp_logging(_env_verbose())  # quiet Warp (no banner) unless WARPDEM_VERBOSE=1

from warpdem.engine.builder import ModelBuilder, resolve_device
from warpdem.engine.contact_model import ContactModel
from warpdem.errors import CapacityError, ParameterError, SimulationError, WarpDEMError
from warpdem.engine.materials import Material, PairProperties
from warpdem.engine.solver import Solver, Stage, advise_time_step
from warpdem.engine.types import Model, State


def get_scene(name: str):
    """The scene object registered under ``name`` (drop, incline, repose, metering)."""
    from warpdem.scenes.base import get_scene as _get

    return _get(name)


def run_scene(scene, worlds, seeds=None, device=None, out=None, **kwargs):
    """Build, run and measure a scene with one world per entry of ``worlds`` (see warpdem.scenes.base)."""
    from warpdem.scenes.base import run_scene as _run

    return _run(scene, worlds, seeds, device, out, **kwargs)


__all__ = [
    "CapacityError",
    "ContactModel",
    "Material",
    "Model",
    "ModelBuilder",
    "PairProperties",
    "ParameterError",
    "SimulationError",
    "Solver",
    "Stage",
    "State",
    "WarpDEMError",
    "advise_time_step",
    "get_scene",
    "resolve_device",
    "run_scene",
]
