"""The async flight API: ``async with connect(url) as vehicle: await vehicle.takeoff(2.0) ...``.

Underneath is the flight runner of ``quad-offboard fly`` (:class:`~quad_offboard.service.runner.FlightRunner`):
the same link, handshake, fixed-rate loop (or lockstep), controller, safety supervisor, hand-back, logs
and dashboard. :class:`ApiRunner` changes two things only: the take-off waits for
:meth:`Vehicle.takeoff`, and the reference the controller tracks is a
:class:`~quad_offboard.trajectories.targets.TargetGenerator` the script steers (targets, trajectories,
hold) instead of a scenario's trajectory; the control phase lasts until :meth:`Vehicle.land` or the end
of the ``async with`` block, which hand the vehicle back as ``fly`` does at the end of a scenario.

Coordinates are the autopilot's local NED frame (metres, z down: z = -2 is 2 m above home), headings
degrees clockwise from north, as MAVSDK's ``PositionNedYaw``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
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
from quad_offboard.config import ConfigError
from quad_offboard.scenario import InitialState, Scenario
from quad_offboard.service.config import FlyConfig, load_fly_config
from quad_offboard.service.result import (
    EXIT_CONFIG,
    EXIT_FAILSAFE,
    EXIT_HANDSHAKE,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_TAKEOVER,
    FlightResult,
)
from quad_offboard.service.runner import FlightRunner, FlyRequest
from quad_offboard.service.signals import install_signal_handlers
from quad_offboard.service.supervisor import check_state
from quad_offboard.trajectories import N_DERIVS, Trajectory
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


class CallableTrajectory(Trajectory):
    """A user function ``f(t) -> (4, n)`` array-like as a trajectory: rows x, y, z (NED m), yaw (rad),
    columns the value and its time derivatives 0..n-1 (n <= 5; missing orders are zero: give them up to
    snap, or the reference input of eq. 24 misses their terms)."""

    def __init__(self, fn: Callable[[float], Any]) -> None:
        self.fn = fn

    def _state(self, t: float) -> np.ndarray:
        a = np.asarray(self.fn(float(t)), float)
        if a.ndim == 1:
            a = a[:, None]
        if a.shape[0] != 4 or not 1 <= a.shape[1] <= N_DERIVS:
            raise ValueError(f"a trajectory function must return a (4, n) array, n in 1..{N_DERIVS} (rows x, "
                             f"y, z, yaw; columns value and derivatives), got shape {a.shape}")
        out = np.zeros((4, N_DERIVS))
        out[:, : a.shape[1]] = a
        return out

    def position_derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[0:3]

    def heading_derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[3]

    def derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[[2, 1, 0, 3]]


def as_trajectory(trajectory: Any, heading_deg: float) -> tuple[Trajectory, float | None]:
    """(trajectory, natural duration or None) of a bundled trajectory type (a reference dataclass such
    as :class:`~quad_offboard.trajectories.Figure8Reference`, a ``{"type": ...}`` mapping), a built
    :class:`Trajectory`, or a callable; headings not given default to *heading_deg*."""
    if isinstance(trajectory, Trajectory):
        return trajectory, None
    spec = trajectory
    if isinstance(trajectory, Mapping):
        from quad_offboard.trajectories import parse_reference

        spec = parse_reference(trajectory, "follow")
    if hasattr(spec, "build") and dataclasses.is_dataclass(spec):
        duration = getattr(spec, "period_s", None)
        if hasattr(spec, "knot_times"):
            duration = float(spec.knot_times()[-1])
        return spec.build(heading_deg), (float(duration) if duration is not None else None)
    if callable(trajectory):
        return CallableTrajectory(trajectory), None
    raise TypeError(f"follow: expected a trajectory type (e.g. Figure8Reference(...)), a {{'type': ...}} "
                    f"mapping, a Trajectory or a callable, got {type(trajectory).__name__}")


class ApiRunner(FlightRunner):
    """The ``fly`` runner with the take-off on request and a live reference (module docstring)."""

    def __init__(self, req: FlyRequest, conn, session, telemetry, limits: TargetLimits) -> None:
        super().__init__(req, conn, session, telemetry)
        self.limits = limits
        self.generator: TargetGenerator | None = None
        self.prepared = asyncio.Event()
        self.go = asyncio.Event()
        self.finish = asyncio.Event()
        self.takeoff_alt: float | None = None
        self._on_ground = False
        self.loop.on_control_start = self._reference_from

    async def prepare(self) -> None:
        await super().prepare()
        # until the script asks for the take-off the vehicle waits on the ground, disarmed: the safe
        # setpoint streams (as before OFFBOARD in fly) and no take-off watchdog runs
        self._on_ground = self.phase == "takeoff"
        self.phase = "stream"
        self.prepared.set()

    async def engage(self) -> None:
        """Wait for :meth:`Vehicle.takeoff`, then the runner's engagement (take-off from the ground to
        the requested altitude, PX4 in OFFBOARD or ArduPilot in GUIDED) with the generator at the point
        the loop takes over."""
        await self.flight.until_stop(self.go.wait())
        if self.flight.stopping or self.finish.is_set():  # handed back before any take-off
            return
        x = self.telemetry.x_p
        assert x is not None and self.takeoff_alt is not None
        if self._on_ground:
            self.phase = "takeoff"
            self.takeoff_target = np.array([float(x[0]), float(x[1]), -self.takeoff_alt])
            start = self.takeoff_target
        else:  # already flying: the loop takes over where the vehicle is
            start = np.array(x[0:3], float)
        self.generator = TargetGenerator(start, yaw=self.heading_rad, limits=self.limits)
        self.trajectory = self.generator
        await super().engage()

    def _reference_from(self, x_local: np.ndarray) -> None:
        """Flight time 0 (the loop's first controller tick, state *x_local*): the reference starts at rest
        where the vehicle is (a take-off ends within ``takeoff.tolerance_m`` of its point);
        :meth:`Vehicle.takeoff` then flies it to the point."""
        self.generator = TargetGenerator(x_local[0:3] - self.origin, yaw=self.heading_rad, limits=self.limits)
        self.trajectory = self.generator

    async def fly(self) -> None:
        """The control phase lasts until the script hands the vehicle back (or a stop)."""
        await self.flight.until_stop(self.finish.wait())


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


class Vehicle:
    """A connected vehicle (from :func:`connect`). One flight per connection: take off, fly, land (or
    leave the ``async with`` block, which hands the vehicle back in hold, or lands after an exception)."""

    def __init__(self, runner: ApiRunner, task: asyncio.Task, on_exit: str, on_error: str) -> None:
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
            raise _error_for(result) if result.exit_code != EXIT_OK or result.stopped_by else \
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
            raise _error_for(result)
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


def _config(config: str | Path | FlyConfig | None, **overrides: Any) -> FlyConfig:
    cfg = config if isinstance(config, FlyConfig) else load_fly_config(config or "default")
    try:
        return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


@contextlib.asynccontextmanager
async def connect(url: str, controller: str = "recommended", output: Literal["rates", "thrust-torque"] = "rates",
                  autopilot: Literal["auto", "px4", "ardupilot"] = "auto", lockstep: bool = False,
                  config: str | Path | FlyConfig | None = None, limits: TargetLimits | None = None,
                  rate_hz: float | None = None, log_dir: str | Path | None = None, dashboard: bool = False,
                  signing_key: str | Path | None = None, require_signing: bool = False,
                  on_exit: Literal["hold", "land"] = "hold", on_error: Literal["hold", "land"] = "land",
                  handle_signals: bool = True, quiet: bool = False, target_systems: Iterable[int] = (),
                  target_link: str | None = None) -> AsyncIterator[Vehicle]:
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
    where a ground station sends directly); with *require_signing* only signed ones (:mod:`.peer`)."""
    from quad_offboard.service.app import LinkOpenError, open_link, setup_logging, teardown_logging

    cfg = _config(config, controller=controller, output=output, autopilot=autopilot, rate_hz=rate_hz,
                  heading="current")
    if rate_hz is not None and rate_hz > cfg.telemetry_hz:
        cfg = dataclasses.replace(cfg, telemetry_hz=float(rate_hz))
    for name, value in (("on_exit", on_exit), ("on_error", on_error)):
        if value not in ("hold", "land"):
            raise ConfigError(f"{name}: 'hold' or 'land', got {value!r}")
    safety = cfg.safety
    start_alt = min(safety.altitude_max_m - 0.5, max(2.5, safety.altitude_min_m + 1.0))
    scenario = Scenario(name="api", description="flown by quad_offboard.api", spawn_altitude_m=0.0,
                        initial_state=InitialState(position_m=(0.0, 0.0, -start_alt)))
    req = FlyRequest(url=url, scenario=scenario, cfg=cfg, lockstep=lockstep, duration_s=math.inf,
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
            runner = ApiRunner(req, conn, session, telemetry, limits or TargetLimits())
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
                        raise _error_for(result)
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


def run(main: Any) -> Any:
    """Run the coroutine *main* on the event loop ``fly`` uses (select()-based: microsecond timer
    resolution, docs/fly.md "Real-time loop"); ``asyncio.run`` works too, with millisecond wake-ups."""
    from quad_offboard.service.timing import precise_event_loop

    if hasattr(asyncio, "Runner"):
        with asyncio.Runner(loop_factory=precise_event_loop) as runner:
            return runner.run(main)
    return asyncio.run(main)
