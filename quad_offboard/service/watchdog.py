"""The flight's watch on the autopilot, independent of the control loop: the telemetry timeout and a
lost link (checked every 10 ms of wall time, so a dead or frozen autopilot is detected even while the
loop waits for a tick), and a takeover (the autopilot leaving the offboard mode or disarming while the
app flies, seen in its HEARTBEAT)."""

from __future__ import annotations

import asyncio
import logging
import math

from quad_offboard.service import handshake
from quad_offboard.service.result import EXIT_FAILSAFE, EXIT_TAKEOVER
from quad_offboard.service.state import FlightState
from quad_offboard.service.supervisor import SafetyConfig, Trigger, check_telemetry

POSITION_SOURCES = ("LOCAL_POSITION_NED", "ODOMETRY")
ATTITUDE_SOURCES = ("ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY")
#: wall seconds between two checks
CHECK_PERIOD_S = 0.01


class Watchdog:
    """Watches *telemetry* and *session* of one flight and stops *flight* (:meth:`FlightState.request_stop`)
    when the autopilot goes silent or takes the vehicle back."""

    def __init__(self, flight: FlightState, safety: SafetyConfig, lockstep: bool, session, telemetry) -> None:
        self.flight = flight
        self.safety = safety
        self.lockstep = lockstep
        self.session = session
        self.telemetry = telemetry

    async def run(self) -> None:
        """Telemetry timeout and link loss, while the vehicle flies on our setpoints.

        In lockstep the telemetry timeout counts simulated time: a SITL starved of CPU only
        runs slower, and time there moves only when the loop answers, so a wall-clock timeout would
        fail safe on a healthy flight; a dead SITL is caught by ``lockstep_link_timeout_s`` of wall
        time without any message instead."""
        safety, flight = self.safety, self.flight
        while True:
            await asyncio.sleep(CHECK_PERIOD_S)
            if flight.phase not in ("control", "takeoff") or flight.stop_reason is not None:
                continue
            if self.lockstep:
                # in lockstep the SITL only speaks when ticked: silence counts from when this phase
                # started ticking, not across the app's own set-up before it (controller design, cache
                # load), which would otherwise read as a dead SITL the moment the phase begins
                since_phase = asyncio.get_running_loop().time() - flight.phase_since
                silent = min(self.link_silence_s(), since_phase)
                trig = check_telemetry(self.source_ages(simulated=True), safety)
                if trig is None and silent > safety.lockstep_link_timeout_s:
                    trig = Trigger("telemetry", f"telemetry timeout: nothing from the autopilot for {silent:.3f} s "
                                   f"of wall time in lockstep (limit {safety.lockstep_link_timeout_s:g} s)",
                                   safety.on_telemetry_loss)
            else:
                trig = check_telemetry(self.source_ages(), safety)
            if trig is not None:  # link lost (exit 4) or not is decided by whether the hand-back gets through
                flight.request_stop(trig, EXIT_FAILSAFE)

    def link_silence_s(self) -> float:
        """Wall seconds since the last message of the autopilot (telemetry or heartbeat)."""
        ages = self.telemetry.ages()
        newest = min((a.local_s for a in ages.values()), default=math.inf)
        return min(newest, self.session.heartbeat_age())

    def link_alive(self) -> bool:
        """Any message from the autopilot in the last telemetry timeout (lockstep: link timeout)."""
        limit = self.safety.lockstep_link_timeout_s if self.lockstep else self.safety.telemetry_timeout_s
        return self.link_silence_s() <= limit

    def source_ages(self, simulated: bool = False) -> dict[str, float]:
        """Age of the freshest position source and the freshest attitude source: local s, or with
        *simulated* vehicle s (against the newest vehicle time stamp received)."""
        ages = self.telemetry.ages()
        since_phase = asyncio.get_running_loop().time() - self.flight.phase_since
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

    def on_message(self, msg) -> None:
        """Session listener: a HEARTBEAT out of the offboard mode (or disarmed) while we fly is a takeover."""
        flight = self.flight
        if msg.get_type() == "HEARTBEAT" and flight.engaged and flight.stop_reason is None and \
                flight.phase in ("control", "takeoff", "hold-position"):
            hb = self.session.heartbeat  # the session has taken this heartbeat in already
            mode = handshake.offboard_mode(flight.flavour)
            if not hb.armed or not handshake.in_mode(hb, mode, flight.flavour):
                self._taken_over(hb, mode.name)

    def _taken_over(self, hb, offboard_name: str) -> None:
        """The autopilot left OFFBOARD / GUIDED_NOGPS or disarmed while we were flying: someone else (a
        pilot's switch, a ground station, the autopilot's own failsafe) has the vehicle. Adaptation is
        frozen at once (the controller is not stepped again), nothing is commanded, nothing re-engages.
        In lockstep the safe setpoint still answers each tick (the SITL's clock needs an answer; an
        autopilot ignores offboard setpoints outside the offboard mode)."""
        flight = self.flight
        now = hb.mode if hb.armed else f"{hb.mode}, disarmed"
        flight.request_stop(Trigger("takeover", f"the autopilot left {offboard_name} (now {now}): the pilot, a "
                                    "ground station or the autopilot's own failsafe has the vehicle", "release"),
                            EXIT_TAKEOVER)
        flight.phase = "stream" if self.lockstep else "idle"  # not even the safe setpoint in real time
        flight.note(logging.WARNING, "adaptation frozen, not commanding, not re-engaging")
