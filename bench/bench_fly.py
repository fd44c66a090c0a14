"""Benchmark of ``quad-offboard fly`` on the bundled SITL: real-time loop jitter and telemetry-to-setpoint
latency at 250 Hz (``--rates-circle``: the rates-output circle against ``fixed``). Prints the figures and
writes JSON to ``bench/results/``. The code lives in :mod:`quad_offboard.service.benchmark`."""

from __future__ import annotations

import argparse
import sys

from quad_offboard.service.benchmark import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
