"""Autopilot emulation: modes, arming, commands, offboard proof of life and failsafe, PX4 or ArduPilot.

The :class:`Autopilot` is a state machine on simulated time. It never touches sockets: the runner
hands it decoded commands and setpoint messages and sends what it says (ACKs, heartbeats, STATUSTEXTs).
Every control period it picks the setpoint (:mod:`sitl.setpoints`) the internal flight controller
flies: the client's last valid offboard setpoint in OFFBOARD / GUIDED(_NOGPS), or its own HOLD,
TAKEOFF, LAND and RTL built on the internal position controller, so a failsafe really brings the
vehicle down. What differs between PX4 and ArduPilot (modes, mode numbers, arming rules, take-off,
failsafe, which mode takes which setpoint) is the :class:`~sitl.flavours.Flavour` object's; reading the
setpoint messages is :mod:`sitl.decoding`'s.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl import decoding
from sitl.builtin_modes import SETPOINT_OF_KIND, ModeTargets
from sitl.flavours import FLAVOURS, CommandResult, Flavour, ModeInfo, ModeKind, px4_custom_mode
from sitl.params import ParamTable
from sitl.setpoints import (
    AttitudeSetpoint,
    IdleSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    Setpoint,
    SetpointError,
)
from sitl.vehicle import HomeConfig, Measurement

log = logging.getLogger(__name__)

M = mavlink
ARM_FORCE_MAGIC = 21196
__all__ = ["ARM_FORCE_MAGIC", "Autopilot", "CommandResult", "ModeInfo", "ModeKind", "SetpointResult",
           "px4_custom_mode"]


@dataclass(frozen=True)
class SetpointResult:
    """Outcome of an offboard setpoint message: ``accepted`` (valid; proof of life when ``used``),
    ``used`` False when the current mode of this flavour does not take it (ArduPilot outside GUIDED),
    ``ignored`` (not for us, or a message this flavour does not know), or rejected with ``error``."""

    accepted: bool
    used: bool = True
    ignored: bool = False
    error: str | None = None
    stamp: int = 0
    stamp_unit: Literal["ms", "us"] = "ms"


#: PX4 SITL's battery simulator defaults (SIM_BAT_DRAIN, SIM_BAT_MIN_PCT)
BATTERY_DRAIN_S = 60.0
BATTERY_MIN = 0.5


class Battery:
    """PX4 SITL's battery simulator: the state of charge 0..1 drains while armed over
    :data:`BATTERY_DRAIN_S` down to :data:`BATTERY_MIN`, and is full again once disarmed."""

    def __init__(self) -> None:
        self.charge = 1.0
        self._t: float | None = None

    def update(self, now: float, armed: bool) -> None:
        if armed and self._t is not None:
            self.charge = max(BATTERY_MIN, self.charge - max(0.0, now - self._t) / BATTERY_DRAIN_S)
        elif not armed:
            self.charge = 1.0
        self._t = now


class Autopilot:
    """PX4 / ArduPilot-like mode logic on simulated time (seconds)."""

    def __init__(self, flavour: Literal["px4", "ardupilot"] | Flavour, params: ParamTable, home: HomeConfig,
                 system_id: int = 1, component_id: int = 1) -> None:
        self.flavour: Flavour = FLAVOURS[flavour] if isinstance(flavour, str) else flavour
        self.params = params
        self.home = home
        self.system_id = system_id
        self.component_id = component_id
        self.modes = self.flavour.modes
        self.autopilot_type = self.flavour.autopilot_type
        self.mav_type = M.MAV_TYPE_QUADROTOR
        self.armed = False
        self.mode = self.mode_named(self.flavour.boot_mode)
        #: the last mode asked for that does not prevent arming (not LAND, RTL, TAKEOFF); a
        #: disarm in LAND/RTL/TAKEOFF returns to it, as PX4's user mode intention does
        self._after_disarm = self.mode
        self._battery = Battery()
        self.failsafe = False
        self.failsafe_since: float | None = None
        self.failsafe_action_done = False
        self.crashed = False
        self.armed_at: float | None = None
        self.took_off = False
        self.landed_since: float | None = None
        self.guided_timed_out = False
        # offboard input
        self.setpoint: Setpoint | None = None
        self.setpoint_time: float | None = None
        self.attitude_target_time: float | None = None
        self.position_target: PositionSetpoint | None = None
        self.last_thrust: float | None = None
        self.rejected = 0
        # built-in mode targets
        self.targets = ModeTargets()
        self.takeoff_alt: float | None = None
        self.meas: Measurement | None = None
        self.landed = True
        self.now = 0.0
        #: set when the heartbeat must be sent at once (mode or arming changed)
        self.heartbeat_due = True
        #: (severity, text) for STATUSTEXT, drained by the runner
        self.messages: list[tuple[int, str]] = []
        self._warned: set[str] = set()

    # --- modes --------------------------------------------------------------------------------------------

    def mode_named(self, name: str) -> ModeInfo:
        return self.flavour.mode_named(name)

    @property
    def in_offboard(self) -> bool:
        """True in the mode that flies the client's setpoints (OFFBOARD / GUIDED / GUIDED_NOGPS)."""
        return self.mode.kind in ("offboard", "guided", "guided_nogps")

    def stream_live(self, now: float | None = None) -> bool:
        """A valid setpoint arrived within the loss timeout (COM_OF_LOSS_T / GUID_TIMEOUT)."""
        now = self.now if now is None else now
        return self.setpoint_time is not None and \
            now - self.setpoint_time <= self.params.get("offboard_loss_timeout_s")

    def say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text))

    def enter(self, mode: ModeInfo, reason: str | None = None) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s at sim t=%.2f s%s", self.mode.name, mode.name, self.now,
                     f" ({reason})" if reason else "")
            self.mode = mode
            self.heartbeat_due = True
            if reason:
                self.say(M.MAV_SEVERITY_INFO, f"{mode.name}: {reason}")
        self.targets = ModeTargets()
        self.guided_timed_out = False
        if mode.kind in ("guided", "guided_nogps"):
            self.position_target = None
            self.attitude_target_time = None

    def request_mode(self, custom_mode: int) -> CommandResult:
        """A mode change asked for by a client (DO_SET_MODE or SET_MODE)."""
        mode = self.flavour.by_custom.get(custom_mode)
        if mode is None:
            return CommandResult(M.MAV_RESULT_DENIED, text=f"unknown {self.flavour.name} mode 0x{custom_mode:x}")
        if self.armed:
            if mode.kind == "manual":
                return CommandResult(M.MAV_RESULT_DENIED,
                                     text=f"{mode.name} needs manual control input (no RC in the SITL)")
            if self.flavour.offboard_needs_stream and mode.kind == "offboard" and not self.stream_live():
                return CommandResult(M.MAV_RESULT_TEMPORARILY_REJECTED,
                                     text="OFFBOARD rejected: no offboard setpoint stream")
        self.failsafe = False
        self.failsafe_since = None
        if mode.kind not in ("land", "rtl", "takeoff"):
            self._after_disarm = mode
        if mode.kind == "takeoff":
            self.takeoff_alt = self.params.get("takeoff_alt_m") if self.params.has_key("takeoff_alt_m") \
                else 2.5
        self.enter(mode)
        self.heartbeat_due = True
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    # --- arming ---------------------------------------------------------------------------------------

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult(M.MAV_RESULT_ACCEPTED)
        if self.crashed:
            return CommandResult(M.MAV_RESULT_DENIED, text="Arming denied: vehicle crashed, restart the SITL")
        if not force:
            if self.mode.kind == "manual":
                return CommandResult(M.MAV_RESULT_DENIED,
                                     text=f"Arming denied: {self.mode.name} needs manual control input")
            if self.mode.kind in ("land", "rtl"):
                return CommandResult(M.MAV_RESULT_DENIED, text=f"Arming denied: not in {self.mode.name}")
            if self.flavour.offboard_needs_stream and self.mode.kind == "offboard" and not self.stream_live():
                return CommandResult(M.MAV_RESULT_DENIED, text="Arming denied: no offboard setpoint stream")
        self.armed = True
        self.armed_at = self.now
        self.took_off = not self.landed
        self.landed_since = self.now if self.landed else None
        self.targets.hold = None
        self.heartbeat_due = True
        self.say(M.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if force else ""))
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    def disarm(self, force: bool = False, reason: str = "") -> CommandResult:
        if not self.armed:
            return CommandResult(M.MAV_RESULT_ACCEPTED)
        if not force and not self.landed:
            return CommandResult(M.MAV_RESULT_DENIED, text="Disarming denied: not landed (force with 21196)")
        self.armed = False
        self.armed_at = None
        self.failsafe = False
        self.failsafe_since = None
        self.heartbeat_due = True
        self.say(M.MAV_SEVERITY_INFO, "Disarmed" + (f": {reason}" if reason else ""))
        if self.flavour.disarm_leaves_no_arm_modes and self.mode.kind in ("land", "rtl", "takeoff"):
            self.enter(self._after_disarm)  # as PX4 leaves the modes that prevent arming on disarm
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    @property
    def armable(self) -> bool:
        """Whether a (not forced) arm would be accepted now: SYS_STATUS's pre-arm check bit."""
        if self.crashed or self.mode.kind in ("manual", "land", "rtl"):
            return False
        return not (self.flavour.offboard_needs_stream and self.mode.kind == "offboard" and not self.stream_live())

    # --- commands ------------------------------------------------------------------------------------------

    def handle_command(self, command: int, p: list[float]) -> CommandResult:
        """COMMAND_LONG / COMMAND_INT (params p1..p7, unused ones may be NaN)."""
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = math.isfinite(p[1]) and int(round(p[1])) == ARM_FORCE_MAGIC
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                return CommandResult(M.MAV_RESULT_DENIED,
                                     text="ARM_DISARM: param1 must be 1 (arm) or 0 (disarm)")
            return self.arm(force) if p[0] == 1.0 else self.disarm(force)
        if command == M.MAV_CMD_DO_SET_MODE:
            return self.flavour.set_mode(self, p)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            return self.flavour.takeoff(self, p[6])
        if command == M.MAV_CMD_NAV_LAND:
            return self.request_mode(self.mode_named(self.flavour.land_mode).custom_mode)
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode(self.mode_named(self.flavour.rtl_mode).custom_mode)
        if command == M.MAV_CMD_DO_REPOSITION:
            return self.flavour.reposition(self, p)
        return CommandResult(M.MAV_RESULT_UNSUPPORTED)

    # --- setpoints -----------------------------------------------------------------------------------------

    def handle_setpoint(self, msg: mavlink.MAVLink_message) -> SetpointResult:
        """SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED / SET_ACTUATOR_CONTROL_TARGET.

        A valid setpoint is proof of life and becomes the offboard setpoint; an invalid one (NaN, Inf,
        out of range, nothing to fly) is rejected and counted and changes nothing."""
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return SetpointResult(False, ignored=True)
        kind = msg.get_type()
        try:
            if kind == "SET_ATTITUDE_TARGET":
                thrust = decoding.attitude_thrust(msg, self.last_thrust, self.params.get("hover_throttle"))
                note = self.flavour.attitude_target_note(self)
                if note:
                    self._warn_once(note)
                sp = decoding.attitude_setpoint(msg, thrust)
                stamp, unit = msg.time_boot_ms, "ms"
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                here = None if self.meas is None else self.position()
                sp = decoding.position_setpoint(msg, here, self.yaw())
                stamp, unit = msg.time_boot_ms, "ms"
            elif kind == "SET_ACTUATOR_CONTROL_TARGET" and self.flavour.actuator_controls:
                sp = decoding.actuator_setpoint(msg)
                stamp, unit = msg.time_usec, "us"
            else:
                return SetpointResult(False, ignored=True)
        except SetpointError as exc:
            self.rejected += 1
            self.params.set_internal("rejected_setpoints", self.rejected)
            return SetpointResult(False, error=f"{kind}: {exc}")
        return SetpointResult(True, used=self._store(sp), stamp=int(stamp), stamp_unit=unit)

    def _store(self, sp: Setpoint) -> bool:
        if not self.flavour.takes_setpoint(self, sp):
            return False
        self.setpoint = sp
        self.setpoint_time = self.now
        if isinstance(sp, (AttitudeSetpoint, RatesSetpoint)):
            self.last_thrust = sp.thrust
        return True

    def _warn_once(self, text: str) -> None:
        if text not in self._warned:
            self._warned.add(text)
            self.say(M.MAV_SEVERITY_WARNING, text)

    # --- the periodic update --------------------------------------------------------------------------

    def position(self) -> np.ndarray:
        return np.zeros(3) if self.meas is None else np.asarray(self.meas.position, float)

    def yaw(self) -> float:
        return 0.0 if self.meas is None else float(self.meas.euler[2])

    def observe(self, now: float, meas: Measurement, landed: bool, crashed: bool,
                crash_reason: str | None = None) -> None:
        """Take in the vehicle's state at simulated time *now* (before :meth:`update`)."""
        self._battery.update(now, self.armed)
        self.now = now
        if self.meas is not None and meas.reset_counter != self.meas.reset_counter:
            # the estimator reset its frame: a held position of the old frame would send the vehicle
            # the jump's distance away; hold where the vehicle is, in the new frame
            self.targets.hold = None
        self.meas = meas
        self.landed = landed
        if crashed and not self.crashed:
            self.crashed = True
            self.say(M.MAV_SEVERITY_CRITICAL, f"Crash detected: {crash_reason or 'impact'}")
            if self.armed:
                self.disarm(force=True, reason="crash")
            self.heartbeat_due = True
        elif not crashed:
            self.crashed = False

    def update(self) -> Setpoint:
        """Run the mode logic at the current simulated time and return what the flight controller flies."""
        now = self.now
        self._failsafe_logic(now)
        self._landing_logic(now)
        if not self.armed:
            return IdleSetpoint()
        fly = SETPOINT_OF_KIND.get(self.mode.kind)
        return IdleSetpoint() if fly is None else fly(self)

    def _failsafe_logic(self, now: float) -> None:
        if self.armed:
            self.flavour.failsafe(self, now)

    def _landing_logic(self, now: float) -> None:
        if not self.armed:
            self.landed_since = None
            return
        if not self.landed:
            self.took_off = True
            self.landed_since = None
            return
        if self.landed_since is None:
            self.landed_since = now
        if self.took_off or self.mode.kind == "land":
            delay = self.params.get("disarm_land_s")
            if delay > 0 and now - self.landed_since >= delay:
                self.disarm(force=True, reason="landed")
        else:
            delay = self.params.get_or("disarm_preflight_s", 0.0)
            if delay > 0 and self.armed_at is not None and now - self.armed_at >= delay:
                self.disarm(force=True, reason="no takeoff")

    # --- heartbeat and status ------------------------------------------------------------------------------

    @property
    def base_mode(self) -> int:
        bm = self.flavour.base_mode(self.mode)
        if self.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    @property
    def battery(self) -> float:
        """Simulated battery state of charge 0..1 (:class:`Battery`)."""
        return self._battery.charge

    @property
    def system_status(self) -> int:
        if self.failsafe or self.crashed:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode.kind == "takeoff":
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.armed and (self.mode.kind == "land" or (self.mode.kind == "rtl" and self.targets.rtl_landing)):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR
