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

from dataclasses import dataclass

import numpy as np

from quad_offboard.control.px4 import attitude as _att
from quad_offboard.control.px4.mixer import gyro_net_rotor_speed, mix_kernel
from quad_offboard.control.px4.rate_control import RateController
from quad_offboard.vehicle import (
    VehicleParams,
    motor_map,
    motor_mixer_matrix,
)
from sitl.flight_control_gains import FlightControlGains, gains_from_dict
from sitl.flight_state import FlightState, as_state
from sitl.hover_thrust import HoverThrustEstimator
from sitl.position_control import PositionControl, attitude_from_thrust_vector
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

__all__ = ["AttitudeTarget", "FlightControlGains", "FlightController", "attitude_from_thrust_vector",
           "gains_from_dict"]

@dataclass(frozen=True)
class AttitudeTarget:
    """What ATTITUDE_TARGET reports: the attitude (w, x, y, z), body rates (rad/s) and thrust (0..1)
    the attitude/rate controllers are flying."""

    q: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]
    thrust: float


class FlightController(PositionControl):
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

    def _estimate_hover_thrust(self, dt: float, s: FlightState) -> None:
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
        s = as_state(meas)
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

    def _on_new_kind(self, kind: type, s: FlightState) -> None:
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

    # --- attitude (mc_att_control) ------------------------------------------------------------------------

    def _attitude_control(self, s: FlightState, q_sp: np.ndarray,
                          ff: np.ndarray | None = None) -> np.ndarray:
        """Body-rate setpoint from the quaternion error, roll/pitch first, yaw weighted (PX4
        AttitudeControl), the yaw rate limited to what the small yaw authority can still stop
        (``yaw_decel_fraction`` of it) before the heading is reached."""
        return _att.attitude_control(np.asarray(s.q, dtype=np.float64), np.asarray(q_sp, dtype=np.float64),
                                     self._att_p, float(self.gains.yaw_weight),
                                     np.zeros(3) if ff is None else np.asarray(ff, dtype=np.float64),
                                     self._rate_max, self._yaw_decel)

    # --- rates (mc_rate_control) ----------------------------------------------------------------------------

    def _rate_control(self, dt: float, s: FlightState, rates_sp: np.ndarray, thrust: float) -> np.ndarray:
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
