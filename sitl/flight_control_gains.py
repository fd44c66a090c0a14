"""Gains and limits of the SITL's internal PX4-like cascade (:mod:`sitl.flight_control`), read from the
``flight_control:`` section of a SITL config (PX4 parameter names in the field docs)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from quad_offboard.config import ConfigError, build_dataclass
from quad_offboard.control.px4.rate_control import RateControlGains

#: the shared rate loop's defaults: the SITL's rate gains default to them (one autopilot, two entry points)
_RC = RateControlGains()


@dataclass(frozen=True)
class FlightControlGains:
    """Gains and limits of the internal controllers (PX4 parameter names in brackets; PX4 defaults
    where PX4 has one). Velocity gains are in (m/s^2)/(m/s); rate gains in PX4's units, normalised
    torque per rad/s of error, with the defaults of :class:`RateControlGains` (the in-process rate loop's)."""

    pos_p_xy: float = 0.95          # MPC_XY_P
    pos_p_z: float = 1.0            # MPC_Z_P
    vel_p_xy: float = 1.8           # MPC_XY_VEL_P_ACC
    vel_i_xy: float = 0.4           # MPC_XY_VEL_I_ACC
    vel_d_xy: float = 0.2           # MPC_XY_VEL_D_ACC
    vel_p_z: float = 4.0            # MPC_Z_VEL_P_ACC
    vel_i_z: float = 2.0            # MPC_Z_VEL_I_ACC
    vel_d_z: float = 0.0            # MPC_Z_VEL_D_ACC
    vel_max_xy: float = 5.0         # MPC_XY_VEL_MAX (cruise)
    vel_max_up: float = 3.0         # MPC_Z_VEL_MAX_UP
    vel_max_down: float = 1.5       # MPC_Z_VEL_MAX_DN
    #: the velocity setpoint is slew-limited to these accelerations and the slope is fed forward, so a
    #: position step is flown as a ramp (PX4 smooths its auto-mode setpoints the same way)
    acc_max_xy: float = 3.0         # MPC_ACC_HOR
    acc_max_up: float = 4.0         # MPC_ACC_UP_MAX
    acc_max_down: float = 3.0       # MPC_ACC_DOWN_MAX
    tilt_max_deg: float = 45.0      # MPC_TILTMAX_AIR
    thrust_min: float = 0.12        # MPC_THR_MIN
    thrust_max: float = 1.0         # MPC_THR_MAX
    att_p_roll: float = 6.5         # MC_ROLL_P
    att_p_pitch: float = 6.5        # MC_PITCH_P
    att_p_yaw: float = 2.8          # MC_YAW_P
    yaw_weight: float = 0.4         # MC_YAW_WEIGHT
    rate_max_rp_deg_s: float = 220.0   # MC_ROLLRATE_MAX / MC_PITCHRATE_MAX
    rate_max_yaw_deg_s: float = 200.0  # MC_YAWRATE_MAX
    yaw_rate_auto_max_deg_s: float = 45.0  # MPC_YAWRAUTO_MAX: heading changes of position setpoints
    #: fraction of the yaw authority (yaw_torque_max / J_z) the attitude loop may plan to brake with
    yaw_decel_fraction: float = 0.5
    rate_p_rp: float = _RC.p[0]         # MC_ROLLRATE_P = MC_PITCHRATE_P
    rate_i_rp: float = _RC.i[0]         # MC_ROLLRATE_I = MC_PITCHRATE_I
    rate_d_rp: float = _RC.d[0]         # MC_ROLLRATE_D = MC_PITCHRATE_D
    rate_ff_rp: float = _RC.ff[0]       # MC_ROLLRATE_FF = MC_PITCHRATE_FF
    rate_p_yaw: float = _RC.p[2]        # MC_YAWRATE_P
    rate_i_yaw: float = _RC.i[2]        # MC_YAWRATE_I
    rate_d_yaw: float = _RC.d[2]        # MC_YAWRATE_D
    rate_ff_yaw: float = _RC.ff[2]      # MC_YAWRATE_FF
    #: limit of the rate integrators, normalised torque (MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM)
    rate_int_lim: float = _RC.int_lim[0]
    #: cut-off of the low-pass filter on the derivative terms, Hz (the rate loop's: IMU_DGYRO_CUTOFF)
    d_cutoff_hz: float = _RC.d_cutoff_hz
    #: cancel eq. 5's inertial and rotor-gyroscopic drift in the rate loop (False: PX4's law alone)
    rate_drift_compensation: bool = _RC.drift_compensation
    #: rotor-speed lag (s) the gyroscopic part of that compensation assumes (the shared law's rotor_lag_s)
    rate_rotor_lag_s: float = _RC.rotor_lag_s
    #: estimate the hover thrust in flight (MPC_USE_HTE) instead of trusting MPC_THR_HOVER alone
    use_hover_thrust_estimator: bool = True
    hte_noise: float = 0.0036       # HTE_HT_NOISE, hover-thrust random walk, 1/sqrt(s)
    hte_err_init: float = 0.1       # HTE_HT_ERR_INIT, initial standard deviation
    hte_acc_noise: float = 1.0      # vertical-acceleration measurement noise, m/s^2
    hte_acc_gate: float = 3.0       # HTE_ACC_GATE, innovation gate in standard deviations
    hte_vz_max: float = 2.0         # HTE_VZ_THR, learn only below this vertical speed, m/s

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if isinstance(v, bool):
                continue
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"flight_control.{name}: must be a finite non-negative number, got {v!r}")
        if not 0 < self.tilt_max_deg < 90:
            raise ConfigError(f"flight_control.tilt_max_deg: must be in (0, 90), got {self.tilt_max_deg}")
        if not 0 <= self.thrust_min < self.thrust_max <= 1:
            raise ConfigError("flight_control: need 0 <= thrust_min < thrust_max <= 1, got "
                              f"{self.thrust_min}, {self.thrust_max}")
        if not 0 <= self.yaw_weight <= 1:
            raise ConfigError(f"flight_control.yaw_weight: must be in [0, 1], got {self.yaw_weight}")

    def rate_control_gains(self) -> RateControlGains:
        """The rate controller's gains (the shared law's dataclass)."""
        return RateControlGains(p=(self.rate_p_rp, self.rate_p_rp, self.rate_p_yaw),
                                i=(self.rate_i_rp, self.rate_i_rp, self.rate_i_yaw),
                                d=(self.rate_d_rp, self.rate_d_rp, self.rate_d_yaw),
                                ff=(self.rate_ff_rp, self.rate_ff_rp, self.rate_ff_yaw),
                                int_lim=(self.rate_int_lim,) * 3, d_cutoff_hz=self.d_cutoff_hz,
                                drift_compensation=self.rate_drift_compensation,
                                rotor_lag_s=self.rate_rotor_lag_s)


def gains_from_dict(data: dict | None, where: str = "flight_control") -> FlightControlGains:
    """Build :class:`FlightControlGains` from a YAML mapping (unknown keys are errors with hints)."""
    return build_dataclass(FlightControlGains, data or {}, where=where)

