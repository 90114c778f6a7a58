"""The hook that lets an effect edit a scene's model builder without editing the scene.

Every scene builds its model with :class:`warpdem.engine.builder.ModelBuilder` and calls ``finalize`` once per
Simulation. Inside ``with builder_hook(fn):`` every ``finalize`` first calls ``fn(builder)``, so an effect can
add a material, swap spheres for clumps or change body kinematics of the scene as built. This is the builder's
own :func:`warpdem.engine.builder.finalize_hook`; hooks nest and are undone on exit (also on error).
"""

from __future__ import annotations

from warpdem.engine.builder import finalize_hook as builder_hook

__all__ = ["builder_hook"]
