"""``quad-offboard bench``: the project's speed figures on this machine (compiled vs plain paths), or with
``--fly`` / ``--rates-circle`` / ``--agreement`` the fly benchmarks of :mod:`quad_offboard.service.benchmark`."""

from __future__ import annotations

import argparse

HELP = ("measure controller step, truth step, simulate, batch, lockstep and real-time fly speed on this "
        "machine (--quick, --json FILE); --fly / --rates-circle / --agreement for the fly benchmarks")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from quad_offboard.perf import add_arguments as perf_arguments
    from quad_offboard.service.benchmark import add_arguments as fly_arguments

    perf_arguments(parser)
    fly = parser.add_argument_group("fly benchmarks (with --fly, --rates-circle or --agreement)")
    fly.add_argument("--fly", action="store_true", help="only the real-time fly benchmark (bench/bench_fly.py)")
    fly_arguments(fly)


def run(args: argparse.Namespace) -> int:
    if args.fly or args.rates_circle or args.agreement:
        from quad_offboard.service.benchmark import run as fly_run

        return fly_run(args)
    from quad_offboard.perf import run as perf_run

    return perf_run(args)
