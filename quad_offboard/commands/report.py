"""``quad-offboard report LOG``: the ``simulate`` metrics of a controller log (from ``simulate --log`` or
``fly --log``), recomputed from the flown rows.

Exit status: 0 on success, 1 if the logged run diverged or ended in a failsafe, 2 for an unreadable log.
"""

from __future__ import annotations

import argparse
import sys

from rich.console import Console

from quad_offboard.commands.simulate import metrics_table, write_json
from quad_offboard.logs.controller_log import LogFormatError, read_controller_log
from quad_offboard.metrics import compute_metrics, metric_spec
from quad_offboard.scenario import load_scenario

HELP = "metrics of a controller log (the same keys as simulate --json)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="controller log written by simulate --log or fly --log")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON to FILE ('-' = stdout)")
    p.add_argument("--scenario", metavar="NAME",
                   help="judge against this scenario's metric set instead of the one recorded in the log")


def run(args: argparse.Namespace) -> int:
    try:
        rec = read_controller_log(args.log)
    except LogFormatError as exc:
        print(f"quad-offboard report: {exc}", file=sys.stderr)
        return 2
    if len(rec) == 0:
        print(f"quad-offboard report: {args.log}: the log has no rows", file=sys.stderr)
        return 2
    spec = metric_spec(load_scenario(args.scenario)) if args.scenario else None
    metrics = compute_metrics(rec, spec)
    failsafe = rec.summary.get("failsafe")
    if "failsafe" in rec.summary:
        metrics["failsafe"] = failsafe
    console = Console(stderr=args.json == "-")
    source = rec.meta.get("source", "log")
    console.print(metrics_table(metrics, f"report {args.log} ({source}, {len(rec)} rows, "
                                         f"{rec.t[-1] - rec.t[0]:.2f} s)"))
    if not rec.summary:
        console.print("[yellow]the log has no summary line: the run did not close it (crash or kill); "
                      "metrics cover the rows written[/yellow]")
    if args.json:
        write_json(metrics, args.json)
    return 1 if metrics["diverged"] or failsafe else 0
