"""``quad-offboard demo``: start the bundled SITL and fly the paper's circle on it with the dashboard."""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
from pathlib import Path

from quad_offboard.commands.fly import add_flight_arguments, build_request, execute, realtime_check

HELP = "start the bundled SITL as a child process and fly the paper's circle on it (the README's demo)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_flight_arguments(parser, scenario_default="circle")
    parser.add_argument("--sitl-arg", action="append", default=[], metavar="ARG",
                        help="extra argument for quad-sitl (repeatable), e.g. --sitl-arg=--speed")


def _terminate(signum: int, frame) -> None:
    raise SystemExit(128 + signum)


def run(args: argparse.Namespace) -> int:
    from quad_offboard.service.sitl_process import SitlStartError, start_sitl

    # the SITL child is stopped on SIGTERM and SIGHUP (terminal closed) too, not only on Ctrl-C
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGHUP, _terminate)

    log_dir = args.log or Path(tempfile.mkdtemp(prefix="quad-offboard-demo-"))
    args.log = log_dir
    req = build_request(args, "udpin://127.0.0.1:0")  # validates the scenario and config first
    why = realtime_check(req, bool(args.allow_slow))
    if why:
        print(f"quad-offboard demo: refusing to fly in real time: {why}", file=sys.stderr, flush=True)
        return 2
    print(f"quad-offboard demo: starting the bundled SITL ({'lockstep' if args.lockstep else 'real time'}, "
          f"scenario {req.scenario.name}); logs in {log_dir}", flush=True)
    try:
        sitl = start_sitl(args.scenario, lockstep=bool(args.lockstep), extra=args.sitl_arg,
                          log_path=log_dir / "sitl.log")
    except SitlStartError as exc:
        print(f"quad-offboard demo: {exc}", file=sys.stderr)
        return 1
    try:
        req.url = sitl.url
        print(f"quad-offboard demo: {sitl.ready_line}", flush=True)
        code = execute(req, args.json)
        if code == 0:
            log_file = log_dir / "controller_log.csv"
            print(f"quad-offboard demo: done - plot it with `quad-offboard plot {log_file}`", flush=True)
        return code
    finally:
        sitl.stop()
