"""Opening a flight: ``async with connect(url) as vehicle: await vehicle.takeoff(2.0) ...``, the event
loop to run a script on (:func:`run`), and ``quad-offboard fly`` as a client of the same connection
(:func:`fly_request`).

Underneath is the flight runner of ``fly`` (:mod:`quad_offboard.service.runner`, driven by a script:
:mod:`quad_offboard.api.runners`), on ``fly``'s link set-up (``service/app.py: open_link``), logs,
signal handlers and dashboard.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from collections.abc import AsyncIterator, Iterable
from pathlib import Path
from typing import Any, Literal

from quad_offboard.api.errors import ConnectionFailed, VehicleError
from quad_offboard.api.peer import PeerTargets
from quad_offboard.api.runners import ApiRunner, ScenarioRunner, ScriptedRunner
from quad_offboard.api.vehicle import POLL_S, Vehicle, error_for
from quad_offboard.config import ConfigError
from quad_offboard.scenario import InitialState, Scenario, load_scenario
from quad_offboard.service.config import FlyConfig, load_fly_config
from quad_offboard.service.result import EXIT_LINK_LOST, FlightResult
from quad_offboard.service.runner import FlyRequest
from quad_offboard.service.signals import install_signal_handlers
from quad_offboard.trajectories.targets import TargetLimits

log = logging.getLogger("quad_offboard.api")


def _api_scenario(cfg: FlyConfig) -> Scenario:
    """The frame a script flies in: local NED as it is (no origin), the take-off point inside the
    altitude window."""
    safety = cfg.safety
    start_alt = min(safety.altitude_max_m - 0.5, max(2.5, safety.altitude_min_m + 1.0))
    return Scenario(name="api", description="flown by quad_offboard.api", spawn_altitude_m=0.0,
                    initial_state=InitialState(position_m=(0.0, 0.0, -start_alt)))


def _config(config: str | Path | FlyConfig | None, **overrides: Any) -> FlyConfig:
    cfg = config if isinstance(config, FlyConfig) else load_fly_config(config or "default")
    try:
        return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


@contextlib.asynccontextmanager
async def connect(url: str, controller: str | None = "recommended",
                  output: Literal["rates", "thrust-torque"] | None = "rates",
                  autopilot: Literal["auto", "px4", "ardupilot"] | None = "auto", lockstep: bool = False,
                  config: str | Path | FlyConfig | None = None, limits: TargetLimits | None = None,
                  rate_hz: float | None = None, log_dir: str | Path | None = None, dashboard: bool = False,
                  signing_key: str | Path | None = None, require_signing: bool = False,
                  on_exit: Literal["hold", "land"] = "hold", on_error: Literal["hold", "land"] = "land",
                  handle_signals: bool = True, quiet: bool = False, target_systems: Iterable[int] = (),
                  target_link: str | None = None, scenario: str | Scenario | None = None,
                  duration: float | None = None) -> AsyncIterator[Vehicle]:
    """Connect to the autopilot at *url* (``udpin://127.0.0.1:14540``, ``tcp://...``, ``serial://...``),
    wait for its heartbeat and state, design *controller* for *output*, and yield a :class:`Vehicle`.

    *config* is a ``config/fly`` name, a YAML path or a :class:`FlyConfig` (limits, geofence, timeouts);
    *limits* bound the reference's motion; *log_dir* gets ``flight.tlog``, ``controller_log.csv`` and
    ``fly.log`` as with ``fly --log``. Leaving the block hands the vehicle back: *on_exit* normally,
    *on_error* when the block raised. With *handle_signals* SIGINT / SIGTERM / SIGHUP land the vehicle
    (then :class:`Interrupted` is raised in the script). Raises :class:`ConnectionFailed` when no
    autopilot answers.

    With *target_systems* (MAVLink system ids, e.g. ``(255,)`` for a ground station) the vehicle also
    takes SET_POSITION_TARGET_LOCAL_NED addressed to the app (its system id, component 191) from those
    systems, on the autopilot's link and on *target_link* (a second URL, e.g. ``udpin://127.0.0.1:14561``,
    where a ground station sends directly); with *require_signing* only signed ones (:mod:`.peer`).

    With *scenario* (a ``config/scenarios`` name, a YAML path or a :class:`Scenario`) the connection flies
    that scenario, as ``quad-offboard fly`` does, when :meth:`Vehicle.fly_scenario` is called: the
    controller is designed at its heading (``heading`` of the fly config), the take-off goes to its start
    point, and *duration* (default: its own) bounds its flight time. *controller*, *output* and
    *autopilot* None take the fly config's."""
    from quad_offboard.service.app import LinkOpenError, open_link, setup_logging, teardown_logging

    cfg = _config(config, controller=controller, output=output, autopilot=autopilot, rate_hz=rate_hz,
                  heading="current" if scenario is None else None)
    if rate_hz is not None and rate_hz > cfg.telemetry_hz:
        cfg = dataclasses.replace(cfg, telemetry_hz=float(rate_hz))
    for name, value in (("on_exit", on_exit), ("on_error", on_error)):
        if value not in ("hold", "land"):
            raise ConfigError(f"{name}: 'hold' or 'land', got {value!r}")
    if scenario is None:
        flown, length = _api_scenario(cfg), math.inf
    else:
        flown, length = (scenario if isinstance(scenario, Scenario) else load_scenario(scenario)), duration
    req = FlyRequest(url=url, scenario=flown, cfg=cfg, lockstep=lockstep, duration_s=length,
                     log_dir=Path(log_dir) if log_dir is not None else None, dashboard=dashboard,
                     signing_key_file=Path(signing_key) if signing_key is not None else None,
                     require_signing=require_signing)
    handlers = setup_logging(req.log_dir, quiet_console=dashboard or quiet)
    try:
        try:
            link = open_link(req)
            conn, session, telemetry = await link.__aenter__()
        except LinkOpenError as exc:
            raise ConnectionFailed(str(exc), EXIT_LINK_LOST) from exc
        try:
            runner: ScriptedRunner = ApiRunner(req, conn, session, telemetry, limits or TargetLimits()) \
                if scenario is None else ScenarioRunner(req, conn, session, telemetry)
            remove_signals = install_signal_handlers(runner) if handle_signals else (lambda: None)
            dash = None
            task = asyncio.create_task(runner.run(), name="quad-offboard-flight")
            vehicle = Vehicle(runner, task, on_exit, on_error)
            peers = contextlib.AsyncExitStack()
            try:
                if tuple(target_systems):
                    vehicle.peer_targets = await _listen_for_targets(peers, vehicle, req, conn, target_systems,
                                                                     target_link)
                if dashboard:
                    from quad_offboard.service.dashboard_feed import open_dashboard
                    dash = await open_dashboard(runner)
                while not runner.prepared.is_set():
                    if task.done():
                        result = task.result()
                        vehicle.result = result
                        raise error_for(result)
                    await asyncio.sleep(POLL_S)
                try:
                    yield vehicle
                except BaseException as exc:
                    await vehicle._close(exc)
                    raise
                await vehicle._close(None)
            finally:
                if not task.done():  # an error before the script ran: still hand back and finish
                    runner.finish.set()
                    runner.go.set()
                    with contextlib.suppress(Exception):
                        vehicle.result = await asyncio.shield(task)
                if dash is not None:
                    with contextlib.suppress(Exception):
                        await dash.__aexit__(None, None, None)
                await peers.aclose()
                remove_signals()
        finally:
            await link.__aexit__(None, None, None)
    finally:
        teardown_logging(handlers)


