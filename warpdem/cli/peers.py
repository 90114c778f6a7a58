"""``python -m warpdem.cli.peers liggghts|yade|table …``: the settle benchmark scene run in the peer codes
(:mod:`warpdem.tools.peers.run`), and the side-by-side ratio table of their JSON records and warpdem's.

    python -m warpdem.cli.peers liggghts --n 8000 --steps 2000 --json liggghts-8000.json
    python -m warpdem.cli.peers yade --n 8000 --steps 2000 --json yade-8000.json
    python -m warpdem.cli.peers table warpdem-8000.json liggghts-8000.json yade-8000.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from warpdem.errors import WarpDEMError
from warpdem.tools.peers.run import (LIGGGHTS_ROLLING, PEERS, ratio_table, run_liggghts, run_yade,
                                     split_table_args)
from warpdem.tools.peers.scene import settle_scene


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m warpdem.cli.peers", description="run the settle benchmark scene in LIGGGHTS or Yade, or print the ratio table")
    sub = parser.add_subparsers(dest="what", metavar="PEER|table", required=True)
    for peer in PEERS:
        p = sub.add_parser(peer, help=f"run the settle scene in {peer}")
        p.add_argument("--n", type=int, required=True, help="number of spheres N")
        p.add_argument("--steps", type=int, default=2000, help="timed steps S (default 2000)")
        p.add_argument("--settle-time", type=float, default=0.3, help="untimed settling [s] (default 0.3)")
        p.add_argument("--repeats", type=int, default=3, help="timed runs of S steps; the shortest counts (3)")
        p.add_argument("--jitter", type=float, default=0.0, help="lattice jitter in radii, [0, 0.1) (default 0)")
        p.add_argument("--seed", type=int, default=0, help="seed of the jitter (default 0)")
        p.add_argument("--json", required=True, help="where to write the JSON record")
        p.add_argument("--workdir", default=None, help="keep the peer's input and log in this directory")
        if peer == "liggghts":
            p.add_argument("--rolling", choices=LIGGGHTS_ROLLING, default="epsd2", help="rolling model")
        if peer == "yade":
            p.add_argument("--threads", type=int, default=1, help="Yade OpenMP threads (default 1: serial)")
    t = sub.add_parser("table", help="print the ratio table of benchmark JSON files")
    t.add_argument("paths", nargs="+", help="JSON records of warpdem bench settle and of the peers")
    args = parser.parse_args(argv)
    try:
        if args.what == "table":
            print(ratio_table(*split_table_args(args.paths)))
            return 0
        scene = settle_scene(args.n, args.steps, args.settle_time, args.jitter, args.seed)
        if args.what == "liggghts":
            rec = run_liggghts(scene, workdir=args.workdir, rolling=args.rolling, repeats=args.repeats)
        else:
            rec = run_yade(scene, threads=args.threads, workdir=args.workdir, repeats=args.repeats)
    except WarpDEMError as err:
        print(f"warpdem.cli.peers: error: {err}", file=sys.stderr)
        return 2
    Path(args.json).write_text(json.dumps(rec, indent=2) + "\n")
    print(json.dumps(rec, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
