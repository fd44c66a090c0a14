"""What the telemetry hands the loop: :class:`TelemetrySample` (x_p of eq. 6, the body rates, the time stamps,
the estimator's reset counter), the ages of its sources, and the quaternion to ZYX Euler angles of eq. 1."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class SourceAge:
    """Age of a telemetry source: local monotonic seconds, and vehicle seconds (time_boot_ms)."""

    local_s: float
    vehicle_s: float


@dataclass(frozen=True)
class TelemetrySample:
    """A state estimate: x_p (12,), the body rates it came with, and its time stamps."""

    x_p: np.ndarray
    body_rates: np.ndarray
    time_boot_ms: int
    position_time_boot_ms: int
    attitude_time_boot_ms: int
    time_local: float
    #: the estimator's frame resets so far (ODOMETRY.reset_counter); None from sources that do not count
    reset_counter: int | None = None

    @property
    def complete_tick(self) -> bool:
        """Position and attitude carry the same vehicle time stamp."""
        return self.position_time_boot_ms == self.attitude_time_boot_ms


class _Position(NamedTuple):
    """The newest position: floats, not arrays (one tiny numpy array per field and message cost more than
    the rest of the intake; :meth:`TelemetryState.sample` builds the one array x_p)."""

    time_boot_ms: int
    time_local: float
    source: str
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    reset_counter: int | None = None


class _Attitude(NamedTuple):
    """The newest attitude, as floats (see :class:`_Position`)."""

    time_boot_ms: int
    time_local: float
    source: str
    euler: tuple[float, float, float]  # phi, theta, psi
    body_rates: tuple[float, float, float]  # p, q, r


def quaternion_to_euler(q_wxyz: np.ndarray | list[float]) -> np.ndarray:
    """MAVLink quaternion [w, x, y, z] -> ZYX Euler [phi, theta, psi].

    Written out in ``math`` (normalised first, the pitch argument clamped at the poles) rather than
    with scipy's ``Rotation``: this runs for every attitude message, and scipy's object costs about
    100 us a call against about 2 us here; the result equals ``Rotation.as_euler("ZYX")``."""
    w, x, y, z = q_wxyz  # four entries, or ValueError
    return np.array(euler_from_quaternion(w, x, y, z))


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`quaternion_to_euler` as a tuple of floats (the telemetry's intake: no array)."""
    w, x, y, z = float(w), float(x), float(y), float(z)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        return (math.nan, math.nan, math.nan)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def euler_rates(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """Body rates [p, q, r] -> ZYX Euler-angle rates [phid, thetad, psid] (the kinematics under eq. 1),
    on floats: :func:`quad_offboard.vehicle.body_rates_to_euler_rates` operation for operation (the
    same products and sums in the same order, ``math.sin``/``math.cos`` equal numpy's; the tangent is
    numpy's, which ``math.tan`` is not always equal to), so x_p is bit for bit what that gives."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), float(np.tan(theta))
    return (p + (q * sf + r * cf) * tt, q * cf - r * sf, (q * sf + r * cf) / ct)


def body_to_ned(phi: float, theta: float, psi: float,
                v: tuple[float, float, float]) -> tuple[float, float, float]:
    """R(phi, theta, psi) v of eq. 1 (body -> inertial): R's entries as
    :func:`quad_offboard.vehicle.rotation_matrix` forms them, on floats, and numpy's matrix product (whose
    summation order is BLAS's, with fused multiply-adds: no sum of products in Python equals it), so the
    result is bit for bit ``rotation_matrix(phi, theta, psi) @ v``."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    rot = np.array((ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp,
                    ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp,
                    -st, sf * ct, cf * ct)).reshape(3, 3)
    # np.dot is the same BLAS matrix-vector product as ``@`` (checked equal bit for bit) at half the cost
    x, y, z = np.dot(rot, np.array(v, float)).tolist()
    return (x, y, z)
