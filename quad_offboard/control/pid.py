"""The baseline a user would otherwise fly: a PX4-style cascade (``mc_pos_control`` + ``mc_att_control``
+ ``mc_rate_control``), implementing the :class:`~quad_offboard.control.base.Controller` protocol.

    position P  ->  velocity PID (+ velocity and acceleration feed-forward from the trajectory)
    ->  thrust vector (tilt-limited) -> attitude setpoint (body z along the thrust, heading psi_d)
    ->  attitude P on the quaternion error (PX4 ``AttitudeControl``) -> body-rate setpoint
    ->  rate PID (:class:`quad_offboard.sim.rate_loop.RateLoop`, torque = J (...) + omega x J omega)
    ->  u = [F_z, M_x, M_y, M_z]

For ``plant_kind="rates"`` the cascade stops at the body-rate setpoint and outputs [F_z, p, q, r]:
the autopilot's own rate loop does the rest. Gains are in physical units (1/s, 1/s^2), the hover
thrust is m_hat g from the *estimated* parameters (the velocity integrator removes a mass error, as
PX4's hover-thrust estimator would). ``y_m`` is y_d (a PID has no reference model) and ``r`` = y_d.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from quad_offboard.config import ConfigError, build_dataclass
from quad_offboard.control.base import ControlOutput, ReferenceSample
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant
from quad_offboard.sim.rate_loop import RateLoop, RateLoopGains
from quad_offboard.vehicle.dynamics import (
    euler_rates_to_body_rates,
    hover_operating_point,
    motor_mixer_matrix,
)
from quad_offboard.vehicle.params import VehicleParams

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PIDConfig:
    """``config/controllers/pid.yaml`` (``type: pid``). Axes are [x (north), y (east), z (down)] for the
    position and velocity loops and [roll, pitch, yaw] for attitude and rates."""

    type: Literal["pid"] = "pid"
    description: str = ""
    position_p: Vec3 = (1.5, 1.5, 2.0)            # 1/s
    velocity_p: Vec3 = (4.0, 4.0, 6.0)            # 1/s
    velocity_i: Vec3 = (1.0, 1.0, 3.0)            # 1/s^2
    velocity_d: Vec3 = (0.0, 0.0, 0.0)            # dimensionless (on measured acceleration)
    velocity_integral_limit: float = 6.0          # m/s^2
    velocity_max: Vec3 = (5.0, 5.0, 3.0)          # m/s, clamp of the velocity setpoint
    feedforward: bool = True                      # use the trajectory's velocity and acceleration
    tilt_max_deg: float = 35.0
    thrust_min_fraction: float = 0.05             # of thrust_max_n
    thrust_max_fraction: float = 0.9
    attitude_p: Vec3 = (8.0, 8.0, 2.0)            # 1/s
    body_rate_max: Vec3 = (3.5, 3.5, 2.0)         # rad/s
    rate_p: Vec3 = (30.0, 30.0, 6.0)              # 1/s (angular acceleration per rate error)
    rate_i: Vec3 = (30.0, 30.0, 1.0)              # 1/s^2
    rate_d: Vec3 = (0.0, 0.0, 0.0)
    rate_integral_limit: float = 5.0              # rad/s^2
    #: torque limits as fractions of the vehicle's maxima [roll, pitch, yaw]: the yaw authority of a
    #: quadrotor is small, and a saturated yaw demand would eat the roll/pitch authority in the mixer
    torque_limit_fraction: Vec3 = (0.6, 0.6, 0.5)

    def __post_init__(self) -> None:
        for name in ("position_p", "velocity_p", "velocity_i", "velocity_d", "attitude_p", "rate_p", "rate_i",
                     "rate_d"):
            if any(v < 0 for v in getattr(self, name)):
                raise ConfigError(f"{name}: gains must be >= 0, got {list(getattr(self, name))}")
        if not 0 < self.tilt_max_deg < 90:
            raise ConfigError(f"tilt_max_deg must be in (0, 90), got {self.tilt_max_deg}")
        if not 0 <= self.thrust_min_fraction < self.thrust_max_fraction <= 1:
            raise ConfigError("need 0 <= thrust_min_fraction < thrust_max_fraction <= 1")
        if not all(0 < v <= 1 for v in self.torque_limit_fraction):
            raise ConfigError("torque_limit_fraction entries must be in (0, 1], "
                              f"got {list(self.torque_limit_fraction)}")
        if any(v <= 0 for v in self.velocity_max) or any(v <= 0 for v in self.body_rate_max):
            raise ConfigError("velocity_max and body_rate_max must be positive")


def thrust_attitude(force_ned: np.ndarray, psi_d: float) -> Rotation:
    """Attitude whose body z axis points against *force_ned* (the thrust vector) with heading *psi_d*
    (PX4 ``bodyzToAttitude``)."""
    z_b = -force_ned / np.linalg.norm(force_ned)
    y_c = np.array([-np.sin(psi_d), np.cos(psi_d), 0.0])
    x_b = np.cross(y_c, z_b)
    if np.linalg.norm(x_b) < 1e-9:  # thrust horizontal: keep the heading's x
        x_b = np.array([np.cos(psi_d), np.sin(psi_d), 0.0])
    x_b /= np.linalg.norm(x_b)
    y_b = np.cross(z_b, x_b)
    return Rotation.from_matrix(np.column_stack([x_b, y_b, z_b]))


def attitude_error(att: Rotation, att_d: Rotation, yaw_weight: float = 1.0) -> np.ndarray:
    """PX4's attitude error (``AttitudeControl::update``), body frame, rad.

    The reduced attitude first tilts the body z axis onto the desired one by the shortest arc; the
    remaining rotation about z (the heading error) is scaled by *yaw_weight* (PX4: yaw gain / roll
    gain, clamped to [0, 1]) so that a slow heading correction never rotates the roll/pitch
    correction axes. Then e = 2 sign(q_e,w) q_e,xyz of q_e = q^-1 q_d.
    """
    e_z = att.as_matrix()[:, 2]
    e_z_d = att_d.as_matrix()[:, 2]
    axis = np.cross(e_z, e_z_d)
    s, c = np.linalg.norm(axis), float(np.dot(e_z, e_z_d))
    if s > 1e-12:
        att_red = Rotation.from_rotvec(axis / s * np.arctan2(s, c)) * att
    elif c > 0:
        att_red = att
    else:  # upside down: any tilt axis will do; use body x
        att_red = Rotation.from_rotvec(att.as_matrix()[:, 0] * np.pi) * att
    mix = (att_red.inv() * att_d).as_rotvec()  # a rotation about body z
    w = float(np.clip(yaw_weight, 0.0, 1.0))
    target = att_red * Rotation.from_rotvec(mix * w)
    qx, qy, qz, qw = (att.inv() * target).as_quat()
    return 2.0 * np.sign(qw if qw != 0 else 1.0) * np.array([qx, qy, qz])


def desaturate(u: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Scale the torques of u = [F_z, M_x, M_y, M_z] so that every rotor stays within its speed limits
    (eq. 4), keeping the thrust and the torque direction -- the mixer desaturation of PX4 (airmode off).

    Yaw is given up first: if the roll/pitch torques alone fit, only M_z is scaled.
    """
    mix_inv = np.linalg.inv(motor_mixer_matrix(p))
    lo, hi = p.rotor_speed_min**2, p.rotor_speed_max**2

    def largest_scale(base: np.ndarray, part: np.ndarray) -> float:
        w_base, w_part = mix_inv @ base, mix_inv @ part
        alpha = 1.0
        for b, d in zip(w_base, w_part):
            if d > 0 and b + d > hi:
                alpha = min(alpha, max(0.0, (hi - b) / d))
            elif d < 0 and b + d < lo:
                alpha = min(alpha, max(0.0, (lo - b) / d))
        return alpha

    u = np.asarray(u, dtype=float)
    thrust = np.array([u[0], 0.0, 0.0, 0.0])
    rp = np.array([0.0, u[1], u[2], 0.0])
    a_rp = largest_scale(thrust, rp)
    a_yaw = largest_scale(thrust + a_rp * rp, np.array([0.0, 0.0, 0.0, u[3]]))
    return np.array([u[0], a_rp * u[1], a_rp * u[2], a_yaw * u[3]])


