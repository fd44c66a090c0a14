"""Estimator frame resets: the local NED frame of an autopilot's estimate moving under the vehicle.

An EKF that fuses a new position source (GPS after a dropout, a vision fix, a heading alignment from the
magnetometer) resets its local frame: from one sample to the next the reported position jumps and the
reported heading turns while the vehicle itself did neither (PX4 counts these in ODOMETRY's
``reset_counter``). The relation between the frame before the reset (F) and after it (A) is a rotation
about the vertical by alpha and a shift d:

    p_A = R_z(alpha) p_F + d,    v_A = R_z(alpha) v_F,    psi_A = psi_F + alpha,

roll, pitch, their rates and the body rates being unchanged (a rotation about the world's z leaves the
ZYX angles phi and theta of eq. 1 alone). Successive resets compose. The state layout is eq. 6's
x = [x, y, z, phi, theta, psi, vx, vy, vz, phi_dot, theta_dot, psi_dot].

:class:`FrameShift` is that transformation (pure maths, shared by the SITL, which applies it to what its
estimator reports, and by ``fly``, which takes it out again); :func:`detect_reset` estimates it from two
consecutive samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_pi(a: float) -> float:
    """*a* wrapped to (-pi, pi]."""
    return float(-((math.pi - a) % (2.0 * math.pi)) + math.pi)


@dataclass(frozen=True)
class FrameShift:
    """p_A = R_z(yaw_rad) p_F + offset_m (the frame F before the resets, A the autopilot's now)."""

    yaw_rad: float = 0.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: resets composed into this shift
    count: int = 0

    @property
    def identity(self) -> bool:
        return self.yaw_rad == 0.0 and not any(self.offset_m)

    def then(self, jump: FrameShift) -> FrameShift:
        """This shift followed by *jump* (a further reset, from this A to the next)."""
        R = _rz(jump.yaw_rad)
        d = R @ np.asarray(self.offset_m) + np.asarray(jump.offset_m)
        return FrameShift(self.yaw_rad + jump.yaw_rad, (float(d[0]), float(d[1]), float(d[2])),
                          self.count + max(jump.count, 1))

    def to_autopilot(self, x: np.ndarray) -> np.ndarray:
        """The state *x* (eq. 6, frame F) as the autopilot reports it (frame A)."""
        return self._apply(np.asarray(x, float), self.yaw_rad, np.asarray(self.offset_m), forward=True)

    def to_flight(self, x: np.ndarray) -> np.ndarray:
        """The autopilot's state *x* (frame A) in the frame before the resets (F)."""
        return self._apply(np.asarray(x, float), self.yaw_rad, np.asarray(self.offset_m), forward=False)

    @staticmethod
    def _apply(x: np.ndarray, a: float, d: np.ndarray, forward: bool) -> np.ndarray:
        out = np.array(x, dtype=float)
        if forward:
            R = _rz(a)
            out[0:3] = R @ x[0:3] + d
            out[6:9] = R @ x[6:9]
            out[5] = wrap_pi(x[5] + a)
        else:
            Rt = _rz(-a)
            out[0:3] = Rt @ (x[0:3] - d)
            out[6:9] = Rt @ x[6:9]
            out[5] = wrap_pi(x[5] - a)
        return out


@dataclass(frozen=True)
class ResetLimits:
    """What a jump between two consecutive samples must exceed, beyond what the reported velocities
    explain, to be taken for a frame reset when the autopilot does not count its resets (ArduPilot's
    LOCAL_POSITION_NED + ATTITUDE): no vehicle moves a metre or turns 20 degrees in one telemetry period
    against its own reported velocity."""

    position_m: float = 1.0
    yaw_deg: float = 20.0


def detect_reset(prev: np.ndarray, prev_t_s: float, new: np.ndarray, new_t_s: float,
                 counted: bool = False, limits: ResetLimits | None = None) -> FrameShift | None:
    """The frame jump between two consecutive samples (eq. 6 states, frame A before and after), or None.

    The vehicle's heading and position at the new sample are predicted from the previous one with the
    trapezoidal rule on the reported rates (the velocity of the new sample taken back into the old
    frame by the yaw jump); what the prediction does not explain is the reset. It is a reset when the
    autopilot says so (``counted``: ODOMETRY's reset_counter moved) or when it exceeds *limits*.
    The jump maps the old frame onto the new about the vehicle's predicted position:
    p_new = R_z(dpsi) (p - p_pred) + p_meas."""
    limits = limits or ResetLimits()
    dt = max(new_t_s - prev_t_s, 0.0)
    psi_pred = prev[5] + 0.5 * (prev[11] + new[11]) * dt
    dpsi = wrap_pi(new[5] - psi_pred)
    v_new_old_frame = _rz(-dpsi) @ new[6:9]
    p_pred = prev[0:3] + 0.5 * (prev[6:9] + v_new_old_frame) * dt
    jump_p = new[0:3] - p_pred
    if not counted and np.linalg.norm(jump_p) <= limits.position_m and abs(math.degrees(dpsi)) <= limits.yaw_deg:
        return None
    d = new[0:3] - _rz(dpsi) @ p_pred
    return FrameShift(dpsi, (float(d[0]), float(d[1]), float(d[2])), 1)
