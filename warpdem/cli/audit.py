"""``warpdem audit paper [--json PATH]``: recompute the study's published regressions from its own tables."""

from __future__ import annotations

from pathlib import Path

from warpdem.errors import ParameterError

TARGETS = ("paper",)


def register(parser) -> None:
    parser.add_argument("target", choices=TARGETS, help="what to audit: 'paper' = the fluted-wheel EDEM study")
    parser.add_argument("--json", metavar="PATH", default=None, help="also write the findings as JSON to PATH")
    parser.add_argument("--all", action="store_true", help="list the agreeing checks too, not only disagreements and notes")


def run(args) -> int:
    from warpdem.calibration.audit import audit_paper

    if args.target not in TARGETS:
        raise ParameterError("target", args.target, f"one of {TARGETS}")
    path = Path(args.json) if args.json else None
    if path is not None and not path.parent.exists():
        raise ParameterError("--json", args.json, "a path in an existing folder")
    report = audit_paper()
    print(report.text(show_agreements=args.all))
    if path is not None:
        path.write_text(report.to_json(), encoding="utf-8")
        print(f"wrote {path}")
    return 0
