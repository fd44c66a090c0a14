"""The command line the examples share: where the autopilot is and how to fly."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Coroutine
from typing import Any

from quad_offboard.api import VehicleError, run


def parse(description: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--connect", default="udpin://127.0.0.1:14540", metavar="URL",
                   help="the autopilot's link (default: the bundled SITL's, udpin://127.0.0.1:14540)")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto")
    p.add_argument("--lockstep", action="store_true", help="a lockstep SITL (quad-sitl --lockstep)")
    p.add_argument("--log", metavar="DIR", help="write flight.tlog, controller_log.csv, fly.log here")
    p.add_argument("--config", metavar="NAME-OR-FILE", help="fly configuration (config/fly/; limits, geofence, "
                   "timeouts)")
    return p.parse_args()


def fly(main: Coroutine[Any, Any, Any]) -> None:
    """Run *main*; a flight error ends the script with its message and ``fly``'s exit code for it (the
    vehicle has been handed back by then)."""
    try:
        run(main)
    except VehicleError as exc:
        print(f"-- {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(exc.code) from None
