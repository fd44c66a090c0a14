"""The autopilots the SITL emulates, one object each: what PX4 (1.14) and ArduPilot (Copter 4.5) do
differently, so that :class:`sitl.autopilot.Autopilot` is one state machine for both.

A flavour holds its mode table (name, heartbeat custom_mode, kind of behaviour), its boot, hold, land and
return modes, its HEARTBEAT identity and version, its parameter table, and the rules that differ: how
DO_SET_MODE is read, whether the offboard mode needs a live setpoint stream to be entered or armed in,
what a take-off command does, which offboard setpoints each mode takes, the offboard-loss failsafe, and
whether a disarm leaves the modes that prevent arming. A new flavour is one subclass of :class:`Flavour`
here, added to :data:`FLAVOURS`, with its parameter table in :mod:`sitl.params`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.params import ParamSpec, ardupilot_specs, px4_specs
from sitl.setpoints import PositionSetpoint, Setpoint

if TYPE_CHECKING:
    from sitl.autopilot import Autopilot

M = mavlink
#: pymavlink's flat-earth radius (mavextra.gps_offset), so DO_REPOSITION inverts GLOBAL_POSITION_INT
EARTH_RADIUS_M = 6378100.0
ModeKind = Literal["offboard", "guided", "guided_nogps", "hold", "takeoff", "land", "rtl", "manual"]


@dataclass(frozen=True)
class ModeInfo:
    """A flight mode: its name, its heartbeat custom_mode and what the autopilot does in it."""

    name: str
    custom_mode: int
    kind: ModeKind


@dataclass(frozen=True)
class CommandResult:
    """What to answer a command with: the MAV_RESULT, messages to send to the requester after the
    ACK (by id), and an optional STATUSTEXT explaining a refusal."""

    result: int
    send: tuple[int, ...] = ()
    text: str | None = None


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's custom_mode layout: main << 16 | sub << 24."""
    return (main << 16) | (sub << 24)


