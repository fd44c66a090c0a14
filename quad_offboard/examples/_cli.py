"""The command line the examples share: where the autopilot is and how to fly."""

from __future__ import annotations

import argparse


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
