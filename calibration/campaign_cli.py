"""``warpdem doe CAMPAIGN.toml --store PATH.sqlite [--executor local|dask] [--scheduler ADDRESS] [--export CSV]
[--plots DIR] [--wall-limit SECONDS]``: run a DOE campaign as batched worlds; killed at any point, or stopped by
its wall-time limit, the same command resumes it."""

from __future__ import annotations

from pathlib import Path

from warpdem.errors import ParameterError


def register(parser) -> None:
    parser.add_argument("campaign", help="campaign TOML file (scene, factors, design, responses, ...)")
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


def output_path(option: str, value, folder: bool = False) -> Path:
    """Prepare an output path before any work, as ``run --out`` does: create the missing folders (the path
    itself with ``folder``, else its parent); an existing path of the wrong kind or a folder that cannot be
    written is a :class:`ParameterError` naming the option, the path and the problem."""
    import os

    path = Path(value)
    parent = path if folder else path.parent
    wrong = path.exists() and (path.is_dir() != folder)
    if wrong:
        raise ParameterError(option, str(path), "a folder" if folder else "a file path (this is a folder)")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ParameterError(option, str(path), f"a path whose folder can be created ({err.strerror or err})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ParameterError(option, str(path), f"a path in a writable folder ({str(parent)!r} is not writable)")
    return path


def run(args) -> int:
    import sys

    from warpdem.calibration.campaign import (CampaignInterrupted, check_campaign, default_model, load_campaign,
                                              run_campaign)
    from warpdem.calibration.executors import make_executor
    from warpdem.scenes.base import resume_message, wall_deadline

    deadline = wall_deadline(args.wall_limit)
    campaign = load_campaign(args.campaign)
    if args.batch_size is not None:
        if args.batch_size < 1:
            raise ParameterError("--batch-size", args.batch_size, "an integer >= 1")
        campaign.batch_size = args.batch_size
    executor = make_executor(args.executor, args.scheduler, args.workers, args.gpus)
    check_campaign(campaign)  # the whole file, before any folder or store is made
    output_path("--store", args.store)
    if args.export:
        output_path("--export", args.export)
    if args.plots:
        output_path("--plots", args.plots, folder=True)
    try:
        result = run_campaign(campaign, args.store, executor, device=args.device, progress=not args.quiet,
                              deadline=deadline)
    except CampaignInterrupted as stop:
        print(resume_message(stop, getattr(args, "argv", sys.argv[1:])))
        return 0
    finally:
        if hasattr(executor, "close"):
            executor.close()
    print(f"campaign {campaign.name!r}: {sum(r.status == 'done' for r in result.rows)}/{len(result.rows)} "
          f"(row, seed) runs done in {args.store}")
    print(result.table_text())
    model = default_model(campaign)
    if model is not None:
        for name in campaign.responses:
            try:
                fit = result.fit(name, model)
            except ParameterError as err:
                print(f"\n{name}: no {model} fit ({err})")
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
