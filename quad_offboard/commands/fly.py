"""``quad-offboard fly``: fly a scenario on a PX4/ArduPilot vehicle (or the bundled SITL) over MAVLink."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from quad_offboard.config import ConfigError

HELP = "fly a scenario offboard over MAVLink (telemetry in, MRAC at a fixed rate, setpoints out)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", required=True, metavar="URL",
                        help="udpin://127.0.0.1:14540, udpout://HOST:PORT, tcp://HOST:PORT or serial:///dev/X:BAUD")
    parser.add_argument("--signing-key", type=Path, metavar="FILE",
                        help="MAVLink 2 signing key file (made by quad-offboard keygen FILE; the autopilot has the "
                        "same key): every frame sent is signed")
    parser.add_argument("--require-signing", action="store_true",
                        help="with --signing-key: refuse unsigned, wrongly signed and replayed autopilot traffic")
    add_flight_arguments(parser)


def add_flight_arguments(parser: argparse.ArgumentParser, scenario_default: str | None = None) -> None:
    """The flags ``fly`` and ``demo`` share."""
    parser.add_argument("--scenario", required=scenario_default is None, default=scenario_default,
                        metavar="NAME-OR-FILE",
                        help="a bundled scenario (e.g. circle; a wrong name lists them) or a YAML path")
    parser.add_argument("--config", default="default", metavar="NAME-OR-FILE",
                        help="fly configuration (limits, geofence, timeouts): a bundled name "
                             "(default) or a YAML path")
    parser.add_argument("--controller", metavar="PRESET", help="controller preset (default: recommended)")
    parser.add_argument("--output", choices=("thrust-torque", "rates"),
                        help="thrust-torque: SET_ACTUATOR_CONTROL_TARGET; "
                        "rates: SET_ATTITUDE_TARGET body rates")
    parser.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), help="dialect (default: detect)")
    parser.add_argument("--target-system", type=int, metavar="SYSID",
                        help="the autopilot's system id (default: the first autopilot heard; with two on the "
                        "link the flight is refused until one is chosen)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="controller rate (default 250)")
    parser.add_argument("--heading", choices=("scenario", "current"),
                        help="operating-point heading: the scenario's heading_deg (default) or the vehicle's")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run the flight loop SCHED_FIFO at priority N (1-99; needs root or CAP_SYS_NICE; "
                        "0 = ordinary scheduling, the default)")
    parser.add_argument("--allow-slow", action="store_true",
                        help="fly in real time even if the controller step is too slow for its rate "
                             "(e.g. without numba); by default fly refuses and says why")
    parser.add_argument("--lockstep", action="store_true",
                        help="step once per telemetry tick of a lockstep SITL (docs/lockstep.md)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="scenario time to fly (default: scenario's)")
    parser.add_argument("--end", choices=("hold", "land"),
                        help="after the scenario (default: land, then disarm)")
    view = parser.add_mutually_exclusive_group()
    view.add_argument("--dashboard", dest="dashboard", action="store_true", default=None,
                      help="live dashboard (default when stdout is a terminal)")
    view.add_argument("--headless", dest="dashboard", action="store_false", help="plain log lines")
    parser.add_argument("--log", type=Path, metavar="DIR",
                        help="write flight.tlog, controller_log.csv, fly.log")
    parser.add_argument("--json", metavar="FILE",
                        help="write the metrics and loop figures as JSON (- = stdout)")


def flight_config(args: argparse.Namespace):
    """FlyConfig from --config, overridden by the flags."""
    from quad_offboard.service.config import load_fly_config

    cfg = load_fly_config(args.config)
    overrides: dict[str, Any] = {}
    for flag, key in (("controller", "controller"), ("output", "output"), ("autopilot", "autopilot"),
                      ("rate", "rate_hz"), ("end", "end_action"), ("heading", "heading"),
                      ("rt_priority", "rt_priority"), ("target_system", "target_system")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = value
    if args.rate is not None and args.rate != cfg.rate_hz:
        overrides["telemetry_hz"] = max(cfg.telemetry_hz, args.rate)
    try:
        return dataclasses.replace(cfg, **overrides)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def print_summary(result, out=sys.stdout) -> None:
    """The figures at the end of a flight, one per line."""
    m = result.metrics
    print(f"quad-offboard fly: {result.message}", file=out)
    keys = [k for k in m if k not in ("scenario", "controller")]
    print(f"  scenario {m.get('scenario')}  controller {m.get('controller')}  ticks "
          f"{len(result.record) if result.record is not None else 0}", file=out)
    for k in keys:
        v = m[k]
        print(f"  {k:<24} {v:.6g}" if isinstance(v, float) else f"  {k:<24} {v}", file=out)
    t = result.timing
    for k in ("loop_jitter_p99_ms", "latency_p50_ms", "latency_p99_ms", "compute_p99_ms", "loop_overruns"):
        if k in t:
            print(f"  {k:<24} {t[k]:.4g}", file=out)
    print(f"  failsafe                 {result.failsafe.describe() if result.failsafe else None}", file=out)
    out.flush()


def build_request(args: argparse.Namespace, url: str):
    from quad_offboard.scenario import load_scenario
    from quad_offboard.service.runner import FlyRequest

    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration:g}")
    dashboard = args.dashboard if args.dashboard is not None else sys.stdout.isatty()
    return FlyRequest(url=url, scenario=load_scenario(args.scenario), cfg=flight_config(args),
                      lockstep=bool(args.lockstep), duration_s=args.duration, log_dir=args.log,
                      dashboard=dashboard, signing_key_file=getattr(args, "signing_key", None),
                      require_signing=bool(getattr(args, "require_signing", False)))


def execute(req, json_path: str | None) -> int:
    """Fly *req*, print the figures, write the JSON; returns the exit code."""
    from quad_offboard.api import ConnectionFailed, fly_request
    from quad_offboard.service.result import EXIT_LINK_LOST, result_json, write_json

    try:
        result = fly_request(req)  # connect, fly the scenario, hand back: through quad_offboard.api
    except ConnectionFailed as exc:  # the link could not be opened (no result: nothing was flown)
        print(f"quad-offboard fly: {exc}", file=sys.stderr, flush=True)
        return EXIT_LINK_LOST
    print_summary(result, sys.stdout if json_path != "-" else sys.stderr)
    if json_path:
        write_json(json_path, result_json(result, req))
    if result.exit_code != 0:
        print(f"quad-offboard fly: {result.message}", file=sys.stderr, flush=True)
    return result.exit_code


def realtime_check(req, allow_slow: bool) -> str | None:
    """Why this flight must not start in real time (None if it may): the controller it would fly,
    built and timed here (quad_offboard.control.speed). Lockstep flights wait for the controller."""
    if req.lockstep:
        return None
    import math

    from quad_offboard.control.speed import realtime_refusal
    from quad_offboard.service.runner import build_flight_controller
    from quad_offboard.vehicle.params import load_vehicle

    ctrl = build_flight_controller(req.cfg, load_vehicle(req.cfg.vehicle), math.radians(req.scenario.heading_deg))
    return realtime_refusal(ctrl, allow_slow)


def run(args: argparse.Namespace) -> int:
    from quad_offboard.link import LinkUrlError, parse_url

    try:
        parse_url(args.connect)
    except LinkUrlError as exc:
        raise ConfigError(f"--connect: {exc}") from exc
    req = build_request(args, args.connect)
    why = realtime_check(req, bool(getattr(args, "allow_slow", False)))
    if why:
        print(f"quad-offboard fly: refusing to fly in real time: {why}", file=sys.stderr, flush=True)
        return 2
    return execute(req, args.json)