class PIDController:
    """PX4-style position/velocity/attitude/rate cascade; see the module docstring."""

    def __init__(self, name: str, config: PIDConfig, estimated: VehicleParams,
                 plant_kind: Literal["thrust-torque", "rates"] = "thrust-torque", heading_rad: float = 0.0,
                 rate_hz: float = 250.0) -> None:
        if rate_hz <= 0:
            raise ConfigError(f"rate_hz must be positive, got {rate_hz}")
        self.name = name
        self.config = config
        self.params = estimated
        self.period_s = 1.0 / rate_hz
        if plant_kind == "thrust-torque":
            op = hover_operating_point(estimated, heading_rad)
            self.plant: LinearPlant = quadrotor_plant(estimated, op)
        elif plant_kind == "rates":
            self.plant = rate_plant(estimated, psi=heading_rad)
        else:
            raise ConfigError(f"plant_kind must be 'thrust-torque' or 'rates', got {plant_kind!r}")
        self.rate_loop = RateLoop(estimated, RateLoopGains(config.rate_p, config.rate_i, config.rate_d,
                                                           config.rate_integral_limit,
                                                           config.torque_limit_fraction))
        self._vel_int = np.zeros(3)
        self._last_vel: np.ndarray | None = None

    def reset(self, t: float, x: np.ndarray) -> None:
        """Clear the velocity and rate integrators."""
        self._vel_int = np.zeros(3)
        self._last_vel = None
        self.rate_loop.reset()

    def step(self, t: float, x: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        cfg, p, h = self.config, self.params, self.period_s
        x = np.asarray(x, dtype=float)
        pos, att, vel = x[0:3], x[3:6], x[6:9]
        d = ref.derivs
        pos_d = d[[2, 1, 0], 0]
        vel_d = d[[2, 1, 0], 1] if cfg.feedforward else np.zeros(3)
        acc_d = d[[2, 1, 0], 2] if cfg.feedforward else np.zeros(3)
        psi_d, psid_d = float(d[3, 0]), float(d[3, 1]) if cfg.feedforward else 0.0

        # position P -> velocity setpoint
        vmax = np.asarray(cfg.velocity_max)
        vel_sp = np.clip(np.asarray(cfg.position_p) * (pos_d - pos) + vel_d, -vmax, vmax)
        # velocity PID -> acceleration setpoint (D on the measured acceleration: no setpoint kick)
        err_v = vel_sp - vel
        acc_meas = np.zeros(3) if self._last_vel is None else (vel - self._last_vel) / h
        self._last_vel = vel.copy()
        lim = cfg.velocity_integral_limit
        self._vel_int = np.clip(self._vel_int + np.asarray(cfg.velocity_i) * err_v * h, -lim, lim)
        acc_sp = (np.asarray(cfg.velocity_p) * err_v + self._vel_int - np.asarray(cfg.velocity_d) * acc_meas
                  + acc_d)
        # thrust vector f = m (a - g e3), tilt- and magnitude-limited
        # the z integrator is a hover-thrust estimate (PX4 MPC_USE_HTE): scale the horizontal demand by it
        hover_scale = max(0.5, (p.g - self._vel_int[2]) / p.g)
        force = p.mass_kg * (acc_sp - np.array([0.0, 0.0, p.g]))
        force[0:2] *= hover_scale
        force[2] = min(force[2], -cfg.thrust_min_fraction * p.thrust_max_n)
        horiz = np.hypot(force[0], force[1])
        max_h = -force[2] * np.tan(np.radians(cfg.tilt_max_deg))
        if horiz > max_h:
            force[0:2] *= max_h / horiz
        f_norm = np.linalg.norm(force)
        f_max = cfg.thrust_max_fraction * p.thrust_max_n
        if f_norm > f_max:
            force *= f_max / f_norm
            f_norm = f_max
        att_d = thrust_attitude(force, psi_d)
        rot = Rotation.from_euler("ZYX", [att[2], att[1], att[0]])
        body_z = rot.as_matrix()[:, 2]
        f_z = float(force @ body_z)  # thrust along the current body z (negative: up)
        # attitude P -> body-rate setpoint, plus the heading-rate feed-forward
        k_att = np.asarray(cfg.attitude_p)
        yaw_w = k_att[2] / k_att[0] if k_att[0] > 0 else 1.0
        k_roll = np.array([k_att[0], k_att[1], k_att[0]])  # PX4: yaw enters through the yaw weight
        rate_sp = k_roll * attitude_error(rot, att_d, yaw_w)
        rate_sp += euler_rates_to_body_rates(att[0], att[1], np.array([0.0, 0.0, psid_d]))
        rmax = np.asarray(cfg.body_rate_max)
        rate_sp = np.clip(rate_sp, -rmax, rmax)

        if self.plant.kind == "rates":
            u = np.array([f_z, *rate_sp])
        else:
            torques = self.rate_loop.torques(x, rate_sp, h)  # clipped to torque_limit_fraction
            u = desaturate(np.array([f_z, *torques]), p)
        y = self.plant.C @ x
        y_d = ref.y_d
        e = y - y_d
        tilt = np.degrees(np.arccos(np.clip(-force[2] / f_norm, -1.0, 1.0)))
        return ControlOutput(u=u, y=y, y_m=y_d.copy(), e=e, r=y_d.copy(), diagnostics={
            "tilt_sp_deg": float(tilt),
            "vel_int_norm": float(np.linalg.norm(self._vel_int)),
            "rate_sp_norm": float(np.linalg.norm(rate_sp)),
        })


def build_from_config(config: Mapping[str, Any], estimated: VehicleParams,
                      plant_kind: Literal["thrust-torque", "rates"] = "thrust-torque",
                      heading_rad: float = 0.0, rate_hz: float = 250.0, name: str = "pid") -> PIDController:
    """The :class:`PIDController` of a ``type: pid`` preset mapping (called by ``build_controller``)."""
    cfg = build_dataclass(PIDConfig, config)
    return PIDController(name, cfg, estimated, plant_kind, heading_rad, rate_hz)
