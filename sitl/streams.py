"""Telemetry streams of the SITL: what PX4 streams on a MAVLink instance, at rates a client can change
with MAV_CMD_SET_MESSAGE_INTERVAL, all stamped with simulated time.

:class:`Snapshot` is everything a message needs at one instant (built by the runner from the truth
vehicle's measurement, the autopilot and the flight controller); :data:`BUILDERS` maps a message
id to a pure function ``(mav, snapshot) -> MAVLink message``; :class:`StreamScheduler` decides, per
link, which streams are due at a simulated time (drift-free: due times advance by whole intervals).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from pymavlink import mavextra
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.config import ConfigError
from quad_offboard.vehicle import rotation_matrix
from sitl.flavours import Flavour
from sitl.vehicle import HomeConfig, Measurement

M = mavlink
#: Earth magnetic field in NED (gauss) near PX4's default home (Zurich), for HIGHRES_IMU's magnetometer.
MAG_FIELD_NED_GAUSS = np.array([0.216, 0.008, 0.423])
#: Sensors reported present, enabled and healthy in SYS_STATUS.
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS)
#: PWM range used for SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS (rotor speed 0 .. rotor_speed_max).
PWM_MIN, PWM_MAX = 1000, 2000


@dataclass(frozen=True)
class Snapshot:
    """The state of the SITL at simulated time ``time_us`` as the streams report it."""

    time_us: int
    meas: Measurement
    home: HomeConfig
    # heartbeat
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    # flight controller
    attitude_target_q: tuple[float, float, float, float]
    attitude_target_rates: tuple[float, float, float]
    attitude_target_thrust: float
    rotor_speed_max: float
    flavour: str = "px4"
    system_id: int = 1
    #: a plain arm would be accepted (SYS_STATUS pre-arm check bit, MAVSDK's health.is_armable)
    armable: bool = True
    #: battery state of charge 0..1
    battery: float = 1.0
    #: Unix time (us) at simulated t = 0; 0: unknown
    epoch_us: int = 0

    @property
    def time_boot_ms(self) -> int:
        return self.time_us // 1000


# --- builders: pure functions of the snapshot -------------------------------------------------------


def heartbeat(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    return mav.heartbeat_encode(s.mav_type, s.autopilot, s.base_mode, s.custom_mode, s.system_status)


#: Simulated battery (PX4 SITL's): 4S LiPo, BAT1_V_CHARGED 4.05 V and BAT1_V_EMPTY 3.5 V a cell.
BATTERY_CELLS, CELL_V_FULL, CELL_V_EMPTY = 4, 4.05, 3.5


def cell_voltage(s: Snapshot) -> float:
    return CELL_V_EMPTY + (CELL_V_FULL - CELL_V_EMPTY) * s.battery


def sys_status(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    # no geofence: not present, not enabled, but healthy (not breached), as autopilots report it;
    # the pre-arm check bit is present and enabled, healthy when arming would be accepted (PX4)
    present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
    healthy = SENSORS | M.MAV_SYS_STATUS_GEOFENCE | (M.MAV_SYS_STATUS_PREARM_CHECK if s.armable else 0)
    mv = int(round(BATTERY_CELLS * cell_voltage(s) * 1000.0))
    return mav.sys_status_encode(present, present, healthy, 0, mv, -1, int(round(s.battery * 100.0)),
                                 0, 0, 0, 0, 0, 0)


def battery_status(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """Cell voltages (mV, unused cells UINT16_MAX), current and consumption unknown (-1)."""
    cells = [int(round(cell_voltage(s) * 1000.0))] * BATTERY_CELLS + [65535] * (10 - BATTERY_CELLS)
    return mav.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                     -1, -1, -1, int(round(s.battery * 100.0)), 0,
                                     M.MAV_BATTERY_CHARGE_STATE_OK)


def gps_raw_int(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """A perfect 3D fix at the true position (10 satellites, HDOP/VDOP 0.8/1.2), ground speed and
    course over ground."""
    lat, lon = _lat_lon(s)
    v = s.meas.velocity
    speed = math.hypot(float(v[0]), float(v[1]))
    cog = int(round(math.degrees(math.atan2(v[1], v[0])) * 100.0)) % 36000
    alt_mm = int(round((s.home.alt_m - float(s.meas.position[2])) * 1000.0))
    return mav.gps_raw_int_encode(s.time_us, M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                  int(round(lon * 1e7)), alt_mm, 80, 120, int(round(speed * 100.0)), cog, 10,
                                  alt_mm, 300, 500, 100, 0, 0)


def vfr_hud(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """Airspeed = ground speed (no wind estimate), heading (deg), throttle (% of the thrust target), AMSL
    altitude, climb rate. pymavlink's wait_gps_fix() waits for it."""
    v = s.meas.velocity
    speed = math.hypot(float(v[0]), float(v[1]))
    hdg = int(round(math.degrees(s.meas.euler[2]))) % 360
    throttle = int(round(100.0 * min(max(s.attitude_target_thrust, 0.0), 1.0)))
    amsl = s.home.alt_m - float(s.meas.position[2])
    return mav.vfr_hud_encode(speed, speed, hdg, throttle, amsl, -float(v[2]))


