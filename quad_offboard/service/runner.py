"""The flight runner behind ``quad-offboard fly``: connect, hand over, fly the scenario, hand back.

One asyncio task carries the loop (:meth:`FlightRunner._loop`): in real time it wakes on absolute
deadlines (:class:`~quad_offboard.service.timing.FixedRateClock`, default 250 Hz); in lockstep it
steps once per telemetry tick of the SITL (docs/lockstep.md: tick burst k in, setpoint k stamped
t_k out, the SITL advances by one period). Each tick it does what the current *phase* says:

* ``stream``  - the safe hover setpoint (before OFFBOARD, and while handing back);
* ``takeoff`` - a position setpoint to the scenario's start point (vehicle started on the ground, PX4);
* ``hold-position`` - a position setpoint where the vehicle is (a stop during the take-off);
* ``control`` - the controller: x_scenario = x_local - origin, ``controller.step(t, x, ref)``,
  supervisor checks, setpoint out, one controller-log row;
* ``paused``  - nothing (lockstep handshake: the SITL's time stands still while the commands go);
* ``idle``    - nothing (after the hand-back in real time).

A watchdog task applies the telemetry timeout (default 0.3 s) independently of the loop, so a dead
or frozen autopilot is detected even while the loop waits for a tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import signal
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.control.base import Controller, ControlOutput
from quad_offboard.control.predictor import DelayPredictor
from quad_offboard.logs.controller_log import TIMING_FIELDS, ControllerLogWriter, FlightRecord
from quad_offboard.logs.record import flight_meta, flight_record
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import Scenario
from quad_offboard.service import handshake
from quad_offboard.service.config import FlyConfig
from quad_offboard.service.estimator import EstimatorFrame
from quad_offboard.service.outputs import (
    NonFiniteSetpoint,
    Setpoint,
    encode_setpoint,
    hover_setpoint,
    make_setpoint,
)
from quad_offboard.service.scenario_check import check_sitl_scenario
from quad_offboard.service.supervisor import (
    Supervisor,
    Trigger,
    check_command,
    check_state,
    check_telemetry,
)
from quad_offboard.service.timing import FixedRateClock, GcGuard, PhaseLock, RealtimePriority, TimingStats
from quad_offboard.sim.closed_loop import divergence
from quad_offboard.vehicle.dynamics import INPUT_NAMES, RATE_INPUT_NAMES
from quad_offboard.vehicle.params import VehicleParams, load_vehicle

log = logging.getLogger("quad_offboard.service")

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_CONFIG = 2
EXIT_FAILSAFE = 3
EXIT_LINK_LOST = 4
EXIT_HANDSHAKE = 5
#: the autopilot left the offboard mode or disarmed mid-flight (an RC switch, a ground station, its
#: own failsafe): the app stopped commanding at once and did not re-engage
EXIT_TAKEOVER = 6
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

Phase = Literal["stream", "takeoff", "hold-position", "control", "paused", "idle"]
POSITION_SOURCES = ("LOCAL_POSITION_NED", "ODOMETRY")
ATTITUDE_SOURCES = ("ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY")
#: stop kinds that are the pilot's, not the supervisor's (no failsafe; exit 0 / 130 / 143)
PILOT_KINDS = ("pilot", "signal", "takeover")
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position + yaw (velocity, acceleration, yaw rate ignored).
POSITION_ONLY_MASK = 0b0000_1001_1111_1000
#: Lockstep: wall time without the next tick after which the last answer is sent again (a lost
#: datagram costs this, not a telemetry timeout); far above a tick's round trip (< 1 ms).
LOCKSTEP_RESEND_S = 0.02


class FlightAbort(RuntimeError):
    """Ends a flight early with an exit code and a message for the user."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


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


class TickRecorder:
    """Collects the control phase, one entry per controller tick, and writes each tick to the
    controller log (:class:`ControllerLogWriter`, flushed every row) at once.

    Kept as flat ``array('d')`` columns, not one object per tick: a 20 s flight at 250 Hz used to keep
    5000 :class:`ControlOutput` objects, dicts and arrays (memory, and objects for the garbage collector
    to walk); now an append copies a few doubles."""

    def __init__(self, meta: dict[str, Any], input_names: tuple[str, ...],
                 log_path: Path | None = None) -> None:
        self.meta = meta
        self.input_names = input_names
        self.writer = ControllerLogWriter(log_path, meta, input_names) if log_path else None
        self.t = array("d")
        self._x = array("d")
        self._cols = {k: array("d") for k in ("y_d", "y_m", "e", "r", "u")}
        self.diagnostics: dict[str, array] = {}
        self.timing = {k: array("d") for k in TIMING_FIELDS}
        self.saturated = array("B")  # bit i: input i was clipped by the output limits

    def append(self, t: float, x: np.ndarray, y_d: np.ndarray, out: ControlOutput, sp: Setpoint,
               timing: dict[str, float]) -> None:
        n = len(self.t)
        self.t.append(t)
        self._x.extend(_floats(x, 12))
        cols = self._cols
        cols["y_d"].extend(_floats(y_d, 4))
        cols["y_m"].extend(_floats(out.y_m, 4))
        cols["e"].extend(_floats(out.e, 4))
        cols["r"].extend(_floats(out.r, 4))
        cols["u"].extend(_floats(out.u, 4))
        for k, v in out.diagnostics.items():
            if not np.isscalar(v):
                continue
            col = self.diagnostics.get(k)
            if col is None:  # a key first seen now: NaN for the ticks before
                col = self.diagnostics[k] = array("d", [math.nan]) * n
            col.append(float(v))
        for col in self.diagnostics.values():
            if len(col) == n:  # a key this tick did not report
                col.append(math.nan)
        for k, col in self.timing.items():
            col.append(float(timing.get(k, math.nan)))
        s0, s1, s2, s3 = sp.saturated
        self.saturated.append((1 if s0 else 0) | (2 if s1 else 0) | (4 if s2 else 0) | (8 if s3 else 0))
        if self.writer is not None:
            self.writer.write_tick(t, x, y_d, out, timing)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def last_y_d(self) -> np.ndarray | None:
        """y_d of the newest tick (the dashboard's)."""
        return np.array(self._cols["y_d"][-4:]) if len(self.t) else None

    def recent_loop_dt_ms(self, n: int) -> list[float]:
        """loop_dt_ms of the last *n* ticks."""
        return list(self.timing["loop_dt_ms"][-n:])

    def record(self, summary: dict[str, Any]) -> FlightRecord:
        """The flown ticks as the shared :class:`FlightRecord` (what ``compute_metrics`` reads)."""
        return flight_record(dict(self.meta, input_names=list(self.input_names)), self.t, self._x,
                             **self._cols, diagnostics=dict(sorted(self.diagnostics.items())), timing=self.timing,
                             summary=summary)

    def close(self, summary: dict[str, Any]) -> None:
        if self.writer is not None:
            self.writer.close(summary)
            self.writer = None