async def _listen_for_targets(stack: contextlib.AsyncExitStack, vehicle: Vehicle, req: FlyRequest, conn,
                              systems: Iterable[int], target_link: str | None) -> PeerTargets:
    """Peer targets on the autopilot's link and on *target_link* (opened here, closed with *stack*)."""
    from quad_offboard.link import MavlinkConnection
    from quad_offboard.link.signing import load_key

    handler = PeerTargets.of(vehicle.set_target, req.source_system, systems, req.require_signing)
    stack.callback(conn.add_listener(lambda msg: handler.handle(conn, msg)))
    if target_link is not None:
        key = load_key(req.signing_key_file) if req.signing_key_file is not None else None
        try:
            link = await stack.enter_async_context(MavlinkConnection.open(
                target_link, source_system=req.source_system, source_component=191, signing_key=key,
                require_signing=req.require_signing))
        except (OSError, ValueError) as exc:
            raise ConnectionFailed(f"cannot open target_link {target_link}: {exc}", EXIT_LINK_LOST) from exc
        stack.callback(link.add_listener(lambda msg: handler.handle(link, msg)))
        log.info("targets from systems %s on %s and %s", sorted(handler.allowed_systems), req.url, target_link)
    return handler


def run(main: Any, lockstep_spin_s: float = 0.0) -> Any:
    """Run the coroutine *main* on the event loop ``fly`` uses (select()-based: microsecond timer
    resolution, docs/fly.md "Real-time loop"; with *lockstep_spin_s* > 0, one that polls that long
    before it sleeps, docs/lockstep.md "Waiting"); ``asyncio.run`` works too, with millisecond wake-ups."""
    from functools import partial

    from quad_offboard.service.timing import lockstep_event_loop, precise_event_loop

    factory = partial(lockstep_event_loop, lockstep_spin_s) if lockstep_spin_s > 0.0 else precise_event_loop
    if hasattr(asyncio, "Runner"):
        with asyncio.Runner(loop_factory=factory) as runner:
            return runner.run(main)
    return asyncio.run(main)


def fly_request(req: FlyRequest) -> FlightResult:
    """``quad-offboard fly`` as a client of this API: connect, fly the request's scenario
    (:meth:`Vehicle.fly_scenario`), hand back, on ``fly``'s event loop and logs. Returns the flight's
    result whatever the outcome (its exit code says it); raises :class:`ConnectionFailed` only when the
    link cannot be opened, ``SystemExit(4)`` for a link timeout that escaped the flight."""
    async def main() -> FlightResult:
        try:
            async with connect(req.url, controller=None, output=None, autopilot=None, lockstep=req.lockstep,
                               config=req.cfg, log_dir=req.log_dir, dashboard=req.dashboard,
                               signing_key=req.signing_key_file, require_signing=req.require_signing,
                               on_exit=req.cfg.end_action, scenario=req.scenario,
                               duration=req.duration_s) as vehicle:
                return await vehicle.fly_scenario()
        except VehicleError as exc:
            if exc.result is None:
                raise
            return exc.result

    from quad_offboard.link.polling import default_spin_s

    try:
        return run(main(), default_spin_s(req.cfg.lockstep_spin_s) if req.lockstep else 0.0)
    except TimeoutError as exc:  # a link-level timeout that escaped the runner
        log.error("link timeout: %s", exc)
        raise SystemExit(EXIT_LINK_LOST) from exc
