"""``quad-offboard bench``: the fly benchmark (real-time jitter and latency, or the rates-output circle)."""

from __future__ import annotations

import argparse

HELP = "benchmark fly on the bundled SITL: loop jitter and latency at 250 Hz, or --rates-circle"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from quad_offboard.service.benchmark import add_arguments as bench_arguments

    bench_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from quad_offboard.service.benchmark import run as bench_run

    return bench_run(args)
