"""The flight behind ``quad-offboard fly`` and :mod:`quad_offboard.api`: prepare -> engage -> fly ->
hand back, over an open link (``MavlinkConnection`` + ``AutopilotSession`` + ``TelemetryState`` of
:mod:`quad_offboard.link`).

:class:`FlightRunner` tells that story and owns one flight's parts, each with one job:

* :mod:`~quad_offboard.service.state` - the phase (what the loop does on each tick) and the stop request;
* :mod:`~quad_offboard.service.loop` - the control loop and its clock (real time or lockstep);
* :mod:`~quad_offboard.service.engagement` - discovery, streams, the handshake, the take-off, the hand-back;
* :mod:`~quad_offboard.service.watchdog` - telemetry timeout, link loss and takeover, beside the loop;
* :mod:`~quad_offboard.service.recorder` - the controller log, row by row;
* :mod:`~quad_offboard.service.result` - exit codes, the result and its ``--json`` document;
* :mod:`~quad_offboard.service.signals` - SIGINT / SIGTERM / SIGHUP -> land.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quad_offboard.control.base import Controller
from quad_offboard.control.predictor import DelayPredictor
from quad_offboard.logs.record import flight_meta
from quad_offboard.scenario import Scenario
from quad_offboard.service import handshake
from quad_offboard.service.config import FlyConfig
from quad_offboard.service.engagement import Engagement
from quad_offboard.service.loop import LOCKSTEP_RESEND_S, POSITION_ONLY_MASK, ControlLoop
from quad_offboard.service.loop import position_in_scenario as _position_in_frame
from quad_offboard.service.outputs import hover_setpoint
from quad_offboard.service.recorder import TickRecorder
from quad_offboard.service.result import (
    EXIT_CONFIG,
    EXIT_ERROR,
    EXIT_FAILSAFE,
    EXIT_HANDSHAKE,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_TAKEOVER,
    PILOT_KINDS,
    FlightAbort,
    FlightResult,
    close_record,
    rejected_counts,
    result_json,
    split_stop,
    stop_message,
    write_json,
)
from quad_offboard.service.signals import install_signal_handlers
from quad_offboard.service.state import FlightState, Phase
from quad_offboard.service.supervisor import Supervisor, Trigger
from quad_offboard.service.timing import RealtimePriority
from quad_offboard.service.watchdog import ATTITUDE_SOURCES, POSITION_SOURCES, Watchdog
from quad_offboard.vehicle.dynamics import INPUT_NAMES, RATE_INPUT_NAMES
from quad_offboard.vehicle.params import VehicleParams, load_vehicle

__all__ = [
    "ATTITUDE_SOURCES", "EXIT_CONFIG", "EXIT_ERROR", "EXIT_FAILSAFE", "EXIT_HANDSHAKE", "EXIT_LINK_LOST",
    "EXIT_OK", "EXIT_SIGINT", "EXIT_SIGTERM", "EXIT_TAKEOVER", "LOCKSTEP_RESEND_S", "PILOT_KINDS",
    "POSITION_ONLY_MASK", "POSITION_SOURCES", "FlightAbort", "FlightResult", "FlightRunner", "FlyRequest",
    "Phase", "TickRecorder", "build_flight_controller", "install_signal_handlers", "position_in_scenario",
    "result_json", "stop_message", "write_json",
]

log = logging.getLogger("quad_offboard.service")


@dataclass
class FlyRequest:
    """One flight: where the autopilot is, what to fly and how."""

    url: str
    scenario: Scenario
    cfg: FlyConfig = field(default_factory=FlyConfig)
    lockstep: bool = False
    duration_s: float | None = None
    log_dir: Path | None = None
    dashboard: bool = False
    source_system: int = 1
    #: MAVLink 2 signing key file (None: no signing) and whether unsigned traffic is refused
    signing_key_file: Path | None = None
    require_signing: bool = False

    @property
    def duration(self) -> float:
        """Scenario time flown by the controller, s."""
        return float(self.duration_s if self.duration_s is not None else self.scenario.duration_s)


def position_in_scenario(x_local: np.ndarray, scenario: Scenario) -> np.ndarray:
    """x_scenario = x_local - origin_local_ned (positions only; attitude and rates unchanged)."""
    return _position_in_frame(x_local, scenario.origin_local_ned)


def build_flight_controller(cfg: FlyConfig, params: VehicleParams, heading_rad: float) -> Controller:
    """The same controller object the in-process simulation builds (:func:`quad_offboard.control.build_controller`)."""
    from quad_offboard.control.factory import build_controller

    plant_kind = "rates" if cfg.output == "rates" else "thrust-torque"
    return build_controller(cfg.controller, params, plant_kind=plant_kind, heading_rad=heading_rad,
                            rate_hz=cfg.rate_hz)


def _on(part: str, name: str, doc: str = "", settable: bool = False) -> property:
    """A runner attribute that lives on one of its parts (kept for the dashboard, the API and tests)."""
    def get(self):
        return getattr(getattr(self, part), name)

    def put(self, value) -> None:
        setattr(getattr(self, part), name, value)
    return property(get, put if settable else None, doc=doc or f"``{part}.{name}``")


class FlightRunner:
    """One flight over an open link: its parts (module docstring) and the story :meth:`run` tells."""

    def __init__(self, req: FlyRequest, conn, session, telemetry,
                 controller_factory: Callable[[FlyConfig, VehicleParams, float], Controller] | None = None
                 ) -> None:
        self.req = req
        self.cfg = req.cfg
        self.conn = conn
        self.session = session
        self.telemetry = telemetry
        self.params = load_vehicle(self.cfg.vehicle)
        self.origin = req.scenario.origin_local_ned
        self.controller_factory = controller_factory or build_flight_controller
        self.supervisor = Supervisor(self.cfg.safety)
        #: where a take-off from the ground ends: the scenario's initial position (local NED)
        takeoff_target = self.origin + np.asarray(req.scenario.initial_state.position_m, float)
        self.flight = FlightState(self.supervisor, takeoff_target, math.radians(req.scenario.heading_deg),
                                  lambda: telemetry.x_p)
        self.loop = ControlLoop(self.flight, self.cfg, self.params, conn, session, telemetry,
                                req.scenario.trajectory(), self.origin, req.duration, req.lockstep,
                                hover_setpoint(self.cfg.output, self.params, limits=self.cfg.limits))
        self.watchdog = Watchdog(self.flight, self.cfg.safety, req.lockstep, session, telemetry)
        self.engagement = Engagement(self.flight, self.loop, self.cfg, req.url, req.scenario, req.lockstep,
                                     conn, session, telemetry)
        self.rt_priority = RealtimePriority(self.cfg.rt_priority)

    phase = _on("flight", "phase", "What the loop does on each tick (:mod:`quad_offboard.service.state`).",
                settable=True)
    stop_event = _on("flight", "stop_event")
    stop_reason = _on("flight", "stop_reason")
    t_scenario = _on("flight", "t_scenario", settable=True)
    messages = _on("flight", "messages")
    flavour = _on("flight", "flavour")
    engaged = _on("flight", "engaged")
    takeoff_target = _on("flight", "takeoff_target", settable=True)
    heading_rad = _on("flight", "heading_rad", settable=True)
    controller = _on("loop", "controller", settable=True)
    recorder = _on("loop", "recorder")
    trajectory = _on("loop", "trajectory", settable=True)
    last_out = _on("loop", "last_out", settable=True)
    stats = _on("loop", "stats")
    period_s = _on("loop", "period_s")

    def note(self, level: int, text: str, *args: Any) -> None:
        """Log *text* and keep it for the dashboard's message pane."""
        self.flight.note(level, text, *args)

    def request_stop(self, trig: Trigger, code: int) -> None:
        """Stop driving at once (the loop falls back to the safe setpoint) and hand the vehicle back."""
        self.flight.request_stop(trig, code)

    def on_key(self, key: str) -> None:
        """Dashboard keys: l land, h hold, q quit safely (land)."""
        self.flight.on_key(key)

    def link_alive(self) -> bool:
        return self.watchdog.link_alive()

    # --- the story ------------------------------------------------------------------------------

    async def run(self) -> FlightResult:
        """prepare -> engage -> fly -> hand back (-> land, disarm); every exit hands the vehicle back."""
        flight = self.flight
        remove_listener = self.session.add_listener(self.watchdog.on_message)
        tasks = (asyncio.create_task(self.loop.run(), name="control-loop"),
                 asyncio.create_task(self.watchdog.run(), name="watchdog"))
        confirmed: bool | None = None
        code, message = EXIT_OK, "flight completed"
        try:
            await flight.until_stop(self.prepare())  # Ctrl-C while connecting is honoured at once
            self._flight_scheduling()
            if not flight.stopping:
                await self.engage()
            if not flight.stopping:
                await self.fly()
            code, message, confirmed = await self._hand_back_at_end()
        except FlightAbort as exc:
            code, message, confirmed = await self._hand_back_after_abort(exc)
        finally:
            if self.loop.error is not None and code == EXIT_OK:
                code, message = EXIT_ERROR, f"control loop failed: {self.loop.error!r}"
            await self._shut_down(tasks)
            remove_listener()
        self.note(logging.INFO if code == EXIT_OK else logging.ERROR, "%s (exit %d)", message, code)
        return self.result(code, message, confirmed)

    async def prepare(self) -> None:
        """Discover the autopilot and its telemetry, design the controller at the scenario's heading (or
        the vehicle's, ``heading: current``), open the controller log; on the ground the take-off first."""
        await self.engagement.discover()
        cfg, req, flight = self.cfg, self.req, self.flight
        x = self.telemetry.x_p
        if cfg.heading == "current":
            flight.heading_rad = float(x[5])
        controller = self.loop.controller = self.controller_factory(cfg, self.params, flight.heading_rad)
        plant_kind = controller.plant.kind
        self.loop.predictor = None if req.lockstep or cfg.delay_compensation == "off" else \
            DelayPredictor(self.params, plant_kind)
        names = RATE_INPUT_NAMES if plant_kind == "rates" else INPUT_NAMES
        meta = flight_meta("fly", req.scenario, cfg.controller, plant_kind, cfg.rate_hz, req.duration,
                           names, url=req.url, lockstep=req.lockstep, output=cfg.output,
                           autopilot=flight.flavour)
        log_path = req.log_dir / "controller_log.csv" if req.log_dir else None
        self.loop.recorder = TickRecorder(meta, names, log_path)
        if abs(1.0 / controller.period_s - cfg.rate_hz) > 1e-6 * cfg.rate_hz:
            raise FlightAbort(EXIT_ERROR, f"controller period {controller.period_s} s does not match "
                              f"--rate {cfg.rate_hz:g} Hz")
        if -x[2] < cfg.takeoff.ground_altitude_m:
            flight.phase = "takeoff"
            self.note(logging.INFO, "on the ground (altitude %.2f m): will climb to the scenario's start "
                      "point first", -x[2])

    async def engage(self) -> None:
        """Hand over: stream, OFFBOARD/GUIDED_NOGPS, arm, and from the ground the take-off
        (:meth:`Engagement.engage`)."""
        await self.engagement.engage()

    async def fly(self) -> None:
        """Run until the scenario is done or a stop is requested."""
        await self.flight.until_stop(self.flight.control_done.wait())

    async def hand_back(self, action: handshake.HandBack) -> bool | None:
        """Hold or land, confirmed (None: nothing to hand back)."""
        return await self.engagement.hand_back(action)

    async def land_and_disarm(self) -> None:
        await self.engagement.land_and_disarm()

    def _flight_scheduling(self) -> None:
        """Start-up is over: nothing of it for the collector to walk in flight, and the real-time
        priority if configured (after start-up: compiling under SCHED_FIFO would starve others)."""
        self.loop.gc_guard.start()
        why = self.rt_priority.acquire()
        if why:
            self.note(logging.WARNING, "%s: ordinary scheduling", why)
        elif self.cfg.rt_priority:
            self.note(logging.INFO, "flight loop SCHED_FIFO priority %d", self.cfg.rt_priority)

    async def _hand_back_at_end(self) -> tuple[int, str, bool | None]:
        """(code, message, confirmed): the end action after a flown scenario, or the stop's own."""
        trig = self.flight.stop_reason
        if trig is None:
            action = self.cfg.end_action
            confirmed = await self.hand_back(action)
            if confirmed and action == "land" and self.cfg.disarm_after_land:
                await self.land_and_disarm()
            if confirmed is False:
                return EXIT_FAILSAFE, f"scenario flown, but the {action} hand-back was not confirmed", confirmed
            return EXIT_OK, "flight completed", confirmed
        if trig.kind == "takeover":
            return EXIT_TAKEOVER, f"stopped: {trig.cause}; nothing commanded since", None
        confirmed = await self.hand_back(trig.action if trig.action != "warn" else "hold")
        code = self.flight.stop_code
        if code == EXIT_LINK_LOST or (confirmed is False and not self.link_alive()):
            return EXIT_LINK_LOST, (f"link to the autopilot lost: {trig.cause}; {trig.action} could not be "
                                    "confirmed"), confirmed
        return code, stop_message(trig, self.flight.engaged, confirmed), confirmed

    async def _hand_back_after_abort(self, exc: FlightAbort) -> tuple[int, str, bool | None]:
        """(code, message, confirmed) of an aborted flight: the vehicle landed (armed) or held if the
        autopilot is still there."""
        code, message, confirmed = exc.code, str(exc), None
        if self.flight.stop_reason is not None and exc.code != EXIT_HANDSHAKE:
            code = self.flight.stop_code or exc.code
        try:
            if self.session.target is not None and self.session.autopilot_alive(1.0):
                confirmed = await self.hand_back("land" if self.session.heartbeat.armed else "hold")
        except Exception:  # the hand-back is a courtesy here: the abort's own code and message stand
            pass
        return code, message, confirmed

    async def _shut_down(self, tasks: tuple[asyncio.Task, ...]) -> None:
        self.loop.closing = True
        self.loop.gc_guard.stop()
        self.rt_priority.release()
        self.engagement.restore_streams()
        for task in tasks:
            task.cancel()
        done, pending = await asyncio.wait(set(tasks), timeout=2.0)
        if pending:
            log.error("control loop did not stop within 2 s")

    # --- the result -----------------------------------------------------------------------------

    def rejected_counts(self) -> dict[str, int]:
        return rejected_counts(self.conn, self.session, self.telemetry)

    def result(self, code: int, message: str, confirmed: bool | None) -> FlightResult:
        loop, flight = self.loop, self.flight
        timing = loop.timing_summary()
        lat = self.session.latency
        fs, stopped_by = split_stop(flight.stop_reason)
        rec = loop.recorder
        summary = {"diverged": loop.divergence is not None, "divergence": loop.divergence,
                   "failsafe": fs.describe() if fs else None, "stopped_by": stopped_by,
                   "exit_code": code, "message": message,
                   "t_end_s": rec.t[-1] if rec and len(rec) else 0.0}
        record, metrics = close_record(rec, summary, self.req.scenario.name, self.cfg.controller)
        return FlightResult(
            exit_code=code, message=message, record=record, metrics=metrics, failsafe=fs,
            failsafe_time_unix=flight.failsafe_time_unix, stopped_by=stopped_by, timing=timing,
            link_latency_ms={"timesync_latency_ms_p50": lat.latency_ms_p50,
                             "timesync_latency_ms_p99": lat.latency_ms_p99},
            hand_back_confirmed=confirmed, completed=flight.control_done.is_set() and flight.stop_reason is None,
            rejected=self.rejected_counts(), estimator_resets=len(loop.estimator_frame.events))
