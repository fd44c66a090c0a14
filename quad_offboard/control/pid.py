"""The baseline a user would otherwise fly: a PX4-style cascade (``mc_pos_control`` + ``mc_att_control``
+ ``mc_rate_control``), implementing the :class:`~quad_offboard.control.base.Controller` protocol.

    position P  ->  velocity PID (+ velocity and acceleration feed-forward from the trajectory)
    ->  thrust vector (tilt-limited) -> attitude setpoint (body z along the thrust, heading psi_d)
    ->  attitude P on the quaternion error (PX4 ``AttitudeControl``) -> body-rate setpoint
    ->  PX4 rate controller (normalised torque x the torque maxima, + eq. 5 drift compensation)
    ->  u = [F_z, M_x, M_y, M_z]

The attitude and rate laws are the compiled kernels of :mod:`quad_offboard.control.px4`, the ones the
SITL's flight stack and the in-process rate loop fly (one autopilot in the whole project).

For ``plant_kind="rates"`` the cascade stops at the body-rate setpoint and outputs [F_z, p, q, r]:
the autopilot's own rate loop does the rest. Outer gains are in physical units (1/s, 1/s^2), rate
gains in PX4's (normalised torque per rad/s, :class:`~quad_offboard.control.px4.RateControlGains`), the hover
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
from quad_offboard.control.base import ControlOutput
from quad_offboard.control.px4 import attitude as _att
from quad_offboard.control.px4.mixer import gyro_net_rotor_speed
from quad_offboard.control.px4.rate_control import RateControlGains, RateController, body_rates_kernel
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant
from quad_offboard.trajectories.base import ReferenceSample
from quad_offboard.vehicle.dynamics import (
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
    #: rate gains in normalised torque per rad/s (PX4 MC_*RATE_*): 30 (rad/s^2)/(rad/s) roll/pitch and 6
    #: yaw on the paper's vehicle (K = accel gain x J / torque_max)
    rate_p: Vec3 = (0.4132, 0.4132, 2.583)
    rate_i: Vec3 = (0.4132, 0.4132, 0.4304)       # 1/s
    rate_d: Vec3 = (0.0, 0.0, 0.0)                # s
    rate_integral_limit: float = 0.3              # normalised torque (MC_RR_INT_LIM)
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
    (PX4 ``bodyzToAttitude``, the shared kernel; a scipy Rotation for callers and tests)."""
    q = _att.bodyz_to_attitude(-np.asarray(force_ned, dtype=float), float(psi_d))
    return Rotation.from_quat(q, scalar_first=True)


def attitude_error(att: Rotation, att_d: Rotation, yaw_weight: float = 1.0) -> np.ndarray:
    """PX4's attitude error (``AttitudeControl::update``), body frame, rad: the shared kernel
    :func:`quad_offboard.control.px4.attitude_error` on scipy Rotations.

    The reduced attitude first tilts the body z axis onto the desired one by the shortest arc; the
    remaining rotation about z (the heading error) is scaled by *yaw_weight* (clamped to [0, 1]) so that
    a slow heading correction never rotates the roll/pitch correction axes. Then e = 2 sign(q_e,w) q_e,xyz
    of q_e = q^-1 q_d.
    """
    q = np.asarray(att.as_quat(scalar_first=True), dtype=float)
    q_d = np.asarray(att_d.as_quat(scalar_first=True), dtype=float)
    return _att.attitude_error(q, q_d, float(yaw_weight))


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
        self.rate_control = RateController(estimated, RateControlGains(
            p=config.rate_p, i=config.rate_i, d=config.rate_d, int_lim=(config.rate_integral_limit,) * 3,
            out_lim=config.torque_limit_fraction))
        self._mix_inv = np.linalg.inv(motor_mixer_matrix(estimated))
        self._omega_r = 0.0
        self._rates = np.zeros(3)
        self._vel_int = np.zeros(3)
        self._last_vel: np.ndarray | None = None

    def reset(self, t: float, x: np.ndarray) -> None:
        """Clear the velocity and rate integrators."""
        self._vel_int = np.zeros(3)
        self._last_vel = None
        self.rate_control.reset()
        self._omega_r = 0.0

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
        q_d = _att.bodyz_to_attitude(-force, float(psi_d))
        q = _att.euler_to_quat(float(att[0]), float(att[1]), float(att[2]))
        body_z = _att.dcm_z(q)
        f_z = float(force @ body_z)  # thrust along the current body z (negative: up)
        # attitude P -> body-rate setpoint, plus the heading-rate feed-forward (PX4: yaw gain = yaw P /
        # yaw weight, so the effective yaw P is attitude_p[2] when the weight is attitude_p[2] / roll P)
        k_att = np.asarray(cfg.attitude_p, dtype=float)
        yaw_w = min(k_att[2] / k_att[0], 1.0) if k_att[0] > 0 else 1.0
        k = np.array([k_att[0], k_att[1], k_att[2]])
        ff = _att.yaw_rate_feedforward(float(att[0]), float(att[1]), float(psid_d))
        rate_sp = _att.attitude_control(q, q_d, k, yaw_w, ff, np.asarray(cfg.body_rate_max, dtype=float), 0.0)

        if self.plant.kind == "rates":
            u = np.array([f_z, *rate_sp])
        else:
            # the shared rate law, at this controller's rate (the baseline is its own autopilot here)
            if x.shape[0] == 12:
                body_rates_kernel(x, self._rates)
            torques = self.rate_control.update(float(att[0]), float(att[1]), self._rates, rate_sp, h, False,
                                               self._omega_r)
            u = desaturate(np.array([f_z, *torques]), p)
            rp_limited = (float(u[1] != torques[0]), float(u[2] != torques[1]))
            self._omega_r = gyro_net_rotor_speed(self._omega_r, self._mix_inv @ u, rp_limited, h,
                                                 self.rate_control.gains.rotor_lag_s)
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
