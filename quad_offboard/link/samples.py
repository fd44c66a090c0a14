"""What the telemetry hands the loop: :class:`TelemetrySample` (x_p of eq. 6, the body rates, the time stamps,
the estimator's reset counter), the ages of its sources, and the quaternion to ZYX Euler angles of eq. 1."""

from __future__ import annotations

import math
from dataclasses import dataclass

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


@dataclass(frozen=True)
class _Position:
    time_boot_ms: int
    time_local: float
    source: str
    pos: np.ndarray
    vel: np.ndarray
    reset_counter: int | None = None


@dataclass(frozen=True)
class _Attitude:
    time_boot_ms: int
    time_local: float
    source: str
    euler: np.ndarray  # phi, theta, psi
    body_rates: np.ndarray  # p, q, r


def quaternion_to_euler(q_wxyz: np.ndarray | list[float]) -> np.ndarray:
    """MAVLink quaternion [w, x, y, z] -> ZYX Euler [phi, theta, psi].

    Written out in ``math`` (normalised first, the pitch argument clamped at the poles) rather than
    with scipy's ``Rotation``: this runs for every attitude message, and scipy's object costs about
    100 us a call against about 2 us here; the result equals ``Rotation.as_euler("ZYX")``."""
    w, x, y, z = (float(v) for v in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        return np.array([math.nan, math.nan, math.nan])
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])
