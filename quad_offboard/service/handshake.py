"""Handing the vehicle to the companion computer and back, per autopilot dialect.

PX4 (1.14+): setpoints already streaming above 2 Hz for at least 1 s, then MAV_CMD_DO_SET_MODE
(base CUSTOM_MODE_ENABLED, main mode 6 OFFBOARD), then arm (MAV_CMD_COMPONENT_ARM_DISARM); both
are confirmed in the HEARTBEAT (custom_mode = 6 << 16 and SAFETY_ARMED), never in the ACK alone.
ArduPilot Copter: GUIDED_NOGPS (custom mode 20) with SET_ATTITUDE_TARGET, then arm. From the ground
(:func:`guided_takeoff`): GUIDED (4), arm, MAV_CMD_NAV_TAKEOFF (param7: altitude above home, m), the
climb flown by the autopilot, then GUIDED_NOGPS for the loop (ArduCopter takes off only on that command:
in GUIDED a landed vehicle ignores position targets, and an attitude target replaces the take-off).

Hand back: *hold* (PX4 AUTO.LOITER = main 4 / sub 3, ArduPilot LOITER 5) or *land* (PX4 AUTO.LAND
= 4 / 6, ArduPilot LAND 9), again confirmed in the heartbeat.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("quad_offboard.service")

Flavour = Literal["px4", "ardupilot"]
HandBack = Literal["hold", "land"]

PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_LOITER = 3
PX4_SUB_LAND = 6
COPTER_GUIDED = 4
COPTER_GUIDED_NOGPS = 20
COPTER_LOITER = 5
COPTER_LAND = 9
ARM_FORCE_MAGIC = 21196


class HandshakeError(RuntimeError):
    """The autopilot refused or never confirmed a mode change or arming; the message says which."""


@dataclass(frozen=True)
class ModeTarget:
    """A mode as DO_SET_MODE parameters plus the heartbeat custom_mode that confirms it."""

    name: str
    main: int
    sub: int = 0

    def custom_mode(self, flavour: Flavour) -> int:
        """The heartbeat's custom_mode for this mode (PX4: main << 16 | sub << 24)."""
        if flavour == "px4":
            return (self.main << 16) | (self.sub << 24)
        return self.main


def offboard_mode(flavour: Flavour) -> ModeTarget:
    """The mode in which the autopilot takes our setpoints."""
    return ModeTarget("OFFBOARD", PX4_MAIN_OFFBOARD) if flavour == "px4" else \
        ModeTarget("GUIDED_NOGPS", COPTER_GUIDED_NOGPS)


def hand_back_mode(flavour: Flavour, action: HandBack) -> ModeTarget:
    """The autopilot's own hold or land mode."""
    if flavour == "px4":
        return ModeTarget("HOLD", PX4_MAIN_AUTO, PX4_SUB_LOITER) if action == "hold" else \
            ModeTarget("LAND", PX4_MAIN_AUTO, PX4_SUB_LAND)
    return ModeTarget("LOITER", COPTER_LOITER) if action == "hold" else ModeTarget("LAND", COPTER_LAND)


def in_mode(hb, mode: ModeTarget, flavour: Flavour) -> bool:
    """True when heartbeat state *hb* (link ``HeartbeatState``) shows *mode*."""
    if not hb.received or not hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return False
    want = mode.custom_mode(flavour)
    if flavour == "px4" and mode.sub == 0:  # main mode only (OFFBOARD has no sub mode)
        return (hb.custom_mode >> 16) & 0xFF == mode.main
    return hb.custom_mode == want


def result_name(result: int) -> str:
    """``MAV_RESULT_TEMPORARILY_REJECTED (1)`` for an ACK result."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return f"{entry.name if entry else 'MAV_RESULT'} ({result})"


async def set_mode(session, mode: ModeTarget, flavour: Flavour, confirm_timeout: float = 3.0) -> None:
    """DO_SET_MODE to *mode*; raise :class:`HandshakeError` unless ACCEPTED and seen in the heartbeat."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if session.heartbeat.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    result = await session.command_long(mavlink.MAV_CMD_DO_SET_MODE, base, mode.main, mode.sub)
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise HandshakeError(f"the autopilot refused mode {mode.name}: {result_name(result)}")
    try:
        await session.wait_for(lambda hb: in_mode(hb, mode, flavour), timeout=confirm_timeout)
    except TimeoutError as exc:
        raise HandshakeError(f"mode {mode.name} was ACKed but the heartbeat did not show it within "
                             f"{confirm_timeout:g} s (mode now {session.heartbeat.mode})") from exc
    log.info("mode %s confirmed in the heartbeat", mode.name)


