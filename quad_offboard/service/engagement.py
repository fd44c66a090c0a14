"""The engagement procedure of a flight, around the control loop: find the autopilot and its
telemetry, hand over (PX4: stream, OFFBOARD, arm; from the ground a climb to the start point on
position setpoints; ArduPilot from the ground: the GUIDED take-off, then GUIDED_NOGPS), and hand back
(hold or land, confirmed in the heartbeat; after a land, touchdown and disarm). The MAVLink commands
themselves are :mod:`quad_offboard.service.handshake`'s; this module sequences them with the loop's
phases."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.service import handshake
from quad_offboard.service.loop import ControlLoop
from quad_offboard.service.result import (
    EXIT_CONFIG,
    EXIT_FAILSAFE,
    EXIT_HANDSHAKE,
    EXIT_LINK_LOST,
    EXIT_TAKEOVER,
    FlightAbort,
)
from quad_offboard.service.scenario_check import check_sitl_scenario
from quad_offboard.service.state import FlightState
from quad_offboard.service.supervisor import check_state

log = logging.getLogger("quad_offboard.service")


class Engagement:
    """Connects, hands over and hands back one flight (*flight*'s phases drive *loop* meanwhile)."""

    def __init__(self, flight: FlightState, loop: ControlLoop, cfg, url: str, scenario, lockstep: bool,
                 conn, session, telemetry) -> None:
        self.flight = flight
        self.loop = loop
        self.cfg = cfg
        self.url = url
        self.scenario = scenario
        self.lockstep = lockstep
        self.conn = conn
        self.session = session
        self.telemetry = telemetry
        self.state_source = "split"  # or "odometry": where the state comes from
        self._switched_off: list[int] = []  # streams switched off by request_streams, restored at the end

    # --- connect --------------------------------------------------------------------------------

    async def discover(self) -> None:
        """Discover the autopilot (its flavour), check the SITL's scenario, ask for the telemetry
        streams, wait for a complete state and check the start against the safety limits."""
        cfg, flight = self.cfg, self.flight
        try:
            info = await self.session.wait_autopilot(timeout=cfg.connect_timeout_s)
        except TimeoutError as exc:
            sig = self.conn.signing
            if sig is not None and sig.rejected:
                why = ", ".join(f"{n} {reason}" for reason, n in sig.rejected.most_common())
                raise FlightAbort(EXIT_LINK_LOST, f"no signed autopilot heartbeat on {self.url} within "
                                  f"{cfg.connect_timeout_s:g} s: frames were rejected by signing ({why}); the "
                                  "autopilot must sign with the same key (quad-sitl --signing-key FILE), or "
                                  "fly without --require-signing") from exc
            raise FlightAbort(EXIT_LINK_LOST, f"no autopilot heartbeat (component 1) on {self.url} "
                              f"within {cfg.connect_timeout_s:g} s: is the autopilot or `quad-sitl` running, "
                              "and is the URL/port right?") from exc
        detected = info.flavour if info.flavour in ("px4", "ardupilot") else "px4"
        flight.flavour = detected if cfg.autopilot == "auto" else cfg.autopilot  # type: ignore[assignment]
        if cfg.autopilot != "auto" and cfg.autopilot != info.flavour:
            flight.note(logging.WARNING, "--autopilot %s, but the heartbeat says %s", cfg.autopilot,
                        info.flavour)
        if flight.flavour == "ardupilot" and cfg.output == "thrust-torque":
            raise FlightAbort(EXIT_HANDSHAKE, "ArduPilot takes no thrust+torque setpoint over MAVLink: use "
                              "--output rates (SET_ATTITUDE_TARGET in GUIDED_NOGPS)")
        flight.note(logging.INFO, "autopilot %d/%d (%s) on %s", info.system, info.component, flight.flavour,
                    self.url)
        mismatch = await check_sitl_scenario(self.session, self.scenario)
        if mismatch is not None:
            raise FlightAbort(EXIT_CONFIG, mismatch)
        self._refuse_two_autopilots(info)
        await self.request_streams()
        deadline = asyncio.get_running_loop().time() + cfg.connect_timeout_s
        while self.telemetry.sample() is None or self.telemetry.x_p is None:
            self._refuse_two_autopilots(info)  # the one taken may be the other (it sends no state then)
            if asyncio.get_running_loop().time() > deadline:
                raise FlightAbort(EXIT_LINK_LOST, "the autopilot sends no LOCAL_POSITION_NED/ODOMETRY + "
                                  "ATTITUDE: a local position estimate is needed to fly offboard")
            await asyncio.sleep(0.02)
        start = np.concatenate([flight.takeoff_target, np.zeros(9)])
        bad = check_state(start, self.loop.origin, cfg.safety, in_scenario=True)
        if bad is not None and bad.kind in ("geofence", "altitude"):
            raise FlightAbort(EXIT_CONFIG, f"the scenario starts outside the safety limits ({bad.cause}): "
                              "widen the geofence/altitude window in the --config file")
        self._refuse_two_autopilots(info)

    def _refuse_two_autopilots(self, info) -> None:
        """Which of two autopilots on one link to command is the user's choice (--target-system), not
        the link's: the heartbeats of every other autopilot heard so far (through the session, or dropped
        by the link for their address) refuse the flight."""
        others = self.session.other_autopilots_heard()
        if others and self.cfg.target_system is None:
            heard = ", ".join(f"{s}/{c} ({f})" for (s, c), f in sorted(others.items()))
            raise FlightAbort(EXIT_CONFIG, f"more than one autopilot answers on {self.url}: "
                              f"{info.system}/{info.component} ({info.flavour}) and {heard}; choose the one to "
                              "fly with --target-system SYSID")

    async def _set_interval(self, msg_id: int, hz: float, warn: bool = True) -> bool:
        """SET_MESSAGE_INTERVAL; True if accepted (a refusal or a missing ACK is noted when *warn*)."""
        try:
            res = await self.session.set_message_interval(msg_id, hz)
        except TimeoutError:
            if warn:
                self.flight.note(logging.WARNING, "SET_MESSAGE_INTERVAL %d: no ACK", msg_id)
            return False
        if res != mavlink.MAV_RESULT_ACCEPTED and warn:
            self.flight.note(logging.WARNING, "SET_MESSAGE_INTERVAL %d at %g Hz: %s", msg_id, hz,
                             handshake.result_name(res))
        return res == mavlink.MAV_RESULT_ACCEPTED

    async def request_streams(self) -> None:
        """Ask for the state at ``telemetry_hz`` in as few messages per tick as the autopilot allows.

        ODOMETRY carries position, attitude, velocity and rates in one message: one frame to decode per
        tick instead of two (real time) or four (the lockstep tick burst, which leaves out what the client
        switched off, docs/lockstep.md). ArduPilot streams no ODOMETRY: LOCAL_POSITION_NED + ATTITUDE."""
        cfg = self.cfg
        source = cfg.telemetry_source
        if source == "auto":
            source = "odometry" if self.flight.flavour == "px4" else "split"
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
                self.flight.note(logging.INFO, "ODOMETRY at %g Hz not accepted: state from LOCAL_POSITION_NED + "
                                 "ATTITUDE", cfg.telemetry_hz)
        if self.state_source == "split":
            for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
                await self._set_interval(msg_id, cfg.telemetry_hz)
        await self._set_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)
        log.info("state from %s at %g Hz", "ODOMETRY" if self.state_source == "odometry"
                 else "LOCAL_POSITION_NED + ATTITUDE", cfg.telemetry_hz)

    def restore_streams(self) -> None:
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

    # --- hand over ------------------------------------------------------------------------------

    def _abort_on(self, exc: BaseException) -> FlightAbort:
        if isinstance(exc, handshake.HandshakeError):
            return FlightAbort(EXIT_HANDSHAKE, f"handshake failed: {exc}")
        return FlightAbort(EXIT_LINK_LOST, f"handshake failed: the autopilot did not answer "
                           f"({exc or 'no COMMAND_ACK'})")

    async def engage(self) -> None:
        """Stream, switch to OFFBOARD/GUIDED_NOGPS and arm (confirmed in the heartbeat), from the ground
        with the climb to the start point first; ArduPilot on the ground: :meth:`guided_takeoff`. Ends
        in the ``control`` phase unless a stop came first."""
        flight, cfg = self.flight, self.cfg
        takeoff = flight.phase == "takeoff"
        if takeoff and flight.flavour == "ardupilot":
            await self.guided_takeoff()
            return
        stream_ticks = int(math.ceil(cfg.prearm_stream_s * cfg.rate_hz))
        flight.note(logging.INFO, "streaming %s setpoints for %.1f s before %s",
                    "position" if takeoff else "safe", cfg.prearm_stream_s,
                    handshake.offboard_mode(flight.flavour).name)
        await self.loop.wait_ticks(stream_ticks, timeout=max(5.0, 3 * cfg.prearm_stream_s))
        if flight.stopping:
            return
        if self.lockstep:
            period_s = self.loop.period_s
            want = round(period_s * 1e6)
            seen_us = self.loop.tick_period_us
            if seen_us is not None and abs(seen_us - want) > 1:
                seen = seen_us / 1e6
                raise FlightAbort(EXIT_CONFIG, f"the SITL's lockstep period is {seen:g} s but --rate is "
                                  f"{cfg.rate_hz:g} Hz (period {period_s:g} s): start quad-sitl "
                                  f"with --lockstep-period {period_s:g} or fly with --rate {1 / seen:g}")
            flight.phase = "paused"  # vehicle time stands still while the commands go
        try:
            await flight.until_stop(handshake.engage(self.session, flight.flavour, cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            flight.phase = "stream"
            raise self._abort_on(exc) from exc
        except TimeoutError as exc:
            raise self._abort_on(exc) from exc
        if flight.stopping:
            return
        flight.engaged = True
        flight.note(logging.INFO, "armed and in %s (heartbeat)", handshake.offboard_mode(flight.flavour).name)
        if takeoff:
            flight.phase = "takeoff"
            await flight.until_stop(self.climb())
        if not flight.stopping:
            flight.phase = "control"

    async def guided_takeoff(self) -> None:
        """ArduCopter from the ground: GUIDED, arm, MAV_CMD_NAV_TAKEOFF to the start point's altitude, the
        autopilot's climb, a position target to the start point in GUIDED, then GUIDED_NOGPS for the loop.

        No attitude target may go while GUIDED flies the take-off (it would replace it), so in real time
        nothing is sent during the climb; in lockstep each tick of the bundled SITL is answered with the
        start point as a position target (what the take-off flies). Leaving GUIDED or disarming meanwhile
        is a takeover (exit 6), as in the loop."""
        flight, cfg, lockstep = self.flight, self.cfg, self.lockstep
        alt = float(-flight.takeoff_target[2])
        flight.note(logging.INFO, "taking off in GUIDED to %.2f m (MAV_CMD_NAV_TAKEOFF), then GUIDED_NOGPS", alt)
        flight.phase = "paused" if lockstep else "idle"
        try:
            await flight.until_stop(handshake.guided_takeoff(self.session, alt, cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            flight.phase = "stream" if lockstep else "idle"
            raise self._abort_on(exc) from exc
        except TimeoutError as exc:
            raise self._abort_on(exc) from exc
        if flight.stopping:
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
                if flight.phase == "idle" and x is not None and \
                        abs(x[2] - flight.takeoff_target[2]) < cfg.takeoff.tolerance_m:
                    flight.phase = "hold-position"

        flight.phase = "hold-position" if lockstep else "idle"
        watch = asyncio.ensure_future(climb())
        reach = asyncio.ensure_future(flight.until_stop(self.climb()))
        try:
            await asyncio.wait({watch, reach}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (watch, reach):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        if flight.stopping:
            return
        if lockstep:
            flight.phase = "paused"  # vehicle time stands still while the mode changes
        try:
            await flight.until_stop(handshake.set_mode(self.session, handshake.offboard_mode("ardupilot"),
                                                       "ardupilot", cfg.confirm_timeout_s))
        except handshake.HandshakeError as exc:
            raise self._abort_on(exc) from exc
        if flight.stopping:
            return
        flight.engaged = True
        flight.note(logging.INFO, "armed and in GUIDED_NOGPS (heartbeat)")
        flight.phase = "control"

    async def climb(self) -> None:
        """Until the vehicle has settled at the take-off target for 1 s (FlightAbort after the timeout)."""
        cfg = self.cfg.takeoff
        deadline = asyncio.get_running_loop().time() + cfg.timeout_s
        settled_since = None
        while True:
            await asyncio.sleep(0.05)
            x = self.telemetry.x_p
            now = asyncio.get_running_loop().time()
            near = x is not None and np.linalg.norm(x[0:3] - self.flight.takeoff_target) < cfg.tolerance_m \
                and np.linalg.norm(x[6:9]) < cfg.settle_speed_m_s
            settled_since = (settled_since or now) if near else None
            if settled_since is not None and now - settled_since > 1.0:
                self.flight.note(logging.INFO, "at the scenario's start point: take-off done")
                return
            if now > deadline:
                raise FlightAbort(EXIT_FAILSAFE, "take-off did not reach the scenario's start point within "
                                  f"{cfg.timeout_s:g} s")

    # --- hand back ------------------------------------------------------------------------------

    async def hand_back(self, action: handshake.HandBack) -> bool | None:
        """Hold or land, confirmed in the heartbeat (safe setpoints stream meanwhile). None: nothing to
        hand back (no autopilot found, or it is neither armed nor in the offboard mode)."""
        flight = self.flight
        if flight.phase in ("control", "takeoff", "paused"):
            flight.phase = "stream"
        hb = self.session.heartbeat
        offboard = handshake.in_mode(hb, handshake.offboard_mode(flight.flavour), flight.flavour)
        if self.session.target is None or (not hb.armed and not offboard):
            return None
        ok = await handshake.hand_back(self.session, flight.flavour, action, self.confirm_timeout())
        if ok:
            flight.note(logging.INFO, "handed back: %s confirmed in the heartbeat", action)
        else:
            flight.note(logging.ERROR, "hand-back (%s) NOT confirmed by the autopilot", action)
        if not self.lockstep:
            flight.phase = "idle"  # in lockstep the loop keeps ticking so the autopilot's own mode flies
        return ok

    def confirm_timeout(self) -> float:
        """confirm_timeout_s, in lockstep stretched by how much slower than real time the flight ran: the
        autopilot's heartbeat runs on simulated time, and a lossy lockstep link (every loss costs a resend)
        can run it at a fraction of real time. At most 10 times longer."""
        base = self.cfg.confirm_timeout_s
        speed = self.loop.realtime_factor() if self.lockstep else None
        if speed is None or speed <= 0:
            return base
        return base * min(max(1.0 / speed, 1.0), 10.0)

    async def land_and_disarm(self) -> None:
        """After a confirmed land: wait for touchdown, then disarm (unless the autopilot did)."""
        deadline = asyncio.get_running_loop().time() + self.cfg.land_timeout_s
        while self.session.heartbeat.armed:
            if getattr(self.telemetry, "landed_state", "undefined") == "on_ground":
                with contextlib.suppress(handshake.HandshakeError, TimeoutError):
                    await handshake.arm(self.session, False, confirm_timeout=self.cfg.confirm_timeout_s)
                break
            if asyncio.get_running_loop().time() > deadline:
                self.flight.note(logging.WARNING, "not landed within %g s; left armed in LAND",
                                 self.cfg.land_timeout_s)
                return
            await asyncio.sleep(0.05)
        self.flight.note(logging.INFO, "landed and disarmed")
