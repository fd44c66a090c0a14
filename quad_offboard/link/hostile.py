"""Hostile datagrams for fuzzing the app's end of the link: what a broken radio, a buggy node or an
attacker on the network puts on the wire.

:class:`HostileFrames` draws datagrams of these kinds (:data:`KINDS`), each a way a receiver can fail:

* ``random``: 1-300 random bytes; ``oversized``: 1-8 kB of random bytes with valid frames inside;
* ``truncated``: a valid frame cut short; ``bad_crc``: a valid frame with its checksum broken;
  ``bad_length``: a frame whose length byte claims more payload than follows;
* ``absurd_state``: LOCAL_POSITION_NED / ATTITUDE / ATTITUDE_QUATERNION / ODOMETRY under the autopilot's
  own ids with NaN, Inf or 1e30 in them;
* ``stale_state``: valid-looking state under the autopilot's ids with a time stamp from the past, and
  ``future_state``: one from hours ahead (a replayed or forged stream);
* ``other_system``: plausible state and heartbeats from another system id or another component;
* ``second_autopilot``: heartbeats of a second autopilot (sysid 2, compid 1), armed, in OFFBOARD.

None of them may change what the app commands: a valid-looking state of the autopilot's own ids with a
current time stamp and plausible values is not among them, because only signing can tell it from the
real one (:mod:`quad_offboard.link.signing`). :func:`setpoint_is_finite` is the other side's check: a
setpoint that reaches the autopilot must be finite whatever arrived.
"""

from __future__ import annotations

import math
import os
import random
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

KINDS = ("random", "oversized", "truncated", "bad_crc", "bad_length", "absurd_state", "stale_state",
         "future_state", "other_system", "second_autopilot")
ABSURD = (math.nan, math.inf, -math.inf, 1e30, -1e30)


class _Buf:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


@dataclass
class VehicleClock:
    """The autopilot's clock as the hostile sender last saw it (time_boot_ms of its state messages)."""

    time_boot_ms: int = 0


