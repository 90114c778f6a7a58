"""The ParaView state script of a run folder (``paraview_state.py``): the particle frames as spheres of their
radius coloured by speed, the geometry translucent grey, both following the time slider."""

from __future__ import annotations

from pathlib import Path

import warpdem
from warpdem.io.frames import open_frames, series_top_speed
from warpdem.io.run_folder import BODIES_PREFIX, FRAMES_DIR, PARAVIEW_SCRIPT, PARTICLES_PREFIX, write_text_safely

_PARAVIEW_TEMPLATE = '''"""ParaView state of a warpdem run: the particles as spheres of their radius coloured by speed, the geometry
(plates, wheel, housing) translucent grey, both following the time slider.

Open with:  paraview --script={name}   (or in ParaView: View > Python Shell > Run Script)
Written by warpdem {version}; speed colour range 0 to {top:.6g} m/s (the top speed of the whole series).
"""
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene, GetColorTransferFunction, Glyph,
                             Hide, PVDReader, Render, Show)

HERE = os.path.dirname(os.path.abspath(__file__)) if "__file__" in globals() else {run_dir!r}
FRAMES = os.path.join(HERE, {frames!r})
TOP_SPEED = {top!r}

view = GetActiveViewOrCreate("RenderView")
particles = PVDReader(registrationName="particles", FileName=os.path.join(FRAMES, {particles!r}))
spheres = Glyph(registrationName="spheres (radius, speed)", Input=particles, GlyphType="Sphere")
spheres.ScaleArray = ["POINTS", "radius"]
spheres.ScaleFactor = 2.0  # ParaView's sphere glyph has radius 0.5: scaled by 2 r it has the particle's radius
spheres.OrientationArray = ["POINTS", "No orientation array"]
spheres.GlyphMode = "All Points"
spheres.GlyphType.ThetaResolution = 16
spheres.GlyphType.PhiResolution = 16
Hide(particles, view)
shown = Show(spheres, view)
ColorBy(shown, ("POINTS", "speed"))
speed = GetColorTransferFunction("speed")
speed.ApplyPreset("Jet", True)
speed.RescaleTransferFunction(0.0, TOP_SPEED)
speed.AutomaticRescaleRangeMode = "Never"
shown.SetScalarBarVisibility(view, True)

geometry_file = os.path.join(FRAMES, {bodies!r})
if os.path.exists(geometry_file):
    geometry = PVDReader(registrationName="geometry", FileName=geometry_file)
    surface = Show(geometry, view)
    ColorBy(surface, None)
    surface.DiffuseColor = [0.75, 0.75, 0.75]
    surface.Opacity = 0.3

GetAnimationScene().UpdateAnimationUsingDataTimeSteps()
view.ResetCamera()
Render()
'''


def write_paraview_script(run_dir) -> Path:
    """Write ``run_dir/paraview_state.py``: a ParaView Python script that opens ``frames/particles.pvd`` as
    spheres glyphed by ``radius`` and coloured by ``speed`` (0 to the series' top speed, "Jet" like the renders)
    and ``frames/bodies.pvd`` (the geometry) translucent. Paths are relative to the script's own folder, so the
    run folder can be moved. Returns the path."""
    run_dir = Path(run_dir)
    top = series_top_speed(open_frames(run_dir))
    text = _PARAVIEW_TEMPLATE.format(name=PARAVIEW_SCRIPT, version=warpdem.__version__, top=top if top > 0 else 1.0,
                                     run_dir=str(run_dir.resolve()), frames=FRAMES_DIR,
                                     particles=f"{PARTICLES_PREFIX}.pvd", bodies=f"{BODIES_PREFIX}.pvd")
    return write_text_safely(run_dir / PARAVIEW_SCRIPT, text)
