"""``AutopilotSession``: our heartbeat, autopilot discovery and targeting, commands, TIMESYNC.

Behaviour follows MAVSDK (see docs/mavlink-facts.md): the autopilot is the first HEARTBEAT from
component 1 with a real autopilot type; commands are resent 4 times 0.5 s apart and matched by the
COMMAND_ACK from the target; armed is base_mode bit 128; the mode is pymavlink's decoding of
custom_mode for PX4 and ArduPilot.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.connection import Listener, MavlinkConnection, Message, wait_with_timeout

log = logging.getLogger(__name__)

#: PARAM_VALUE types PX4 encodes bytewise (the integer's bytes in the float field)
INTEGER_PARAM_TYPES = frozenset({mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8,
                                 mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                                 mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32})

AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1


class CommandTimeout(TimeoutError):
    """No COMMAND_ACK from the target after all retries."""


@dataclass(frozen=True)
class AutopilotInfo:
    """The discovered autopilot we target."""

    system: int
    component: int
    flavour: str  # "px4" | "ardupilot" | "generic"
    autopilot: int
    vehicle_type: int


def autopilot_flavour(autopilot: int) -> str:
    """px4 / ardupilot / generic from HEARTBEAT.autopilot (MAV_AUTOPILOT)."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return "generic"


@dataclass(frozen=True)
class HeartbeatState:
    """The target's last HEARTBEAT, decoded."""

    received: bool = False
    mode: str = "unknown"
    custom_mode: int = 0
    base_mode: int = 0
    armed: bool = False
    system_status: int = mavlink.MAV_STATE_UNINIT
    system_status_name: str = "UNINIT"
    autopilot: int = mavlink.MAV_AUTOPILOT_INVALID
    vehicle_type: int = 0
    time_local: float = -math.inf
    count: int = 0

    @classmethod
    def from_message(cls, msg: Message, time_local: float, count: int) -> HeartbeatState:
        mode = mavutil.mode_string_v10(msg)  # PX4 main/sub mode or ArduPilot mode number -> name
        status = mavlink.enums["MAV_STATE"].get(msg.system_status)
        status_name = status.name.removeprefix("MAV_STATE_") if status else str(msg.system_status)
        return cls(True, mode, msg.custom_mode, msg.base_mode,
                   bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), msg.system_status, status_name,
                   msg.autopilot, msg.type, time_local, count)


@dataclass(frozen=True)
class LatencyStats:
    """TIMESYNC round trips (ms) and the one-way estimate RTT / 2."""

    count: int = 0
    last_rtt_ms: float = math.nan
    rtt_ms_p50: float = math.nan
    rtt_ms_p99: float = math.nan

    @property
    def latency_ms_p50(self) -> float:
        return self.rtt_ms_p50 / 2

    @property
    def latency_ms_p99(self) -> float:
        return self.rtt_ms_p99 / 2


