"""The SITL main loop: truth vehicle + internal flight controller + autopilot behind the MAVLink links.

One thread, one ``select`` loop, no asyncio: datagrams are handled as they arrive, and the simulation
advances in control periods T of simulated time, kept as an integer number of microseconds.

* **Real time** (default): tick k is due at wall time ``start + k T / speed`` (a drift-free schedule:
  the due time is computed from k, never accumulated), so ``--speed X`` free-runs X times faster than
  the wall clock. If the loop falls more than 0.5 s behind (an overloaded machine), the schedule is
  re-anchored and the overrun counted instead of bursting ticks.
* **Lockstep** (``--lockstep``): time advances one period per valid setpoint from the controlling
  client, see docs/lockstep.md for the contract implemented by :meth:`Sitl.run_lockstep`.

Every tick: the autopilot observes the measurement and picks a setpoint; the flight controller turns
it into a wrench; the truth vehicle integrates eq. 5 over T; then the streams due at the new time are
sent. All MAVLink encoding and decoding is pymavlink's.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import select
import struct
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavftp_op
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.link.signing import key_id, load_key
from quad_offboard.scenario import Scenario, TruthSpec, scenario_fingerprint
from quad_offboard.vehicle.params import VehicleParams
from sitl.autopilot import Autopilot
from sitl.blackbox import BlackBox, Sample
from sitl.config import SitlConfig, check_period
from sitl.endpoint import Link, Peer
from sitl.flight_control import FlightController
from sitl.params import ParamTable, ardupilot_specs, px4_specs
from sitl.streams import BUILDERS, TICK_BURST, Snapshot, StreamScheduler, stream_rates_from_config
from sitl.vehicle import TruthVehicle

M = mavlink
log = logging.getLogger("sitl")
SETPOINT_TYPES = ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_ACTUATOR_CONTROL_TARGET")
#: Re-anchor the real-time schedule when this far behind (s of wall time).
MAX_LAG_S = 0.5
#: At most one STATUSTEXT about rejected setpoints per this many wall seconds.
REJECT_TEXT_INTERVAL_S = 1.0
#: Lockstep: a stale setpoint of the controlling client repeats the tick burst at most this often (wall s).
REPEAT_BURST_MIN_S = 0.01
#: Ticks kept for the pacing percentile.
PACING_WINDOW = 100_000
#: COMMAND_INT frames whose x, y are latitude / longitude in degE7, and those of them with z above home
GLOBAL_FRAMES = frozenset((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
RELATIVE_ALT_FRAMES = frozenset((M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10


def _freeze_gc() -> None:
    """Start-up is over: move its objects out of the collector's sight (``gc.freeze``), so a full
    collection in the loop walks only what the loop made (milliseconds otherwise: a late tick)."""
    gc.collect()
    gc.freeze()


def _realtime_priority(priority: int) -> None:
    """SCHED_FIFO at *priority* (0: leave the scheduling alone); a refusal is logged, not fatal."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        log.info("simulation loop SCHED_FIFO priority %d", priority)
    except (AttributeError, OSError, ValueError) as exc:
        log.warning("SCHED_FIFO priority %d refused (%s): ordinary scheduling", priority, exc)


@dataclass
class PacingStats:
    """How well the real-time loop kept its schedule (lateness of tick starts, wall seconds; the
    percentile is over the last :data:`PACING_WINDOW` ticks)."""

    ticks: int = 0
    late_sum_s: float = 0.0
    late_max_s: float = 0.0
    overruns: int = 0
    recent: deque = field(default_factory=lambda: deque(maxlen=PACING_WINDOW))

    def record(self, late_s: float) -> None:
        self.ticks += 1
        self.late_sum_s += late_s
        self.late_max_s = max(self.late_max_s, late_s)
        self.recent.append(late_s)

    @property
    def late_mean_s(self) -> float:
        return self.late_sum_s / self.ticks if self.ticks else 0.0

    @property
    def late_p99_s(self) -> float:
        return float(np.percentile(np.asarray(self.recent), 99)) if self.recent else 0.0


@dataclass
class LinkState:
    """A link with its stream schedule."""

    link: Link
    streams: StreamScheduler
    bursts: bool = True