async def arm(session, value: bool = True, force: bool = False, confirm_timeout: float = 3.0) -> None:
    """Arm (or disarm) and confirm it in the heartbeat."""
    what = "arm" if value else "disarm"
    result = await session.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if value else 0.0,
                                        float(ARM_FORCE_MAGIC) if force else 0.0)
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise HandshakeError(f"the autopilot refused to {what}: {result_name(result)}")
    try:
        await session.wait_for(lambda hb: bool(hb.armed) == value, timeout=confirm_timeout)
    except TimeoutError as exc:
        raise HandshakeError(f"{what} was ACKed but the heartbeat did not show it within "
                             f"{confirm_timeout:g} s") from exc
    log.info("%s confirmed in the heartbeat", "armed" if value else "disarmed")


async def engage(session, flavour: Flavour, confirm_timeout: float = 3.0) -> None:
    """Mode OFFBOARD (or GUIDED_NOGPS) then arm, both confirmed; the setpoint stream must be live."""
    mode = offboard_mode(flavour)
    await set_mode(session, mode, flavour, confirm_timeout)
    if not session.heartbeat.armed:
        await arm(session, True, confirm_timeout=confirm_timeout)
    if not in_mode(session.heartbeat, mode, flavour):
        raise HandshakeError(f"armed, but the vehicle left {mode.name} (mode now {session.heartbeat.mode})")


def guided_mode() -> ModeTarget:
    """ArduCopter's GUIDED, where MAV_CMD_NAV_TAKEOFF is flown."""
    return ModeTarget("GUIDED", COPTER_GUIDED)


async def guided_takeoff(session, altitude_m: float, confirm_timeout: float = 3.0) -> None:
    """ArduCopter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF to *altitude_m* above home (each confirmed or
    refused with :class:`HandshakeError`); the autopilot then climbs on its own."""
    flavour: Flavour = "ardupilot"
    await set_mode(session, guided_mode(), flavour, confirm_timeout)
    if not session.heartbeat.armed:
        await arm(session, True, confirm_timeout=confirm_timeout)
    result = await session.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"),
                                        float("nan"), float(altitude_m))
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise HandshakeError(f"the autopilot refused MAV_CMD_NAV_TAKEOFF to {altitude_m:g} m: "
                             f"{result_name(result)}")
    log.info("take-off to %.2f m accepted (GUIDED)", altitude_m)


async def hand_back(session, flavour: Flavour, action: HandBack, confirm_timeout: float = 2.0) -> bool:
    """Command the autopilot's own hold/land and confirm it; returns False (logged) if unconfirmed."""
    mode = hand_back_mode(flavour, action)
    try:
        await asyncio.wait_for(set_mode(session, mode, flavour, confirm_timeout), confirm_timeout + 2.5)
        return True
    except TimeoutError as exc:  # no ACK at all: the autopilot is not listening, a second command won't help
        log.error("hand-back to %s not confirmed: %s", mode.name, exc or "no COMMAND_ACK")
        return False
    except HandshakeError as exc:
        log.error("hand-back to %s not confirmed: %s", mode.name, exc)
    if action == "land":  # refused or not shown: the explicit NAV_LAND command, as a second way down
        try:
            result = await session.command_long(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"),
                                                float("nan"), float("nan"), float("nan"))
            if result == mavlink.MAV_RESULT_ACCEPTED:
                await session.wait_for(lambda hb: in_mode(hb, mode, flavour), timeout=confirm_timeout)
                return True
        except (TimeoutError, HandshakeError) as exc:
            log.error("NAV_LAND not confirmed: %s", exc or "no ACK")
    return False
