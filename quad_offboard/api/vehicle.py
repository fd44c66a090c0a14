"""The connected vehicle of the async flight API: its state, its controller's state, and the commands
(take off, go to, follow, hold, land; or fly a whole scenario as ``fly`` does).

Coordinates are the autopilot's local NED frame (metres, z down: z = -2 is 2 m above home), headings
degrees clockwise from north, as MAVSDK's ``PositionNedYaw``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from quad_offboard.api.errors import (
    CommandRefused,
    ConnectionFailed,
    FailsafeError,
    Interrupted,
    TakenOver,
    TargetRefused,
    VehicleError,
)
from quad_offboard.api.peer import PeerTargets
from quad_offboard.api.runners import ScenarioRunner, ScriptedRunner
from quad_offboard.api.trajectory import as_trajectory
from quad_offboard.service.result import (
    EXIT_CONFIG,
    EXIT_FAILSAFE,
    EXIT_HANDSHAKE,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_TAKEOVER,
    FlightResult,
)
from quad_offboard.service.supervisor import check_state
from quad_offboard.trajectories.targets import TargetGenerator, TargetLimits

log = logging.getLogger("quad_offboard.api")

#: how often the API's waits look at the flight (wall seconds)
POLL_S = 0.01


@dataclass(frozen=True)
class VehicleState:
    """One telemetry sample: vehicle time (s, from time_boot_ms), local NED position (m) and velocity
    (m/s), roll/pitch/yaw (deg), body rates (deg/s), arming, the autopilot's mode, what the app does."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    attitude_deg: tuple[float, float, float]
    rates_deg_s: tuple[float, float, float]
    armed: bool
    mode: str
    phase: str


@dataclass(frozen=True)
class ControllerState:
    """One controller tick: flight time t (s since the loop took over), outputs y = [z, y, x, psi]
    (m, rad; scenario frame = local NED), the reference-model output y_m, the desired y_d, the error
    e = y - y_m, the plant input u, the adaptive law's diagnostics and the supervisor's state."""

    t: float
    y: tuple[float, ...]
    y_m: tuple[float, ...]
    y_d: tuple[float, ...]
    e: tuple[float, ...]
    u: tuple[float, ...]
    diagnostics: dict[str, float]
    supervisor: str


def _error_for(result: FlightResult) -> VehicleError:
    code, msg = result.exit_code, result.message
    if code == EXIT_LINK_LOST:
        return ConnectionFailed(msg, code)
    if code == EXIT_HANDSHAKE:
        return CommandRefused(msg, code)
    if code == EXIT_TAKEOVER:
        return TakenOver(msg, code)
    if code == EXIT_FAILSAFE:
        return FailsafeError(msg, code)
    if result.stopped_by is not None or code >= 128:
        return Interrupted(msg, code)
    return VehicleError(msg, code)


def error_for(result: FlightResult) -> VehicleError:
    """The exception of a flight that did not end well, carrying its :class:`FlightResult` (``.result``)."""
    err = _error_for(result)
    err.result = result
    return err