def _floats(v, size: int) -> list[float]:
    """*v* as a list of *size* floats (an array of that size as it is: no copy through numpy scalars)."""
    if type(v) is np.ndarray and v.size == size:
        return v.ravel().tolist()
    return _padded(v, size).tolist()


def _padded(v, size: int) -> np.ndarray:
    """*v* as *size* floats (a 9-state x_p of the rate plant leaves the rates NaN, as the log does)."""
    a = np.asarray(v, float).ravel()
    if a.size == size:
        return a
    out = np.full(size, math.nan)
    out[: min(size, a.size)] = a[:size]
    return out


@dataclass
class FlightResult:
    """The outcome of :func:`run_flight`."""

    exit_code: int
    message: str
    record: FlightRecord | None
    metrics: dict[str, Any] = field(default_factory=dict)
    failsafe: Trigger | None = None
    failsafe_time_unix: float | None = None
    stopped_by: str | None = None  # a pilot (key) or signal stop: not a failsafe
    timing: dict[str, float] = field(default_factory=dict)
    link_latency_ms: dict[str, float] = field(default_factory=dict)
    hand_back_confirmed: bool | None = None
    completed: bool = False
    #: what the link and the telemetry refused during the flight, by reason (docs/fly.md)
    rejected: dict[str, int] = field(default_factory=dict)
    #: estimator frame resets taken out of the controller's state
    estimator_resets: int = 0


def position_in_scenario(x_local: np.ndarray, scenario: Scenario) -> np.ndarray:
    """x_scenario = x_local - origin_local_ned (positions only; attitude and rates unchanged)."""
    x = np.array(x_local, dtype=float)
    x[0:3] -= scenario.origin_local_ned
    return x


def build_flight_controller(cfg: FlyConfig, params: VehicleParams, heading_rad: float) -> Controller:
    """The same controller object the in-process simulation builds (:func:`quad_offboard.control.build_controller`)."""
    from quad_offboard.control.factory import build_controller

    plant_kind = "rates" if cfg.output == "rates" else "thrust-torque"
    return build_controller(cfg.controller, params, plant_kind=plant_kind, heading_rad=heading_rad,
                            rate_hz=cfg.rate_hz)


