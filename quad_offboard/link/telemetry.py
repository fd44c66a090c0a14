"""``TelemetryState``: the paper's state vector x_p assembled from MAVLink telemetry.

x_p = [x y z phi theta psi xd yd zd phid thetad psid] (``quad_offboard.vehicle.STATE_NAMES``):
position and NED velocity from LOCAL_POSITION_NED or ODOMETRY, ZYX Euler angles from ATTITUDE,
ATTITUDE_QUATERNION or ODOMETRY. Telemetry carries body rates p, q, r; the Euler-angle rates of
x_p are those of ``quad_offboard.vehicle.body_rates_to_euler_rates`` (computed on floats, bit for bit
the same: :mod:`quad_offboard.link.samples`). Every source's age is kept in local monotonic time and in
the vehicle's time_boot_ms.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter, deque

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.connection import MavlinkConnection, Message
from quad_offboard.link.plausibility import absurd_reason, in_range
from quad_offboard.link.samples import (
    SourceAge,
    TelemetrySample,
    _Attitude,
    _Position,
    body_to_ned,
    euler_from_quaternion,
    euler_rates,
)
from quad_offboard.link.session import AutopilotSession

log = logging.getLogger(__name__)

POSITION_SOURCES = ("LOCAL_POSITION_NED", "ODOMETRY")
ATTITUDE_SOURCES = ("ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY")
#: ODOMETRY frames PX4 documents: pose in LOCAL_NED (or LOCAL_FRD), twist in BODY_FRD (or LOCAL_NED).
ODOMETRY_POSE_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD)
ODOMETRY_TWIST_FRAMES = (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED)
LANDED_STATES = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}


#: how far (ms) a state message may lag the newest stamp of any state message (an estimator's position
#: output trails its attitude by a filter period or two; anything older is a replay or a stale queue)
STALE_MS = 100
#: silence of the state stream (s) after which a vehicle clock that went back is taken for a reboot
REBOOT_SILENCE_S = 0.5
#: the messages that carry the state (each is taken only if newer than the state it would replace)
STATE_TYPES = frozenset({"LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY"})


class TelemetryState:
    """Listens to the target's messages and keeps x_p, source ages and the landed state."""

    def __init__(self, source: AutopilotSession | MavlinkConnection,
                 source_id: tuple[int, int] | None = None) -> None:
        if isinstance(source, AutopilotSession):
            self._remove = source.add_listener(self.handle)
        else:
            def filtered(msg: Message) -> None:
                if source_id is None or (msg.get_srcSystem(), msg.get_srcComponent()) == tuple(source_id):
                    self.handle(msg)

            self._remove = source.add_listener(filtered)
        self._position: _Position | None = None
        self._attitude: _Attitude | None = None
        self._stamps: dict[str, tuple[int, float]] = {}
        self.vehicle_time_ms: int | None = None
        #: time_usec of the last ODOMETRY taken (lockstep answers carry it), -1 before
        self.odometry_usec = -1
        self._state_local: float | None = None  # local time of the last state message taken
        #: (stamp, local time) of state messages refused while the vehicle clock was provisional
        self._clock_candidates: deque[tuple[int, float]] = deque(maxlen=16)
        #: the vehicle clock rests on one message so far (see _out_of_order)
        self._provisional = False
        self.landed_state = "undefined"
        self.counts: Counter = Counter()
        self.rejected: Counter = Counter()
        #: state messages dropped for arriving after a newer one of their type (reordered, duplicated)
        self.out_of_order = 0
        #: state messages dropped for a time stamp far ahead of the vehicle's clock
        self.implausible = 0
        self._warned: set = set()
        self.last_tick: TelemetrySample | None = None
        self.ticks = 0
        #: (after_ms, future, deadline in loop time or None, timeout) of each next_tick() waiting
        self._tick_waiters: list[tuple[int | None, asyncio.Future, float | None, float | None]] = []
        #: the one timer that fails the waiters whose deadline has come (see _arm_timer)
        self._timer: asyncio.TimerHandle | None = None
        self._timer_loop: asyncio.AbstractEventLoop | None = None
        #: sample() of the current position/attitude, built once per update (the loop asks several times)
        self._sample: TelemetrySample | None = None

    def close(self) -> None:
        """Stop listening."""
        self._remove()

    # -------------------------------------------------------------- intake
    def handle(self, msg: Message, now: float | None = None) -> None:
        """Take one message (called by the session for every message of the target)."""
        mtype = msg.get_type()
        now = time.monotonic() if now is None else now
        if mtype in STATE_TYPES and (self._absurd(mtype, msg) or self._out_of_order(mtype, msg, now)):
            return
        if mtype == "ODOMETRY":  # first: the lockstep SITL's and PX4's state message
            if not self._take_odometry(msg, now):
                return
            self.odometry_usec = int(msg.time_usec)
            tb = int(msg.time_usec // 1000)
        elif mtype == "LOCAL_POSITION_NED":
            tb = int(msg.time_boot_ms)
            self._position = _Position(tb, now, mtype, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif mtype == "ATTITUDE":
            tb = int(msg.time_boot_ms)
            self._attitude = _Attitude(tb, now, mtype, (msg.roll, msg.pitch, msg.yaw),
                                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif mtype == "ATTITUDE_QUATERNION":
            tb = int(msg.time_boot_ms)
            self._attitude = _Attitude(tb, now, mtype, euler_from_quaternion(msg.q1, msg.q2, msg.q3, msg.q4),
                                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = LANDED_STATES.get(msg.landed_state, "undefined")
            self.counts[mtype] += 1
            self._stamps[mtype] = (self.vehicle_time_ms or 0, now)
            return
        else:
            return
        self._sample = None
        self.counts[mtype] += 1
        self._stamps[mtype] = (tb, now)
        if self.vehicle_time_ms is not None and tb < self.vehicle_time_ms - 1000:
            log.warning("vehicle time went back from %d to %d ms: autopilot rebooted?",
                        self.vehicle_time_ms, tb)
            self.vehicle_time_ms = tb
            self.last_tick = None
        self.vehicle_time_ms = tb if self.vehicle_time_ms is None else max(self.vehicle_time_ms, tb)
        self._check_tick(now)

    def _absurd(self, mtype: str, msg: Message) -> bool:
        """A state message with a non-finite or impossible value (link/plausibility.py): dropped and
        counted in ``rejected`` under its reason, so one bad datagram costs one sample, not the flight
        (a stream of them starves the state: the telemetry watchdog then fails safe)."""
        if in_range(mtype, msg):
            return False
        reason = absurd_reason(mtype, msg)
        if reason is None:
            return False
        self.rejected[reason] += 1
        return True

    def _out_of_order(self, mtype: str, msg: Message, now: float) -> bool:
        """A state message not newer than the state it would replace (the position for
        LOCAL_POSITION_NED, the attitude for ATTITUDE*, both for ODOMETRY, whatever message brought
        that state): a reordered, duplicated or replayed datagram. Dropped, so the newest state is
        never replaced by an older one, and counted in ``out_of_order``.

        A jump back of more than a second is an autopilot reboot only after the state has been silent
        for half a second (a rebooting autopilot sends nothing for seconds; an old stamp in the middle
        of a live stream is a replay). A jump *forward* of the vehicle clock by far more than the local
        time since the last state message (20 times it, plus a second: a lockstep SITL runs faster than
        real time) is no autopilot's clock: dropped and counted in ``implausible`` (a corrupted or
        forged stamp would otherwise end a lockstep scenario at once, its time being the vehicle's)."""
        tb = int(msg.time_usec // 1000) if mtype == "ODOMETRY" else int(msg.time_boot_ms)
        if self.vehicle_time_ms is None:
            self._provisional = True  # one message is no clock yet: a second one confirms it
        elif self._provisional:
            if not self._rejected_stamp(mtype, tb, now):
                self._provisional = False
                return False
            if abs(tb - self.vehicle_time_ms) > 1000 and self._confirmed_by_candidate(tb, now):
                # the first stamp was forged or corrupted, and the stream disagrees with it: start again
                log.warning("the vehicle clock from the first state message (%d ms) is contradicted by the "
                            "stream (%d ms): discarded", self.vehicle_time_ms, tb)
                self._position = self._attitude = self._sample = self.last_tick = None
                self._stamps.clear()
                self.vehicle_time_ms = None
                self._provisional = False
                self._state_local = now
                return False
            return True
        return self._rejected_stamp(mtype, tb, now)

    def _confirmed_by_candidate(self, tb: int, now: float) -> bool:
        """Is stamp *tb* the continuation of a stamp seen shortly before (same or later, no further ahead
        than the local time between them allows)? Otherwise it becomes a candidate itself."""
        confirmed = any(0 <= tb - c_tb <= 1000.0 + 20e3 * max(now - c_now, 0.0)
                        for c_tb, c_now in self._clock_candidates)
        self._clock_candidates.append((tb, now))
        return confirmed

    def _rejected_stamp(self, mtype: str, tb: int, now: float) -> bool:
        # the state the message would replace: the position, the attitude or both (ODOMETRY); held
        # as a pair (one of them twice when one is meant or only one exists), no list per message
        if mtype == "LOCAL_POSITION_NED":
            a = b = self._position
        elif mtype == "ODOMETRY":
            a, b = self._position, self._attitude
            if a is None:
                a = b
            elif b is None:
                b = a
        else:
            a = b = self._attitude
        if a is not None:
            # older than the newest state it would replace, or nothing newer than any of it (ODOMETRY
            # with the stamp of an ATTITUDE_QUATERNION of the same tick still brings a new position)
            newest = max(a.time_boot_ms, b.time_boot_ms)
            oldest = min(a.time_boot_ms, b.time_boot_ms)
            silent = now - max(a.time_local, b.time_local)
            if (tb < newest or tb <= oldest) and (newest - tb <= 1000 or silent < REBOOT_SILENCE_S):
                self.out_of_order += 1
                return True
        vt = self.vehicle_time_ms
        if vt is not None and tb < vt - STALE_MS and \
                (self._state_local is None or now - self._state_local < REBOOT_SILENCE_S):
            self.out_of_order += 1  # far behind the vehicle clock in a live stream: a replay or a stale queue
            return True
        if vt is not None and self._state_local is not None and \
                tb - vt > 1000.0 + 20e3 * max(now - self._state_local, 0.0):
            self.implausible += 1
            return True
        self._state_local = now
        return False

    def _take_odometry(self, msg: Message, now: float) -> bool:
        frames = (int(msg.frame_id), int(msg.child_frame_id))
        if frames[0] not in ODOMETRY_POSE_FRAMES or frames[1] not in ODOMETRY_TWIST_FRAMES:
            self.rejected[frames] += 1
            if frames not in self._warned:
                self._warned.add(frames)
                log.warning("ODOMETRY with frame_id %d / child_frame_id %d ignored: expected pose in "
                            "MAV_FRAME_LOCAL_NED and twist in MAV_FRAME_BODY_FRD or LOCAL_NED", *frames)
            return False
        tb = int(msg.time_usec // 1000)
        qw, qx, qy, qz = msg.q
        euler = euler_from_quaternion(qw, qx, qy, qz)
        vel = (msg.vx, msg.vy, msg.vz)
        if frames[1] == mavlink.MAV_FRAME_BODY_FRD:
            vel = body_to_ned(*euler, vel)  # eq. 1: body -> inertial
        self._position = _Position(tb, now, "ODOMETRY", (msg.x, msg.y, msg.z), vel, int(msg.reset_counter))
        self._attitude = _Attitude(tb, now, "ODOMETRY", euler, (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        return True

    def _check_tick(self, now: float) -> None:
        pos, att = self._position, self._attitude
        if pos is None or att is None or pos.time_boot_ms != att.time_boot_ms:
            return
        if self.last_tick is not None and pos.time_boot_ms <= self.last_tick.time_boot_ms:
            return
        sample = self.sample()
        assert sample is not None
        self.last_tick = sample
        self.ticks += 1
        for after, fut, _, _ in list(self._tick_waiters):
            if not fut.done() and (after is None or sample.time_boot_ms > after):
                fut.set_result(sample)

    # ------------------------------------------------------------- queries
    def sample(self) -> TelemetrySample | None:
        """The newest estimate, or None until both a position and an attitude have arrived."""
        if self._sample is not None:
            return self._sample
        pos, att = self._position, self._attitude
        if pos is None or att is None:
            return None
        phi, theta, psi = att.euler
        p, q, r = att.body_rates
        # one array from floats (not four arrays and a concatenation): the same values in the same places
        x_p = np.array((*pos.pos, phi, theta, psi, *pos.vel, *euler_rates(phi, theta, p, q, r)), float)
        x_p.setflags(write=False)  # shared by every caller until the next message
        self._sample = TelemetrySample(x_p, np.array(att.body_rates, float), max(pos.time_boot_ms, att.time_boot_ms),
                                       pos.time_boot_ms, att.time_boot_ms, max(pos.time_local, att.time_local),
                                       pos.reset_counter)
        return self._sample

    @property
    def x_p(self) -> np.ndarray | None:
        s = self.sample()
        return None if s is None else s.x_p

    @property
    def position_source(self) -> str | None:
        return self._position.source if self._position else None

    @property
    def attitude_source(self) -> str | None:
        return self._attitude.source if self._attitude else None

    def ages(self, now: float | None = None) -> dict[str, SourceAge]:
        """Age of every source seen, in local monotonic seconds and in vehicle seconds."""
        now = time.monotonic() if now is None else now
        vt = self.vehicle_time_ms or 0
        return {name: SourceAge(now - local, (vt - tb) / 1e3) for name, (tb, local) in self._stamps.items()}

    def fresh(self, max_age: float = 0.3, now: float | None = None) -> bool:
        """True if position and attitude exist and both are younger than ``max_age`` seconds, in local
        time and in vehicle time."""
        pos, att = self._position, self._attitude
        if pos is None or att is None:
            return False
        now = time.monotonic() if now is None else now
        vt = self.vehicle_time_ms or 0
        return all(now - s.time_local <= max_age and (vt - s.time_boot_ms) / 1e3 <= max_age
                   for s in (pos, att))

    def age(self, now: float | None = None) -> float:
        """Local age (s) of the older of position and attitude (inf if either is missing)."""
        pos, att = self._position, self._attitude
        if pos is None or att is None:
            return math.inf
        now = time.monotonic() if now is None else now
        return now - min(pos.time_local, att.time_local)

    async def next_tick(self, timeout: float | None = None, after_ms: int | None = None) -> TelemetrySample:
        """The next complete telemetry tick (position and attitude with the same time_boot_ms).

        With ``after_ms``: the first complete tick with time_boot_ms > after_ms, returned at once if it
        has already arrived (the lockstep client waits for "tick k"). ``TimeoutError`` otherwise."""
        if after_ms is not None and self.vehicle_time_ms is not None and after_ms > self.vehicle_time_ms + 1000:
            after_ms = None  # answered under a clock since discarded (a forged first stamp, a reboot)
        if after_ms is not None and self.last_tick is not None and self.last_tick.time_boot_ms > after_ms:
            return self.last_tick
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        deadline = None if timeout is None else loop.time() + timeout
        entry = (after_ms, fut, deadline, timeout)
        self._tick_waiters.append(entry)
        # the future itself is awaited, failed by a timer at the deadline: ``asyncio.wait_for`` would add a
        # waiter future and a callback in between, two more turns of the event loop per tick (lockstep's
        # hot path); and one timer serves every wait (_arm_timer), not one created and cancelled per tick
        if deadline is not None:
            self._arm_timer(loop, deadline)
        try:
            return await fut
        finally:
            self._tick_waiters.remove(entry)

    def _arm_timer(self, loop: asyncio.AbstractEventLoop, deadline: float) -> None:
        """Have the timer fire at *deadline* or before. A timer already due no later stays: when it fires
        it fails the waiters whose deadline has come and is set again for the earliest of the others, so
        a waiter fails at its own deadline (``call_later(timeout)`` from the wait's start), as with a
        timer of its own."""
        timer = self._timer
        if timer is not None and self._timer_loop is loop and not timer.cancelled() and timer.when() <= deadline:
            return
        if timer is not None:
            timer.cancel()
        self._timer = loop.call_at(deadline, self._on_timer)
        self._timer_loop = loop

    def _on_timer(self) -> None:
        timer = self._timer
        assert timer is not None
        due = timer.when()
        self._timer = None
        later = None
        for _, fut, deadline, timeout in list(self._tick_waiters):
            if deadline is None or fut.done():
                continue
            if deadline <= due:
                fut.set_exception(TimeoutError(f"timed out after {timeout:g} s"))
            elif later is None or deadline < later:
                later = deadline
        if later is not None and self._timer_loop is not None:
            self._timer = self._timer_loop.call_at(later, self._on_timer)
