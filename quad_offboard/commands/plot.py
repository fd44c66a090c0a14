"""``quad-offboard plot LOG [LOG ...]``: paper-style PNGs (Fig. 2 for step scenarios, Fig. 3 for paths)
of one or more controller logs of the same scenario, drawn on the same axes (the first solid).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quad_offboard.logs.controller_log import LogFormatError, read_controller_log

HELP = "paper-style figures (cf. Fig. 2 / Fig. 3) of controller logs"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="controller logs (simulate --log / fly --log)")
    p.add_argument("--out", metavar="FILE.png", help="output PNG (default: the first log's name with .png)")
    p.add_argument("--kind", choices=("step", "path"), help="figure type (default: the log's metric set)")


def run(args: argparse.Namespace) -> int:
    records = {}
    for name in args.logs:
        try:
            rec = read_controller_log(name)
        except LogFormatError as exc:
            print(f"quad-offboard plot: {exc}", file=sys.stderr)
            return 2
        if len(rec) == 0:
            print(f"quad-offboard plot: {name}: the log has no rows", file=sys.stderr)
            return 2
        label = str(rec.meta.get("controller") or Path(name).stem)
        while label in records:
            label += "'"
        records[label] = rec
    scenarios = {r.meta.get("scenario") for r in records.values()}
    if len(scenarios) > 1:
        print("quad-offboard plot: note: the logs come from different scenarios "
              f"{sorted(map(str, scenarios))}", file=sys.stderr)
    out = Path(args.out) if args.out else Path(args.logs[0]).with_suffix(".png")
    # matplotlib is imported here, not with the module: every command (fly too) loads this module for the CLI
    from quad_offboard.plotting import plot_records

    print(f"plot: {plot_records(records, out, args.kind)}")
    return 0
