"""The SITL's wiring: truth vehicle + internal flight controller + autopilot behind the MAVLink links.

One thread, one ``select`` loop, no asyncio: datagrams are handled as they arrive (each by its handler
in :data:`sitl.handlers.HANDLERS`), and the simulation advances in control periods T of simulated time,
kept as an integer number of microseconds, in real time or in lockstep with its client
(:mod:`sitl.schedulers`, docs/lockstep.md).

Every tick (:meth:`Sitl.advance`): the autopilot observes the measurement and picks a setpoint; the
flight controller turns it into a wrench; the truth vehicle integrates eq. 5 over T; then the streams due
at the new time are built (:mod:`sitl.streams`) and sent. All MAVLink encoding and decoding is pymavlink's.
"""

from __future__ import annotations

import logging
import math
import select
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.link.polling import SpinWait
from quad_offboard.link.signing import key_id, load_key
from quad_offboard.scenario import Scenario, TruthSpec, scenario_fingerprint
from quad_offboard.vehicle.params import VehicleParams
from sitl.autopilot import Autopilot
from sitl.blackbox import BlackBox, Sample
from sitl.config import SitlConfig, check_period
from sitl.endpoint import Link, Peer
from sitl.flavours import FLAVOURS
from sitl.flight_control import FlightController
from sitl.handlers import HANDLERS
from sitl.params import ParamTable
from sitl.schedulers import LockstepState, PacingStats, run_lockstep, run_realtime
from sitl.statustext import StatusTextChunker, report_signing
from sitl.streams import BUILDERS, TICK_BURST, Snapshot, StreamScheduler, autopilot_version, stream_rates_from_config
from sitl.vehicle import TruthVehicle

M = mavlink
log = logging.getLogger("sitl")


@dataclass
class LinkState:
    """A link with its stream schedule."""

    link: Link
    streams: StreamScheduler
    bursts: bool = True