@dataclass
class LockstepState:
    controller: tuple[str, tuple[str, int]] | None = None
    controller_heard: float = 0.0
    stale: int = 0
    advances: int = 0
    keepalive_due: float = 0.0
    repeats: int = 0
    repeated_at: float = -math.inf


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
        specs = px4_specs(estimated.hover_throttle, **common) if cfg.flavour == "px4" else \
            ardupilot_specs(estimated.hover_throttle, **common)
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
        self._snap: Snapshot | None = None
        self._prev_armed = False
        self.blackbox = BlackBox(self.period_us / 1e6)
        self._crash_logged = False
        self._reject_text_at = -math.inf
        self._status_id = 0
        self._wall_start = time.monotonic()
        self._hb_wall = -math.inf
        self._tick_wall = self._wall_start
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
        self._flush_autopilot()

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
            return self.autopilot.autopilot_version(link.mav)
        builder = BUILDERS.get(msg_id)
        return None if builder is None else builder(link.mav, self.snapshot())

    def _due(self, ls: LinkState) -> list[mavlink.MAVLink_message]:
        out = []
        for msg_id in ls.streams.due(self.time_us):
            if self.lockstep and ls.bursts and msg_id in TICK_BURST:
                continue  # lockstep: sent with the tick burst instead
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                self._hb_wall = time.monotonic()
            msg = self.build(ls.link, msg_id)
            if msg is not None:
                out.append(msg)
        return out

    def send_due_streams(self, with_burst: bool = False) -> None:
        """The streams due at the current simulated time, one batch per link (packed into few
        datagrams); with *with_burst*, the lockstep tick burst follows on the links that get it."""
        for ls in self.links:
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
        self._hb_wall = time.monotonic()
        for ls in self.links:
            ls.link.send(self.build(ls.link, M.MAVLINK_MSG_ID_HEARTBEAT))

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link (MAVLink 2 chunking for texts longer than 50 characters)."""
        log.log(logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        data = text.encode("utf-8", "replace")
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        if len(chunks) > 1:
            self._status_id = self._status_id % 65535 + 1
            if len(chunks[-1]) == 50:
                chunks.append(b"")
        sid = self._status_id if len(chunks) > 1 else 0
        for ls in self.links:
            for i, c in enumerate(chunks):
                ls.link.send(ls.link.mav.statustext_encode(severity, c, sid, i))

    def _flush_autopilot(self) -> None:
        ap = self.autopilot
        while ap.messages:
            sev, text = ap.messages.pop(0)
            self.statustext(sev, text)
        if ap.heartbeat_due:
            ap.heartbeat_due = False
            self.send_heartbeat()

    # --- incoming -------------------------------------------------------------------------------------

    def poll(self, timeout: float) -> None:
        """Wait up to *timeout* s for datagrams and handle everything that arrived."""
        socks = [ls.link for ls in self.links]
        try:
            ready, _, _ = select.select(socks, [], [], max(0.0, timeout))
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
                self._report_signing(link, now)
        self._flush_autopilot()

    def _report_signing(self, link: Link, now: float) -> None:
        """Say why frames were rejected by signing: a log line per (reason, message) as it happens, a
        STATUSTEXT at most every 5 s per reason (the signing spec leaves the reply to the receiver)."""
        st = link.signing
        assert st is not None
        for (reason, msg_id), n in st.rejected_ids.items():
            name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else f"id {msg_id}"
            log.warning("signing: rejected %d %s frame(s) on link %s: %s", n, name, link.name, reason)
            key = (link.name, reason)
            if now - self._signing_said.get(key, -math.inf) >= 5.0:
                self._signing_said[key] = now
                self.statustext(M.MAV_SEVERITY_WARNING, f"Signing: {name} rejected, {reason}")
        st.rejected_ids.clear()

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.cfg.system_id) and target_component in (0, self.cfg.component_id)

    def handle(self, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        t = msg.get_type()
        link = ls.link
        if self.lockstep and self.ls.controller == (link.name, peer.addr):
            self.ls.controller_heard = time.monotonic()
        if t in SETPOINT_TYPES:
            self._on_setpoint(ls, msg, peer)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(ls, msg, peer)
        elif t == "SET_MODE":
            if msg.target_system == self.cfg.system_id:
                res = self.autopilot.request_mode(int(msg.custom_mode))
                if res.text:
                    self.statustext(M.MAV_SEVERITY_WARNING, res.text)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                for i in range(len(self.params)):
                    link.send(self._param_value(link, self.params.name_at(i)), to=peer)
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                name = self.params.name_at(msg.param_index) if msg.param_index >= 0 else msg.param_id
                if name is not None and self.params.index_of(name) is not None:
                    link.send(self._param_value(link, name), to=peer)
        elif t == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):
                self._on_param_set(msg)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(link.mav.timesync_encode(self.clock_ns(), msg.ts1), to=peer)
        elif t == "PING":
            if msg.target_system == 0:
                link.send(link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                               msg.get_srcComponent()), to=peer)
        elif t == "FILE_TRANSFER_PROTOCOL":
            if self._for_us(msg.target_system, msg.target_component):
                self._on_ftp(link, msg, peer)
        elif t == "MISSION_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                link.send(link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                        getattr(msg, "mission_type", 0)), to=peer)
        elif t in ("MISSION_COUNT", "MISSION_CLEAR_ALL"):
            # no missions: clearing the (empty) plan is accepted, an upload refused at once (not left to
            # time out), so MAVSDK's mission / mission_raw report an error instead of hanging
            if self._for_us(msg.target_system, msg.target_component):
                result = M.MAV_MISSION_ACCEPTED if t == "MISSION_CLEAR_ALL" or msg.count == 0 \
                    else M.MAV_MISSION_UNSUPPORTED
                link.send(link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                      getattr(msg, "mission_type", 0)), to=peer)

    def clock_ns(self) -> int:
        """Simulated time for TIMESYNC: the tick time in lockstep, the running clock in real time."""
        if self.lockstep:
            return self.time_us * 1000
        since_tick = min(max(time.monotonic() - self._tick_wall, 0.0) * self.cfg.speed, self.period_us / 1e6)
        return self.time_us * 1000 + int(since_tick * 1e9)

    def _param_value(self, link: Link, name: str) -> mavlink.MAVLink_message:
        p = self.params
        return link.mav.param_value_encode(name.encode(), p.encode_value(name), p.param_type(name), len(p),
                                           p.index_of(name))

    def _on_param_set(self, msg) -> None:
        name = msg.param_id
        if self.params.index_of(name) is None:
            self.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name}")
            return
        err = self.params.set(name, self.params.decode_value(name, msg.param_value, msg.param_type))
        if err:
            self.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET refused: {err}")
        else:
            log.info("param %s = %g", name, self.params.value(name))
        for ls in self.links:  # like PX4: the (new or unchanged) value goes to everyone
            ls.link.send(self._param_value(ls.link, name))

    def _on_ftp(self, link: Link, msg, peer: Peer) -> None:
        """MAVLink FTP is not offered: NAK every request (so MAVProxy falls back to PARAM at once);
        resetting or terminating sessions is acknowledged."""
        payload = bytes(msg.payload)
        seq, session, opcode, _size, _req, _burst, _pad, _off = struct.unpack("<HBBBBBBI", payload[:12])
        if opcode in (mavftp_op.OP_TerminateSession, mavftp_op.OP_ResetSessions):
            op = mavftp_op.FTP_OP((seq + 1) % 65536, session, mavftp_op.OP_Ack, 0, opcode, 0, 0, None)
        else:
            err = FTP_ERR_FILE_NOT_FOUND if opcode in (mavftp_op.OP_OpenFileRO, mavftp_op.OP_ListDirectory,
                                                       mavftp_op.OP_OpenFileWO, mavftp_op.OP_CalcFileCRC32,
                                                       mavftp_op.OP_RemoveFile) else FTP_ERR_FAIL
            op = mavftp_op.FTP_OP((seq + 1) % 65536, session, mavftp_op.OP_Nack, 1, opcode, 0, 0,
                                  bytearray([err]))
        data = bytes(op.pack())
        data = data + bytes(251 - len(data))
        link.send(link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                         list(data)), to=peer)

    def _on_command(self, ls: LinkState, msg, peer: Peer) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return  # commands for another target get no ACK
        link = ls.link
        cmd = int(msg.command)
        if msg.get_type() == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
            if msg.frame in GLOBAL_FRAMES:  # x, y are degE7; relative frames: z above home
                p[4], p[5] = p[4] * 1e-7, p[5] * 1e-7
                if msg.frame in RELATIVE_ALT_FRAMES:
                    p[6] = p[6] + self.home.alt_m
        send: tuple[int, ...] = ()
        text = None
        reboot = 0
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p[0]) and math.isfinite(p[1]) and \
                ls.streams.set_interval(int(p[0]), p[1], self.time_us)
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
            if not ok:
                text = f"SET_MESSAGE_INTERVAL: message {p[0]:g} is not a stream of this SITL"
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION or mid in BUILDERS:
                result, send = M.MAV_RESULT_ACCEPTED, (mid,)
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, send = M.MAV_RESULT_ACCEPTED, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            result, send = M.MAV_RESULT_ACCEPTED, (M.MAVLINK_MSG_ID_HOME_POSITION,)
        elif cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            what = int(p[0]) if math.isfinite(p[0]) else -1
            if what == 0:
                result = M.MAV_RESULT_ACCEPTED  # "do nothing for the autopilot"
            elif what not in (1, 2):
                result, text = M.MAV_RESULT_UNSUPPORTED, f"Reboot: param1 {p[0]:g} not supported (1 reboot, 2 shutdown)"
            elif self.autopilot.armed:
                result, text = M.MAV_RESULT_DENIED, "Reboot denied: vehicle armed, disarm first"
            else:
                result = M.MAV_RESULT_ACCEPTED
                reboot = what
        else:
            res = self.autopilot.handle_command(cmd, p)
            result, send, text = res.result, res.send, res.text
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
                  to=peer)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else 0
            link.send(link.mav.message_interval_encode(mid, ls.streams.interval_us(mid)), to=peer)
        self._snap = None
        for mid in send:
            m = self.build(link, mid)
            if m is not None:
                link.send(m, to=peer)
        if text:
            self.statustext(M.MAV_SEVERITY_WARNING, text)
        self._flush_autopilot()
        if reboot == 1:
            self.statustext(M.MAV_SEVERITY_INFO, "Rebooting: vehicle reset to its start")
            self.reboot()
            self.send_heartbeat()
        elif reboot == 2:
            self.statustext(M.MAV_SEVERITY_INFO, "Shutting down")
            log.info("shutdown commanded by %s:%d", *peer.addr)
            self.running = False

    def _on_setpoint(self, ls: LinkState, msg, peer: Peer) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        key = (ls.link.name, peer.addr)
        if self.lockstep:
            st = self.ls
            now = time.monotonic()
            if st.controller is not None and st.controller != key and now - st.controller_heard > \
                    self.cfg.lockstep.release_s:
                log.info("lockstep: controlling client %s released (silent)", st.controller)
                st.controller = None
            if st.controller is not None and st.controller != key:
                self._stale()
                return
            stamp = msg.time_usec if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" else msg.time_boot_ms
            in_us = msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
            current = self.time_us if in_us else self.time_us // 1000
            if 0 < stamp < current:
                self._stale()
                if st.controller == key:
                    self._repeat_burst(ls)
                return
        self.autopilot.now = self.time_s
        res = self.autopilot.handle_setpoint(msg)
        if res.ignored:
            return
        if res.error:
            self._rejected(res.error)
            return
        if self.lockstep:
            st = self.ls
            if st.controller is None:
                st.controller = key
                st.controller_heard = time.monotonic()
                log.info("lockstep: controlling client is %s on link %s", peer.addr, ls.link.name)
                for other in self.links:
                    other.bursts = other is ls
            self.advance()
            st.advances += 1
            self.send_due_streams(with_burst=True)
            st.keepalive_due = time.monotonic() + self.cfg.lockstep.keepalive_s

    def _repeat_burst(self, ls: LinkState) -> None:
        """The controlling client answered an older tick again: tick burst k was lost on its way (or the
        client repeats itself to find out). Send burst k again at once, instead of leaving the flight to
        the 1 s keep-alive; at most every :data:`REPEAT_BURST_MIN_S` of wall time."""
        now = time.monotonic()
        if now - self.ls.repeated_at >= REPEAT_BURST_MIN_S:
            self.ls.repeated_at = now
            self.ls.repeats += 1
            self.send_burst([ls])

    def _stale(self) -> None:
        self.ls.stale += 1
        self.params.set_internal("stale_setpoints", self.ls.stale)

    def _rejected(self, reason: str) -> None:
        now = time.monotonic()
        if now - self._reject_text_at >= REJECT_TEXT_INTERVAL_S:
            self._reject_text_at = now
            self.statustext(M.MAV_SEVERITY_WARNING,
                            f"Setpoint rejected ({self.autopilot.rejected} so far): {reason}")

    # --- main loops -----------------------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Serve until :attr:`running` is cleared (or *duration_s* of simulated time has passed)."""
        try:
            if self.lockstep:
                self.run_lockstep(duration_s)
            else:
                self.run_realtime(duration_s)
        finally:
            self.close()

    def run_realtime(self, duration_s: float | None = None) -> None:
        """Tick k at ``start + k T / speed``; between ticks the loop sleeps in ``select`` until the next
        tick is due or a datagram arrives (microsecond timeouts: no spinning, no busy loop)."""
        period_wall = self.period_us / 1e6 / self.cfg.speed
        self.send_heartbeat()
        end_us = None if duration_s is None else int(round(duration_s * 1e6))
        # tick 0 before the schedule is anchored: the first call of the compiled paths may compile or load
        # them (tens of ms), which would otherwise count as lateness and be caught up in a burst
        self.advance()
        self.send_due_streams()
        _freeze_gc()
        _realtime_priority(self.cfg.rt_priority)  # after the first tick: compiling stays ordinary
        start = time.monotonic() - period_wall
        self._wall_start = self._tick_wall = start
        k = 1
        while self.running and (end_us is None or self.time_us < end_us):
            due = start + k * period_wall
            now = time.monotonic()
            if now >= due:
                late = now - due
                if late > MAX_LAG_S:
                    self.pacing.overruns += 1
                    log.warning("real-time loop %.2f s behind schedule: re-anchoring (overrun %d)", late,
                                self.pacing.overruns)
                    start = now - k * period_wall
                    late = 0.0
                self.pacing.record(late)
                self.advance()
                self._tick_wall = time.monotonic()
                self.send_due_streams()
                k += 1
                if self._tick_wall >= start + k * period_wall:
                    self.poll(0.0)  # behind: serve the sockets between back-to-back ticks
                continue
            self.poll(min(due - now, 0.1))

    def run_lockstep(self, duration_s: float | None = None) -> None:
        st = self.ls
        end_us = None if duration_s is None else int(round(duration_s * 1e6))
        _freeze_gc()
        _realtime_priority(self.cfg.rt_priority)
        self.send_heartbeat()
        self.send_due_streams(with_burst=True)
        st.keepalive_due = time.monotonic() + self.cfg.lockstep.keepalive_s
        while self.running:
            if end_us is not None and self.time_us >= end_us:
                break
            now = time.monotonic()
            if now >= st.keepalive_due:
                self.send_heartbeat()
                self.send_burst()
                st.keepalive_due = now + self.cfg.lockstep.keepalive_s
                if st.controller is not None and now - st.controller_heard > self.cfg.lockstep.release_s:
                    log.info("lockstep: controlling client %s released (silent)", st.controller)
                    st.controller = None
                    for ls in self.links:
                        ls.bursts = True
            elif now - self._hb_wall >= self.cfg.lockstep.keepalive_s:
                self.send_heartbeat()  # a slow client (e.g. 20 Hz setpoints) must not lose the vehicle
            self.poll(min(st.keepalive_due - now, self._hb_wall + self.cfg.lockstep.keepalive_s - now, 0.2))

    def summary(self) -> str:
        rx = sum(s.link.stats.rx_messages for s in self.links)
        tx = sum(s.link.stats.tx_messages for s in self.links)
        bad = sum(s.link.stats.bad_frames for s in self.links)
        wall = time.monotonic() - self._wall_start
        text = (f"sim {self.time_s:.3f} s in {wall:.3f} s wall; rx {rx} tx {tx} bad frames {bad}; "
                f"rejected setpoints {self.autopilot.rejected}")
        if self.lockstep:
            text += f"; lockstep advances {self.ls.advances} stale {self.ls.stale} repeated bursts {self.ls.repeats}"
        else:
            pc = self.pacing
            text += (f"; pacing late mean {pc.late_mean_s * 1e3:.3f} ms p99 {pc.late_p99_s * 1e3:.3f} ms "
                     f"max {pc.late_max_s * 1e3:.3f} ms overruns {pc.overruns}")
        return text

