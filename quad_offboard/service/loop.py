"""The control loop of a flight and its clock: one asyncio task that answers every tick with what the
current phase says (:mod:`quad_offboard.service.state`).

In real time it wakes on absolute deadlines (:class:`~quad_offboard.service.timing.FixedRateClock`,
default 250 Hz); in lockstep it steps once per telemetry tick of the SITL (docs/lockstep.md: tick burst
k in, setpoint k stamped t_k out, the SITL advances by one period). In the ``control`` phase a tick is:
x_scenario = x_local - origin, ``controller.step(t, x, ref)``, supervisor checks, setpoint out, one
controller-log row. Nothing on that path awaits or builds more than the setpoint and the log row.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.control.base import Controller, ControlOutput
from quad_offboard.control.predictor import DelayPredictor
from quad_offboard.service.estimator import EstimatorFrame
from quad_offboard.service.outputs import NonFiniteSetpoint, Setpoint, encode_setpoint, make_setpoint
from quad_offboard.service.recorder import TickRecorder
from quad_offboard.service.result import EXIT_ERROR, EXIT_FAILSAFE, EXIT_LINK_LOST, FlightAbort
from quad_offboard.service.state import FlightState
from quad_offboard.service.supervisor import Trigger, check_command, check_state, check_telemetry
from quad_offboard.service.timing import FixedRateClock, GcGuard, PhaseLock, TimingStats
from quad_offboard.sim.closed_loop import divergence
from quad_offboard.vehicle.params import VehicleParams

log = logging.getLogger("quad_offboard.service")

#: SET_POSITION_TARGET_LOCAL_NED type_mask: position + yaw (velocity, acceleration, yaw rate ignored).
POSITION_ONLY_MASK = 0b0000_1001_1111_1000
#: Lockstep: wall time without the next tick after which the last answer is sent again (a lost
#: datagram costs this, not a telemetry timeout); far above a tick's round trip (< 1 ms).
LOCKSTEP_RESEND_S = 0.02


def position_in_scenario(x_local: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """x_scenario = x_local - origin_local_ned (positions only; attitude and rates unchanged)."""
    x = np.array(x_local, dtype=float)
    x[0:3] -= origin
    return x


class ControlLoop:
    """Ticks one flight: *trajectory* (``sample(t)``) tracked by :attr:`controller` from scenario
    t = 0 (the first ``control`` tick) to *duration*, *safe_sp* in ``stream``, the take-off target as a
    position setpoint in ``takeoff``/``hold-position``. :attr:`controller`, :attr:`recorder` and
    :attr:`predictor` are set before the ``control`` phase begins; *on_control_start* (optional) is
    called with the first controller tick's local state."""

    def __init__(self, flight: FlightState, cfg, params: VehicleParams, conn, session, telemetry,
                 trajectory, origin: np.ndarray, duration: float, lockstep: bool, safe_sp: Setpoint) -> None:
        self.flight = flight
        self.cfg = cfg
        self.params = params
        self.conn = conn
        self.session = session
        self.telemetry = telemetry
        self.trajectory = trajectory
        self.origin = origin
        self.duration = duration
        self.lockstep = lockstep
        self.period_s = 1.0 / cfg.rate_hz
        self.safe_sp = safe_sp
        self.controller: Controller | None = None
        self.recorder: TickRecorder | None = None
        self.predictor: DelayPredictor | None = None
        self.on_control_start: Callable[[np.ndarray], None] | None = None
        self.stats = TimingStats()
        self.gc_guard = GcGuard()
        self.phase_lock = PhaseLock(self.period_s)
        #: the estimator's frame resets since scenario t = 0, taken out of the controller's state
        self.estimator_frame = EstimatorFrame()
        self.divergence: str | None = None
        self.ticks = 0                    # setpoints sent (all phases)
        self.tick_event = asyncio.Event()
        self.last_out: ControlOutput | None = None
        self.last_sp: Setpoint = safe_sp
        self.closing = False
        self.error: BaseException | None = None  # what broke the loop (a controller bug)
        self.resends = 0
        self.t0_usec: int | None = None   # lockstep: vehicle time of scenario t = 0
        self.k0: int | None = None        # real time: clock tick of scenario t = 0
        self.tick_period_us: int | None = None  # lockstep: the SITL's period T, seen in the tick stamps
        #: lockstep: wall time of the first and the last control tick
        self.control_wall: list[float] = []
        self._answered_ms = -1  # lockstep: time_boot_ms of the last tick answered
        self._last_tick_us: int | None = None
        self._last_sp_msg = None  # lockstep: the answer to the last tick, re-sent if it may have been lost
        self._ref_next: tuple[float, Any] | None = None  # (t, trajectory sample) of the expected next tick
        self._last_control_wall: float | None = None
        self._rtt_s: float | None = None  # the round trip the predictor uses (None: not compensating)
        self._rtt_checked = -math.inf

    # --- the task -------------------------------------------------------------------------------

    async def run(self) -> None:
        flight = self.flight
        clock = None if self.lockstep else FixedRateClock(self.period_s, self.stats)
        loop = asyncio.get_running_loop()
        while not self.closing:  # a flag as well as cancel(): wait_for() can swallow a cancellation
            if self.lockstep and flight.phase in ("paused", "idle"):
                await asyncio.sleep(0.001)  # leave tick k unanswered: the SITL's time stands still
                continue
            sample = await self._next_sample(clock)
            woke = loop.time()
            phase = flight.phase
            if self.closing:
                break
            if sample is None or getattr(sample, "x_p", None) is None:
                continue  # the watchdog decides about missing telemetry
            if self.lockstep:
                if phase in ("paused", "idle"):
                    continue  # the phase changed while waiting: answer this tick later
                us = self._tick_usec(sample)
                if self._last_tick_us is not None and us > self._last_tick_us:
                    self.tick_period_us = us - self._last_tick_us
                    if phase in ("control", "takeoff") and \
                            self.tick_period_us > self.cfg.safety.telemetry_timeout_s * 1e6:
                        # a gap of simulated time between two ticks: the link was down that long while
                        # the vehicle flew on (the watchdog sees no gap: its clock is the tick stamps)
                        trig = check_telemetry({"tick stream (simulated time)": self.tick_period_us / 1e6},
                                               self.cfg.safety)
                        if trig is not None:
                            flight.request_stop(trig, EXIT_FAILSAFE)
                            phase = flight.phase
                self._last_tick_us = us
                self._answered_ms = int(sample.time_boot_ms)
            try:
                if phase == "control":
                    if self.k0 is None and self.t0_usec is None:
                        self.start_control(sample, clock.k if clock else None)
                    self._control_tick(sample, clock.k if clock else None, woke)
                elif phase == "hold-position":
                    self._send_position_target(sample)
                elif phase == "takeoff":
                    trig = check_state(np.asarray(sample.x_p, float), self.origin, self.cfg.safety,
                                       in_scenario=False)
                    if trig is not None and trig.action != "warn":
                        flight.request_stop(trig, EXIT_FAILSAFE)
                    self._send_position_target(sample)
                elif phase == "stream":
                    self._send(self.safe_sp, sample)
            except Exception as exc:  # a bug in a controller must not leave the vehicle unattended
                self.error = exc
                log.exception("control loop failed")
                flight.request_stop(Trigger("error", f"control loop failed: {exc!r}", "land"), EXIT_ERROR)
                flight.phase = "stream"  # keep streaming the safe setpoint until handed back
                self._send(self.safe_sp, sample)
            self.tick_event.set()
            self.gc_guard.tick()

    async def _next_sample(self, clock: FixedRateClock | None):
        """Real time: the next deadline and the newest telemetry; lockstep: the next tick burst."""
        if clock is not None:
            control = self.flight.phase == "control"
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
            if self._last_sp_msg is not None and not self.closing:
                self.conn.send(self._last_sp_msg)
                self.resends += 1
            return None

    async def wait_ticks(self, n: int, timeout: float) -> None:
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
            if self.flight.stopping:
                return

    # --- setpoints out --------------------------------------------------------------------------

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
            self.flight.request_stop(Trigger("nonfinite", str(exc), self.cfg.safety.on_nonfinite), EXIT_FAILSAFE)
            return False
        self.conn.send(msg)
        self._last_sp_msg = msg
        self.ticks += 1
        self.last_sp = sp
        return True

    def _send_position_target(self, sample) -> None:
        target = self.session.target
        ms, _ = self._stamp(sample)
        x, y, z = (float(v) for v in self.flight.takeoff_target)
        msg = self.conn.mav.set_position_target_local_ned_encode(
            ms, target.system, target.component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            x, y, z, 0, 0, 0, 0, 0, 0, self.flight.heading_rad, 0)
        self.conn.send(msg)
        self._last_sp_msg = msg
        self.ticks += 1

    # --- the controller tick --------------------------------------------------------------------

    def _tick_usec(self, sample) -> int:
        return self._stamp(sample)[1]

    def _scenario_time(self, sample, k: int | None) -> float:
        if self.lockstep:
            return (self._tick_usec(sample) - self.t0_usec) * 1e-6
        return (k - self.k0) * self.period_s

    def start_control(self, sample, k: int | None) -> None:
        """Scenario t = 0: reset the controller with the state of this tick."""
        self.estimator_frame = EstimatorFrame()
        x = position_in_scenario(self._rebased(sample), self.origin)
        if self.lockstep:
            self.t0_usec = self._tick_usec(sample)
        else:
            self.k0 = k
        assert self.controller is not None
        self.controller.reset(0.0, x[: self.controller.plant.n])
        self.flight.note(logging.INFO, "scenario t = 0 (vehicle time %d ms): controller %s takes over",
                         int(sample.time_boot_ms), getattr(self.controller, "name", "?"))
        if self.on_control_start is not None:
            self.on_control_start(np.asarray(sample.x_p, float))

    def _control_tick(self, sample, k: int | None, woke_at: float) -> None:
        flight = self.flight
        x_local = self._rebased(sample)
        t = self._scenario_time(sample, k)
        if t > self.duration + 0.5 * self.period_s:  # ticks t = 0, T, ..., duration, as simulate
            flight.phase = "stream"
            flight.control_done.set()
            self._send(self.safe_sp, sample)
            return
        flight.t_scenario = t
        trig = check_state(x_local, self.origin, self.cfg.safety, in_scenario=True)
        if trig is not None and trig.action != "warn":
            flight.request_stop(trig, EXIT_FAILSAFE)
            self._send(self.safe_sp, sample)
            return
        x = position_in_scenario(x_local, self.origin)
        assert self.controller is not None
        nxt = self._ref_next
        ref = nxt[1] if nxt is not None and nxt[0] == t else self.trajectory.sample(t)
        x_ctrl = x[: self.controller.plant.n]
        if self.predictor is not None:
            x_ctrl = self._predicted(x_ctrl, sample)
        out = self.controller.step(t, x_ctrl, ref)
        trig = check_command(out.u, out.diagnostics, self.cfg.safety)
        if trig is not None:
            new = flight.supervisor.offer(trig, t)
            if trig.action != "warn":
                flight.request_stop(trig, EXIT_FAILSAFE)
                self._send(self.safe_sp, sample)
                return
            if new is not None:
                flight.note(logging.WARNING, "supervisor: %s", trig.describe())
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
        if not self.control_wall:
            self.control_wall.append(now)
        self.control_wall[1:] = (now,)  # no new list: a slice assignment reuses the one there
        assert self.recorder is not None
        self.recorder.append(t, x, ref.y_d, out, sp, {"loop_dt_ms": 1e3 * loop_dt,
                                                     "compute_ms": 1e3 * (now - woke_at),
                                                     "latency_ms": 1e3 * latency})
        if self.divergence is None:
            self.divergence = divergence(x)
        # the reference is a pure function of t and the next tick's t is known: sample it now, after the
        # setpoint has gone, instead of between telemetry in and setpoint out (about 70 us of the latency)
        if self.lockstep:  # computed exactly as _scenario_time will compute it: a bit-identical t
            t_next = (self._tick_usec(sample) + round(self.period_s * 1e6) - self.t0_usec) * 1e-6
        else:
            assert k is not None and self.k0 is not None
            t_next = (k + 1 - self.k0) * self.period_s
        self._ref_next = (t_next, self.trajectory.sample(t_next))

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
                self.flight.note(logging.INFO, "delay compensation %s (TIMESYNC round trip %.1f ms)",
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
            self.flight.note(logging.WARNING, "%s", event.describe())
        return x

    # --- figures --------------------------------------------------------------------------------

    def realtime_factor(self) -> float | None:
        """Simulated seconds flown under control per wall second (lockstep: the speed-up; real time:
        about 1); None before two controller ticks."""
        wall = self.control_wall
        if len(wall) != 2 or wall[1] <= wall[0] or not self.recorder or len(self.recorder) < 2:
            return None
        return (self.recorder.t[-1] - self.recorder.t[0]) / (wall[1] - wall[0])

    def timing_summary(self) -> dict[str, float]:
        """The loop's timing figures, ms (lockstep: no wall-clock deadlines, the jitter figure is the
        compute time), the lockstep resends and the real-time factor."""
        timing = self.stats.summary_ms()
        if self.lockstep:
            timing["loop_jitter_p99_ms"] = timing["compute_p99_ms"]
            timing["lockstep_resends"] = float(self.resends)
        wall = self.control_wall
        if len(wall) == 2 and wall[1] > wall[0] and self.recorder:
            timing["realtime_factor"] = (self.recorder.t[-1] - self.recorder.t[0]) / (wall[1] - wall[0])
        return timing