def finite_all(values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


class Flavour:
    """The behaviour common to both autopilots; subclasses set the tables and override the rules."""

    name: str
    autopilot_type: int
    modes: tuple[ModeInfo, ...]
    boot_mode: str
    #: where a finished take-off or the offboard-loss failsafe goes
    hold_mode: str
    land_mode: str
    rtl_mode: str
    #: AUTOPILOT_VERSION flight_sw_version / middleware_sw_version
    version: int
    #: how PARAM_VALUE carries integers (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_*)
    param_encoding_capability: int
    param_specs: Callable[..., list[ParamSpec]]
    #: entering or arming in the offboard mode needs a live setpoint stream
    offboard_needs_stream: bool = False
    #: a disarm in LAND / RTL / TAKEOFF returns to the last mode asked for that allows arming
    disarm_leaves_no_arm_modes: bool = False
    #: SET_ACTUATOR_CONTROL_TARGET is understood (otherwise ignored)
    actuator_controls: bool = False

    def __init__(self) -> None:
        self.by_custom = {m.custom_mode: m for m in self.modes}

    def mode_named(self, name: str) -> ModeInfo:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def base_mode(self, mode: ModeInfo) -> int:
        """HEARTBEAT base_mode flags of *mode*, without SAFETY_ARMED."""
        return M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def set_mode(self, ap: Autopilot, p: list[float]) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with params p1..p7."""
        raise NotImplementedError

    def takeoff(self, ap: Autopilot, alt: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF with param7 *alt*."""
        raise NotImplementedError

    def takes_setpoint(self, ap: Autopilot, sp: Setpoint) -> bool:
        """Whether the current mode flies the valid offboard setpoint *sp* (and its proof of life)."""
        return True

    def attitude_target_note(self, ap: Autopilot) -> str | None:
        """A warning (said once) about how an attitude target is flown here, if any."""
        return None

    def reposition(self, ap: Autopilot, p: list[float]) -> CommandResult:
        """MAV_CMD_DO_REPOSITION (params p1..p7): not understood unless the flavour says otherwise."""
        return CommandResult(M.MAV_RESULT_UNSUPPORTED)

    def failsafe(self, ap: Autopilot, now: float) -> None:
        """The offboard-loss failsafe, each tick while armed."""


class Px4(Flavour):
    """PX4 1.14: custom_mode = main << 16 | sub << 24; OFFBOARD is entered only with a live setpoint
    stream while armed (mode changes are free while disarmed); after COM_OF_LOSS_T without a valid
    setpoint it fails safe to HOLD (system_status CRITICAL), and after COM_FAIL_ACT_T of hold it takes
    the COM_OBL_RC_ACT action (default Land)."""

    name = "px4"
    autopilot_type = M.MAV_AUTOPILOT_PX4
    modes = (
        ModeInfo("MANUAL", px4_custom_mode(1), "manual"),
        ModeInfo("ALTCTL", px4_custom_mode(2), "hold"),
        ModeInfo("POSCTL", px4_custom_mode(3), "hold"),
        ModeInfo("AUTO.TAKEOFF", px4_custom_mode(4, 2), "takeoff"),
        ModeInfo("AUTO.LOITER", px4_custom_mode(4, 3), "hold"),
        ModeInfo("AUTO.RTL", px4_custom_mode(4, 5), "rtl"),
        ModeInfo("AUTO.LAND", px4_custom_mode(4, 6), "land"),
        ModeInfo("ACRO", px4_custom_mode(5), "manual"),
        ModeInfo("OFFBOARD", px4_custom_mode(6), "offboard"),
        ModeInfo("STABILIZED", px4_custom_mode(7), "manual"),
    )
    boot_mode = hold_mode = "AUTO.LOITER"
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    version = (1 << 24) | (14 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
    param_encoding_capability = M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    param_specs = staticmethod(px4_specs)
    offboard_needs_stream = True
    disarm_leaves_no_arm_modes = True
    actuator_controls = True

    def set_mode(self, ap: Autopilot, p: list[float]) -> CommandResult:
        """p1 base mode with CUSTOM_MODE_ENABLED, p2 main mode, p3 sub mode (AUTO alone: hold)."""
        base_mode, main, sub = p[0], p[1], p[2]
        if not finite_all((base_mode, main)) or not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandResult(M.MAV_RESULT_DENIED,
                                 text="DO_SET_MODE: param1 needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)")
        sub_i = int(sub) if math.isfinite(sub) else 0
        main_i = int(main)
        if main_i == 4 and sub_i == 0:
            sub_i = 3  # AUTO without a sub mode: hold
        return ap.request_mode(px4_custom_mode(main_i, sub_i))

    def takeoff(self, ap: Autopilot, alt: float) -> CommandResult:
        """AUTO.TAKEOFF to param7 (AMSL); NaN (MAVSDK's default) or at/below home: MIS_TAKEOFF_ALT above home."""
        rel = alt - ap.home.alt_m if math.isfinite(alt) else math.nan
        target = rel if math.isfinite(rel) and rel > 0.5 else ap.params.get("takeoff_alt_m")
        result = ap.request_mode(self.mode_named("AUTO.TAKEOFF").custom_mode)
        if result.result == M.MAV_RESULT_ACCEPTED:
            ap.takeoff_alt = target
        return result

    def reposition(self, ap: Autopilot, p: list[float]) -> CommandResult:
        """DO_REPOSITION (MAVSDK's goto_location): p2 bit 0 switches to the hold mode, p4 yaw (NaN:
        keep; PX4 reads it in radians, which MAVSDK sends), p5/p6 latitude/longitude (deg), p7 altitude AMSL
        (NaN: keep). Flown when armed and in the air in a hold mode; on the ground only the mode changes
        (PX4's Hold does not take off)."""
        change_mode = math.isfinite(p[1]) and int(p[1]) & 1
        if not change_mode and ap.mode.kind != "hold":
            return CommandResult(M.MAV_RESULT_ACCEPTED)  # PX4: the target applies once in Hold
        if change_mode:
            result = ap.request_mode(self.mode_named(self.hold_mode).custom_mode)
            if result.result != M.MAV_RESULT_ACCEPTED:
                return result
        cur = ap.position()
        north, east = float(cur[0]), float(cur[1])
        if math.isfinite(p[4]) and math.isfinite(p[5]):
            lat0 = math.radians(ap.home.lat_deg)
            north = math.radians(p[4] - ap.home.lat_deg) * EARTH_RADIUS_M
            east = math.radians(p[5] - ap.home.lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
        down = min(float(cur[2]), 0.0)
        if math.isfinite(p[6]):
            down = min(-(p[6] - ap.home.alt_m), 0.0)
        yaw = float(p[3]) if math.isfinite(p[3]) else ap.yaw()  # radians, as PX4 and MAVSDK use it
        if ap.armed and not ap.landed:
            ap.targets.hold = PositionSetpoint(position=(north, east, down), yaw=yaw)
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    def failsafe(self, ap: Autopilot, now: float) -> None:
        if ap.mode.kind == "offboard" and not ap.stream_live(now):
            ap.failsafe = True
            ap.failsafe_since = now
            ap.failsafe_action_done = False
            ap.enter(self.mode_named(self.hold_mode))
            ap.say(M.MAV_SEVERITY_CRITICAL, "Failsafe: offboard setpoints lost, holding")
            ap.heartbeat_due = True
        if ap.failsafe and not ap.failsafe_action_done and ap.failsafe_since is not None \
                and now - ap.failsafe_since >= ap.params.get("failsafe_delay_s"):
            ap.failsafe_action_done = True
            action = int(ap.params.get("loss_action"))
            if action in (3, 4):
                ap.enter(self.mode_named(self.rtl_mode if action == 3 else self.land_mode))
                ap.say(M.MAV_SEVERITY_CRITICAL, f"Failsafe: {'returning' if action == 3 else 'landing'}")
            elif action in (6, 7):
                ap.disarm(force=True, reason="failsafe " + ("terminate" if action == 6 else "disarm"))
            ap.heartbeat_due = True


class ArduPilot(Flavour):
    """ArduPilot Copter 4.5: custom_mode = mode number; SET_ATTITUDE_TARGET in GUIDED and GUIDED_NOGPS,
    SET_POSITION_TARGET_LOCAL_NED in GUIDED; take-off only in GUIDED and armed; after GUID_TIMEOUT
    without an attitude target it levels and holds (Copter's behaviour), staying in the mode."""

    name = "ardupilot"
    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes = (
        ModeInfo("STABILIZE", 0, "manual"),
        ModeInfo("ALT_HOLD", 2, "hold"),
        ModeInfo("GUIDED", 4, "guided"),
        ModeInfo("LOITER", 5, "hold"),
        ModeInfo("RTL", 6, "rtl"),
        ModeInfo("LAND", 9, "land"),
        ModeInfo("POSHOLD", 16, "hold"),
        ModeInfo("BRAKE", 17, "hold"),
        ModeInfo("GUIDED_NOGPS", 20, "guided_nogps"),
    )
    boot_mode = hold_mode = "LOITER"
    land_mode = "LAND"
    rtl_mode = "RTL"
    version = (4 << 24) | (5 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
    param_encoding_capability = M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    param_specs = staticmethod(ardupilot_specs)

    def base_mode(self, mode: ModeInfo) -> int:
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode.kind in ("guided", "guided_nogps"):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        return bm

    def set_mode(self, ap: Autopilot, p: list[float]) -> CommandResult:
        """p2 the mode number."""
        if not finite_all(p[:2]):
            return CommandResult(M.MAV_RESULT_DENIED, text="DO_SET_MODE: param2 must be the mode number")
        return ap.request_mode(int(p[1]))

    def takeoff(self, ap: Autopilot, alt: float) -> CommandResult:
        """GUIDED and armed: climb to param7 m above home where the vehicle stands."""
        if ap.mode.kind != "guided" or not ap.armed:
            return CommandResult(M.MAV_RESULT_FAILED, text="Takeoff needs GUIDED and armed")
        if not math.isfinite(alt) or alt <= 0:
            return CommandResult(M.MAV_RESULT_DENIED,
                                 text="Takeoff: param7 must be the altitude (m) above home")
        pos = ap.position()
        ap.position_target = PositionSetpoint(position=(pos[0], pos[1], -alt), yaw=ap.yaw())
        ap.took_off = True
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    def takes_setpoint(self, ap: Autopilot, sp: Setpoint) -> bool:
        """Position targets in GUIDED, attitude targets in GUIDED and GUIDED_NOGPS (their own timeout)."""
        if isinstance(sp, PositionSetpoint):
            if ap.mode.kind != "guided":
                return False
            ap.position_target = sp
            ap.attitude_target_time = None
        else:
            if ap.mode.kind not in ("guided", "guided_nogps"):
                return False
            ap.attitude_target_time = ap.now
            ap.guided_timed_out = False
        return True

    def attitude_target_note(self, ap: Autopilot) -> str | None:
        if not int(ap.params.get("guided_options")) & 8:
            return "GUID_OPTIONS bit 3 clear: thrust is flown as thrust (climb-rate thrust is not emulated)"
        return None


FLAVOURS: dict[str, Flavour] = {f.name: f for f in (Px4(), ArduPilot())}