class FlightRunner:
    """Carries one flight over an open link (``MavlinkConnection`` + ``AutopilotSession`` +
    ``TelemetryState`` of :mod:`quad_offboard.link`)."""

    def __init__(self, req: FlyRequest, conn, session, telemetry,
                 controller_factory: Callable[[FlyConfig, VehicleParams, float], Controller] | None = None
                 ) -> None:
        self.req = req
        self.cfg = req.cfg
        self.conn = conn
        self.session = session
        self.telemetry = telemetry
        self.params = load_vehicle(self.cfg.vehicle)
        self.trajectory = req.scenario.trajectory()
        self.origin = req.scenario.origin_local_ned
        self.controller_factory = controller_factory or build_flight_controller
        self.controller: Controller | None = None
        self.supervisor = Supervisor(self.cfg.safety)
        self.stats = TimingStats()
        self.recorder: TickRecorder | None = None
        self._last_control_wall: float | None = None
        self.divergence: str | None = None
        self._phase: Phase = "stream"
        self.phase_since = 0.0
        self._answered_ms = -1  # lockstep: time_boot_ms of the last tick answered
        self.flavour: handshake.Flavour = "px4"
        self.period_s = 1.0 / self.cfg.rate_hz
        self.safe_sp = hover_setpoint(self.cfg.output, self.params, limits=self.cfg.limits)
        #: where a take-off from the ground ends: the scenario's initial position (local NED)
        self.takeoff_target = self.origin + np.asarray(req.scenario.initial_state.position_m, float)
        self.heading_rad = math.radians(req.scenario.heading_deg)
        self.stop_event = asyncio.Event()
        self.stop_reason: Trigger | None = None
        self.stop_code = EXIT_OK
        self.failsafe_time_unix: float | None = None
        self.ticks = 0                    # setpoints sent (all phases)
        self.t0_usec: int | None = None   # lockstep: vehicle time of scenario t = 0
        self.k0: int | None = None        # real time: clock tick of scenario t = 0
        self.control_done = asyncio.Event()
        self.tick_event = asyncio.Event()
        self.last_out: ControlOutput | None = None
        self.last_sp: Setpoint = self.safe_sp
        self.t_scenario = 0.0
        self.messages: list[str] = []
        self._loop_error: BaseException | None = None
        self._closing = False
        self.engaged = False  # armed and in OFFBOARD/GUIDED_NOGPS at some point
        self.predictor: DelayPredictor | None = None
        #: the estimator's frame resets since scenario t = 0, taken out of the controller's state
        self.estimator_frame = EstimatorFrame()
        self._rtt_s: float | None = None  # the round trip the predictor uses (None: not compensating)
        self._rtt_checked = -math.inf
        self._last_tick_us: int | None = None
        self.tick_period_us: int | None = None  # lockstep: the SITL's period T, seen in the tick stamps
        self.state_source: Literal["odometry", "split"] = "split"
        self._switched_off: list[int] = []  # streams switched off by _request_streams, restored at the end
        self._last_sp_msg = None  # lockstep: the answer to the last tick, re-sent if it may have been lost
        self.resends = 0
        self._ref_next: tuple[float, Any] | None = None  # (t, trajectory sample) of the expected next tick
        #: lockstep: wall time of the first and the last control tick, and their scenario times
        self._control_wall: list[float] = []
        self.gc_guard = GcGuard()
        self.rt_priority = RealtimePriority(self.cfg.rt_priority)
        self.phase_lock = PhaseLock(self.period_s)

    @property
    def phase(self) -> Phase:
        """What the loop does on each tick (see the module docstring)."""
        return self._phase

    @phase.setter
    def phase(self, value: Phase) -> None:
        if value != self._phase:
            self._phase = value
            self.phase_since = asyncio.get_running_loop().time()

    # --- messages -------------------------------------------------------------------------------

    def note(self, level: int, text: str, *args: Any) -> None:
        """Log *text* and keep it for the dashboard's message pane."""
        msg = text % args if args else text
        log.log(level, msg)
        self.messages.append(msg)
        del self.messages[:-20]

    # --- stopping -------------------------------------------------------------------------------

    def request_stop(self, trig: Trigger, code: int) -> None:
        """Stop driving at once (the loop falls back to the safe setpoint) and hand the vehicle back."""
        first = self.supervisor.offer(trig, self.t_scenario) if trig.kind not in PILOT_KINDS else trig
        if self.stop_reason is not None:
            return
        if first is None and self.supervisor.tripped is not None:
            trig = self.supervisor.tripped
        self.stop_reason = trig
        self.stop_code = code
        self.failsafe_time_unix = time.time()
        if self.phase == "takeoff":  # flying on position setpoints: hold this position meanwhile
            x = self.telemetry.x_p
            if x is not None and np.all(np.isfinite(x[0:3])):
                self.takeoff_target = np.array(x[0:3], float)
            self.phase = "hold-position"
        elif self.phase == "control":
            self.phase = "stream"
        self.note(logging.ERROR if code not in (EXIT_OK,) else logging.WARNING,
                  "stop: %s", trig.describe())
        self.stop_event.set()

    def on_key(self, key: str) -> None:
        """Dashboard keys: l land, h hold, q quit safely (land)."""
        actions = {"l": "land", "h": "hold", "q": "land"}
        if key in actions:
            self.request_stop(Trigger("pilot", f"key '{key}' pressed", actions[key]), EXIT_OK)  # type: ignore[arg-type]

    # --- the loop -------------------------------------------------------------------------------

    async def _next_sample(self, clock: FixedRateClock | None):
        """Real time: the next deadline and the newest telemetry; lockstep: the next tick burst."""
        if clock is not None:
            control = self.phase == "control"
            clock.record_jitter = control  # the figure is the control loop's
            await clock.tick()
            sample = self.telemetry.sample()
            tick = self.telemetry.last_tick
            if tick is not None:
                self.phase_lock.observe(tick.time_local, clock, free=not control)
            return sample
        try:  # tick k: returned at once if it arrived while the loop was paused
            return await self.telemetry.next_tick(timeout=LOCKSTEP_RESEND_S, after_ms=self._answered_ms)
        except TimeoutError:
            # the answer to the last tick or the next tick burst was lost: the answer again. The SITL
            # advances if it never got it, or (stale stamp) repeats its burst if the burst was lost
            if self._last_sp_msg is not None and not self._closing:
                self.conn.send(self._last_sp_msg)
                self.resends += 1
            return None

    def _on_message(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT" and self.engaged and self.stop_reason is None and \
                self.phase in ("control", "takeoff", "hold-position"):
            hb = self.session.heartbeat  # the session has taken this heartbeat in already
            mode = handshake.offboard_mode(self.flavour)
            if not hb.armed or not handshake.in_mode(hb, mode, self.flavour):
                self._taken_over(hb, mode.name)

    def _taken_over(self, hb, offboard_name: str) -> None:
        """The autopilot left OFFBOARD / GUIDED_NOGPS or disarmed while we were flying: someone else (a
        pilot's switch, a ground station, the autopilot's own failsafe) has the vehicle. Adaptation is
        frozen at once (the controller is not stepped again), nothing is commanded, nothing re-engages.
        In lockstep the safe setpoint still answers each tick (the SITL's clock needs an answer; an
        autopilot ignores offboard setpoints outside the offboard mode)."""
        now = hb.mode if hb.armed else f"{hb.mode}, disarmed"
        self.request_stop(Trigger("takeover", f"the autopilot left {offboard_name} (now {now}): the pilot, a "
                                  "ground station or the autopilot's own failsafe has the vehicle", "release"),
                          EXIT_TAKEOVER)
        self.phase = "stream" if self.req.lockstep else "idle"  # not even the safe setpoint in real time
        self.note(logging.WARNING, "adaptation frozen, not commanding, not re-engaging")

    def _stamp(self, sample) -> tuple[int, int]:
        """(time_boot_ms, time_usec) to stamp a setpoint with: the tick's own stamps (lockstep)."""
        ms = int(getattr(sample, "time_boot_ms", 0) or 0) if sample is not None else 0
        odo = self.telemetry.odometry_usec  # of the ODOMETRY the telemetry took (not a forged one)
        us = odo if odo // 1000 == ms else ms * 1000
        return ms, us

    def _send(self, sp: Setpoint, sample) -> bool:
        target = self.session.target
        ms, us = self._stamp(sample)
        try:
            msg = encode_setpoint(self.conn.mav, sp, target.system, target.component, ms, us)
        except NonFiniteSetpoint as exc:  # never reached with a checked setpoint; kept as the last guard
            self.request_stop(Trigger("nonfinite", str(exc), self.cfg.safety.on_nonfinite), EXIT_FAILSAFE)
            return False
        self.conn.send(msg)
        self._last_sp_msg = msg
        self.ticks += 1
        self.last_sp = sp
        return True

    def _send_position_target(self, sample) -> None:
        target = self.session.target
        ms, _ = self._stamp(sample)
        x, y, z = (float(v) for v in self.takeoff_target)
        msg = self.conn.mav.set_position_target_local_ned_encode(
            ms, target.system, target.component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            x, y, z, 0, 0, 0, 0, 0, 0, self.heading_rad, 0)
        self.conn.send(msg)
        self._last_sp_msg = msg
        self.ticks += 1

    def _scenario_time(self, sample, k: int | None) -> float:
        if self.req.lockstep:
            return (self._tick_usec(sample) - self.t0_usec) * 1e-6
        return (k - self.k0) * self.period_s

    def _tick_usec(self, sample) -> int:
        return self._stamp(sample)[1]

    def _control_tick(self, sample, k: int | None, woke_at: float) -> None:
        x_local = self._rebased(sample)
        t = self._scenario_time(sample, k)
        if t > self.req.duration + 0.5 * self.period_s:  # ticks t = 0, T, ..., duration, as simulate
            self.phase = "stream"
            self.control_done.set()
            self._send(self.safe_sp, sample)
            return
        self.t_scenario = t
        trig = check_state(x_local, self.origin, self.cfg.safety, in_scenario=True)
        if trig is not None and trig.action != "warn":
            self.request_stop(trig, EXIT_FAILSAFE)
            self._send(self.safe_sp, sample)
            return
        x = position_in_scenario(x_local, self.req.scenario)
        assert self.controller is not None
        nxt = self._ref_next
        ref = nxt[1] if nxt is not None and nxt[0] == t else self.trajectory.sample(t)
        x_ctrl = x[: self.controller.plant.n]
        if self.predictor is not None:
            x_ctrl = self._predicted(x_ctrl, sample)
        out = self.controller.step(t, x_ctrl, ref)
        trig = check_command(out.u, out.diagnostics, self.cfg.safety)
        if trig is not None:
            new = self.supervisor.offer(trig, t)
            if trig.action != "warn":
                self.request_stop(trig, EXIT_FAILSAFE)
                self._send(self.safe_sp, sample)
                return
            if new is not None:
                self.note(logging.WARNING, "supervisor: %s", trig.describe())
        sp = make_setpoint(self.cfg.output, out.u, self.params, self.cfg.limits)
        self._send(sp, sample)
        now = asyncio.get_running_loop().time()
        if self.predictor is not None:
            self.predictor.sent(now, out.u)
        latency = now - float(sample.time_local)
        self.stats.latency_s.append(latency)
        self.stats.compute_s.append(now - woke_at)
        loop_dt = now - self._last_control_wall if self._last_control_wall is not None else math.nan
        self._last_control_wall = now
        self.last_out = out
        if not self._control_wall:
            self._control_wall.append(now)
        self._control_wall[1:] = (now,)  # no new list: a slice assignment reuses the one there
        assert self.recorder is not None
        self.recorder.append(t, x, ref.y_d, out, sp, {"loop_dt_ms": 1e3 * loop_dt,
                                                     "compute_ms": 1e3 * (now - woke_at),
                                                     "latency_ms": 1e3 * latency})
        if self.divergence is None:
            self.divergence = divergence(x)
        # the reference is a pure function of t and the next tick's t is known: sample it now, after the
        # setpoint has gone, instead of between telemetry in and setpoint out (about 70 us of the latency)
        if self.req.lockstep:  # computed exactly as _scenario_time will compute it: a bit-identical t
            t_next = (self._tick_usec(sample) + round(self.period_s * 1e6) - self.t0_usec) * 1e-6
        else:
            assert k is not None and self.k0 is not None
            t_next = (k + 1 - self.k0) * self.period_s
        self._ref_next = (t_next, self.trajectory.sample(t_next))

    async def _loop(self) -> None:
        clock = None if self.req.lockstep else FixedRateClock(self.period_s, self.stats)
        loop = asyncio.get_running_loop()
        try:
            while not self._closing:  # a flag as well as cancel(): wait_for() can swallow a cancellation
                if self.req.lockstep and self.phase in ("paused", "idle"):
                    await asyncio.sleep(0.001)  # leave tick k unanswered: the SITL's time stands still
                    continue
                sample = await self._next_sample(clock)
                woke = loop.time()
                phase = self.phase
                if self._closing:
                    break
                if sample is None or getattr(sample, "x_p", None) is None:
                    continue  # the watchdog decides about missing telemetry
                if self.req.lockstep:
                    if phase in ("paused", "idle"):
                        continue  # the phase changed while waiting: answer this tick later
                    us = self._tick_usec(sample)
                    if self._last_tick_us is not None and us > self._last_tick_us:
                        self.tick_period_us = us - self._last_tick_us
                    self._last_tick_us = us
                    self._answered_ms = int(sample.time_boot_ms)
                try:
                    if phase == "control":
                        if self.k0 is None and self.t0_usec is None:
                            self._start_control(sample, clock.k if clock else None)
                        self._control_tick(sample, clock.k if clock else None, woke)
                    elif phase == "hold-position":
                        self._send_position_target(sample)
                    elif phase == "takeoff":
                        trig = check_state(np.asarray(sample.x_p, float), self.origin, self.cfg.safety,
                                           in_scenario=False)
                        if trig is not None and trig.action != "warn":
                            self.request_stop(trig, EXIT_FAILSAFE)
                        self._send_position_target(sample)
                    elif phase == "stream":
                        self._send(self.safe_sp, sample)
                except Exception as exc:  # a bug in a controller must not leave the vehicle unattended
                    self._loop_error = exc
                    log.exception("control loop failed")
                    self.request_stop(Trigger("error", f"control loop failed: {exc!r}", "land"), EXIT_ERROR)
                    self.phase = "stream"  # keep streaming the safe setpoint until handed back
                    self._send(self.safe_sp, sample)
                self.tick_event.set()
                self.gc_guard.tick()
        except asyncio.CancelledError:
            raise

    def _predicted(self, x: np.ndarray, sample) -> np.ndarray:
        """The state the command about to be sent will meet (control/predictor.py): *x* advanced over
        the round trip (TIMESYNC, median, refreshed every 0.5 s) plus the sample's age, or *x* itself
        while the round trip is unknown or below delay_compensation_min_ms (``auto``)."""
        assert self.predictor is not None
        now = asyncio.get_running_loop().time()
        if now - self._rtt_checked >= 0.5:
            self._rtt_checked = now
            rtt = self.session.latency.rtt_ms_p50 * 1e-3
            on = math.isfinite(rtt) and (self.cfg.delay_compensation == "on" or
                                        rtt * 1e3 >= self.cfg.delay_compensation_min_ms)
            if on != (self._rtt_s is not None):
                self.note(logging.INFO, "delay compensation %s (TIMESYNC round trip %.1f ms)",
                          "on" if on else "off", rtt * 1e3)
            self._rtt_s = rtt if on else None
        if self._rtt_s is None:
            return x
        return self.predictor.predict(x, now, self._rtt_s + (now - float(sample.time_local)))

    def _rebased(self, sample) -> np.ndarray:
        """The sample's state in the frame the controller started in (service/estimator.py)."""
        x = np.asarray(sample.x_p, float)
        if self.cfg.estimator_reset == "ignore":
            return x
        x, event = self.estimator_frame.observe(x, sample.time_boot_ms * 1e-3, sample.reset_counter)
        if event is not None:
            self.note(logging.WARNING, "%s", event.describe())
        return x

    def _start_control(self, sample, k: int | None) -> None:
        """Scenario t = 0: reset the controller with the state of this tick."""
        self.estimator_frame = EstimatorFrame()
        x = position_in_scenario(self._rebased(sample), self.req.scenario)
        if self.req.lockstep:
            self.t0_usec = self._tick_usec(sample)
        else:
            self.k0 = k
        assert self.controller is not None
        self.controller.reset(0.0, x[: self.controller.plant.n])
        self.note(logging.INFO, "scenario t = 0 (vehicle time %d ms): controller %s takes over",
                  int(sample.time_boot_ms), getattr(self.controller, "name", "?"))

    async def _watchdog(self) -> None:
        """Telemetry timeout and link loss, checked every 10 ms of wall time.

        In lockstep the telemetry timeout counts simulated time: a SITL starved of CPU only
        runs slower, and time there moves only when the loop answers, so a wall-clock timeout would
        fail safe on a healthy flight; a dead SITL is caught by ``lockstep_link_timeout_s`` of wall
        time without any message instead."""
        safety = self.cfg.safety
        while True:
            await asyncio.sleep(0.01)
            if self.phase not in ("control", "takeoff") or self.stop_reason is not None:
                continue
            if self.req.lockstep:
                # in lockstep the SITL only speaks when ticked: silence counts from when this phase
                # started ticking, not across the app's own set-up before it (controller design, cache
                # load), which would otherwise read as a dead SITL the moment the phase begins
                since_phase = asyncio.get_running_loop().time() - self.phase_since
                silent = min(self.link_silence_s(), since_phase)
                trig = check_telemetry(self.source_ages(simulated=True), safety)
                if trig is None and silent > safety.lockstep_link_timeout_s:
                    trig = Trigger("telemetry", f"telemetry timeout: nothing from the autopilot for {silent:.3f} s "
                                   f"of wall time in lockstep (limit {safety.lockstep_link_timeout_s:g} s)",
                                   safety.on_telemetry_loss)
            else:
                trig = check_telemetry(self.source_ages(), safety)
            if trig is not None:  # link lost (exit 4) or not is decided by whether the hand-back gets through
                self.request_stop(trig, EXIT_FAILSAFE)

    def link_silence_s(self) -> float:
        """Wall seconds since the last message of the autopilot (telemetry or heartbeat)."""
        ages = self.telemetry.ages()
        newest = min((a.local_s for a in ages.values()), default=math.inf)
        return min(newest, self.session.heartbeat_age())

    def link_alive(self) -> bool:
        """Any message from the autopilot in the last telemetry timeout (lockstep: link timeout)."""
        limit = self.cfg.safety.lockstep_link_timeout_s if self.req.lockstep else \
            self.cfg.safety.telemetry_timeout_s
        return self.link_silence_s() <= limit

    def source_ages(self, simulated: bool = False) -> dict[str, float]:
        """Age of the freshest position source and the freshest attitude source: local s, or with
        *simulated* vehicle s (against the newest vehicle time stamp received)."""
        ages = self.telemetry.ages()
        since_phase = asyncio.get_running_loop().time() - self.phase_since
        out = {}
        for label, names in (("position (LOCAL_POSITION_NED/ODOMETRY)", POSITION_SOURCES),
                             ("attitude (ATTITUDE/ATTITUDE_QUATERNION/ODOMETRY)", ATTITUDE_SOURCES)):
            if simulated:
                vals = [ages[n].vehicle_s for n in names if n in ages]
                out[label] = min(vals) if vals else math.inf
            else:
                vals = [ages[n].local_s for n in names if n in ages]
                out[label] = min([*vals, since_phase]) if vals else math.inf
        return out

    # --- phases ---------------------------------------------------------------------------------

    async def _wait_ticks(self, n: int, timeout: float) -> None:
        """Wait until the loop has sent *n* more setpoints; stalled = no new one for *timeout* s (a
        lossy link in lockstep progresses slowly, tick by tick through resends, but progresses)."""
        goal = self.ticks + n
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        seen = self.ticks
        while self.ticks < goal:
            self.tick_event.clear()
            if self.ticks != seen:
                seen, deadline = self.ticks, loop.time() + timeout
            left = deadline - loop.time()
            if left <= 0:
                sent = self.ticks - goal + n
                raise FlightAbort(EXIT_LINK_LOST, "setpoint stream stalled: no telemetry ticks from the "
                                  f"autopilot for {timeout:g} s ({sent} of {n} setpoints sent)")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.tick_event.wait(), min(left, 0.1))
            if self.stop_event.is_set():
                return

    async def _until_stop(self, coro, timeout: float | None = None):
        """Run *coro* unless a stop request arrives first (then return None)."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self.stop_event.wait())
        done, _ = await asyncio.wait({task, stop}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        stop.cancel()
        if task in done:
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        return None

    async def _set_interval(self, msg_id: int, hz: float, warn: bool = True) -> bool:
        """SET_MESSAGE_INTERVAL; True if accepted (a refusal or a missing ACK is noted when *warn*)."""
        try:
            res = await self.session.set_message_interval(msg_id, hz)
        except TimeoutError:
            if warn:
                self.note(logging.WARNING, "SET_MESSAGE_INTERVAL %d: no ACK", msg_id)
            return False
        if res != mavlink.MAV_RESULT_ACCEPTED and warn:
            self.note(logging.WARNING, "SET_MESSAGE_INTERVAL %d at %g Hz: %s", msg_id, hz,
                      handshake.result_name(res))
        return res == mavlink.MAV_RESULT_ACCEPTED

    async def _request_streams(self) -> None:
        """Ask for the state at ``telemetry_hz`` in as few messages per tick as the autopilot allows.

        ODOMETRY carries position, attitude, velocity and rates in one message: one frame to decode per
        tick instead of two (real time) or four (the lockstep tick burst, which leaves out what the client
        switched off, docs/lockstep.md). ArduPilot streams no ODOMETRY: LOCAL_POSITION_NED + ATTITUDE."""
        cfg = self.cfg
        source = cfg.telemetry_source
        if source == "auto":
            source = "odometry" if self.flavour == "px4" else "split"
        self.state_source = "split"
        if source == "odometry":
            if await self._set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, cfg.telemetry_hz,
                                        warn=cfg.telemetry_source == "odometry"):
                self.state_source = "odometry"
                for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                               mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
                    if await self._set_interval(msg_id, -1.0, warn=False):
                        self._switched_off.append(msg_id)
            else:
                self.note(logging.INFO, "ODOMETRY at %g Hz not accepted: state from LOCAL_POSITION_NED + "
                          "ATTITUDE", cfg.telemetry_hz)
        if self.state_source == "split":
            for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
                await self._set_interval(msg_id, cfg.telemetry_hz)
        await self._set_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)
        log.info("state from %s at %g Hz", "ODOMETRY" if self.state_source == "odometry"
                 else "LOCAL_POSITION_NED + ATTITUDE", cfg.telemetry_hz)

    def _restore_streams(self) -> None:
        """Give the streams switched off for the flight their default interval back (fire and forget:
        the autopilot keeps intervals until reboot, and a ground station on this link may want them)."""
        target = self.session.target
        if target is None or self.conn.closed:
            return
        for msg_id in self._switched_off:
            self.conn.send(self.conn.mav.command_long_encode(
                target.system, target.component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 0,
                0, 0, 0, 0, 0))
        self._switched_off.clear()

    async def prepare(self) -> None:
        """Discover the autopilot, ask for the telemetry streams, wait for a complete state."""
        cfg = self.cfg
        try:
            info = await self.session.wait_autopilot(timeout=cfg.connect_timeout_s)
        except TimeoutError as exc:
            sig = self.conn.signing
            if sig is not None and sig.rejected:
                why = ", ".join(f"{n} {reason}" for reason, n in sig.rejected.most_common())
                raise FlightAbort(EXIT_LINK_LOST, f"no signed autopilot heartbeat on {self.req.url} within "
                                  f"{cfg.connect_timeout_s:g} s: frames were rejected by signing ({why}); the "
                                  "autopilot must sign with the same key (quad-sitl --signing-key FILE), or "
                                  "fly without --require-signing") from exc
            raise FlightAbort(EXIT_LINK_LOST, f"no autopilot heartbeat (component 1) on {self.req.url} "
                              f"within {cfg.connect_timeout_s:g} s: is the autopilot or `quad-sitl` running, "
                              "and is "
                              "the URL/port right?") from exc
        detected = info.flavour if info.flavour in ("px4", "ardupilot") else "px4"
        self.flavour = detected if cfg.autopilot == "auto" else cfg.autopilot  # type: ignore[assignment]
        if cfg.autopilot != "auto" and cfg.autopilot != info.flavour:
            self.note(logging.WARNING, "--autopilot %s, but the heartbeat says %s", cfg.autopilot,
                      info.flavour)
        if self.flavour == "ardupilot" and cfg.output == "thrust-torque":
            raise FlightAbort(EXIT_HANDSHAKE, "ArduPilot takes no thrust+torque setpoint over MAVLink: use "
                              "--output rates (SET_ATTITUDE_TARGET in GUIDED_NOGPS)")
        self.note(logging.INFO, "autopilot %d/%d (%s) on %s", info.system, info.component, self.flavour,
                  self.req.url)
        mismatch = await check_sitl_scenario(self.session, self.req.scenario)
        if mismatch is not None:
            raise FlightAbort(EXIT_CONFIG, mismatch)
        await self._request_streams()
        deadline = asyncio.get_running_loop().time() + cfg.connect_timeout_s
        while self.telemetry.sample() is None or self.telemetry.x_p is None:
            if asyncio.get_running_loop().time() > deadline:
                raise FlightAbort(EXIT_LINK_LOST, "the autopilot sends no LOCAL_POSITION_NED/ODOMETRY + "
                                  "ATTITUDE: a local position estimate is needed to fly offboard")
            await asyncio.sleep(0.02)
        start = np.concatenate([self.takeoff_target, np.zeros(9)])
        bad = check_state(start, self.origin, cfg.safety, in_scenario=True)
        if bad is not None and bad.kind in ("geofence", "altitude"):
            raise FlightAbort(EXIT_CONFIG, f"the scenario starts outside the safety limits ({bad.cause}): "
                              "widen the geofence/altitude window in the --config file")
        others = self.session.other_autopilots_heard()
        if others and cfg.target_system is None:
            heard = ", ".join(f"{s}/{c} ({f})" for (s, c), f in sorted(others.items()))
            raise FlightAbort(EXIT_CONFIG, f"more than one autopilot answers on {self.req.url}: "
                              f"{info.system}/{info.component} ({info.flavour}) and {heard}; choose the one to "
                              "fly with --target-system SYSID")
        x = self.telemetry.x_p
        if cfg.heading == "current":
            self.heading_rad = float(x[5])
        self.controller = self.controller_factory(cfg, self.params, self.heading_rad)
        plant_kind = self.controller.plant.kind
        self.predictor = None if self.req.lockstep or cfg.delay_compensation == "off" else \
            DelayPredictor(self.params, plant_kind)
        names = RATE_INPUT_NAMES if plant_kind == "rates" else INPUT_NAMES
        meta = flight_meta("fly", self.req.scenario, cfg.controller, plant_kind, cfg.rate_hz, self.req.duration,
                           names, url=self.req.url, lockstep=self.req.lockstep, output=cfg.output,
                           autopilot=self.flavour)
        log_path = self.req.log_dir / "controller_log.csv" if self.req.log_dir else None
        self.recorder = TickRecorder(meta, names, log_path)
        if abs(1.0 / self.controller.period_s - cfg.rate_hz) > 1e-6 * cfg.rate_hz:
            raise FlightAbort(EXIT_ERROR, f"controller period {self.controller.period_s} s does not match "
                              f"--rate {cfg.rate_hz:g} Hz")
        if -x[2] < cfg.takeoff.ground_altitude_m:
            self.phase = "takeoff"
            self.note(logging.INFO, "on the ground (altitude %.2f m): will climb to the scenario's start "
                      "point first", -x[2])

    async def engage(self) -> None:
        """Stream, switch to OFFBOARD/GUIDED_NOGPS and arm (confirmed in the heartbeat); ArduPilot on the
        ground: the GUIDED take-off first (:meth:`_guided_takeoff`)."""
        takeoff = self.phase == "takeoff"
        if takeoff and self.flavour == "ardupilot":
            await self._guided_takeoff()
            return
        stream_ticks = int(math.ceil(self.cfg.prearm_stream_s * self.cfg.rate_hz))
        self.note(logging.INFO, "streaming %s setpoints for %.1f s before %s",
                  "position" if takeoff else "safe", self.cfg.prearm_stream_s,
                  handshake.offboard_mode(self.flavour).name)
        await self._wait_ticks(stream_ticks, timeout=max(5.0, 3 * self.cfg.prearm_stream_s))
        if self.stop_event.is_set():
            return
        if self.req.lockstep:
            want = round(self.period_s * 1e6)
            if self.tick_period_us is not None and abs(self.tick_period_us - want) > 1:
                seen = self.tick_period_us / 1e6
                raise FlightAbort(EXIT_CONFIG, f"the SITL's lockstep period is {seen:g} s but --rate is "
                                  f"{self.cfg.rate_hz:g} Hz (period {self.period_s:g} s): start quad-sitl "
                                  f"with --lockstep-period {self.period_s:g} or fly with --rate {1 / seen:g}")
            self.phase = "paused"  # vehicle time stands still while the commands go
        try:
            await self._until_stop(handshake.engage(self.session, self.flavour, self.cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            self.phase = "stream"
            raise FlightAbort(EXIT_HANDSHAKE, f"handshake failed: {exc}") from exc
        except TimeoutError as exc:
            raise FlightAbort(EXIT_LINK_LOST, "handshake failed: the autopilot did not answer "
                              f"({exc or 'no COMMAND_ACK'})") from exc
        if self.stop_event.is_set():
            return
        self.engaged = True
        self.note(logging.INFO, "armed and in %s (heartbeat)", handshake.offboard_mode(self.flavour).name)
        if takeoff:
            self.phase = "takeoff"
            await self._until_stop(self._climb())
        if not self.stop_event.is_set():
            self.phase = "control"

    async def _guided_takeoff(self) -> None:
        """ArduCopter from the ground: GUIDED, arm, MAV_CMD_NAV_TAKEOFF to the start point's altitude, the
        autopilot's climb, a position target to the start point in GUIDED, then GUIDED_NOGPS for the loop.

        No attitude target may go while GUIDED flies the take-off (it would replace it), so in real time
        nothing is sent during the climb; in lockstep each tick of the bundled SITL is answered with the
        start point as a position target (what the take-off flies). Leaving GUIDED or disarming meanwhile
        is a takeover (exit 6), as in the loop."""
        lockstep = self.req.lockstep
        alt = float(-self.takeoff_target[2])
        self.note(logging.INFO, "taking off in GUIDED to %.2f m (MAV_CMD_NAV_TAKEOFF), then GUIDED_NOGPS", alt)
        self.phase = "paused" if lockstep else "idle"
        try:
            await self._until_stop(handshake.guided_takeoff(self.session, alt, self.cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            self.phase = "stream" if lockstep else "idle"
            raise FlightAbort(EXIT_HANDSHAKE, f"handshake failed: {exc}") from exc
        except TimeoutError as exc:
            raise FlightAbort(EXIT_LINK_LOST, "handshake failed: the autopilot did not answer "
                              f"({exc or 'no COMMAND_ACK'})") from exc
        if self.stop_event.is_set():
            return
        guided = handshake.guided_mode()

        async def climb() -> None:
            while True:  # vertical climb by the autopilot; then the start point as a GUIDED position target
                await asyncio.sleep(0.05)
                hb = self.session.heartbeat
                if not hb.armed or not handshake.in_mode(hb, guided, "ardupilot"):
                    raise FlightAbort(EXIT_TAKEOVER, f"take-off interrupted: the autopilot left GUIDED (now "
                                      f"{hb.mode}{'' if hb.armed else ', disarmed'}); nothing commanded since")
                x = self.telemetry.x_p
                if self.phase == "idle" and x is not None and \
                        abs(x[2] - self.takeoff_target[2]) < self.cfg.takeoff.tolerance_m:
                    self.phase = "hold-position"

        self.phase = "hold-position" if lockstep else "idle"
        watch = asyncio.ensure_future(climb())
        reach = asyncio.ensure_future(self._until_stop(self._climb()))
        try:
            await asyncio.wait({watch, reach}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (watch, reach):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        if self.stop_event.is_set():
            return
        if lockstep:
            self.phase = "paused"  # vehicle time stands still while the mode changes
        try:
            await self._until_stop(handshake.set_mode(self.session, handshake.offboard_mode("ardupilot"),
                                                      "ardupilot", self.cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            raise FlightAbort(EXIT_HANDSHAKE, f"handshake failed: {exc}") from exc
        if self.stop_event.is_set():
            return
        self.engaged = True
        self.note(logging.INFO, "armed and in GUIDED_NOGPS (heartbeat)")
        self.phase = "control"

    async def _climb(self) -> None:
        cfg = self.cfg.takeoff
        deadline = asyncio.get_running_loop().time() + cfg.timeout_s
        settled_since = None
        while True:
            await asyncio.sleep(0.05)
            x = self.telemetry.x_p
            now = asyncio.get_running_loop().time()
            near = x is not None and np.linalg.norm(x[0:3] - self.takeoff_target) < cfg.tolerance_m \
                and np.linalg.norm(x[6:9]) < cfg.settle_speed_m_s
            settled_since = (settled_since or now) if near else None
            if settled_since is not None and now - settled_since > 1.0:
                self.note(logging.INFO, "at the scenario's start point: take-off done")
                return
            if now > deadline:
                raise FlightAbort(EXIT_FAILSAFE, "take-off did not reach the scenario's start point within "
                                  f"{cfg.timeout_s:g} s")

    async def fly(self) -> None:
        """Run until the scenario is done or a stop is requested."""
        await self._until_stop(self.control_done.wait())

    async def hand_back(self, action: handshake.HandBack) -> bool | None:
        """Hold or land, confirmed in the heartbeat (safe setpoints stream meanwhile). None: nothing to
        hand back (no autopilot found, or it is neither armed nor in the offboard mode)."""
        if self.phase in ("control", "takeoff", "paused"):
            self.phase = "stream"
        hb = self.session.heartbeat
        offboard = handshake.in_mode(hb, handshake.offboard_mode(self.flavour), self.flavour)
        if self.session.target is None or (not hb.armed and not offboard):
            return None
        ok = await handshake.hand_back(self.session, self.flavour, action, self._confirm_timeout())
        if ok:
            self.note(logging.INFO, "handed back: %s confirmed in the heartbeat", action)
        else:
            self.note(logging.ERROR, "hand-back (%s) NOT confirmed by the autopilot", action)
        if not self.req.lockstep:
            self.phase = "idle"  # in lockstep the loop keeps ticking so the autopilot's own mode flies
        return ok

    def _confirm_timeout(self) -> float:
        """confirm_timeout_s, in lockstep stretched by how much slower than real time the flight ran: the
        autopilot's heartbeat runs on simulated time, and a lossy lockstep link (every loss costs a resend)
        can run it at a fraction of real time. At most 10 times longer."""
        base = self.cfg.confirm_timeout_s
        if not self.req.lockstep or len(self._control_wall) != 2 or not self.recorder or len(self.recorder) < 2:
            return base
        wall = self._control_wall[1] - self._control_wall[0]
        sim = self.recorder.t[-1] - self.recorder.t[0]
        speed = sim / wall if wall > 0 else 1.0
        return base * min(max(1.0 / speed, 1.0), 10.0) if speed > 0 else base

    async def land_and_disarm(self) -> None:
        """After a confirmed land: wait for touchdown, then disarm (unless the autopilot did)."""
        deadline = asyncio.get_running_loop().time() + self.cfg.land_timeout_s
        while self.session.heartbeat.armed:
            if getattr(self.telemetry, "landed_state", "undefined") == "on_ground":
                with contextlib.suppress(handshake.HandshakeError, TimeoutError):
                    await handshake.arm(self.session, False, confirm_timeout=self.cfg.confirm_timeout_s)
                break
            if asyncio.get_running_loop().time() > deadline:
                self.note(logging.WARNING, "not landed within %g s; left armed in LAND",
                          self.cfg.land_timeout_s)
                return
            await asyncio.sleep(0.05)
        self.note(logging.INFO, "landed and disarmed")

    def result(self, code: int, message: str, confirmed: bool | None) -> FlightResult:
        timing = self.stats.summary_ms()
        if self.req.lockstep:  # no wall-clock deadlines in lockstep: the figure is the compute time
            timing["loop_jitter_p99_ms"] = timing["compute_p99_ms"]
            timing["lockstep_resends"] = float(self.resends)
        # simulated seconds flown under control per wall second (lockstep: the speed-up; real time: ~1)
        if len(self._control_wall) == 2 and self._control_wall[1] > self._control_wall[0] and self.recorder:
            timing["realtime_factor"] = (self.recorder.t[-1] - self.recorder.t[0]) / \
                (self._control_wall[1] - self._control_wall[0])
        lat = self.session.latency
        # a stop by the pilot (dashboard key) or by SIGINT/SIGTERM is not a failsafe: it is kept in
        # ``stopped_by``, so ``--json`` and ``report`` (exit 1 = failsafe) agree with exit 0 / 130 / 143
        fs = self.stop_reason if self.stop_reason is not None and self.stop_reason.kind not in PILOT_KINDS \
            else None
        stopped_by = self.stop_reason.describe() if self.stop_reason is not None and fs is None else None
        summary = {"diverged": self.divergence is not None, "divergence": self.divergence,
                   "failsafe": fs.describe() if fs else None, "stopped_by": stopped_by,
                   "exit_code": code, "message": message,
                   "t_end_s": self.recorder.t[-1] if self.recorder and len(self.recorder) else 0.0}
        if self.recorder is not None:
            record = self.recorder.record(summary)
            self.recorder.close(summary)
            metrics = compute_metrics(record) if len(record) else {
                "scenario": self.req.scenario.name, "controller": self.cfg.controller, "diverged": False}
        else:
            record, metrics = None, {"scenario": self.req.scenario.name, "controller": self.cfg.controller,
                                     "diverged": False}
        return FlightResult(
            exit_code=code, message=message, record=record, metrics=metrics, failsafe=fs,
            failsafe_time_unix=self.failsafe_time_unix, stopped_by=stopped_by, timing=timing,
            link_latency_ms={"timesync_latency_ms_p50": lat.latency_ms_p50,
                             "timesync_latency_ms_p99": lat.latency_ms_p99},
            hand_back_confirmed=confirmed, completed=self.control_done.is_set() and self.stop_reason is None,
            rejected=self.rejected_counts(), estimator_resets=len(self.estimator_frame.events))

    def rejected_counts(self) -> dict[str, int]:
        """Everything refused on the way in, by reason: undecodable bytes (bad CRC, truncated, garbage),
        valid frames from another address or another system, state messages out of order, with a time
        stamp far ahead, or with non-finite or absurd values, frames refused by signing."""
        st = self.conn.stats
        out = {"undecodable": st.parse_errors, "other_address": st.foreign_rx,
               "other_system": sum(self.session.ignored.values()),
               "state_out_of_order": self.telemetry.out_of_order,
               "state_time_implausible": self.telemetry.implausible}
        for reason, n in self.telemetry.rejected.items():
            out[f"state {reason}" if isinstance(reason, str) else f"ODOMETRY frames {reason}"] = n
        sig = self.conn.signing
        if sig is not None:
            for reason, n in sig.rejected.items():
                out[f"signing: {reason}"] = n
        return {k: int(v) for k, v in out.items()}

    async def run(self) -> FlightResult:
        """prepare -> engage -> fly -> hand back (-> land, disarm); every exit hands the vehicle back."""
        remove_listener = self.session.add_listener(self._on_message)
        loop_task = asyncio.create_task(self._loop(), name="control-loop")
        watchdog = asyncio.create_task(self._watchdog(), name="watchdog")
        confirmed: bool | None = None
        code, message = EXIT_OK, "flight completed"
        try:
            await self._until_stop(self.prepare())  # Ctrl-C while connecting is honoured at once
            self.gc_guard.start()  # start-up is over: nothing of it for the collector to walk in flight
            why = self.rt_priority.acquire()  # after start-up: compiling under SCHED_FIFO would starve others
            if why:
                self.note(logging.WARNING, "%s: ordinary scheduling", why)
            elif self.cfg.rt_priority:
                self.note(logging.INFO, "flight loop SCHED_FIFO priority %d", self.cfg.rt_priority)
            if not self.stop_event.is_set():
                await self.engage()
            if not self.stop_event.is_set():
                await self.fly()
            if self.stop_reason is None:
                action = self.cfg.end_action
                confirmed = await self.hand_back(action)
                if confirmed and action == "land" and self.cfg.disarm_after_land:
                    await self.land_and_disarm()
                if confirmed is False:
                    code = EXIT_FAILSAFE
                    message = f"scenario flown, but the {action} hand-back was not confirmed"
            elif self.stop_reason.kind == "takeover":
                code, message = EXIT_TAKEOVER, f"stopped: {self.stop_reason.cause}; nothing commanded since"
            else:
                trig = self.stop_reason
                confirmed = await self.hand_back(trig.action if trig.action != "warn" else "hold")
                code = self.stop_code
                if code == EXIT_LINK_LOST or (confirmed is False and not self.link_alive()):
                    code = EXIT_LINK_LOST
                    message = (f"link to the autopilot lost: {trig.cause}; {trig.action} could not be "
                               "confirmed")
                else:
                    message = stop_message(trig, self.engaged, confirmed)
        except FlightAbort as exc:
            code, message = exc.code, str(exc)
            if self.stop_reason is not None and exc.code != EXIT_HANDSHAKE:
                code = self.stop_code or exc.code
            with contextlib.suppress(Exception):
                if self.session.target is not None and self.session.autopilot_alive(1.0):
                    confirmed = await self.hand_back("land" if self.session.heartbeat.armed else "hold")
        finally:
            if self._loop_error is not None and code == EXIT_OK:
                code, message = EXIT_ERROR, f"control loop failed: {self._loop_error!r}"
            self._closing = True
            self.gc_guard.stop()
            self.rt_priority.release()
            self._restore_streams()
            for task in (loop_task, watchdog):
                task.cancel()
            done, pending = await asyncio.wait({loop_task, watchdog}, timeout=2.0)
            if pending:
                log.error("control loop did not stop within 2 s")
            remove_listener()
        self.note(logging.INFO if code == EXIT_OK else logging.ERROR, "%s (exit %d)", message, code)
        return self.result(code, message, confirmed)


def stop_message(trig: Trigger, engaged: bool, confirmed: bool | None) -> str:
    """What a stopped flight says: the cause, and whether the hand-back (*confirmed*: True, False, or
    None when there was nothing to hand back) was confirmed. A stop before engagement never claims a
    land or hold it did not command."""
    if confirmed is None:
        outcome = ("nothing to hand back (neither armed nor in offboard)" if engaged else
                   "before engagement, nothing to hand back (neither armed nor in offboard)")
    else:
        outcome = f"{trig.action} " + ("confirmed" if confirmed else "NOT confirmed")
        if not engaged:
            outcome = f"before engagement: {outcome}"
    if trig.kind == "signal":
        return f"interrupted ({trig.cause}): {outcome}"
    if trig.kind == "pilot":
        return f"stopped by the pilot ({trig.cause}): {outcome}"
    return f"failsafe {trig.describe()}" + (" (NOT confirmed)" if confirmed is False else "")


def install_signal_handlers(runner: FlightRunner) -> Callable[[], None]:
    """SIGINT / SIGTERM / SIGHUP -> land, confirmed, then exit 130 / 143 / 129 (never silent in offboard).

    SIGHUP is what a closed terminal or a dropped SSH session sends: the vehicle is handed back the same way.
    """
    loop = asyncio.get_running_loop()

    def handler(signum: int) -> None:
        name = signal.Signals(signum).name
        if runner.stop_reason is not None:
            return
        runner.request_stop(Trigger("signal", f"{name} received", "land"), 128 + int(signum))

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            previous = signal.getsignal(sig)
            loop.add_signal_handler(sig, handler, sig)
            installed.append((sig, previous))

    def remove() -> None:
        for sig, previous in installed:
            loop.remove_signal_handler(sig)
            with contextlib.suppress(TypeError, ValueError):
                signal.signal(sig, previous)
    return remove


def result_json(result: FlightResult, req: FlyRequest) -> dict[str, Any]:
    """The ``fly --json`` document: the simulate metric keys + loop/latency figures + failsafe."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, np.generic):
            return clean(v.item())
        return v
    doc = {k: clean(v) for k, v in result.metrics.items()}
    doc.update({
        "loop_jitter_p99_ms": clean(result.timing.get("loop_jitter_p99_ms", math.nan)),
        "latency_p50_ms": clean(result.timing.get("latency_p50_ms", math.nan)),
        "latency_p99_ms": clean(result.timing.get("latency_p99_ms", math.nan)),
        "failsafe": result.failsafe.describe() if result.failsafe else None,
        "failsafe_kind": result.failsafe.kind if result.failsafe else None,
        "stop_time_unix": result.failsafe_time_unix,
        "stopped_by": result.stopped_by,
        "exit_code": result.exit_code,
        "message": result.message,
        "completed": result.completed,
        "hand_back_confirmed": result.hand_back_confirmed,
        "lockstep": req.lockstep,
        "output": req.cfg.output,
        "rate_hz": req.cfg.rate_hz,
        "ticks": len(result.record) if result.record is not None else 0,
        "timing": {k: clean(v) for k, v in result.timing.items()},
        "link_latency": {k: clean(v) for k, v in result.link_latency_ms.items()},
        "rejected": dict(result.rejected),
        "estimator_resets": result.estimator_resets,
    })
    return doc


def write_json(path: str | Path, doc: dict[str, Any]) -> None:
    """Write *doc* to *path* (``-`` = stdout)."""
    text = json.dumps(doc, indent=2, sort_keys=False)
    if str(path) == "-":
        print(text, flush=True)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