class AutopilotSession:
    """Talk to one autopilot over a :class:`MavlinkConnection`. Use ``async with``."""

    def __init__(self, conn: MavlinkConnection, heartbeat_hz: float = 1.0, timesync_hz: float = 1.0,
                 latency_window: int = 1000, target_system: int | None = None) -> None:
        self.conn = conn
        #: fly this system id only (None: the first autopilot heard)
        self.target_system = target_system
        #: autopilots heard that are not the target: (sysid, compid) -> flavour
        self.other_autopilots: dict[tuple[int, int], str] = {}
        self.heartbeat_hz = heartbeat_hz
        self.timesync_hz = timesync_hz
        self.target: AutopilotInfo | None = None
        self.heartbeat = HeartbeatState()
        self.ignored: dict[tuple[int, int], int] = {}
        self._listeners: list[Listener] = []
        self._found: asyncio.Event | None = None
        self._heartbeat_waiters: list[tuple[Callable[[HeartbeatState], bool], asyncio.Future]] = []
        self._pending_acks: dict[int, asyncio.Future] = {}
        self._command_locks: dict[int, asyncio.Lock] = {}
        self._timesync_sent: dict[int, float] = {}
        self._rtts: deque[float] = deque(maxlen=latency_window)
        self._last_rtt_ms = math.nan
        self._tasks: list[asyncio.Task] = []
        self._remove: Callable[[], None] | None = None

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self._found = asyncio.Event()
        self._remove = self.conn.add_listener(self._on_message)
        loop = asyncio.get_running_loop()
        if self.heartbeat_hz > 0:
            self._tasks.append(loop.create_task(self._periodic(self.heartbeat_hz, self.send_heartbeat)))
        if self.timesync_hz > 0:
            self._tasks.append(loop.create_task(self._periodic(self.timesync_hz, self._send_timesync)))

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        if self._remove is not None:
            self._remove()
            self._remove = None

    async def __aenter__(self) -> AutopilotSession:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _periodic(self, hz: float, action: Callable[[], object]) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / hz
        next_t = loop.time()
        while True:
            action()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    def send_heartbeat(self) -> None:
        """HEARTBEAT as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID)."""
        self.conn.send(self.conn.mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE))

    # ------------------------------------------------------------- receive
    def _is_target(self, msg: Message) -> bool:
        t = self.target
        return t is not None and msg.get_srcSystem() == t.system and msg.get_srcComponent() == t.component

    def _on_message(self, msg: Message) -> None:
        mtype = msg.get_type()
        is_autopilot = mtype == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPONENT \
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        if self.target is None and is_autopilot and \
                (self.target_system is None or msg.get_srcSystem() == self.target_system):
            self.target = AutopilotInfo(msg.get_srcSystem(), msg.get_srcComponent(),
                                        autopilot_flavour(msg.autopilot), msg.autopilot, msg.type)
            log.info("autopilot found: sysid %d compid %d (%s)", self.target.system, self.target.component,
                     self.target.flavour)
            # udpin: only this autopilot's traffic moves the reply address from now on
            self.conn.lock_peer(self.target.system, self.target.component)
            assert self._found is not None
            self._found.set()
            if self.heartbeat_hz > 0:
                self.send_heartbeat()  # at once: on udpin the earlier ones had nowhere to go
        if not self._is_target(msg):
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            self.ignored[key] = self.ignored.get(key, 0) + 1
            if is_autopilot and key not in self.other_autopilots and len(self.other_autopilots) < 64:
                self.other_autopilots[key] = autopilot_flavour(msg.autopilot)
            return
        if mtype == "HEARTBEAT":
            self.heartbeat = HeartbeatState.from_message(msg, time.monotonic(), self.heartbeat.count + 1)
            self._check_waiters()
        elif mtype == "COMMAND_ACK":
            fut = self._pending_acks.get(msg.command)
            if fut is not None and not fut.done():
                fut.set_result(msg)
        elif mtype == "TIMESYNC":
            self._on_timesync(msg)
        for listener in list(self._listeners):
            try:
                listener(msg)
            except Exception:
                self.conn.stats.listener_errors += 1
                log.exception("session listener %r failed on %s", listener, mtype)

    def other_autopilots_heard(self) -> dict[tuple[int, int], str]:
        """Every autopilot heard that is not the target: through this session, or dropped by the link
        for its address (udpin keeps only the target's address once it is found)."""
        out = dict(self.other_autopilots)
        for key, autopilot in self.conn.stats.foreign_autopilots.items():
            if self.target is None or key != (self.target.system, self.target.component):
                out.setdefault(key, autopilot_flavour(autopilot))
        return out

    def _check_waiters(self) -> None:
        for predicate, fut in list(self._heartbeat_waiters):
            if fut.done():
                continue
            try:
                if predicate(self.heartbeat):
                    fut.set_result(self.heartbeat)
            except Exception as exc:
                fut.set_exception(exc)

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(msg)`` for every message from the target; returns a remover."""
        self._listeners.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(callback)

        return remove

    # -------------------------------------------------------------- status
    async def wait_autopilot(self, timeout: float | None = 10.0) -> AutopilotInfo:
        """Wait for discovery; ``TimeoutError`` with a hint if no autopilot heartbeat arrives."""
        assert self._found is not None, "use 'async with AutopilotSession(conn)' first"
        try:
            await wait_with_timeout(self._found.wait(), timeout)
        except TimeoutError:
            seen = ", ".join(f"{s}/{c}" for s, c in sorted(self.ignored)) or "nothing"
            raise TimeoutError(f"no autopilot heartbeat (component 1) on {self.conn.url} within "
                               f"{timeout:g} s (heard from sysid/compid: {seen}); is the autopilot or "
                               "SITL running and sending to this address?") from None
        assert self.target is not None
        return self.target

    def heartbeat_age(self, now: float | None = None) -> float:
        """Seconds since the target's last HEARTBEAT (inf before the first)."""
        return (time.monotonic() if now is None else now) - self.heartbeat.time_local

    def autopilot_alive(self, max_age: float = 3.0) -> bool:
        return self.heartbeat.received and self.heartbeat_age() <= max_age

    async def wait_for(self, predicate: Callable[[HeartbeatState], bool],
                       timeout: float | None = 5.0) -> HeartbeatState:
        """Wait until ``predicate(heartbeat)`` holds for a heartbeat of the target (checked now and on
        every heartbeat); ``TimeoutError`` otherwise."""
        if self.heartbeat.received and predicate(self.heartbeat):
            return self.heartbeat
        entry = (predicate, asyncio.get_running_loop().create_future())
        self._heartbeat_waiters.append(entry)
        try:
            return await wait_with_timeout(entry[1], timeout)
        finally:
            self._heartbeat_waiters.remove(entry)

    # ------------------------------------------------------------ commands
    async def command_long(self, command: int, *params: float, timeout: float = 0.5,
                           retries: int = 4) -> int:
        """COMMAND_LONG to the target, resent up to ``retries`` times ``timeout`` s apart; -> MAV_RESULT.

        Raises :class:`CommandTimeout` if no matching COMMAND_ACK arrives."""
        if self.target is None:
            raise RuntimeError("no autopilot yet: await session.wait_autopilot() first")
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            loop = asyncio.get_running_loop()
            try:
                for confirmation in range(max(1, retries)):
                    fut = loop.create_future()
                    self._pending_acks[command] = fut
                    self.conn.send(self.conn.mav.command_long_encode(
                        self.target.system, self.target.component, command, confirmation % 256, *p))
                    while True:
                        try:
                            ack = await wait_with_timeout(fut, timeout)
                        except TimeoutError:
                            break
                        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            fut = loop.create_future()
                            self._pending_acks[command] = fut
                            continue
                        return int(ack.result)
            finally:
                self._pending_acks.pop(command, None)
        name = mavlink.enums["MAV_CMD"].get(command)
        raise CommandTimeout(f"no COMMAND_ACK for {name.name if name else command} from "
                             f"{self.target.system}/{self.target.component} after {retries} tries "
                             f"{timeout:g} s apart")

    async def set_message_interval(self, msg_id: int, hz: float, **kw: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``hz > 0`` that rate, 0 the default, < 0 off."""
        interval_us = 1e6 / hz if hz > 0 else (0.0 if hz == 0 else -1.0)
        return await self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, **kw)

    async def request_message(self, msg_id: int, *params: float, **kw: float) -> int:
        """MAV_CMD_REQUEST_MESSAGE (the message itself arrives like any other)."""
        return await self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, *params, **kw)

    async def read_param(self, name: str, timeout: float = 0.3, retries: int = 2) -> float | None:
        """PARAM_REQUEST_READ of *name*; its PARAM_VALUE decoded (an INT32 from PX4 carries the
        integer's bytes in the float, ArduPilot casts), or None if the autopilot does not answer (no
        such parameter: PX4 and ArduPilot stay silent)."""
        if self.target is None:
            raise RuntimeError("no autopilot yet: await session.wait_autopilot() first")
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()

        def on_value(msg: Message) -> None:
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == name and not fut.done():
                fut.set_result(msg)

        remove = self.add_listener(on_value)
        try:
            for _ in range(max(1, retries)):
                self.conn.send(self.conn.mav.param_request_read_encode(
                    self.target.system, self.target.component, name.encode(), -1))
                try:
                    msg = await wait_with_timeout(asyncio.shield(fut), timeout)
                except TimeoutError:
                    continue
                if msg.param_type in INTEGER_PARAM_TYPES and self.target.flavour == "px4":
                    return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
                return float(msg.param_value)
            return None
        finally:
            remove()
            fut.cancel()

    # ------------------------------------------------------------ timesync
    def _send_timesync(self) -> None:
        ts1 = time.monotonic_ns()
        self._timesync_sent[ts1] = time.monotonic()
        if len(self._timesync_sent) > 16:  # unanswered requests are forgotten
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self.conn.send(self.conn.mav.timesync_encode(0, ts1))

    def _on_timesync(self, msg: Message) -> None:
        if msg.tc1 == 0:  # a request from the autopilot: answer it
            self.conn.send(self.conn.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
            return
        sent = self._timesync_sent.pop(msg.ts1, None)
        if sent is not None:
            self._last_rtt_ms = (time.monotonic() - sent) * 1e3
            self._rtts.append(self._last_rtt_ms)

    @property
    def latency(self) -> LatencyStats:
        if not self._rtts:
            return LatencyStats()
        arr = np.fromiter(self._rtts, float)
        p50, p99 = np.percentile(arr, [50, 99])
        return LatencyStats(len(arr), self._last_rtt_ms, float(p50), float(p99))
