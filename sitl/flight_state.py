"""What the internal controllers read of the vehicle each period: a :class:`~sitl.vehicle.Measurement`
(or, in the in-process tests and benchmarks, the 12-state x of eq. 6) as position, velocity, attitude
(Euler angles, quaternion and the rotation matrix of eq. 1), body rates and, when measured, specific
force and rotor speeds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_offboard.control.px4 import attitude as _att
from quad_offboard.control.px4.rate_control import body_rates_kernel
from quad_offboard.vehicle import rotation_matrix
from sitl.vehicle import Measurement


@dataclass
class FlightState:
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    q: np.ndarray  # (w, x, y, z) body -> NED
    R: np.ndarray  # the same rotation as a matrix (eq. 1)
    body_rates: np.ndarray
    landed: bool
    accel: np.ndarray | None = None  # specific force, body frame (None: not measured)
    rotor_speeds: np.ndarray | None = None  # rad/s (None: not measured)


def as_state(meas: Measurement | np.ndarray) -> FlightState:
    if isinstance(meas, Measurement):
        e = np.asarray(meas.euler, float)
        return FlightState(np.asarray(meas.position, float), np.asarray(meas.velocity, float), e,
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
    return FlightState(x[0:3], x[6:9], x[3:6], q, R, rates, bool(x[2] >= 0.0))

