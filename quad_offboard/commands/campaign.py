"""``quad-offboard campaign FILE.yaml``: fly a campaign (scenarios x presets x parameter draws) on a Dask
cluster, a LocalCluster of single-threaded workers by default, into checkpointed Parquet parts.

Exit status: 0 when every run of the campaign has a result, 1 when some task failed (run again with
``--resume``), 2 for bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "fly a campaign of many runs (grids or seeded random draws) on a Dask cluster into a Parquet table"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="campaign YAML (a path, or a name under config/campaigns/)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786", help="run on this existing Dask scheduler instead")
    p.add_argument("--out", metavar="DIR", help="results directory (default: campaigns/NAME)")
    p.add_argument("--resume", action="store_true", help="continue DIR: fly only the tasks without a result")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from quad_offboard.campaign.run import Outcome, run_campaign
    from quad_offboard.campaign.spec import load_campaign
    from quad_offboard.config import ConfigError

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers starts local workers; with --scheduler the cluster has its own")
    spec = load_campaign(args.file)
    out = Path(args.out or Path("campaigns") / spec.name)
    console = Console(stderr=True)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"),
               TextColumn("failed {task.fields[failed]}  errors {task.fields[errors]}"), TimeElapsedColumn(),
               TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as bar:
        tid = bar.add_task(spec.name, total=spec.n_runs, failed=0, errors=0)

        def progress(o: Outcome, in_flight: int) -> None:
            # the bar counts the runs of this invocation, so the ETA is not fooled by results already on disk
            if o.runs_skipped and o.runs_computed == 0:
                bar.update(tid, total=o.runs_total - o.runs_skipped,
                           description=f"{spec.name} ({o.runs_skipped} done before)")
            bar.update(tid, completed=o.runs_computed, failed=o.runs_failed, errors=o.task_errors)

        outcome = run_campaign(args.file, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                               progress=progress)
    print(f"campaign {spec.name}: {outcome.runs_computed} runs flown in {outcome.wall_s:.1f} s "
          f"({outcome.runs_per_s:.1f} runs/s, {outcome.workers} workers), {outcome.runs_skipped} already done, "
          f"{outcome.runs_failed} not successful, {outcome.task_errors} failed tasks; results: {out}", flush=True)
    if outcome.task_errors:
        print(f"quad-offboard campaign: {outcome.task_errors} tasks failed (see {out / 'campaign.log'}); "
              "run again with --resume", file=sys.stderr)
        return 1
    return 0