def altitude(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """AMSL, local (up) and relative to home; no terrain or distance sensor (NaN)."""
    up = -float(s.meas.position[2])
    amsl = s.home.alt_m + up
    return mav.altitude_encode(s.time_us, amsl, amsl, up, up, math.nan, math.nan)


def extended_sys_state(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    return mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, s.landed_state)


def attitude(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    e, w = s.meas.euler, s.meas.body_rates
    return mav.attitude_encode(s.time_boot_ms, e[0], e[1], e[2], w[0], w[1], w[2])


def attitude_quaternion(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    q, w = s.meas.q, s.meas.body_rates
    return mav.attitude_quaternion_encode(s.time_boot_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def local_position_ned(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    p, v = s.meas.position, s.meas.velocity
    return mav.local_position_ned_encode(s.time_boot_ms, p[0], p[1], p[2], v[0], v[1], v[2])


def odometry(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """Pose in LOCAL_NED, velocity and rates in BODY_FRD (the child frame), covariances unknown."""
    m = s.meas
    e = m.euler
    v_body = rotation_matrix(e[0], e[1], e[2]).T @ m.velocity
    nan21 = [math.nan] + [0.0] * 20
    return mav.odometry_encode(s.time_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                               m.position[0], m.position[1], m.position[2], list(m.q),
                               v_body[0], v_body[1], v_body[2], m.body_rates[0], m.body_rates[1],
                               m.body_rates[2], nan21, nan21, m.reset_counter % 256,
                               M.MAV_ESTIMATOR_TYPE_NAIVE, 100)


def _lat_lon(s: Snapshot) -> tuple[float, float]:
    p = s.meas.position
    return mavextra.gps_offset(s.home.lat_deg, s.home.lon_deg, float(p[1]), float(p[0]))


def global_position_int(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    lat, lon = _lat_lon(s)
    p, v = s.meas.position, s.meas.velocity
    hdg = int(round(math.degrees(s.meas.euler[2]) * 100.0)) % 36000
    return mav.global_position_int_encode(
        s.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round((s.home.alt_m - p[2]) * 1000.0)), int(round(-p[2] * 1000.0)),
        _i16(v[0] * 100.0), _i16(v[1] * 100.0), _i16(v[2] * 100.0), hdg)


def home_position(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """Home is the local NED origin, on the ground."""
    h = s.home
    return mav.home_position_encode(int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                                    int(round(h.alt_m * 1000.0)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                    0.0, 0.0, 0.0, s.time_us)


def highres_imu(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    """Accelerometer (specific force, body FRD), gyro, magnetometer and an ISA barometer."""
    m = s.meas
    e = m.euler
    mag = rotation_matrix(e[0], e[1], e[2]).T @ MAG_FIELD_NED_GAUSS
    alt_amsl = s.home.alt_m - float(m.position[2])
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt_amsl) ** 5.25588  # ISA troposphere
    temperature_c = 15.0 - 0.0065 * alt_amsl
    return mav.highres_imu_encode(s.time_us, m.accel[0], m.accel[1], m.accel[2], m.body_rates[0],
                                  m.body_rates[1], m.body_rates[2], mag[0], mag[1], mag[2], pressure_hpa,
                                  0.0, alt_amsl, temperature_c, 0x1FFF, 0)


def attitude_target(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    q, w = s.attitude_target_q, s.attitude_target_rates
    return mav.attitude_target_encode(s.time_boot_ms, 0, list(q), w[0], w[1], w[2], s.attitude_target_thrust)


def _pwm(s: Snapshot) -> list[int]:
    frac = np.clip(np.asarray(s.meas.rotor_speeds, float) / s.rotor_speed_max, 0.0, 1.0)
    return [int(round(PWM_MIN + (PWM_MAX - PWM_MIN) * f)) for f in frac]


def servo_output_raw(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    pwm = _pwm(s) + [0] * 4
    return mav.servo_output_raw_encode(s.time_us & 0xFFFFFFFF, 0, *pwm)


def actuator_output_status(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    pwm = [float(v) for v in _pwm(s)]
    return mav.actuator_output_status_encode(s.time_us, 0b1111, pwm + [0.0] * 28)


def system_time(mav: mavlink.MAVLink, s: Snapshot) -> mavlink.MAVLink_message:
    # Unix time advances with simulated time from the host's clock at start (PX4 SITL's GPS time)
    return mav.system_time_encode(s.epoch_us + s.time_us if s.epoch_us else 0, s.time_boot_ms)


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


Builder = Callable[[mavlink.MAVLink, Snapshot], mavlink.MAVLink_message]
BUILDERS: dict[int, Builder] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_ODOMETRY: odometry,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: highres_imu,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: attitude_target,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: actuator_output_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_ALTITUDE: altitude,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
}
#: name -> id for the streams a config file may name.
STREAM_IDS: dict[str, int] = {M.mavlink_map[i].msgname: i for i in BUILDERS}
#: The messages of a lockstep tick burst, in sending order (docs/lockstep.md): LOCAL_POSITION_NED last.
TICK_BURST = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_ODOMETRY,
              M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)


def stream_rates_from_config(rates: Mapping[str, float], where: str) -> dict[int, float]:
    """``{MESSAGE_NAME: Hz}`` from a config file -> ``{msg_id: Hz}`` with actionable errors."""
    import difflib

    out: dict[int, float] = {}
    for name, hz in rates.items():
        if name not in STREAM_IDS:
            hint = difflib.get_close_matches(name, list(STREAM_IDS), n=1)
            msg = f"{where}.{name}: not a stream of the SITL"
            msg += f" (did you mean {hint[0]!r}?)" if hint else f"; streams: {', '.join(STREAM_IDS)}"
            raise ConfigError(msg)
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not 0 <= hz <= 1000:
            raise ConfigError(f"{where}.{name}: rate must be a number of Hz in [0, 1000] (0 = off), "
                              f"got {hz!r}")
        out[STREAM_IDS[name]] = float(hz)
    return out


class StreamScheduler:
    """Per-link stream intervals in simulated microseconds (SET_MESSAGE_INTERVAL semantics)."""

    def __init__(self, default_rates_hz: Mapping[int, float]) -> None:
        self.defaults = {i: _interval_us(hz) for i, hz in default_rates_hz.items()}
        self.intervals: dict[int, int] = dict(self.defaults)
        self._next_due: dict[int, int] = {}
        #: streams a client switched off with interval -1 (they also leave the lockstep tick burst)
        self.disabled: set[int] = set()
        self._burst: tuple[int, ...] = TICK_BURST
        #: no stream is due before this simulated time (us): due() returns at once until then
        self._earliest_us = -_NEVER_US

    def set_interval(self, msg_id: int, interval_us: float, now_us: int) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, else the interval (us).
        Returns False if *msg_id* is not a stream of the SITL."""
        if msg_id not in BUILDERS or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.intervals[msg_id] = 0
            self.disabled.add(msg_id)
        elif interval_us == 0:
            self.intervals[msg_id] = self.defaults.get(msg_id, 0)
            self.disabled.discard(msg_id)
        else:
            self.intervals[msg_id] = max(1, int(round(interval_us)))
            self.disabled.discard(msg_id)
        self._next_due[msg_id] = now_us
        self._earliest_us = min(self._earliest_us, now_us)
        # the burst is computed here, once, not on every tick
        self._burst = tuple(i for i in TICK_BURST if i not in self.disabled) or TICK_BURST
        return True

    def burst(self) -> tuple[int, ...]:
        """The lockstep tick burst of this link (docs/lockstep.md): the messages of :data:`TICK_BURST` the
        client has not switched off with interval -1, in burst order; all four if it switched off all.
        A client that reads the whole state from ODOMETRY switches the other three off and gets one
        message per tick instead of four."""
        return self._burst

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL semantics: -1 disabled (or not a stream), else the interval in us."""
        iv = self.intervals.get(msg_id, 0)
        return iv if iv > 0 else -1

    def due(self, now_us: int) -> list[int]:
        """The streams due at *now_us*; each due time advances by whole intervals (no drift), and a
        stream that fell more than one interval behind is re-phased rather than burst."""
        if now_us < self._earliest_us:
            return []  # most ticks: nothing due (the fastest default stream is every 5th tick)
        out = []
        earliest = None
        for msg_id, iv in self.intervals.items():
            if iv <= 0:
                continue
            nxt = self._next_due.get(msg_id, now_us)
            if now_us >= nxt:
                out.append(msg_id)
                nxt += iv
                if nxt <= now_us:
                    nxt = now_us + iv
                self._next_due[msg_id] = nxt
            if earliest is None or nxt < earliest:
                earliest = nxt
        self._earliest_us = earliest if earliest is not None else _NEVER_US
        return out


_NEVER_US = 1 << 62


def _interval_us(hz: float) -> int:
    return int(round(1e6 / hz)) if hz > 0 else 0


def autopilot_version(mav: mavlink.MAVLink, flavour: Flavour, system_id: int) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION (sent on request only, not a stream): the capabilities the SITL has, the
    flavour's parameter encoding and version, a uid made of the system id."""
    caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | flavour.param_encoding_capability)
    return mav.autopilot_version_encode(caps, flavour.version, flavour.version, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                        0, 0, 0x5157AD0000 + system_id)
