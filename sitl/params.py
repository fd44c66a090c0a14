"""The SITL's own parameters, served over the MAVLink PARAM protocol (PARAM_REQUEST_LIST / READ / SET,
PARAM_VALUE) under the names the emulated autopilot uses (PX4: COM_OF_LOSS_T, MPC_THR_HOVER, ...;
ArduPilot: GUID_TIMEOUT, MOT_THST_HOVER, ...). The autopilot reads them by a flavour-independent
*key* in SI units (``table.get("offboard_loss_timeout_s")``), so one state machine serves both
flavours.

Integer parameters are encoded as PX4 does (the int32's bytes in the float field,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) for PX4 and as a plain value cast to float for
ArduPilot (PARAM_ENCODE_C_CAST), so MAVProxy, QGroundControl and MAVSDK decode them either way.
"""

from __future__ import annotations

import difflib
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.config import ConfigError

Flavour = Literal["px4", "ardupilot"]
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink ``name`` (<= 16 chars), flavour-independent ``key``, ``default`` in the
    parameter's own unit, ``scale`` from that unit to SI (e.g. 0.01 for cm/s), limits and whether a
    client may set it."""

    key: str
    name: str
    default: float
    description: str
    minimum: float = -math.inf
    maximum: float = math.inf
    integer: bool = False
    scale: float = 1.0
    readonly: bool = False

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")


def _common_specs(hover_throttle_truth: float, rotor_min: float, rotor_max: float, motor_tau_s: float,
                  thrust_max_n: float, roll_torque_max: float, yaw_torque_max: float,
                  lockstep_period_s: float, sysid: int, sysid_name: str, scenario_id: int = 0
                  ) -> list[ParamSpec]:
    """Parameters shared by both flavours (the SITL's own, prefix SITL_)."""
    return [
        ParamSpec("lockstep_period_s", "SITL_LOCKSTEP_T", lockstep_period_s,
                  "lockstep control period T (s), see docs/lockstep.md", 0.001, 1.0),
        ParamSpec("rotor_speed_min", "SITL_ROTOR_MIN", rotor_min, "rotor speed lower limit (rad/s)",
                  readonly=True),
        ParamSpec("rotor_speed_max", "SITL_ROTOR_MAX", rotor_max, "rotor speed upper limit (rad/s)",
                  readonly=True),
        ParamSpec("motor_tau_s", "SITL_MOTOR_TAU", motor_tau_s, "motor time constant (s)", readonly=True),
        ParamSpec("thrust_max_n", "SITL_THR_MAX_N", thrust_max_n,
                  "|F_z| at actuator thrust 1.0 (N)", readonly=True),
        ParamSpec("roll_torque_max_nm", "SITL_MXY_MAX_NM", roll_torque_max,
                  "|M_x|, |M_y| at actuator roll/pitch 1.0 (N m)", readonly=True),
        ParamSpec("yaw_torque_max_nm", "SITL_MZ_MAX_NM", yaw_torque_max,
                  "|M_z| at actuator yaw 1.0 (N m)", readonly=True),
        ParamSpec("rejected_setpoints", "SITL_REJ_CNT", 0, "setpoints rejected as invalid (counter)",
                  integer=True, readonly=True),
        ParamSpec("stale_setpoints", "SITL_LS_STALE", 0,
                  "lockstep setpoints dropped as stale/duplicate/foreign (counter)", integer=True,
                  readonly=True),
        ParamSpec("bad_frames", "SITL_BAD_FRAMES", 0,
                  "datagrams/frames that failed to parse: bad CRC, unknown id, garbage (counter)",
                  integer=True, readonly=True),
        ParamSpec("hover_throttle_truth", "SITL_THR_HOV_TRU", hover_throttle_truth,
                  "true hover thrust of the simulated plant (0..1)", readonly=True),
        ParamSpec("sysid", sysid_name, sysid, "MAVLink system id",
                  integer=True, readonly=True),
        ParamSpec("scenario_id", "SITL_SCEN_ID", scenario_id,
                  "fingerprint of the scenario the SITL runs (quad_offboard.scenario.scenario_fingerprint; "
                  "0: none); fly compares it with its own before engaging", integer=True, readonly=True),
    ]


def px4_specs(hover_throttle: float, **common) -> list[ParamSpec]:
    """The PX4 flavour's parameter table (names and defaults as in PX4 1.14)."""
    return [
        ParamSpec("offboard_loss_timeout_s", "COM_OF_LOSS_T", 1.0,
                  "offboard setpoint loss timeout (s)", 0.0, 60.0),
        ParamSpec("loss_action", "COM_OBL_RC_ACT", 4,
                  "offboard loss action after COM_FAIL_ACT_T: 0 Position, 1 Altitude, 2 Stabilized, "
                  "3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm", 0, 7, integer=True),
        ParamSpec("failsafe_delay_s", "COM_FAIL_ACT_T", 5.0,
                  "hold this long (s) before the failsafe action", 0.0, 25.0),
        ParamSpec("disarm_land_s", "COM_DISARM_LAND", 2.0,
                  "auto-disarm this long (s) after landing; <= 0 disables", -1.0, 20.0),
        ParamSpec("disarm_preflight_s", "COM_DISARM_PRFLT", 10.0,
                  "auto-disarm if no takeoff this long (s) after arming; <= 0 disables", -1.0, 20.0),
        ParamSpec("hover_throttle", "MPC_THR_HOVER", hover_throttle,
                  "hover thrust (0..1) the position controller feeds forward; SET_ATTITUDE_TARGET "
                  "thrust is |F_z| / SITL_THR_MAX_N", 0.1, 0.8),
        ParamSpec("land_speed_m_s", "MPC_LAND_SPEED", 0.7, "landing descent speed (m/s)", 0.1, 5.0),
        ParamSpec("takeoff_alt_m", "MIS_TAKEOFF_ALT", 2.5, "default takeoff altitude (m above home)",
                  0.0, 100.0),
        ParamSpec("rtl_return_alt_m", "RTL_RETURN_ALT", 2.0,
                  "RTL climbs to at least this altitude (m above home) before returning (PX4's default is "
                  "60 m; the SITL's keeps flights short)", 0.0, 150.0),
        *_common_specs(sysid_name="MAV_SYS_ID", **common),
    ]


def ardupilot_specs(hover_throttle: float, **common) -> list[ParamSpec]:
    """The ArduPilot (Copter 4.5) flavour's parameter table."""
    specs = [
        ParamSpec("offboard_loss_timeout_s", "GUID_TIMEOUT", 3.0,
                  "guided attitude-target timeout (s): then level and hold altitude", 0.1, 5.0),
        ParamSpec("guided_options", "GUID_OPTIONS", 0,
                  "bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, else a climb rate (0.5 = hold)",
                  0, 255, integer=True),
        ParamSpec("disarm_land_s", "DISARM_DELAY", 10.0, "auto-disarm delay after landing (s); 0 disables",
                  0.0, 127.0, integer=True),
        ParamSpec("hover_throttle", "MOT_THST_HOVER", hover_throttle, "hover thrust (0..1)", 0.125, 0.6875),
        ParamSpec("land_speed_m_s", "LAND_SPEED", 50.0, "landing descent speed (cm/s)", 30.0, 200.0,
                  scale=0.01),
    ]
    return specs + _common_specs(sysid_name="SYSID_THISMAV", **common)


class ParamTable:
    """The live parameter set: ordered (PARAM_VALUE index), typed, limited, with change callbacks."""

    def __init__(self, specs: list[ParamSpec], flavour: Flavour) -> None:
        self.flavour = flavour
        self.specs = list(specs)
        self._by_name = {s.name: s for s in self.specs}
        self._by_key = {s.key: s for s in self.specs}
        if len(self._by_name) != len(self.specs) or len(self._by_key) != len(self.specs):
            raise ValueError("duplicate parameter name or key")
        self._values = {s.name: float(s.default) for s in self.specs}
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self.on_change: list[Callable[[str, float], None]] = []

    # --- access --------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.specs)

    def has_key(self, key: str) -> bool:
        return key in self._by_key

    def get(self, key: str) -> float:
        """Value of the parameter with flavour-independent *key*, in SI units."""
        spec = self._by_key[key]
        return self._values[spec.name] * spec.scale

    def get_or(self, key: str, default: float) -> float:
        return self.get(key) if key in self._by_key else default

    def value(self, name: str) -> float:
        """Raw value of parameter *name* (its own unit)."""
        return self._values[name]

    def set_internal(self, key: str, value: float) -> None:
        """Update a parameter from inside the SITL (counters); no limit check, no callbacks."""
        self._values[self._by_key[key].name] = float(value)

    def apply_overrides(self, overrides: Mapping[str, float], where: str = "params") -> None:
        """Apply ``params:`` from a config file: unknown names and out-of-range values are errors."""
        for name, value in overrides.items():
            spec = self._by_name.get(name)
            if spec is None:
                hint = difflib.get_close_matches(name, list(self._by_name), n=1)
                msg = f"{where}.{name}: unknown {self.flavour} SITL parameter"
                msg += f" (did you mean {hint[0]!r}?)" if hint else f"; known: {', '.join(self._by_name)}"
                raise ConfigError(msg)
            err = self._check(spec, value)
            if err:
                raise ConfigError(f"{where}.{name}: {err}")
            self._values[name] = float(value)

    def set(self, name: str, value: float) -> str | None:
        """PARAM_SET: returns None on success, else why the value was refused (the value is unchanged)."""
        spec = self._by_name.get(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        if spec.readonly:
            return f"{name} is read-only"
        err = self._check(spec, value)
        if err:
            return f"{name}: {err}"
        self._values[name] = float(round(value) if spec.integer else value)
        for cb in self.on_change:
            cb(spec.key, self.get(spec.key))
        return None

    @staticmethod
    def _check(spec: ParamSpec, value: float) -> str | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"value must be a finite number, got {value!r}"
        if spec.integer and float(value) != round(value):
            return f"must be an integer, got {value}"
        if not spec.minimum <= value <= spec.maximum:
            return f"{value:g} out of range [{spec.minimum:g}, {spec.maximum:g}]"
        return None

    # --- MAVLink encoding ------------------------------------------------------------------------------

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def name_at(self, index: int) -> str | None:
        return self.specs[index].name if 0 <= index < len(self.specs) else None

    def param_type(self, name: str) -> int:
        return INT32 if self._by_name[name].integer else REAL32

    def encode_value(self, name: str) -> float:
        """The float that goes into PARAM_VALUE.param_value for *name*."""
        v = self._values[name]
        if not self._by_name[name].integer:
            return v
        if self.flavour == "px4":  # PARAM_ENCODE_BYTEWISE: the int32's bytes in the float
            return struct.unpack("<f", struct.pack("<i", int(v)))[0]
        return float(int(v))

    def decode_value(self, name: str, raw: float, param_type: int) -> float:
        """The value a PARAM_SET carries, decoded by the flavour's encoding."""
        spec = self._by_name.get(name)
        if spec is None or not spec.integer:
            return raw
        if self.flavour == "px4" and param_type != REAL32:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return raw
