"""What the autopilot flies on its own in each kind of mode, while armed: the client's setpoint in the
offboard modes (hold if none yet, or after ArduPilot's guided timeout), a held position in the hold
modes, a climb to the take-off altitude, a descent, a return to home at a safe altitude then a descent.
:data:`SETPOINT_OF_KIND` maps a mode kind to its function ``(autopilot) -> Setpoint``; the targets are
kept on the autopilot (:class:`ModeTargets`, ``autopilot.targets``) and cleared on a mode change.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.flavours import ModeKind
from sitl.setpoints import AttitudeSetpoint, IdleSetpoint, LandSetpoint, PositionSetpoint, RatesSetpoint, Setpoint

if TYPE_CHECKING:
    from sitl.autopilot import Autopilot

M = mavlink
#: a take-off is complete this close below its altitude (m)
TAKEOFF_DONE_M = 0.15
#: RTL descends once this close to home horizontally (m)
RTL_HOME_RADIUS_M = 0.5


@dataclass
class ModeTargets:
    """What the current built-in mode is flying to: the held position, the take-off climb, the descent,
    and whether RTL has reached home and is landing. A fresh one on every mode change."""

    hold: PositionSetpoint | None = None
    takeoff: PositionSetpoint | None = None
    land: LandSetpoint | None = None
    rtl_landing: bool = False


def hold_here(ap: Autopilot) -> PositionSetpoint:
    """Hold where the vehicle is (not below home), heading kept; the target is kept until cleared."""
    if ap.targets.hold is None:
        p = ap.position()
        ap.targets.hold = PositionSetpoint(position=(float(p[0]), float(p[1]), float(min(p[2], 0.0))), yaw=ap.yaw())
    return ap.targets.hold


def offboard(ap: Autopilot) -> Setpoint:
    return ap.setpoint if ap.setpoint is not None else hold_here(ap)


def guided(ap: Autopilot) -> Setpoint:
    """ArduPilot GUIDED / GUIDED_NOGPS: a live attitude target; after GUID_TIMEOUT without one, level and
    hold (said once); else the GUIDED position target; on the ground before any take-off, idle."""
    now = ap.now
    timeout = ap.params.get("offboard_loss_timeout_s")
    att_live = ap.attitude_target_time is not None and now - ap.attitude_target_time <= timeout
    if att_live and isinstance(ap.setpoint, (AttitudeSetpoint, RatesSetpoint)):
        return ap.setpoint
    if ap.attitude_target_time is not None and not att_live and not ap.guided_timed_out:
        ap.guided_timed_out = True
        ap.say(M.MAV_SEVERITY_WARNING, "Guided attitude target timed out: levelling, holding altitude")
        ap.targets.hold = None
    if ap.mode.kind == "guided" and ap.position_target is not None and not ap.guided_timed_out:
        return ap.position_target
    if ap.landed and not ap.took_off:
        return IdleSetpoint()
    return hold_here(ap)


def hold(ap: Autopilot) -> Setpoint:
    """Hold modes (and manual ones, armed by force): idle on the ground, else hold position."""
    return IdleSetpoint() if ap.landed else hold_here(ap)


def takeoff(ap: Autopilot) -> Setpoint:
    """Climb straight up to the take-off altitude, then the flavour's hold mode holding it."""
    alt = ap.takeoff_alt if ap.takeoff_alt is not None else ap.params.get("takeoff_alt_m")
    if ap.targets.takeoff is None:
        p = ap.position()
        ap.targets.takeoff = PositionSetpoint(position=(float(p[0]), float(p[1]), -alt), yaw=ap.yaw())
    target = ap.targets.takeoff
    if ap.position()[2] <= -alt + TAKEOFF_DONE_M:
        ap.enter(ap.mode_named(ap.flavour.hold_mode), "takeoff complete")
        ap.targets.hold = target
    return target


def land(ap: Autopilot) -> Setpoint:
    if ap.targets.land is None:
        ap.targets.land = LandSetpoint(descent_rate=ap.params.get("land_speed_m_s"))
    return ap.targets.land


def rtl(ap: Autopilot) -> Setpoint:
    """Climb to at least RTL_RETURN_ALT, fly home, then land there."""
    p = ap.position()
    if not ap.targets.rtl_landing and math.hypot(p[0], p[1]) < RTL_HOME_RADIUS_M:
        ap.targets.rtl_landing = True
    if ap.targets.rtl_landing:
        if ap.targets.land is None:
            ap.targets.land = LandSetpoint(descent_rate=ap.params.get("land_speed_m_s"), hold_xy=(0.0, 0.0))
        return ap.targets.land
    if ap.targets.hold is None:
        climb_to = -ap.params.get_or("rtl_return_alt_m", 2.0)
        ap.targets.hold = PositionSetpoint(position=(0.0, 0.0, float(min(p[2], climb_to))), yaw=ap.yaw())
    return ap.targets.hold


SETPOINT_OF_KIND: dict[ModeKind, Callable[[Autopilot], Setpoint]] = {
    "offboard": offboard,
    "guided": guided,
    "guided_nogps": guided,
    "hold": hold,
    "manual": hold,
    "takeoff": takeoff,
    "land": land,
    "rtl": rtl,
}
