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
    from warpdem.scenes.scene import get_scene as _get

    return _get(name)


def run_scene(scene, worlds, seeds=None, device=None, out=None, **options):
    """Build, run and measure a scene with one world per entry of ``worlds``, writing the run folder ``out``
    (None: nothing); ``options`` are the other fields of :class:`warpdem.scenes.run.RunOptions` (``preset``,
    ``frame_interval``, ``renders``, ``progress``, ``checkpoint_every``, ``resume``, ``watchdog``, ``deadline``,
    ``command``). See :func:`warpdem.scenes.run.run_scene`."""
    from warpdem.scenes.run import RunOptions, run_scene as _run

    return _run(scene, worlds, seeds, device, RunOptions(out=out, **options))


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
