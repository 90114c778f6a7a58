"""The names this module held before it was split along a reader's lines, re-exported so that code written
against ``warpdem.scenes.base`` keeps working. New code imports each from its home:

- the Scene protocol, its types and the registry of scenes: :mod:`warpdem.scenes.scene`;
- running a scene (:func:`warpdem.scenes.run.run_scene` with its :class:`RunOptions`, :func:`advance`, wall-time
  limits, Ctrl-C): :mod:`warpdem.scenes.run`; :func:`run_scene` here is the public :func:`warpdem.run_scene`,
  which takes the options as keywords (``out``, ``preset``, ``frame_interval``, ...) as this module's did;
- the progress line: :mod:`warpdem.scenes.progress`; a simulation's frames: :mod:`warpdem.scenes.frames`;
- ``summary.json`` and the run folder's other outputs: :mod:`warpdem.scenes.summary`;
- per-world readings (granules, lowest point): :mod:`warpdem.scenes.readings`; :func:`check_shared`:
  :mod:`warpdem.scenes.params`; :func:`softened_fertilizer`: :mod:`warpdem.scenes.materials`;
  :func:`device_name`: :mod:`warpdem.io.provenance`.
"""

from warpdem import run_scene
from warpdem.io.provenance import device_name
from warpdem.io.run_folder import RUN_LOG
from warpdem.scenes.frames import PLANE_MARGIN_RADII, plane_bodies, write_frame
from warpdem.scenes.materials import softened_fertilizer
from warpdem.scenes.params import check_shared
from warpdem.scenes.progress import BAR_FORMAT, Progress
from warpdem.scenes.readings import Granules, world_granules, world_lowest_point
from warpdem.scenes.run import (DEFAULT_FRAME_COUNT, Interrupted, RunOptions, StopRequest, WallLimitReached, advance,
                                resume_message, wall_deadline)
from warpdem.scenes.scene import (PRESETS, SCENES, Measurement, Scene, SceneOutputs, Simulation, get_scene,
                                  jsonable)
from warpdem.scenes.summary import effective_params, run_summary

__all__ = [
    "BAR_FORMAT", "DEFAULT_FRAME_COUNT", "Granules", "Interrupted", "Measurement", "PLANE_MARGIN_RADII", "PRESETS",
    "Progress", "RUN_LOG", "RunOptions", "SCENES", "Scene", "SceneOutputs", "Simulation", "StopRequest",
    "WallLimitReached", "advance", "check_shared", "device_name", "effective_params", "get_scene", "jsonable",
    "plane_bodies", "resume_message", "run_scene", "run_summary", "softened_fertilizer", "wall_deadline",
    "world_granules", "world_lowest_point", "write_frame",
]
