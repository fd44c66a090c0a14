"""What the autopilot's sensors and estimator report: :class:`Measurement`, built by
:meth:`sitl.vehicle.TruthVehicle.measurement`, read by the autopilot, the flight controller and the
telemetry builders."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What the autopilot's sensors/estimator report at ``time_s`` (simulated seconds since start).

    position/velocity: local NED (m, m/s); euler: (roll, pitch, yaw) rad; q: (w, x, y, z) body->NED;
    body_rates: (p, q, r) rad/s; accel: specific force in the body frame (FRD), m/s^2, as HIGHRES_IMU
    reports it (about (0, 0, -g) at rest); rotor_speeds rad/s; landed: on the ground, or held at
    the spawn point (supported, as on the ground; :attr:`TruthVehicle.landed` stays False then).
    """

    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    q: np.ndarray
    body_rates: np.ndarray
    accel: np.ndarray
    rotor_speeds: np.ndarray
    landed: bool
    #: estimator frame resets so far (ODOMETRY.reset_counter, as PX4 counts them)
    reset_counter: int = 0


def euler_to_quaternion(euler: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) ZYX -> quaternion (w, x, y, z) of R of eq. 1, w >= 0.

    Closed form (half angles) rather than scipy's Rotation: it runs for every telemetry sample, where
    scipy's object construction cost ~75 us against ~2 us; tests check it against scipy.
    """
    hr, hp, hy = 0.5 * float(euler[0]), 0.5 * float(euler[1]), 0.5 * float(euler[2])
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                  cr * cp * sy - sr * sp * cy])
    return -q if q[0] < 0.0 else q

