"""The position and velocity part of the SITL's PX4-like cascade (``mc_pos_control``): a position or
velocity setpoint (or a landing) -> a smooth reference limited in velocity and acceleration -> the
velocity PID -> a thrust vector with tilt and thrust limits, vertical priority and anti-windup -> an
attitude setpoint and collective thrust; and the climb-rate control of an attitude-and-climb setpoint.

:class:`PositionControl` is one stage of :class:`sitl.flight_control.FlightController`, which holds the
state it uses (the reference, the velocity integrators and filters, the yaw setpoint, the hover thrust)
and resets it on arming and on a change of setpoint kind.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.px4 import attitude as _att
from quad_offboard.vehicle import VehicleParams
from sitl.flight_control_gains import FlightControlGains
from sitl.flight_state import FlightState
from sitl.setpoints import LandSetpoint, PositionSetpoint

#: PX4 1.14 land speed profile defaults: MPC_LAND_ALT1, MPC_LAND_ALT2 (m above home), MPC_Z_V_AUTO_DN (m/s)
LAND_ALT1_M, LAND_ALT2_M, LAND_FAST_DESCENT_M_S = 10.0, 5.0, 1.5


def attitude_from_thrust_vector(body_z: np.ndarray, yaw: float) -> np.ndarray:
    """Attitude (w, x, y, z) whose body z axis (NED) is *body_z* and whose heading is *yaw*
    (PX4 bodyzToAttitude; :func:`quad_offboard.control.px4.bodyz_to_attitude`)."""
    return _att.bodyz_to_attitude(np.asarray(body_z, dtype=np.float64), float(yaw))


class PositionControl:
    """The ``mc_pos_control`` stage, flown on the state of the :class:`FlightController` it is part of."""

    params: VehicleParams
    gains: FlightControlGains
    _hover_thrust: float
    _yaw_decel: float

    def _position_control(self, dt: float, s: FlightState, sp: PositionSetpoint | LandSetpoint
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

    def _velocity_control(self, dt: float, s: FlightState, vel_sp: np.ndarray, yaw_sp: float,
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

    def _climb_control(self, dt: float, s: FlightState, q_sp: np.ndarray, climb_rate: float) -> float:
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
