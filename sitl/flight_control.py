"""The SITL's internal flight controllers, PX4-like: position -> velocity -> attitude -> rate -> mixer.

The cascade follows PX4's multicopter stack (``mc_pos_control``, ``mc_att_control``,
``mc_rate_control``, the control-allocation mixer):

* position P (MPC_XY_P, MPC_Z_P) -> velocity setpoint, limited (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN);
* velocity PID (MPC_*_VEL_*_ACC) -> acceleration -> thrust vector scaled by the hover thrust, tilt
  limited (MPC_TILTMAX_AIR), thrust limited (MPC_THR_MIN/MAX) with vertical priority and anti-windup;
* thrust vector + yaw -> attitude setpoint (quaternion) and collective thrust (0..1);
* attitude P on the quaternion error with roll/pitch priority and yaw weight (MC_*_P, MC_YAW_WEIGHT),
  rate limited -> body-rate setpoint (plus any feed-forward rates);
* PX4's rate controller (MC_*RATE_P/I/D/FF, MC_*R_INT_LIM): P, I and D on the body-rate error plus
  feed-forward, in normalised torque, mapped to N m by the estimated vehicle's torque maxima
  (docs/interfaces.md), plus the torque cancelling eq. 5's inertial and rotor-gyroscopic drift (the
  paper's J_r is large; ``rate_drift_compensation``): the law of
  :mod:`quad_offboard.control.px4.rate_control`, the same one (same gains, same rate) that flies
  ``simulate --plant rates`` in-process, so both rate paths test an offboard controller against one
  autopilot. The mixer's saturation flags stop the integrators (PX4's control-allocator feedback);
* mixer with desaturation: the wrench is turned into squared rotor speeds (eq. 4); when a rotor would
  leave its limits, collective thrust is shifted (or roll/pitch scaled) first and yaw is reduced last,
  as PX4 prioritises roll/pitch over yaw; the achievable wrench is returned.

Normalised thrust 0..1 is ``|F_z| / thrust_max_n`` of the estimated vehicle (docs/interfaces.md).
The controller sees only what an autopilot knows: the estimated :class:`VehicleParams` and the
measurement. The attitude, rate and mixer laws are the compiled kernels of
:mod:`quad_offboard.control.px4`, shared with the ``pid`` baseline and the in-process rate loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.config import ConfigError, build_dataclass
from quad_offboard.control.px4 import attitude as _att
from quad_offboard.control.px4.mixer import gyro_net_rotor_speed, mix_kernel
from quad_offboard.control.px4.rate_control import RateControlGains, RateController, body_rates_kernel
from quad_offboard.vehicle import (
    VehicleParams,
    motor_map,
    motor_mixer_matrix,
    rotation_matrix,
)
from sitl.setpoints import (
    ActuatorSetpoint,
    AttitudeClimbSetpoint,
    AttitudeSetpoint,
    IdleSetpoint,
    LandSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    Setpoint,
    SetpointError,
)
from sitl.vehicle import Measurement

#: PX4 1.14 land speed profile defaults: MPC_LAND_ALT1, MPC_LAND_ALT2 (m above home), MPC_Z_V_AUTO_DN (m/s)
LAND_ALT1_M, LAND_ALT2_M, LAND_FAST_DESCENT_M_S = 10.0, 5.0, 1.5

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


class HoverThrustEstimator:
    """PX4's ``mc_hover_thrust_estimator``: a one-state Kalman filter of the hover thrust h from the
    vertical acceleration and the collective thrust, with the model a_up = g (T_up / h - 1)
    (T_up: normalised thrust along the vertical; the controller computes it from the measured rotor
    speeds, as with ESC telemetry, so the motor lag does not bias the estimate). The state is a
    random walk (``hte_noise``); innovations beyond ``hte_acc_gate`` standard deviations are rejected."""

    def __init__(self, hover_thrust: float, gains: FlightControlGains, g: float) -> None:
        self.gains = gains
        self.g = g
        self.reset(hover_thrust)

    #: this many rejected samples in a row mean the estimate is wrong: learn again from it
    RELEARN_AFTER = 50

    def reset(self, hover_thrust: float) -> None:
        self.hover_thrust = float(hover_thrust)
        self.variance = self.gains.hte_err_init**2
        self.rejected = 0
        self._rejected_in_a_row = 0

    def update(self, dt: float, thrust_up: float, acc_up: float) -> float:
        """Fuse one sample (normalised vertical thrust, vertical acceleration m/s^2, up positive)."""
        g, h = self.g, self.hover_thrust
        self.variance += self.gains.hte_noise**2 * dt
        H = -g * thrust_up / (h * h)
        innov = acc_up - g * (thrust_up / h - 1.0)
        S = H * H * self.variance + self.gains.hte_acc_noise**2
        if innov * innov > self.gains.hte_acc_gate**2 * S:
            self.rejected += 1
            self._rejected_in_a_row += 1
            if self._rejected_in_a_row >= self.RELEARN_AFTER:  # (PX4 inflates the variance likewise)
                self.variance = self.gains.hte_err_init**2
                self._rejected_in_a_row = 0
            return h
        self._rejected_in_a_row = 0
        K = self.variance * H / S
        self.hover_thrust = min(max(h + K * innov, 0.05), 0.95)
        self.variance = max((1.0 - K * H) * self.variance, 1e-12)
        return self.hover_thrust


@dataclass(frozen=True)
class AttitudeTarget:
    """What ATTITUDE_TARGET reports: the attitude (w, x, y, z), body rates (rad/s) and thrust (0..1)
    the attitude/rate controllers are flying."""

    q: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]
    thrust: float


@dataclass
class _FlightState:
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    q: np.ndarray  # (w, x, y, z) body -> NED
    R: np.ndarray  # the same rotation as a matrix (eq. 1)
    body_rates: np.ndarray
    landed: bool
    accel: np.ndarray | None = None  # specific force, body frame (None: not measured)
    rotor_speeds: np.ndarray | None = None  # rad/s (None: not measured)


def _as_state(meas: Measurement | np.ndarray) -> _FlightState:
    if isinstance(meas, Measurement):
        e = np.asarray(meas.euler, float)
        return _FlightState(np.asarray(meas.position, float), np.asarray(meas.velocity, float), e,
                            np.asarray(meas.q, float), rotation_matrix(e[0], e[1], e[2]),
                            np.asarray(meas.body_rates, float), bool(meas.landed),
                            np.asarray(meas.accel, float), np.asarray(meas.rotor_speeds, float))
    x = np.asarray(meas, dtype=float)
    if x.shape != (12,):
        raise ValueError(f"expected a Measurement or a 12-state x (eq. 6), got shape {x.shape}")
    R = rotation_matrix(x[3], x[4], x[5])
    q = _att.euler_to_quat(x[3], x[4], x[5])
    rates = np.empty(3)
    body_rates_kernel(x, rates)  # the gyro exactly as the in-process rate loop computes it
    return _FlightState(x[0:3], x[6:9], x[3:6], q, R, rates, bool(x[2] >= 0.0))


def attitude_from_thrust_vector(body_z: np.ndarray, yaw: float) -> np.ndarray:
    """Attitude (w, x, y, z) whose body z axis (NED) is *body_z* and whose heading is *yaw*
    (PX4 bodyzToAttitude; :func:`quad_offboard.control.px4.bodyz_to_attitude`)."""
    return _att.bodyz_to_attitude(np.asarray(body_z, dtype=np.float64), float(yaw))


class FlightController:
    """PX4-like cascade flown at ``rate_hz`` for every kind of setpoint of :mod:`sitl.setpoints`."""

    def __init__(self, params: VehicleParams, gains: FlightControlGains | None = None,
                 rate_hz: float = 1000.0) -> None:
        if not 10.0 <= rate_hz <= 100000.0:
            raise ValueError(f"rate_hz must be in [10, 100000], got {rate_hz}")
        self.params = params
        self.gains = gains or FlightControlGains()
        self.rate_hz = float(rate_hz)
        self._mixer = motor_mixer_matrix(params)
        self._mixer_inv = np.linalg.inv(self._mixer)
        self._w2_lo = params.rotor_speed_min**2
        self._w2_hi = params.rotor_speed_max**2
        self._torque_max = np.array([params.roll_torque_max_nm, params.pitch_torque_max_nm,
                                     params.yaw_torque_max_nm])
        #: yaw deceleration the attitude loop plans with, rad/s^2
        self._yaw_decel = self.gains.yaw_decel_fraction * params.yaw_torque_max_nm / params.jz
        self._hover_thrust = params.hover_throttle
        self.hte = HoverThrustEstimator(self._hover_thrust, self.gains, params.g)
        self.rate_control = RateController(params, self.gains.rate_control_gains())
        g = self.gains
        self._att_p = np.array([g.att_p_roll, g.att_p_pitch, g.att_p_yaw])
        self._rate_max = np.radians([g.rate_max_rp_deg_s, g.rate_max_rp_deg_s, g.rate_max_yaw_deg_s])
        self._w2 = np.zeros(4)
        self._mix_out = np.zeros(4)
        self.reset()

    # --- state ------------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget integrators, filters and captured holds (on arming, mode change from outside)."""
        self._vel_int = np.zeros(3)
        self.rate_control.reset()
        self._prev_vel: np.ndarray | None = None
        self._p_ref: np.ndarray | None = None
        self._v_ref = np.zeros(3)
        self._yaw_rate_ff = 0.0
        self._last_fz = 0.0
        self._omega_r = 0.0
        #: per torque axis, +1 / -1 when the mixer could not give the last torque asked in that direction
        self._mix_limited = np.zeros(3)
        self._vel_d = np.zeros(3)
        self._yaw_sp: float | None = None
        self._land_xy: np.ndarray | None = None
        self._kind: type | None = None
        self.landed = True
        self.last_attitude_target = AttitudeTarget((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        self.last_rate_setpoint = np.zeros(3)
        #: the rate controller's last output, normalised torque (N m = this x the torque maxima)
        self.last_torque_sp = np.zeros(3)
        self.last_thrust_vector = np.zeros(3)

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust at hover in use: MPC_THR_HOVER (default: the estimated vehicle's), refined
        in flight by the hover-thrust estimator when ``use_hover_thrust_estimator``."""
        return self._hover_thrust

    @hover_thrust.setter
    def hover_thrust(self, value: float) -> None:
        """Set MPC_THR_HOVER (restarts the estimator from it)."""
        if not 0.05 <= value <= 0.95:
            raise ValueError(f"hover thrust must be in [0.05, 0.95], got {value}")
        self._hover_thrust = float(value)
        self.hte.reset(self._hover_thrust)

    def _estimate_hover_thrust(self, dt: float, s: _FlightState) -> None:
        if not self.gains.use_hover_thrust_estimator or s.accel is None or s.landed or self._last_fz >= 0:
            return
        if s.R[2, 2] < 0.7:  # only near level flight (tilt < ~45 deg)
            return
        if abs(s.velocity[2]) > self.gains.hte_vz_max:
            return
        acc_up = -(s.R @ s.accel)[2] - self.params.g
        # the thrust the rotors give, from their measured speeds (ESC telemetry) through eq. 4 of the
        # estimated vehicle: the commanded thrust would be biased by the motor lag during transients
        fz = motor_map(s.rotor_speeds, self.params)[0] if s.rotor_speeds is not None else self._last_fz
        thrust_up = -fz / self.params.thrust_max_n * s.R[2, 2]
        self._hover_thrust = self.hte.update(dt, thrust_up, acc_up)

    # --- top level ---------------------------------------------------------------------------------------

    def update(self, dt: float, meas: Measurement | np.ndarray, setpoint: Setpoint) -> np.ndarray:
        """One control period: returns the wrench u = [F_z, M_x, M_y, M_z] to command (mixed, so that
        it is achievable within the rotor-speed limits of eq. 4)."""
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        s = _as_state(meas)
        self.landed = s.landed
        self._estimate_hover_thrust(dt, s)
        if type(setpoint) is not self._kind:
            self._on_new_kind(type(setpoint), s)
        if isinstance(setpoint, IdleSetpoint):
            self._vel_int[:] = 0.0
            self.rate_control.reset_integral()
            self._set_target(s.q, np.zeros(3), 0.0)
            self._last_fz = 0.0
            return np.zeros(4)
        if isinstance(setpoint, ActuatorSetpoint):
            u = setpoint.wrench(self.params)
            self._set_target(s.q, np.zeros(3), setpoint.controls[3])
            return self.mix(u)
        ff = np.zeros(3)
        if isinstance(setpoint, (PositionSetpoint, LandSetpoint)):
            if isinstance(setpoint, LandSetpoint) and s.landed:
                # touched down: motors to idle (the autopilot disarms on landing)
                self._vel_int[:] = 0.0
                self.rate_control.reset_integral()
                self._set_target(s.q, np.zeros(3), 0.0)
                self._last_fz = 0.0
                return np.zeros(4)
            q_sp, thrust = self._position_control(dt, s, setpoint)
            # yaw-rate feed-forward about the NED z axis, in body axes (PX4 mc_att_control)
            ff = s.R[2, :] * self._yaw_rate_ff  # R^T (0, 0, 1)
            rates_sp = self._attitude_control(s, q_sp, ff)
        elif isinstance(setpoint, AttitudeSetpoint):
            q_sp = np.asarray(setpoint.q, dtype=float)
            thrust = setpoint.thrust
            if setpoint.body_rates is not None:
                ff = np.asarray(setpoint.body_rates)
            rates_sp = self._attitude_control(s, q_sp, ff)
        elif isinstance(setpoint, AttitudeClimbSetpoint):
            q_sp = np.asarray(setpoint.q, dtype=float)
            thrust = self._climb_control(dt, s, q_sp, setpoint.climb_rate)
            if setpoint.body_rates is not None:
                ff = np.asarray(setpoint.body_rates)
            rates_sp = self._attitude_control(s, q_sp, ff)
        elif isinstance(setpoint, RatesSetpoint):
            q_sp, thrust = None, setpoint.thrust
            rates_sp = np.asarray(setpoint.body_rates, dtype=float)
        else:
            raise SetpointError(f"unknown setpoint type {type(setpoint).__name__}")
        torque = self._rate_control(dt, s, rates_sp, thrust)
        self._set_target(q_sp if q_sp is not None else s.q, rates_sp, thrust)
        u = np.array([-thrust * self.params.thrust_max_n, *torque])
        return self.mix(u)

    def _on_new_kind(self, kind: type, s: _FlightState) -> None:
        if kind is AttitudeClimbSetpoint:
            self._vel_int[:] = 0.0
        if kind in (PositionSetpoint, LandSetpoint) and self._kind not in (PositionSetpoint, LandSetpoint):
            self._vel_int[:] = 0.0
            self._prev_vel = None
            self._p_ref = None
        self._yaw_sp = None
        self._land_xy = None
        self._kind = kind

    def _set_target(self, q: np.ndarray, rates: np.ndarray, thrust: float) -> None:
        q = _att.canonical(np.asarray(q, dtype=np.float64))
        r = rates.tolist() if type(rates) is np.ndarray else [float(v) for v in rates]
        self.last_attitude_target = AttitudeTarget(tuple(q.tolist()), tuple(r), float(thrust))
        self.last_rate_setpoint = np.asarray(rates, dtype=float)

    # --- position and velocity (mc_pos_control) ----------------------------------------------------------

    def _position_control(self, dt: float, s: _FlightState, sp: PositionSetpoint | LandSetpoint
                          ) -> tuple[np.ndarray, float]:
        """Position/velocity setpoint -> smooth reference (p_ref, v_ref, a_ref) -> velocity setpoint.

        The reference is what PX4's trajectory generators give its position controller: it moves
        towards the target with the velocity limits and with accelerations limited to MPC_ACC_*, so
        a step is flown as a ramp and the velocity integrators do not wind up. The feedback
        (position P around the reference) sees the measurement unfiltered.
        """
        g = self.gains
        self._yaw_rate_ff = 0.0
        yaw_now = float(s.euler[2])
        if self._p_ref is None or s.landed:
            self._p_ref = s.position.copy()
            self._v_ref = s.velocity.copy() if not s.landed else np.zeros(3)
        kp = np.array([g.pos_p_xy, g.pos_p_xy, g.pos_p_z])
        use_pos = np.zeros(3, dtype=bool)
        target = np.zeros(3)
        v_des = np.zeros(3)
        if isinstance(sp, LandSetpoint):
            if self._land_xy is None:
                self._land_xy = np.asarray(sp.hold_xy if sp.hold_xy is not None else s.position[:2], float)
            use_pos[:2] = True
            target[:2] = self._land_xy
            # PX4's land speed profile: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below
            # MPC_LAND_ALT2, linear in between (a landing from 100 m does not take minutes)
            height = -float(s.position[2])
            fast = max(LAND_FAST_DESCENT_M_S, sp.descent_rate)
            blend = min(max((height - LAND_ALT2_M) / (LAND_ALT1_M - LAND_ALT2_M), 0.0), 1.0)
            v_des[2] = sp.descent_rate + blend * (fast - sp.descent_rate)
            if self._yaw_sp is None:
                self._yaw_sp = yaw_now
        else:
            if sp.velocity is not None:
                v_des = np.asarray(sp.velocity, float).copy()
            if sp.position is not None:
                use_pos[:] = True
                target = np.asarray(sp.position, float)
            if sp.yaw is not None:
                # turn towards the heading at no more than MPC_YAWRAUTO_MAX (PX4 auto modes), slowing
                # down in time to stop on it with the yaw authority there is
                cur = yaw_now if self._yaw_sp is None else self._yaw_sp
                yaw_err = math.remainder(sp.yaw - cur, 2.0 * math.pi)
                rate = min(math.radians(g.yaw_rate_auto_max_deg_s),
                           math.sqrt(2.0 * self._yaw_decel * abs(yaw_err)))
                lim = rate * dt
                self._yaw_sp = cur + min(max(yaw_err, -lim), lim)
                self._yaw_rate_ff = (self._yaw_sp - cur) / dt
            elif sp.yaw_rate is not None:
                self._yaw_sp = (yaw_now if self._yaw_sp is None else self._yaw_sp) + sp.yaw_rate * dt
                self._yaw_rate_ff = sp.yaw_rate
            elif self._yaw_sp is None:
                self._yaw_sp = yaw_now
        # reference: velocity towards the target (P on the reference, not on the measurement) ...
        v_des = np.where(use_pos, v_des + kp * (target - self._p_ref), v_des)
        v_des = _limit_velocity(v_des, g)
        # ... reached with limited acceleration
        step = v_des - self._v_ref
        n_xy = float(np.hypot(step[0], step[1]))
        if n_xy > g.acc_max_xy * dt:
            step[:2] *= g.acc_max_xy * dt / n_xy
        step[2] = min(max(step[2], -g.acc_max_up * dt), g.acc_max_down * dt)
        a_ref = step / dt
        self._v_ref = self._v_ref + step
        self._p_ref = np.where(use_pos, self._p_ref + self._v_ref * dt, s.position)
        # feedback around the reference
        vel_sp = self._v_ref + np.where(use_pos, kp * (self._p_ref - s.position), 0.0)
        vel_sp = _limit_velocity(vel_sp, g)
        return self._velocity_control(dt, s, vel_sp, self._yaw_sp, a_ref)

    def _velocity_control(self, dt: float, s: _FlightState, vel_sp: np.ndarray, yaw_sp: float,
                          acc_ff: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        g = self.gains
        grav = self.params.g
        hover = self._hover_thrust
        kp = np.array([g.vel_p_xy, g.vel_p_xy, g.vel_p_z])
        ki = np.array([g.vel_i_xy, g.vel_i_xy, g.vel_i_z])
        kd = np.array([g.vel_d_xy, g.vel_d_xy, g.vel_d_z])
        # derivative of the measured velocity, low-pass filtered
        if self._prev_vel is not None:
            a = _lowpass_alpha(g.d_cutoff_hz, dt)
            self._vel_d = self._vel_d + a * ((s.velocity - self._prev_vel) / dt - self._vel_d)
        self._prev_vel = s.velocity.copy()
        vel_err = vel_sp - s.velocity
        acc_sp = kp * vel_err + self._vel_int - kd * self._vel_d
        if acc_ff is not None:
            acc_sp = acc_sp + acc_ff
        # acceleration -> thrust vector (PX4 _accelerationControl)
        body_z = np.array([-acc_sp[0], -acc_sp[1], grav])
        body_z /= np.linalg.norm(body_z)
        body_z = _limit_tilt(body_z, math.radians(g.tilt_max_deg))
        collective = acc_sp[2] * (hover / grav) - hover
        collective /= body_z[2]
        collective = min(collective, -g.thrust_min)
        thr = body_z * collective
        # saturation with vertical priority
        thr_z = min(max(thr[2], -g.thrust_max), -g.thrust_min)
        sat_up, sat_down = thr[2] < -g.thrust_max, thr[2] >= -g.thrust_min
        thr[2] = thr_z
        xy_max = math.sqrt(max(g.thrust_max**2 - thr_z**2, 0.0))
        tilt_xy_max = abs(thr_z) * math.tan(math.radians(g.tilt_max_deg))
        xy_max = min(xy_max, tilt_xy_max)
        n_xy = float(np.hypot(thr[0], thr[1]))
        if n_xy > xy_max:
            thr[:2] *= xy_max / n_xy
        # anti-windup: vertical stop in the saturating direction, horizontal tracking ARW (Rundqwist)
        if (sat_up and vel_err[2] < 0) or (sat_down and vel_err[2] > 0) or s.landed:
            vel_err[2] = 0.0
        acc_xy_produced = thr[:2] * (grav / hover)
        arw = 2.0 / max(g.vel_p_xy, 1e-6)
        vel_err[:2] -= arw * (acc_sp[:2] - acc_xy_produced)
        self._vel_int = self._vel_int + ki * vel_err * dt
        self._vel_int[2] = min(max(self._vel_int[2], -grav), grav)
        if s.landed:
            self._vel_int[:2] = 0.0
        self.last_thrust_vector = thr
        thrust = float(np.linalg.norm(thr))
        return attitude_from_thrust_vector(-thr, yaw_sp), thrust

    def _climb_control(self, dt: float, s: _FlightState, q_sp: np.ndarray, climb_rate: float) -> float:
        """Collective thrust (0..1) that flies *climb_rate* (m/s, up) at attitude *q_sp*: the vertical
        velocity PI of the position controller, divided by the tilt of the attitude setpoint."""
        g = self.gains
        grav, hover = self.params.g, self._hover_thrust
        vz_sp = min(max(-climb_rate, -g.vel_max_up), g.vel_max_down)
        err = vz_sp - s.velocity[2]
        acc_z = g.vel_p_z * err + self._vel_int[2]
        cos_tilt = max(float(_att.dcm_z(np.asarray(q_sp, dtype=np.float64))[2]), 0.3)
        thrust = hover * (1.0 - acc_z / grav) / cos_tilt
        saturated = thrust > g.thrust_max or thrust < g.thrust_min
        thrust = min(max(thrust, g.thrust_min), g.thrust_max)
        if not (saturated or s.landed):
            self._vel_int[2] = min(max(self._vel_int[2] + g.vel_i_z * err * dt, -grav), grav)
        return thrust

    # --- attitude (mc_att_control) ------------------------------------------------------------------------

    def _attitude_control(self, s: _FlightState, q_sp: np.ndarray,
                          ff: np.ndarray | None = None) -> np.ndarray:
        """Body-rate setpoint from the quaternion error, roll/pitch first, yaw weighted (PX4
        AttitudeControl), the yaw rate limited to what the small yaw authority can still stop
        (``yaw_decel_fraction`` of it) before the heading is reached."""
        return _att.attitude_control(np.asarray(s.q, dtype=np.float64), np.asarray(q_sp, dtype=np.float64),
                                     self._att_p, float(self.gains.yaw_weight),
                                     np.zeros(3) if ff is None else np.asarray(ff, dtype=np.float64),
                                     self._rate_max, self._yaw_decel)

    # --- rates (mc_rate_control) ----------------------------------------------------------------------------

    def _rate_control(self, dt: float, s: _FlightState, rates_sp: np.ndarray, thrust: float) -> np.ndarray:
        """Torques (N m) from PX4's rate law (shared kernel) on the measured body rates."""
        # PX4 keeps the rate integrators at zero on the ground (here: landed and below hover thrust)
        grounded = s.landed and thrust < self._hover_thrust
        if grounded:
            self.rate_control.reset_integral()
        # net rotor speed of the gyroscopic term: that of the last mixer output, what the rotors are
        # heading for (the measured, lagging speeds make the strongly coupled roll/pitch loop ring)
        torque = self.rate_control.update(float(s.euler[0]), float(s.euler[1]),
                                          np.asarray(s.body_rates, dtype=np.float64),
                                          np.asarray(rates_sp, dtype=np.float64), dt, grounded, self._omega_r)
        self.last_torque_sp = self.rate_control.torque_sp.copy()
        return torque.copy()

    # --- mixer ---------------------------------------------------------------------------------------------

    def mix(self, u: np.ndarray) -> np.ndarray:
        """Desaturate u = [F_z, M_x, M_y, M_z] so that eq. 4 can produce it within the rotor limits:
        keep roll/pitch (shift collective thrust, or scale roll/pitch if they alone do not fit), then
        fit as much yaw as possible. Returns the achievable wrench."""
        u = np.asarray(u, dtype=np.float64)
        limited = np.zeros(3)
        mix_kernel(u, self._mixer, self._mixer_inv, self._w2_lo, self._w2_hi, self._w2, self._mix_out, limited)
        out = self._mix_out.copy()
        self._last_fz = float(out[0])
        self._mix_limited = limited
        self._omega_r = gyro_net_rotor_speed(self._omega_r, self._w2, limited, 1.0 / self.rate_hz,
                                             self.rate_control.gains.rotor_lag_s)
        self.rate_control.mixer_limited(limited)
        return out


# Quaternion helpers (w, x, y, z; Hamilton product, body -> NED): the shared compiled kernels, under the
# names the tests check against scipy.spatial.transform.Rotation.
_qmul = _att.qmul
_qconj = _att.qconj
_canonical = _att.canonical
_dcm_z = _att.dcm_z
_shortest_arc = _att.shortest_arc
_cross = _att.cross


def _limit_velocity(v: np.ndarray, g: FlightControlGains) -> np.ndarray:
    """Velocity (NED) limited to vel_max_xy horizontally and vel_max_up / vel_max_down vertically."""
    v = np.array(v, dtype=float)
    n_xy = float(np.hypot(v[0], v[1]))
    if n_xy > g.vel_max_xy:
        v[:2] *= g.vel_max_xy / n_xy
    v[2] = min(max(v[2], -g.vel_max_up), g.vel_max_down)
    return v


def _limit_tilt(body_z: np.ndarray, tilt_max: float) -> np.ndarray:
    """Limit the angle between *body_z* (NED, unit) and straight up (0, 0, 1 in the down-pointing z)."""
    up = np.array([0.0, 0.0, 1.0])
    cos_t = float(np.dot(body_z, up))
    if cos_t >= math.cos(tilt_max):
        return body_z
    horiz = body_z - cos_t * up
    n = np.linalg.norm(horiz)
    if n < 1e-12:
        return up
    return math.cos(tilt_max) * up + math.sin(tilt_max) * horiz / n


def _lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    if cutoff_hz <= 0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
