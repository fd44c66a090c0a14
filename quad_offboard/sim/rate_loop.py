"""A PX4-like inner body-rate loop for the in-process simulation of the rate plant (``--plant rates``).

Behind an autopilot the offboard controller commands [F_z, p, q, r]; the autopilot's rate PID turns
the body-rate error into torques on the airframe. This module is that inner loop for the in-process
simulation: a PID on body rates with the angular-acceleration gains scaled by the autopilot's
(estimated) inertia, plus the gyroscopic feed-forward omega x J omega, producing [M_x, M_y, M_z] for
the nonlinear eq. 5 truth. The derivative acts on the measured rate (no derivative kick), the
integrator is clamped (anti-windup), as in PX4's ``RateControl``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quad_offboard.vehicle.dynamics import euler_rates_to_body_rates
from quad_offboard.vehicle.params import VehicleParams


@dataclass(frozen=True)
class RateLoopGains:
    """Rate PID gains in angular-acceleration units (torque = J * (...)), per axis [roll, pitch, yaw].

    ``kp`` 1/s, ``ki`` 1/s^2, ``kd`` dimensionless; ``integrator_limit`` rad/s^2 of the I term.
    The defaults give a roll/pitch bandwidth of about 40 rad/s (yaw 6 rad/s), far above the outer
    MRAC loop's reference-model poles at -2, as on a tuned PX4 vehicle; the integrator's zero sits
    next to the slow closed-loop pole (ki/kp <= 1/s), so it removes steady errors without overshoot.
    """

    kp: tuple[float, float, float] = (40.0, 40.0, 6.0)
    ki: tuple[float, float, float] = (40.0, 40.0, 1.0)
    kd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    integrator_limit: float = 5.0
    #: output limits as fractions of the vehicle's [roll, pitch, yaw] torque maxima: yaw authority is
    #: small and a saturated yaw demand would eat roll/pitch authority in the mixer (PX4 gives roll
    #: and pitch priority the same way)
    torque_limit_fraction: tuple[float, float, float] = (1.0, 1.0, 0.5)


@dataclass
class RateLoop:
    """Body-rate PID stepped at the physics rate; ``torques(x_p, pqr_cmd, dt)`` -> [M_x, M_y, M_z]."""

    params: VehicleParams
    gains: RateLoopGains = field(default_factory=RateLoopGains)
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False, repr=False)
    _last_rate: np.ndarray | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        """Clear the integrator and the derivative memory."""
        self._integral = np.zeros(3)
        self._last_rate = None

    def body_rates(self, x_p: np.ndarray) -> np.ndarray:
        """Measured [p, q, r] from the 12-state x_p (the gyro of the vehicle)."""
        return euler_rates_to_body_rates(x_p[3], x_p[4], x_p[9:12])

    def torques(self, x_p: np.ndarray, pqr_cmd: np.ndarray, dt: float) -> np.ndarray:
        """Torques for one rate-loop period *dt* from commanded body rates *pqr_cmd* (rad/s)."""
        g = self.gains
        omega = self.body_rates(x_p)
        err = np.asarray(pqr_cmd, dtype=float) - omega
        self._integral = np.clip(self._integral + np.asarray(g.ki) * err * dt, -g.integrator_limit,
                                 g.integrator_limit)
        d_rate = np.zeros(3) if self._last_rate is None else (omega - self._last_rate) / dt
        self._last_rate = omega
        alpha = np.asarray(g.kp) * err + self._integral - np.asarray(g.kd) * d_rate
        J = np.diag([self.params.jx, self.params.jy, self.params.jz])
        p = self.params
        tmax = np.asarray(g.torque_limit_fraction) * np.array([p.roll_torque_max_nm, p.pitch_torque_max_nm,
                                                               p.yaw_torque_max_nm])
        # Like PX4: torque = J alpha + omega x J omega in the body frame. (Eq. 5 applies M / J to the
        # Euler-angle accelerations; mapping alpha through W^-1 instead would decouple the body rates
        # when tilted but spends the small yaw authority on it and measurably degrades hover.)
        return np.clip(J @ alpha + np.cross(omega, J @ omega), -tmax, tmax)
