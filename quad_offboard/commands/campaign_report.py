"""``quad-offboard campaign-report DIR``: robustness maps (PNG), a markdown summary and the worst runs of a
campaign, each with the ``quad-offboard simulate`` command that replays it.

Exit status: 0 on success, 2 for a directory without results.
"""

from __future__ import annotations

import argparse

HELP = "robustness maps, summary table and worst runs (with their replay command) of a campaign directory"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="results directory of quad-offboard campaign (its --out)")
    p.add_argument("--out", metavar="DIR", help="where to write the maps and NAME.md (default: DIR/report)")
    p.add_argument("--worst", type=int, default=3, metavar="N", help="worst runs listed per preset (default 3)")
    p.add_argument("--link-prefix", default="", metavar="P", help="put P before the figure names in NAME.md")


def run(args: argparse.Namespace) -> int:
    from quad_offboard.campaign.report import write_report

    md, figures = write_report(args.dir, args.out, args.worst, args.link_prefix)
    for f in figures:
        print(f"map: {f}")
    print(f"summary: {md}", flush=True)
    return 0