class Vehicle:
    """A connected vehicle (from :func:`connect`). One flight per connection: take off, fly, land (or
    leave the ``async with`` block, which hands the vehicle back in hold, or lands after an exception)."""

    def __init__(self, runner: ScriptedRunner, task: asyncio.Task, on_exit: str, on_error: str) -> None:
        self._runner = runner
        self._task = task
        self.on_exit = on_exit
        self.on_error = on_error
        self.result: FlightResult | None = None
        #: the ground-station target handler (``connect(target_systems=...)``), with its counters
        self.peer_targets: PeerTargets | None = None

    # --- state ---------------------------------------------------------------------------------

    @property
    def flavour(self) -> str:
        """``px4`` or ``ardupilot`` (from the heartbeat, or as asked)."""
        return self._runner.flavour

    @property
    def position(self) -> np.ndarray:
        """Local NED position now, m."""
        x = self._runner.telemetry.x_p
        return np.full(3, math.nan) if x is None else np.array(x[0:3], float)

    @property
    def yaw_deg(self) -> float:
        x = self._runner.telemetry.x_p
        return math.nan if x is None else math.degrees(float(x[5]))

    @property
    def flight_time(self) -> float:
        """Seconds since the loop took over (vehicle time; 0 before)."""
        return self._runner.t_scenario

    @property
    def flying(self) -> bool:
        """True while the controller drives the vehicle."""
        return self._runner.phase == "control" and not self._task.done() and self._runner.stop_reason is None

    def _state_now(self) -> VehicleState | None:
        r = self._runner
        sample = r.telemetry.sample()
        if sample is None or sample.x_p is None:
            return None
        x = np.asarray(sample.x_p, float)
        hb = r.session.heartbeat
        return VehicleState(
            t=sample.time_boot_ms * 1e-3, position=tuple(x[0:3].tolist()), velocity=tuple(x[6:9].tolist()),
            attitude_deg=tuple(np.degrees(x[3:6]).tolist()),
            rates_deg_s=tuple(np.degrees(np.asarray(sample.body_rates, float)).tolist()),
            armed=bool(hb.armed), mode=str(hb.mode), phase=r.phase)

    async def state(self, rate_hz: float = 10.0) -> AsyncIterator[VehicleState]:
        """Telemetry as an async iterator: the newest sample at up to *rate_hz* per second of wall time,
        until the flight ends. ``async for s in vehicle.state(): print(s.position)``."""
        last = None
        while not self._task.done():
            s = self._state_now()
            if s is not None and s.t != last:
                last = s.t
                yield s
            await asyncio.sleep(1.0 / rate_hz)

    async def controller_state(self, rate_hz: float = 10.0) -> AsyncIterator[ControllerState]:
        """The controller's newest tick at up to *rate_hz* per second of wall time, while it flies."""
        r = self._runner
        last = None
        while not self._task.done():
            out, rec = r.last_out, r.recorder
            if out is not None and rec is not None and len(rec) and rec.t[-1] != last:
                last = rec.t[-1]
                y_d = rec.last_y_d
                yield ControllerState(
                    t=float(last), y=tuple(np.asarray(out.y, float).tolist()),
                    y_m=tuple(np.asarray(out.y_m, float).tolist()),
                    y_d=tuple(np.asarray(y_d, float).tolist()) if y_d is not None else (),
                    e=tuple(np.asarray(out.e, float).tolist()), u=tuple(np.asarray(out.u, float).tolist()),
                    diagnostics={k: float(v) for k, v in out.diagnostics.items() if np.isscalar(v)},
                    supervisor=r.supervisor.state)
            await asyncio.sleep(1.0 / rate_hz)

    # --- waiting -------------------------------------------------------------------------------

    async def _raise_if_stopped(self) -> None:
        """The flight ended or is being handed back: wait for the hand-back, then raise what happened."""
        if self._runner.stop_reason is not None or self._task.done():
            result = await asyncio.shield(self._task)
            self.result = result
            raise error_for(result) if result.exit_code != EXIT_OK or result.stopped_by else \
                VehicleError(f"the flight has ended: {result.message}", result.exit_code)

    async def _wait(self, done: Callable[[], bool]) -> None:
        while True:
            await self._raise_if_stopped()
            if done():
                return
            await asyncio.sleep(POLL_S)

    def _generator(self) -> TargetGenerator:
        r = self._runner
        if r.generator is None or r.phase != "control":
            raise VehicleError("not flying: call `await vehicle.takeoff(altitude)` first", EXIT_CONFIG)
        return r.generator

    async def _until_settled(self, goal: np.ndarray | None, tolerance_m: float, timeout_s: float) -> None:
        """Until the reference is at the end of its plan and the vehicle within *tolerance_m* of *goal*
        (flight time: *timeout_s* after the plan's end raises)."""
        gen = self._generator()
        revision = gen.revision
        r = self._runner

        def done() -> bool:
            if gen.revision != revision:  # replaced by a newer target: this wait is over
                return True
            if r.t_scenario < gen.t_settled:
                return False
            if goal is None:
                return True
            err = float(np.linalg.norm(self.position - goal))
            if err <= tolerance_m:
                return True
            if r.t_scenario > gen.t_settled + timeout_s:
                raise VehicleError(f"not within {tolerance_m:g} m of {np.round(goal, 3).tolist()} "
                                   f"{timeout_s:g} s after the reference got there (error {err:.3f} m)")
            return False

        await self._wait(done)

    async def sleep(self, seconds: float) -> None:
        """Wait *seconds* of flight time (vehicle time: in lockstep it passes as fast as the SITL runs),
        raising if the flight is stopped meanwhile."""
        r = self._runner
        if r.phase != "control" and r.recorder is not None and not len(r.recorder):
            raise VehicleError("not flying: call `await vehicle.takeoff(altitude)` first", EXIT_CONFIG)
        end = r.t_scenario + float(seconds)
        await self._wait(lambda: r.t_scenario >= end)

    # --- commands ------------------------------------------------------------------------------

    async def takeoff(self, altitude_m: float = 2.5) -> None:
        """Arm and climb to *altitude_m* above home (PX4: OFFBOARD position setpoints; ArduPilot: GUIDED
        take-off), then the adaptive loop takes over and holds there. Returns once it holds. A vehicle
        already in the air is taken over where it is and flown to that altitude."""
        r = self._runner
        alt = float(altitude_m)
        safety = r.cfg.safety
        if not (math.isfinite(alt) and safety.altitude_min_m < alt < safety.altitude_max_m):
            raise TargetRefused(f"take-off altitude {altitude_m!r} m: must lie inside the altitude window "
                                f"({safety.altitude_min_m:g}, {safety.altitude_max_m:g}) m of the fly config")
        if r.go.is_set():
            raise VehicleError("takeoff() was already called on this connection", EXIT_CONFIG)
        r.takeoff_alt = alt
        r.go.set()
        await self._wait(lambda: r.phase == "control" and r.recorder is not None and len(r.recorder) > 0)
        x = self.position
        await self.goto(float(x[0]), float(x[1]), -alt)

    def _check_target(self, position: np.ndarray) -> None:
        if not np.all(np.isfinite(position)):
            raise TargetRefused(f"target {position.tolist()} is not finite")
        r = self._runner
        trig = check_state(np.concatenate([position, np.zeros(9)]), r.origin, r.cfg.safety, in_scenario=True)
        if trig is not None and trig.kind in ("geofence", "altitude"):
            raise TargetRefused(f"target {np.round(position, 3).tolist()} refused: {trig.cause}")

    def set_target(self, x: float, y: float, z: float, yaw_deg: float | None = None,
                   velocity: tuple[float, float, float] = (0.0, 0.0, 0.0), speed: float | None = None) -> float:
        """Steer to a new target now (local NED m, heading deg; None keeps the current one), arriving with
        *velocity* (a moving target, extrapolated for ``TargetLimits.coast_s`` until the next one). The
        reference is replanned from where it is, continuous up to snap. Returns the flight time of
        arrival. Raises :class:`TargetRefused` for a non-finite or out-of-geofence target."""
        gen = self._generator()
        pos = np.array([x, y, z], float)
        self._check_target(pos)
        vel = np.asarray(velocity, float)
        if not np.all(np.isfinite(vel)) or (yaw_deg is not None and not math.isfinite(yaw_deg)):
            raise TargetRefused(f"velocity {vel.tolist()} / yaw {yaw_deg!r}: must be finite")
        limits = self._limits(speed)
        try:
            return gen.set_target(pos, None if yaw_deg is None else math.radians(yaw_deg), vel, limits=limits)
        except ValueError as exc:
            raise TargetRefused(str(exc)) from exc

    def _limits(self, speed: float | None) -> TargetLimits | None:
        if speed is None:
            return None
        if not (math.isfinite(speed) and speed > 0):
            raise TargetRefused(f"speed {speed!r} m/s: must be a positive number")
        return dataclasses.replace(self._runner.limits, speed_m_s=float(speed))

    async def goto(self, x: float, y: float, z: float, yaw_deg: float | None = None, speed: float | None = None,
                   tolerance_m: float = 0.1, timeout_s: float = 10.0) -> None:
        """Fly to (x, y, z) local NED m at heading *yaw_deg* (None: keep), at most *speed* m/s (None: the
        connection's limits), and return once the reference is there and the vehicle within
        *tolerance_m* (:class:`VehicleError` *timeout_s* of flight time later if not)."""
        self.set_target(x, y, z, yaw_deg, speed=speed)
        await self._until_settled(np.array([x, y, z], float), tolerance_m, timeout_s)

    async def follow(self, trajectory: Any, duration: float | None = None,
                     origin: tuple[float, float, float] | None = None, speed: float | None = None) -> None:
        """Fly *trajectory* for *duration* s (default: one period of a bundled periodic type, the whole of
        a waypoint list) shifted to *origin* (local NED; default: the current target, so a figure-8 about
        its centre is flown about where the vehicle holds), joined and left by smooth transfers, then hold
        at its end. *trajectory*: a bundled type (``Figure8Reference(...)``, ``{"type": "circle", ...}``),
        a :class:`Trajectory`, or ``f(t) -> (4, n)`` (rows x, y, z, yaw rad; columns derivatives)."""
        gen = self._generator()
        traj, natural = as_trajectory(trajectory, math.degrees(self._runner.heading_rad))
        length = duration if duration is not None else natural
        if length is None:
            raise TargetRefused("follow: give duration= (this trajectory has no period or end of its own)")
        off = np.zeros(4)
        off[0:3] = gen.goal[0:3] if origin is None else np.asarray(origin, float)
        # every point of the path inside the geofence before anything is flown
        for t in np.linspace(0.0, float(length), 200):
            p = np.asarray(traj.position(t), float) + off[0:3]
            self._check_target(p)
        try:
            gen.follow(traj, float(length), off, limits=self._limits(speed))
        except ValueError as exc:
            raise TargetRefused(str(exc)) from exc
        await self._until_settled(None, 0.0, 0.0)

    async def hold(self) -> None:
        """Bring the reference to rest as the limits allow and keep the loop holding there; returns once
        the reference is at rest (the vehicle stays under the adaptive loop until land or the end)."""
        gen = self._generator()
        gen.stop()
        await self._until_settled(None, 0.0, 0.0)

    async def fly_scenario(self) -> FlightResult:
        """Fly the scenario given to :func:`connect` (``scenario=``) as ``quad-offboard fly`` does: engage
        (from the ground: the climb to its start point; ArduPilot: the GUIDED take-off), its trajectory
        from t = 0 (the first controller tick) for its duration on the scenario's timing (the fixed-rate
        clock, or one tick per SITL tick in lockstep), then the hand-back of the fly config's
        ``end_action`` (hold, or land and disarm). Returns the flight's result; raises the
        :class:`VehicleError` of ``fly``'s exit code otherwise (its ``.result`` is the result)."""
        r = self._runner
        if not isinstance(r, ScenarioRunner):
            raise VehicleError("fly_scenario(): connect with scenario=NAME to fly a scenario", EXIT_CONFIG)
        if r.go.is_set():
            raise VehicleError("fly_scenario() was already called on this connection", EXIT_CONFIG)
        r.go.set()
        result = await asyncio.shield(self._task)
        self.result = result
        if result.exit_code != EXIT_OK:
            raise error_for(result)
        return result

    async def land(self) -> FlightResult:
        """Hand the vehicle to the autopilot's land, confirmed, wait for touchdown and disarm (as
        ``fly --end land``). Returns the flight's result (metrics, timing)."""
        return await self._hand_back("land")

    async def _hand_back(self, action: Literal["hold", "land"]) -> FlightResult:
        r = self._runner
        if self._task.done() or r.stop_reason is not None:
            await self._raise_if_stopped()
        r.cfg = dataclasses.replace(r.cfg, end_action=action)
        r.go.set()  # never taken off: the runner goes straight to its hand-back (nothing to hand back)
        r.finish.set()
        result = await asyncio.shield(self._task)
        self.result = result
        if result.exit_code != EXIT_OK:
            raise error_for(result)
        return result

    async def _close(self, exc: BaseException | None) -> None:
        """End of the ``async with``: hand back (hold, or after an exception *on_error*), always."""
        if self._task.done():
            return
        r = self._runner
        action = self.on_exit if exc is None else self.on_error
        if exc is not None:
            log.error("script raised %r: handing back (%s)", exc, action)
        r.cfg = dataclasses.replace(r.cfg, end_action=action)  # type: ignore[arg-type]
        r.finish.set()
        if not r.go.is_set():
            r.go.set()
        self.result = await asyncio.shield(self._task)
