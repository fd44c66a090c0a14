"""``quad-sitl`` / ``python -m sitl``: the bundled PX4/ArduPilot-like SITL.

Prints ``quad-sitl ready: ...`` on stdout once its sockets are bound (with the ports actually bound,
so ``--offboard-port 0`` works), logs to stderr (flushed per line), stops cleanly on SIGINT/SIGTERM
and with ``--duration`` after that many simulated seconds.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from quad_offboard.config import ConfigError
from quad_offboard.scenario import load_scenario
from quad_offboard.vehicle.params import load_vehicle
from sitl.config import LinkConfig, SitlConfig, load_sitl_config

log = logging.getLogger("sitl")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-sitl",
        description="PX4/ArduPilot-compatible MAVLink SITL of the paper's quadrotor (eq. 1-5). "
                    "Links like PX4 SITL: offboard API 127.0.0.1:14580 -> 14540, "
                    "GCS 127.0.0.1:18570 -> 14550.")
    p.add_argument("--config", help="SITL config: a bundled name (e.g. px4; a wrong name lists them) or a YAML path "
                                    "(default: default, or the --flavour's file)")
    p.add_argument("--vehicle", help="vehicle: a bundled name (e.g. paper) or a YAML path (the estimated "
                                     "parameters; a scenario's truth scales apply on top)")
    p.add_argument("--scenario", help="scenario name or YAML: true-parameter scales, initial state, events")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), help="autopilot to emulate (default: px4)")
    p.add_argument("--lockstep", action="store_true", help="advance time one period per setpoint "
                                                           "(docs/lockstep.md)")
    p.add_argument("--lockstep-blackout", action="append", default=[], metavar="START:DUR",
                   help="lockstep: nothing passes to or from the clients from scenario time START for DUR "
                   "simulated seconds while the simulation goes on (repeatable)")
    p.add_argument("--lockstep-period", type=float, metavar="S", help="lockstep control period T in s "
                                                                      "(default 0.004)")
    p.add_argument("--lockstep-spin", type=float, metavar="S", help="lockstep: poll for the client's answer "
                   "up to S wall seconds before sleeping (default 0.002 with two or more CPUs, else 0)")
    p.add_argument("--speed", type=float, metavar="X", help="free-run X times faster than real time")
    p.add_argument("--rt-priority", type=int, metavar="N", help="run the simulation loop SCHED_FIFO at "
                   "priority N once started (1-99; needs root or CAP_SYS_NICE; default 0: ordinary)")
    p.add_argument("--sysid", type=int, help="MAVLink system id (default 1)")
    p.add_argument("--offboard-port", type=int, metavar="PORT",
                   help="bind port of the offboard API link (14580; 0 = any free port)")
    p.add_argument("--offboard-remote", type=int, metavar="PORT",
                   help="port the offboard link sends to (14540)")
    p.add_argument("--gcs-port", type=int, metavar="PORT", help="bind port of the GCS link (18570; 0 = any)")
    p.add_argument("--gcs-remote", type=int, metavar="PORT", help="port the GCS link sends to (14550)")
    p.add_argument("--no-gcs", action="store_true", help="run the offboard link only")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a MAVLink parameter at start (repeatable), e.g. COM_OF_LOSS_T=0.5")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (64 hex digits, mode "
                   "600; made by quad-offboard keygen FILE): sign every frame, check signed ones")
    p.add_argument("--require-signing", action="store_true",
                   help="with --signing-key: reject unsigned, wrongly signed and replayed frames")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def _parse_params(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"--param {item!r}: expected NAME=VALUE, e.g. --param COM_OF_LOSS_T=0.5")
        try:
            v = float(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"--param {item!r}: value must be finite")
        out[name.strip()] = v
    return out


def _with_port(link: LinkConfig, bind_port: int | None, remote_port: int | None) -> LinkConfig:
    bind, remote = link.bind, link.remote
    if bind_port is not None:
        bind = f"{bind.rpartition(':')[0]}:{bind_port}"
    if remote_port is not None:
        host = remote.rpartition(":")[0] if remote else "127.0.0.1"
        remote = f"{host}:{remote_port}"
    return LinkConfig(bind, remote, dict(link.streams))


def resolve_config(args: argparse.Namespace) -> SitlConfig:
    """Config file plus command-line overrides (the flags win)."""
    cfg = load_sitl_config(args.config or (args.flavour if args.flavour else "default"))
    changes: dict = {}
    if args.flavour:
        changes["flavour"] = args.flavour
    if args.sysid is not None:
        changes["system_id"] = args.sysid
    if args.rt_priority is not None:
        changes["rt_priority"] = args.rt_priority
    if args.speed is not None:
        if args.lockstep:
            raise ConfigError("--speed and --lockstep exclude each other: "
                              "in lockstep the client sets the pace")
        changes["speed"] = args.speed
    if args.lockstep or args.lockstep_period is not None or args.lockstep_blackout or args.lockstep_spin is not None:
        ls = cfg.lockstep
        blackouts = ls.blackouts_s + tuple(_blackout(b) for b in args.lockstep_blackout)
        changes["lockstep"] = type(ls)(enabled=args.lockstep or ls.enabled,
                                       period_s=args.lockstep_period if args.lockstep_period is not None
                                       else ls.period_s, release_s=ls.release_s, keepalive_s=ls.keepalive_s,
                                       blackouts_s=blackouts,
                                       spin_s=args.lockstep_spin if args.lockstep_spin is not None else ls.spin_s)
    links = dict(cfg.links)
    for name, bind, remote in (("offboard", args.offboard_port, args.offboard_remote),
                               ("gcs", args.gcs_port, args.gcs_remote)):
        if bind is None and remote is None:
            continue
        if name not in links:
            raise ConfigError(f"--{name}-port/--{name}-remote: the config has no '{name}' link "
                              f"(links: {', '.join(links)})")
        links[name] = _with_port(links[name], bind, remote)
    if args.no_gcs:
        links.pop("gcs", None)
    if args.signing_key:
        changes["signing_key_file"] = args.signing_key
    if args.require_signing:
        changes["require_signing"] = True
    changes["links"] = links
    return cfg.replace(**changes)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s quad-sitl %(levelname)s %(message)s")
    from sitl.runner import Sitl

    try:
        cfg = resolve_config(args)
        scenario = load_scenario(args.scenario) if args.scenario else None
        vehicle_name = args.vehicle or (scenario.truth.vehicle if scenario is not None else cfg.vehicle)
        estimated = load_vehicle(vehicle_name)
        if args.duration is not None and not args.duration > 0:
            raise ConfigError(f"--duration: must be positive, got {args.duration}")
        sim = Sitl(cfg, estimated, scenario, param_overrides=_parse_params(args.param))
    except ConfigError as exc:
        print(f"quad-sitl: error: {exc}", file=sys.stderr, flush=True)
        return 2

    def _stop(signum, _frame) -> None:
        log.info("signal %d: stopping", signum)
        sim.running = False

    def _status(_signum, _frame) -> None:
        log.info("status: %s", sim.summary())
        for ls in sim.links:
            log.info("link %s: %s peers %s", ls.link.name, ls.link.stats,
                     {p.addr: p.messages for p in ls.link.peers.values()})

    signal.signal(signal.SIGUSR1, _status)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"quad-sitl ready: {sim.describe()}", flush=True)
    try:
        sim.run(args.duration)
    finally:
        log.info("%s", sim.summary())
        logging.shutdown()
    return 0


def _blackout(text: str) -> tuple[float, float]:
    start, sep, dur = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return float(start), float(dur)
    except ValueError:
        raise ConfigError(f"--lockstep-blackout {text!r}: expected START:DURATION in simulated seconds, "
                          "e.g. 6:0.5") from None