class Sitl:
    """The whole simulator. Build it, then :meth:`run` (real time or lockstep)."""

    def __init__(self, cfg: SitlConfig, estimated: VehicleParams, scenario: Scenario | None = None,
                 lockstep: bool | None = None, param_overrides: dict[str, float] | None = None) -> None:
        self.cfg = cfg
        self.lockstep = cfg.lockstep.enabled if lockstep is None else lockstep
        self.scenario = scenario
        physics = cfg.physics_config()
        truth = scenario.truth if scenario is not None else TruthSpec()
        self.vehicle = self._make_vehicle(estimated)
        self.home = physics.home
        self.period_us = check_period(cfg.lockstep.period_s if self.lockstep else cfg.control_period_s,
                                      "lockstep.period_s" if self.lockstep else "control_period_s")
        self.fc = FlightController(estimated, cfg.gains(), rate_hz=1e6 / self.period_us)
        # every kernel a control period can reach, compiled or loaded now, not at the first setpoint
        from sitl.warmup import warm_up_kernels

        self.warm_up_s = warm_up_kernels(estimated, physics, cfg.gains(), 1e6 / self.period_us, truth)
        common = dict(hover_throttle_truth=self.vehicle.params.hover_throttle,
                      rotor_min=estimated.rotor_speed_min, rotor_max=estimated.rotor_speed_max,
                      motor_tau_s=physics.motor_tau_s, thrust_max_n=estimated.thrust_max_n,
                      roll_torque_max=estimated.roll_torque_max_nm,
                      yaw_torque_max=estimated.yaw_torque_max_nm,
                      lockstep_period_s=cfg.lockstep.period_s, sysid=cfg.system_id,
                      scenario_id=scenario_fingerprint(scenario) if scenario is not None else 0)
        specs = FLAVOURS[cfg.flavour].param_specs(estimated.hover_throttle, **common)
        self.params = ParamTable(specs, cfg.flavour)
        self.params.apply_overrides(cfg.params, where="params")
        if param_overrides:
            self.params.apply_overrides(param_overrides, where="--param")
        self.params.on_change.append(self._param_changed)
        self.fc.hover_thrust = self.params.get("hover_throttle")
        self.autopilot = Autopilot(cfg.flavour, self.params, self.home, cfg.system_id, cfg.component_id)
        self.links: list[LinkState] = []
        key = None
        if cfg.signing_key_file:
            key = load_key(cfg.signing_key_file)  # a SigningError is a ConfigError
            log.info("MAVLink 2 signing on (key %s)%s", key_id(key),
                     ": unsigned, wrongly signed and replayed frames rejected" if cfg.require_signing else "")
        self._signing_said: dict[tuple[str, str], float] = {}
        try:
            for i, (name, lc) in enumerate(cfg.links.items()):
                link = Link(name, lc.bind, lc.remote, cfg.system_id, cfg.component_id,
                            cfg.allow_non_loopback, cfg.peer_timeout_s, signing_key=key,
                            require_signing=cfg.require_signing, link_id=i)
                self.links.append(LinkState(link, StreamScheduler(stream_rates_from_config(
                    lc.streams, f"links.{name}.streams"))))
        except Exception:
            self.close()
            raise
        self.time_us = 0
        #: wall-clock Unix time (us) at simulated t = 0: SYSTEM_TIME's clock, as PX4 SITL takes the host's
        self.epoch_us = int(time.time() * 1e6)
        self.running = True
        self.engaged_at_us: int | None = None
        self.pacing = PacingStats()
        self.ls = LockstepState()
        self._spin: SpinWait | None = None  # lockstep: polling before sleeping (Sitl.poll)
        self._snap: Snapshot | None = None
        self._prev_armed = False
        self.blackbox = BlackBox(self.period_us / 1e6)
        self._crash_logged = False
        self.reject_text_at = -math.inf
        self._chunker = StatusTextChunker()
        self.wall_start = time.monotonic()
        self.hb_wall = -math.inf
        self.tick_wall = self.wall_start
        self._observe()

    # --- lifecycle ------------------------------------------------------------------------------------------

    def _make_vehicle(self, estimated: VehicleParams) -> TruthVehicle:
        """The truth vehicle as at start: on the ground at home, or held at the scenario's start point."""
        sc = self.scenario
        truth = sc.truth if sc is not None else TruthSpec()
        vehicle = TruthVehicle(estimated, truth, self.cfg.physics_config(), events=sc.events if sc else (),
                               estimator_resets=sc.estimator_resets if sc else ())
        if sc is not None:
            x0 = sc.initial_state.as_state()
            x0[0:3] += sc.origin_local_ned
            vehicle.spawn(x0, hold=True)
        return vehicle

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 = 1 (disarmed only): the vehicle back to its start
        (a crash cleared), the autopilot and flight controller restarted, the parameters kept (PX4
        keeps them across a reboot), the clock and the links kept (clients stay connected)."""
        self.vehicle = self._make_vehicle(self.vehicle.estimated)
        self.fc = FlightController(self.vehicle.estimated, self.cfg.gains(), rate_hz=1e6 / self.period_us)
        self.fc.hover_thrust = self.params.get("hover_throttle")
        self.autopilot = Autopilot(self.cfg.flavour, self.params, self.home, self.cfg.system_id,
                                   self.cfg.component_id)
        self.autopilot.now = self.time_s
        self.engaged_at_us = None
        self._prev_armed = False
        self._crash_logged = False
        self.blackbox = BlackBox(self.period_us / 1e6)
        self._snap = None
        self._observe()
        log.info("rebooted at sim t=%.2f s: vehicle reset to its start", self.time_s)

    def close(self) -> None:
        for ls in self.links:
            ls.link.close()

    def describe(self) -> str:
        """The ready line's content (ports actually bound)."""
        timing = f"lockstep period={self.period_us / 1e6:g}" if self.lockstep else \
            f"realtime speed={self.cfg.speed:g} period={self.period_us / 1e6:g}"
        links = " ".join(f"{ls.link.name}={ls.link.bind_addr[0]}:{ls.link.port}->"
                         + (f"{ls.link.remote[0]}:{ls.link.remote[1]}" if ls.link.remote else "none")
                         for ls in self.links)
        scen = f" scenario={self.scenario.name}" if self.scenario is not None else ""
        return (f"flavour={self.cfg.flavour} sysid={self.cfg.system_id} {timing}{scen} "
                f"vehicle={self.vehicle.estimated.name} {links}")

    @property
    def time_s(self) -> float:
        return self.time_us / 1e6

    def _param_changed(self, key: str, value: float) -> None:
        if key == "hover_throttle":
            self.fc.hover_thrust = value
        elif key == "lockstep_period_s" and self.lockstep:
            try:
                self.period_us = check_period(round(value * 1e6) / 1e6, "SITL_LOCKSTEP_T")
            except ValueError as exc:
                log.warning("%s", exc)
        self._snap = None

    # --- simulation -----------------------------------------------------------------------------------

    def _observe(self) -> None:
        v = self.vehicle
        self.autopilot.observe(self.time_s, v.measurement(), v.landed, v.crashed, v.crash_reason)
        if v.crashed and not self._crash_logged:
            self._crash_logged = True
            log.warning("crash at sim t=%.2f s (%s); the last %d flight-recorder samples:\n  %s",
                        self.time_s, v.crash_reason, len(self.blackbox.samples),
                        "\n  ".join(self.blackbox.dump()))
        elif not v.crashed:
            self._crash_logged = False

    def _record(self, sp: object, u: np.ndarray) -> None:
        ap, m = self.autopilot, self.vehicle.measurement()
        age = self.time_s - ap.setpoint_time if ap.setpoint_time is not None else math.inf
        self.blackbox.record(Sample(
            t=self.time_s, mode=ap.mode.name, setpoint=type(sp).__name__,
            position=tuple(float(x) for x in m.position), velocity=tuple(float(x) for x in m.velocity),
            euler_deg=tuple(math.degrees(float(x)) for x in m.euler), thrust_n=float(u[0]),
            offboard_age_s=age))

    def advance(self) -> None:
        """One control period: autopilot -> flight controller -> truth vehicle, then the clock."""
        ap, v = self.autopilot, self.vehicle
        self._observe()
        sp = ap.update()
        self._check_engage()
        if ap.armed and not self._prev_armed:
            self.fc.reset()
        self._prev_armed = ap.armed
        dt = self.period_us / 1e6
        u = self.fc.update(dt, v.measurement(), sp)
        if self.blackbox.due():
            self._record(sp, u)
        v.step(dt, u)
        self.time_us += self.period_us
        ap.now = self.time_s
        self._snap = None
        self.flush_autopilot()

    def _check_engage(self) -> None:
        """Scenario t = 0: the first instant the vehicle is armed and in the offboard mode."""
        ap = self.autopilot
        if self.engaged_at_us is None and ap.armed and ap.in_offboard:
            self.engaged_at_us = self.time_us
            if self.vehicle.held:
                self.vehicle.release_hold()
            self.vehicle.start_events()
            self.fc.reset()
            log.info("offboard engaged at sim t=%.3f s: scenario t = 0", self.time_s)

    # --- telemetry ------------------------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        if self._snap is None:
            ap = self.autopilot
            at = self.fc.last_attitude_target
            self._snap = Snapshot(
                time_us=self.time_us, meas=self.vehicle.measurement(), home=self.home, mav_type=ap.mav_type,
                autopilot=ap.autopilot_type, base_mode=ap.base_mode, custom_mode=ap.mode.custom_mode,
                system_status=ap.system_status, landed_state=ap.landed_state, attitude_target_q=at.q,
                attitude_target_rates=at.body_rates, attitude_target_thrust=at.thrust,
                rotor_speed_max=self.vehicle.params.rotor_speed_max, flavour=self.cfg.flavour,
                system_id=self.cfg.system_id, armable=ap.armable, battery=ap.battery,
                epoch_us=self.epoch_us)
        return self._snap

    def build(self, link: Link, msg_id: int) -> mavlink.MAVLink_message | None:
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return autopilot_version(link.mav, self.autopilot.flavour, self.cfg.system_id)
        builder = BUILDERS.get(msg_id)
        return None if builder is None else builder(link.mav, self.snapshot())

    def _due(self, ls: LinkState) -> list[mavlink.MAVLink_message]:
        out = []
        for msg_id in ls.streams.due(self.time_us):
            if self.lockstep and ls.bursts and msg_id in TICK_BURST:
                continue  # lockstep: sent with the tick burst instead
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                self.hb_wall = time.monotonic()
            msg = self.build(ls.link, msg_id)
            if msg is not None:
                out.append(msg)
        return out

    def send_due_streams(self, with_burst: bool = False) -> None:
        """The streams due at the current simulated time, one batch per link (packed into few
        datagrams); with *with_burst*, the lockstep tick burst follows on the links that get it."""
        # the links with the tick burst first: the client waiting for it is the clock; the others
        # only get their streams, which may as well follow (order between links is free)
        for ls in sorted(self.links, key=_burst_last) if with_burst else self.links:
            msgs = self._due(ls)
            if with_burst and ls.bursts:
                msgs += [self.build(ls.link, msg_id) for msg_id in ls.streams.burst()]
            if msgs:
                ls.link.send_batch(msgs)

    def send_burst(self, links: list[LinkState] | None = None) -> None:
        """Lockstep tick burst (docs/lockstep.md): ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY and
        LOCAL_POSITION_NED last, less those the link's client switched off."""
        for ls in links if links is not None else self.links:
            ls.link.send_batch([self.build(ls.link, msg_id) for msg_id in ls.streams.burst()])

    def send_heartbeat(self) -> None:
        self._snap = None
        self.hb_wall = time.monotonic()
        for ls in self.links:
            ls.link.send(self.build(ls.link, M.MAVLINK_MSG_ID_HEARTBEAT))

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link (MAVLink 2 chunking for texts longer than 50 characters)."""
        log.log(logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        sid, chunks = self._chunker.chunk(text)
        for ls in self.links:
            for i, c in enumerate(chunks):
                ls.link.send(ls.link.mav.statustext_encode(severity, c, sid, i))

    def invalidate(self) -> None:
        """The autopilot's state changed outside a tick (a command): the next message rebuilds the snapshot."""
        self._snap = None

    def flush_autopilot(self) -> None:
        ap = self.autopilot
        while ap.messages:
            sev, text = ap.messages.pop(0)
            self.statustext(sev, text)
        if ap.heartbeat_due:
            ap.heartbeat_due = False
            self.send_heartbeat()

    # --- incoming -------------------------------------------------------------------------------------

    def poll(self, timeout: float, spin_s: float = 0.0) -> None:
        """Wait up to *timeout* s for datagrams and handle everything that arrived; with *spin_s*, poll
        the sockets that long before sleeping (lockstep: the answer is usually a few hundred us away)."""
        socks = [ls.link for ls in self.links]
        try:
            if spin_s > 0.0:
                if self._spin is None or self._spin.spin_s != spin_s:
                    self._spin = SpinWait(spin_s)
                ready = self._spin.wait(lambda: select.select(socks, [], [], 0.0)[0],
                                        lambda t: select.select(socks, [], [], t)[0], max(0.0, timeout))
            else:
                ready = select.select(socks, [], [], max(0.0, timeout))[0]
        except InterruptedError:
            return
        now = time.monotonic()
        for link in ready:
            ls = next(s for s in self.links if s.link is link)
            for msg, peer in link.read(now):
                try:
                    self.handle(ls, msg, peer)
                except Exception:  # a bug in one handler must not stop the vehicle
                    log.exception("error handling %s from %s", msg.get_type(), peer.addr)
            self.params.set_internal("bad_frames", sum(s.link.stats.bad_frames for s in self.links))
            if link.signing is not None and link.signing.rejected_ids:
                report_signing(link, now, self._signing_said, self.statustext)
        self.flush_autopilot()

    def for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.cfg.system_id) and target_component in (0, self.cfg.component_id)

    def handle(self, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        """One incoming message, to its handler in :data:`sitl.handlers.HANDLERS` (others are dropped)."""
        if ls.link.muted:
            return  # a simulated link blackout: lost on the way
        if self.lockstep and self.ls.controller == (ls.link.name, peer.addr):
            self.ls.controller_heard = time.monotonic()
        handler = HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, ls, msg, peer)

    def clock_ns(self) -> int:
        """Simulated time for TIMESYNC: the tick time in lockstep, the running clock in real time."""
        if self.lockstep:
            return self.time_us * 1000
        since_tick = min(max(time.monotonic() - self.tick_wall, 0.0) * self.cfg.speed, self.period_us / 1e6)
        return self.time_us * 1000 + int(since_tick * 1e9)

    # --- main loops -----------------------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Serve until :attr:`running` is cleared (or *duration_s* of simulated time has passed)."""
        try:
            (run_lockstep if self.lockstep else run_realtime)(self, duration_s)
        finally:
            self.close()

    def summary(self) -> str:
        rx = sum(s.link.stats.rx_messages for s in self.links)
        tx = sum(s.link.stats.tx_messages for s in self.links)
        bad = sum(s.link.stats.bad_frames for s in self.links)
        wall = time.monotonic() - self.wall_start
        text = (f"sim {self.time_s:.3f} s in {wall:.3f} s wall; rx {rx} tx {tx} bad frames {bad}; "
                f"rejected setpoints {self.autopilot.rejected}")
        if self.lockstep:
            text += f"; lockstep advances {self.ls.advances} stale {self.ls.stale} repeated bursts {self.ls.repeats}"
            if self._spin is not None:
                text += f" polled answers {self._spin.answered} contended {self._spin.contended}"
        else:
            pc = self.pacing
            text += (f"; pacing late mean {pc.late_mean_s * 1e3:.3f} ms p99 {pc.late_p99_s * 1e3:.3f} ms "
                     f"max {pc.late_max_s * 1e3:.3f} ms overruns {pc.overruns}")
        return text


def _burst_last(ls: LinkState) -> bool:
    return not ls.bursts
