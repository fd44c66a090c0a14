"""A minimal pymavlink client for the SITL's links, for scripts, the benchmarks and the tests: it listens
where the SITL sends (``udpin``), learns the SITL's address from its first datagram, and offers bounded
waits for a message, COMMAND_LONG with its ACK, PX4 mode changes and the parameter protocol."""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 1 unless told otherwise

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402


class Client:
    """A minimal pymavlink GCS/offboard client listening where the SITL sends (udpin)."""

    #: called when a wait times out; what it returns is appended to the error (the tests show the SITL's log)
    on_timeout: Callable[[], str] | None = None

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                               source_component=source_component, dialect="ardupilotmega")
        self.mav: mavlink.MAVLink = self.conn.mav
        self.heartbeat: mavlink.MAVLink_message | None = None
        self.wait_heartbeat(timeout=10.0)  # also teaches the udpin connection where the SITL is

    def close(self) -> None:
        self.conn.close()

    def drain(self) -> None:
        """Discard everything already received. Call it before a request whose reply matters: a
        client that has not read for a while has a full socket buffer (the SITL streams hundreds of
        messages a second), and the kernel drops the reply."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def recv(self, types: str | list[str] | None = None, timeout: float = 3.0,
             condition: Callable[[mavlink.MAVLink_message], bool] | None = None) -> mavlink.MAVLink_message:
        """The next message of *types* satisfying *condition*; AssertionError after *timeout*."""
        deadline = time.monotonic() + timeout
        want = {types} if isinstance(types, str) else set(types) if types else None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                extra = self.on_timeout() if self.on_timeout is not None else ""
                raise AssertionError(f"no {want} (condition) within {timeout} s\n{extra}")
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.heartbeat = m
            if (want is None or m.get_type() in want) and (condition is None or condition(m)):
                return m

    def wait_heartbeat(self, condition: Callable[[mavlink.MAVLink_message], bool] | None = None,
                       timeout: float = 3.0) -> mavlink.MAVLink_message:
        return self.recv("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1 and
                         (condition is None or condition(m)))

    def command(self, command: int, *params: float, timeout: float = 2.0, target_system: int = 1,
                target_component: int = 1) -> int:
        """COMMAND_LONG (unused params NaN, as MAVSDK sends them); returns the ACK's result."""
        p = list(params) + [float("nan")] * (7 - len(params))
        self.drain()
        self.mav.command_long_send(target_system, target_component, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == command)
        assert ack.get_srcComponent() == 1, "ACK must come from component 1"
        return ack.result

    def set_mode_px4(self, main: int, sub: int = 0, armed: bool = False) -> int:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)

    def param_set(self, name: str, value: float, timeout: float = 2.0) -> float:
        self.drain()
        self.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name).param_value

    def param_get(self, name: str, timeout: float = 2.0) -> mavlink.MAVLink_message:
        self.drain()
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)


def param_int(msg: mavlink.MAVLink_message) -> int:
    """An INT32 PARAM_VALUE as PX4 encodes it (the int's bytes in the float)."""
    return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]


def custom_main(hb: mavlink.MAVLink_message) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def armed(hb: mavlink.MAVLink_message) -> bool:
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
