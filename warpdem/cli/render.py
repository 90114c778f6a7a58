"""``warpdem render DIR``: off-screen renders of a run directory into ``DIR/renders/`` (see :mod:`warpdem.io.render`).

    warpdem render DIR                       PNG of the last frame, particles coloured by speed
    warpdem render DIR --frame 10            PNG of frame 10 (negative counts from the end)
    warpdem render DIR --section             also the cut-away at the fluted wheel's mid-plane (Fig. 14)
    warpdem render DIR --section 0,0,0.1 1,0,0   cut-away at the plane through ORIGIN [m] with NORMAL
    warpdem render DIR --movie               MP4 (GIF without imageio-ffmpeg) of the series
    warpdem render DIR --trajectory 42       path and speed-over-time of particle 42 (Fig. 15)
"""

from __future__ import annotations

import argparse
import re

from warpdem.errors import ParameterError


def _vector(field: str, text: str) -> list[float]:
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ParameterError(field, text, "three numbers separated by commas, e.g. 0,0,0.1")
    return values


def parse_section(tokens: list[str] | None):
    """``--section`` tokens → None (no cut), ``"wheel"`` (no tokens, or a body name) or (origin, normal)."""
    if tokens is None:
        return None
    if len(tokens) == 0:
        return "wheel"
    if len(tokens) == 1 and not re.match(r"^[-+\d.]", tokens[0]):
        return tokens[0]
    if len(tokens) == 2:
        return _vector("section ORIGIN", tokens[0]), _vector("section NORMAL", tokens[1])
    if len(tokens) == 6:
        return _vector("section ORIGIN", ",".join(tokens[:3])), _vector("section NORMAL", ",".join(tokens[3:]))
    raise ParameterError("section", " ".join(tokens), "nothing (wheel mid-plane), a body name, or ORIGIN NORMAL "
                                                       "as x,y,z nx,ny,nz")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="run directory holding frames/ (written by warpdem run)")
    parser.add_argument("--frame", default="last", help="frame to draw: an index (negative from the end) or 'last'")
    parser.add_argument("--section", nargs="*", metavar="ORIGIN NORMAL", default=None,
                        help="also draw a cut-away: no value = the fluted wheel's mid-plane; a body name; or the "
                             "plane ORIGIN NORMAL as x,y,z nx,ny,nz [m] (the normal's side is cut away)")
    parser.add_argument("--movie", action="store_true", help="also write an MP4 (or GIF) of the series")
    parser.add_argument("--movie-format", choices=("auto", "mp4", "gif"), default="auto", help="movie format")
    parser.add_argument("--fps", type=float, default=10.0, help="movie frames per second")
    parser.add_argument("--every", type=int, default=1, help="use every n-th frame in the movie")
    parser.add_argument("--trajectory", type=int, metavar="PARTICLE_ID",
                        help="also draw the path of this particle coloured by speed, and its speed over time")


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from warpdem.io import render
    from warpdem.io.frames import open_frames

    section = parse_section(args.section)
    frames = open_frames(args.dir)
    index = frames.index(args.frame)
    t0 = time.perf_counter()

    def stage(text: str) -> None:  # renders take seconds each (pyvista, off-screen): say what is being drawn
        print(f"render [{time.perf_counter() - t0:5.1f} s]: {text}", file=sys.stderr, flush=True)

    stage(f"frame {index} of {len(frames)} (the first picture also loads pyvista)")
    written = [render.render_frame(args.dir, frame=index)]
    if section is not None:
        stage("the cut-away of the same frame")
        written.append(render.render_frame(args.dir, frame=index, section=section))
    if args.trajectory is not None:
        stage(f"the path of particle {args.trajectory}")
        written.extend(render.render_trajectory(args.dir, args.trajectory).values())
    if args.movie:
        count = len(range(0, len(frames), max(1, args.every)))
        stage(f"a movie of {count} frames")
        written.append(render.render_movie(args.dir, section=section, fps=args.fps, every=args.every,
                                           fmt=args.movie_format))
    stage("done")
    for path in written:
        print(path)
    return 0
