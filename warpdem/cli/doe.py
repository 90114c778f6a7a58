"""``warpdem doe CAMPAIGN.toml --store PATH.sqlite [--executor local|dask] [--scheduler ADDRESS] [--export CSV]
[--plots DIR] [--wall-limit SECONDS]``: run a DOE campaign as batched worlds; killed at any point, or stopped by
its wall-time limit, the same command resumes it."""

from __future__ import annotations

from pathlib import Path

from warpdem.errors import ParameterError


CAMPAIGN_FORMAT = ("the campaign file's format (every key, design kinds and their options, factors, responses, "
                   "[fixed]): python -m pydoc warpdem.calibration.campaign; an example: the README's DOE campaigns "
                   "section; the responses a scene offers: warpdem gap observables SCENE")


def register(parser) -> None:
    parser.epilog = CAMPAIGN_FORMAT
    parser.add_argument("campaign", help="campaign TOML file (scene, factors, design, responses, ...; format below)")
    parser.add_argument("--store", required=True, metavar="PATH.sqlite", help="SQLite store (created if absent; resumes if present)")
    parser.add_argument("--device", default=None, help="cpu or cuda:N (default: the campaign's, else CUDA if present)")
    parser.add_argument("--batch-size", type=int, default=None, help="worlds per batch (default: as many as fit)")
    parser.add_argument("--export", default=None, metavar="CSV", help="write every stored row to this CSV file")
    parser.add_argument("--plots", default=None, metavar="DIR", help="write response-surface, Pareto and predicted-vs-actual plots")
    add_batch_options(parser)


def add_batch_options(parser) -> None:
    """The options of every command that runs campaigns (``doe``, ``calibrate``): executor, cluster, wall limit."""
    parser.add_argument("--executor", default="local", choices=("local", "dask"), help="where batches run (default local)")
    parser.add_argument("--gpus", default=None, metavar="N|all",
                        help="dask: a local cluster of one worker per GPU, each pinned to its own (default: all visible)")
    parser.add_argument("--workers", type=int, default=None, metavar="N", help="dask: a local cluster of N CPU workers")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="dask: join the cluster of this scheduler (tcp://host:8786), on any number of hosts")
    parser.add_argument("--wall-limit", type=float, default=None, metavar="SECONDS",
                        help="after SECONDS of wall time, checkpoint the running batches, exit 0 and print the "
                             "command that resumes")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def output_paths(paths: list[tuple[str, str, bool]]) -> None:
    """Prepare output paths, given as (option, path, is a folder), before any work, as ``run --out`` does: every
    one is checked first — an existing path of the wrong kind, or a nearest existing folder that is a file or
    cannot be written, is a :class:`ParameterError` naming the option, the path and the problem — then the
    missing folders are created (the path itself for a folder, else its parent)."""
    import os

    for option, value, folder in paths:
        path = Path(value)
        if path.exists() and path.is_dir() != folder:
            raise ParameterError(option, value, "a folder" if folder else "a file path (this is a folder)")
        base = path if folder else path.parent
        while not base.exists() and base != base.parent:
            base = base.parent
        if not base.is_dir():
            raise ParameterError(option, value, f"a path whose folder can be created ({str(base)!r} is a file)")
        if not os.access(base, os.W_OK | os.X_OK):
            raise ParameterError(option, value, f"a path in a writable folder ({str(base)!r} is not writable)")
    for option, value, folder in paths:
        (Path(value) if folder else Path(value).parent).mkdir(parents=True, exist_ok=True)


def _unmeasured(rows, name: str) -> list[tuple[int, int]]:
    """(row, seed) of the stored runs whose response ``name`` is missing or not a finite number."""
    import math

    out = []
    for r in rows:
        value = (r.responses or {}).get(name)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            out.append((r.row, r.seed))
    return out


def run_with_executor(args, executor, work):
    """``work()`` with the batches on ``executor``, closed afterwards; a wall-time stop (CampaignInterrupted)
    prints the command that resumes and gives None (exit 0), else ``work``'s result."""
    import sys

    from warpdem.calibration.campaign import CampaignInterrupted
    from warpdem.scenes.run import resume_message

    try:
        return work()
    except CampaignInterrupted as stop:
        print(resume_message(stop, getattr(args, "argv", sys.argv[1:])))
        return None
    finally:
        if hasattr(executor, "close"):
            executor.close()


def run(args) -> int:
    from warpdem.calibration.campaign import check_campaign, default_model, run_campaign
    from warpdem.calibration.executors import make_executor
    from warpdem.cli.config import load_campaign
    from warpdem.scenes.run import wall_deadline

    deadline = wall_deadline(args.wall_limit)
    campaign = load_campaign(args.campaign)
    if args.batch_size is not None:
        if args.batch_size < 1:
            raise ParameterError("--batch-size", args.batch_size, "an integer >= 1")
        campaign.batch_size = args.batch_size
    check_campaign(campaign)  # the whole file, before any folder, store or worker is made
    executor = make_executor(args.executor, args.scheduler, args.workers, args.gpus)
    output_paths([("--store", args.store, False)] + ([("--export", args.export, False)] if args.export else [])
                 + ([("--plots", args.plots, True)] if args.plots else []))
    result = run_with_executor(args, executor, lambda: run_campaign(
        campaign, args.store, executor, device=args.device, progress=not args.quiet, deadline=deadline))
    if result is None:
        return 0
    print(f"campaign {campaign.name!r}: {sum(r.status == 'done' for r in result.rows)}/{len(result.rows)} "
          f"(row, seed) runs done in {args.store}")
    print(result.table_text())
    model = default_model(campaign)
    if model is not None:
        for name in campaign.responses:
            try:
                fit = result.fit(name, model)
            except ParameterError as err:
                missing = _unmeasured(result.rows, name)
                why = (f"{len(missing)} of {len(result.rows)} (row, seed) runs gave no value: "
                       + ", ".join(f"row {r} seed {k}" for r, k in missing[:8]) + (" …" if len(missing) > 8 else "")
                       + " (their scene could not measure it; `warpdem run` of that row prints why)"
                       if missing else str(err))
                print(f"\n{name}: no {model} fit: {why}")
                continue
            print("\n" + fit.report())
            if args.plots:
                from warpdem.calibration.plots import campaign_plots

                for path in campaign_plots(fit, args.plots, prefix=f"{campaign.name}_{name}"):
                    print(f"wrote {path}")
    if args.export:
        from warpdem.calibration.store import CampaignStore

        with CampaignStore(args.store) as st:
            print(f"wrote {st.export_csv(campaign.name, args.export)}")
    return 0
