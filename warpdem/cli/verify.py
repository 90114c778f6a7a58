"""``warpdem verify``: the closed-form verification cases of :mod:`warpdem.tools.verify`, with a progress bar and
an optional JSON record; exit code 1 when a case fails."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from warpdem.io.provenance import provenance
from warpdem.tools.verify import CASES, run_cases


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default=None, help="cpu or cuda:0 (default: CUDA if present)")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    parser.add_argument("--case", action="append", choices=sorted(CASES), help="run only this case (repeatable)")


def run(args) -> int:
    from tqdm import tqdm

    from warpdem.engine.builder import resolve_device
    from warpdem.io.run_folder import check_output_file, write_text_safely

    device = resolve_device(args.device)
    if args.json:
        check_output_file(args.json, "--json", create=False)  # before the cases run, not after
    results = []
    names = args.case or list(CASES)
    with tqdm(names, desc="verify", unit="case", file=sys.stderr, leave=False, disable=None) as bar:
        for name in bar:
            bar.set_postfix_str(name)
            results += run_cases(device, [name])
    for r in results:
        mark = "ok  " if r.passed else "FAIL"
        print(f"{mark} {r.case:24s} {r.quantity:32s} {r.describe()}")
    if args.json:
        write_text_safely(args.json, json.dumps({
            **provenance(getattr(args, "command_line", None)),
            "device": device.name if hasattr(device, "name") else str(device),
            "results": [asdict(r) for r in results]}, indent=2))
    failed = sum(not r.passed for r in results)
    print(f"{len(results) - failed} passed, {failed} failed")
    return 1 if failed else 0
