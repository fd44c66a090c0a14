"""Targets from a MAVLink peer: a ground station steers the vehicle with SET_POSITION_TARGET_LOCAL_NED
addressed to the app (its system id, component 191, MAV_FRAME_LOCAL_NED).

Accepted only from the system ids the user allows, signed where the link requires signing (the link
itself drops unsigned and wrongly signed frames then; the check here is the second line), with a
position (velocity and yaw optional, as the type_mask says), finite, and inside the geofence and
altitude window of the fly configuration. A refused target changes nothing and is answered with a
STATUSTEXT saying why; an accepted one replans the reference through the target generator, smooth
as any :meth:`Vehicle.set_target`.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.api.errors import TargetRefused, VehicleError

log = logging.getLogger("quad_offboard.api")

APP_COMPONENT = 191
#: SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK)
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
YAW_IGNORE = 1 << 10
#: STATUSTEXT carries 50 characters
TEXT_MAX = 50


@dataclass
class PeerTargets:
    """The SET_POSITION_TARGET_LOCAL_NED handler of one or more links (:meth:`handle`)."""

    set_target: Callable[..., float]
    app_system: int
    allowed_systems: frozenset[int]
    require_signing: bool = False
    accepted: int = 0
    refused: Counter = field(default_factory=Counter)
    last_refusal: str | None = None

    @classmethod
    def of(cls, set_target: Callable[..., float], app_system: int, allowed: Iterable[int],
           require_signing: bool) -> PeerTargets:
        systems = frozenset(int(s) for s in allowed)
        bad = [s for s in systems if not 1 <= s <= 255]
        if bad:
            raise ValueError(f"target_systems: MAVLink system ids are 1..255, got {sorted(bad)}")
        return cls(set_target, app_system, systems, require_signing)

    def handle(self, conn, msg) -> None:
        """Take or refuse one message received on *conn* (others are ignored)."""
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            return
        if msg.target_system != self.app_system or msg.target_component != APP_COMPONENT:
            return  # for someone else (the autopilot's own offboard input)
        why = self._check(msg)
        if why is None:
            try:
                self._apply(msg)
                self.accepted += 1
                log.info("target from %d/%d: (%.2f, %.2f, %.2f)", msg.get_srcSystem(), msg.get_srcComponent(),
                         msg.x, msg.y, msg.z)
                return
            except TargetRefused as exc:
                text = str(exc)
                why = "outside the geofence" if "geofence" in text else \
                    "outside the altitude window" if "altitude" in text else text
            except VehicleError as exc:
                why = f"not flying ({exc})"
        self.refused[why] += 1
        self.last_refusal = why
        log.warning("target from %d/%d refused: %s", msg.get_srcSystem(), msg.get_srcComponent(), why)
        text = f"target refused: {why}"[:TEXT_MAX]
        conn.send(conn.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text.encode()))

    def _check(self, msg) -> str | None:
        src = msg.get_srcSystem()
        if src not in self.allowed_systems:
            return f"system {src} not allowed"
        if self.require_signing and not getattr(msg, "_signed", False):
            return "unsigned"
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return f"frame {msg.coordinate_frame}, need LOCAL_NED"
        if msg.type_mask & POS_IGNORE:
            return "no position in type_mask"
        values = [msg.x, msg.y, msg.z]
        if not msg.type_mask & VEL_IGNORE:
            values += [msg.vx, msg.vy, msg.vz]
        if not msg.type_mask & YAW_IGNORE:
            values.append(msg.yaw)
        if not all(math.isfinite(v) for v in values):
            return "not finite"
        return None

    def _apply(self, msg) -> None:
        vel = (0.0, 0.0, 0.0) if msg.type_mask & VEL_IGNORE else (msg.vx, msg.vy, msg.vz)
        yaw = None if msg.type_mask & YAW_IGNORE else math.degrees(msg.yaw)
        self.set_target(msg.x, msg.y, msg.z, yaw, velocity=vel)