class HostileFrames:
    """Draws hostile datagrams; ``autopilot`` is the (sysid, compid) the app flies with."""

    def __init__(self, seed: int = 0, autopilot: tuple[int, int] = (1, 1),
                 clock: VehicleClock | None = None) -> None:
        self.rng = random.Random(seed)
        self.clock = clock or VehicleClock()
        self._buf = _Buf()
        sys_id, comp = autopilot
        self._as_autopilot = mavlink.MAVLink(self._buf, srcSystem=sys_id, srcComponent=comp)
        self._other_system = mavlink.MAVLink(self._buf, srcSystem=(sys_id % 250) + 3, srcComponent=comp)
        self._other_component = mavlink.MAVLink(self._buf, srcSystem=sys_id, srcComponent=100)
        self._second = mavlink.MAVLink(self._buf, srcSystem=2 if sys_id != 2 else 3, srcComponent=1)
        self.sent = dict.fromkeys(KINDS, 0)

    # --- building blocks -------------------------------------------------------------------------------
    def _frame(self, mav: mavlink.MAVLink, build, *args) -> bytes:
        getattr(mav, build)(*args)
        return self._buf.frames.pop()

    def _state(self, mav: mavlink.MAVLink, stamp_ms: int, value) -> bytes:
        """One state message of a random type, every field *value* (a number or a callable)."""
        v = value if callable(value) else (lambda: value)
        kind = self.rng.randrange(4)
        if kind == 0:
            return self._frame(mav, "local_position_ned_send", stamp_ms % 2**32, *(v() for _ in range(6)))
        if kind == 1:
            return self._frame(mav, "attitude_send", stamp_ms % 2**32, *(v() for _ in range(6)))
        if kind == 2:
            return self._frame(mav, "attitude_quaternion_send", stamp_ms % 2**32, *(v() for _ in range(7)))
        return self._frame(mav, "odometry_send", (stamp_ms * 1000) % 2**64, mavlink.MAV_FRAME_LOCAL_NED,
                           mavlink.MAV_FRAME_BODY_FRD, v(), v(), v(), [v(), v(), v(), v()], v(), v(), v(), v(),
                           v(), v(), [math.nan] * 21, [math.nan] * 21, 0, 0, 100)

    def _plausible(self) -> float:
        return self.rng.uniform(-1.0, 1.0)

    def _heartbeat(self, mav: mavlink.MAVLink) -> bytes:
        return self._frame(mav, "heartbeat_send", mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                           mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                           6 << 16, mavlink.MAV_STATE_ACTIVE)

    def _valid(self) -> bytes:
        return self._heartbeat(self._second) if self.rng.random() < 0.5 else \
            self._state(self._other_system, self.clock.time_boot_ms, self._plausible)

    # --- the datagrams ---------------------------------------------------------------------------------
    def draw(self, kind: str | None = None) -> tuple[str, bytes]:
        """One hostile datagram: (kind, bytes)."""
        rng = self.rng
        kind = kind or rng.choice(KINDS)
        now = self.clock.time_boot_ms
        if kind == "random":
            data = rng.randbytes(rng.randint(1, 300))
        elif kind == "oversized":
            parts = [rng.randbytes(rng.randint(0, 600)) + self._valid() for _ in range(rng.randint(2, 12))]
            data = b"".join(parts)[:8192]
        elif kind == "truncated":
            f = self._valid()
            data = f[: rng.randrange(1, len(f))]
        elif kind == "bad_crc":
            f = self._valid()
            data = f[:-2] + bytes([f[-2] ^ 0xFF, f[-1] ^ rng.randrange(1, 256)])
        elif kind == "bad_length":
            f = bytearray(self._valid())
            f[1] = min(255, f[1] + rng.randint(1, 200))  # MAVLink 2: byte 1 is the payload length
            data = bytes(f)
        elif kind == "absurd_state":
            data = self._state(self._as_autopilot, now, lambda: rng.choice(ABSURD + (0.0,)))
            # at least one absurd field, whatever the draw gave
            data = self._state(self._as_autopilot, now, rng.choice(ABSURD)) if rng.random() < 0.5 else data
        elif kind == "stale_state":
            # older than the vehicle clock by more than any stream lags it: a replay, or a datagram that sat
            # in a queue (quad_offboard.link.telemetry.STALE_MS)
            age = rng.randint(120, 900) if rng.random() < 0.7 else rng.randint(1000, 600_000)
            data = self._state(self._as_autopilot, max(now - age, 0), self._plausible)
        elif kind == "future_state":
            data = self._state(self._as_autopilot, now + rng.randint(3_600_000, 10 * 3_600_000), self._plausible)
        elif kind == "other_system":
            mav = self._other_system if rng.random() < 0.5 else self._other_component
            data = self._heartbeat(mav) if rng.random() < 0.3 else self._state(mav, now, self._plausible)
        elif kind == "second_autopilot":
            data = self._heartbeat(self._second)
        else:
            raise ValueError(f"unknown hostile kind {kind!r}; known: {', '.join(KINDS)}")
        self.sent[kind] += 1
        return kind, data


#: the fields of each setpoint message that must be finite on the wire
SETPOINT_FIELDS = {
    "SET_ACTUATOR_CONTROL_TARGET": ("controls",),
    "SET_ATTITUDE_TARGET": ("q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"),
}


def setpoint_is_finite(msg) -> bool | None:
    """True/False for a thrust-torque or attitude/rate setpoint (are its used fields finite?), None for
    any other message. Position targets may carry NaN in ignored fields by design (type_mask)."""
    names = SETPOINT_FIELDS.get(msg.get_type())
    if names is None:
        return None
    for name in names:
        v = getattr(msg, name)
        values = v if isinstance(v, (list, tuple)) else (v,)
        if not all(math.isfinite(x) for x in values):
            return False
    return True
