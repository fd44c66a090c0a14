"""PX4's multicopter attitude controller (``AttitudeControl``) and the attitude helpers of the cascade.

Quaternions are (w, x, y, z), Hamilton product, body -> NED. The law (facts of PX4's mc_att_control):
the reduced attitude first turns the thrust axis onto the desired one by the shortest arc (roll/pitch
priority); the remaining rotation about body z is mixed in with weight ``yaw_weight`` (MC_YAW_WEIGHT)
by scaling its angle; the body-rate setpoint is K e with e = 2 sign(q_e,w) q_e,xyz of
q_e = q^-1 q_d and the yaw gain divided by the weight (so ``p[2]`` is the effective MC_YAW_P).

Compiled kernels (the cascade runs them every control period); small arrays are returned, which numba
allocates cheaply. The SITL's heading brake (``yaw_stop_accel``) is an option: the yaw-rate setpoint
is limited to what the vehicle can still stop from before the heading is reached.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.jit import njit


@njit(cache=True)
def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b."""
    return np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                     a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                     a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                     a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


@njit(cache=True)
def qconj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


@njit(cache=True)
def canonical(q: np.ndarray) -> np.ndarray:
    """The same rotation with w >= 0 and unit norm."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    s = -1.0 / n if q[0] < 0.0 else 1.0 / n
    return np.array([q[0] * s, q[1] * s, q[2] * s, q[3] * s])


@njit(cache=True)
def dcm_z(q: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrix of q: the body z axis in NED."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array([2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z])


@njit(cache=True)
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def shortest_arc(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction v1 to direction v2 (PX4 ``Quaternion(src, dst)``)."""
    cr = cross(v1, v2)
    d = v1[0] * v2[0] + v1[1] * v2[1] + v1[2] * v2[2]
    if cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2] < 1e-12 and d < 0.0:
        # opposite: half turn about any axis perpendicular to v1
        other = np.array([1.0, 0.0, 0.0]) if abs(v1[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        ax = cross(v1, other)
        return canonical(np.array([0.0, ax[0], ax[1], ax[2]]))
    n = math.sqrt((v1[0] ** 2 + v1[1] ** 2 + v1[2] ** 2) * (v2[0] ** 2 + v2[1] ** 2 + v2[2] ** 2))
    return canonical(np.array([d + n, cr[0], cr[1], cr[2]]))


@njit(cache=True)
def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Quaternion of ZYX Euler angles (the R of eq. 1)."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return np.array([cp * ct * cf + sp * st * sf, cp * ct * sf - sp * st * cf,
                     cp * st * cf + sp * ct * sf, sp * ct * cf - cp * st * sf])


@njit(cache=True)
def dcm_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion (w >= 0) of a rotation matrix (Shepperd's method: the largest pivot, no cancellation)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    return canonical(q)


@njit(cache=True)
def bodyz_to_attitude(body_z: np.ndarray, yaw: float) -> np.ndarray:
    """Attitude whose body z axis (NED) is along *body_z* and whose heading is *yaw* (PX4
    ``bodyzToAttitude``): the thrust points along -body_z."""
    n = math.sqrt(body_z[0] ** 2 + body_z[1] ** 2 + body_z[2] ** 2)
    z = np.array([body_z[0] / n, body_z[1] / n, body_z[2] / n])
    y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    x = cross(y_c, z)
    if z[2] < 0.0:  # upside down: keep the heading's x
        x = -x
    nx = math.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2)
    if nx < 1e-8:  # thrust vector horizontal: any x perpendicular to z
        x = np.array([0.0, 0.0, 1.0])
        nx = 1.0
    x = x / nx
    y = cross(z, x)
    R = np.empty((3, 3))
    for i in range(3):
        R[i, 0], R[i, 1], R[i, 2] = x[i], y[i], z[i]
    return dcm_to_quat(R)


@njit(cache=True)
def attitude_error(q: np.ndarray, q_sp: np.ndarray, yaw_weight: float) -> np.ndarray:
    """PX4's attitude error e = 2 sign(q_e,w) q_e,xyz (body frame, rad) with the heading part scaled by
    *yaw_weight* in [0, 1] (reduced attitude first: roll/pitch priority)."""
    e_z = dcm_z(q)
    e_z_d = dcm_z(q_sp)
    qd_red = qmul(shortest_arc(e_z, e_z_d), q)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = q_sp.copy()  # thrust axes opposite: full attitude control
    q_mix = canonical(qmul(qconj(qd_red), q_sp))
    w = min(max(q_mix[0], -1.0), 1.0)
    z = min(max(q_mix[3], -1.0), 1.0)
    yw = min(max(yaw_weight, 0.0), 1.0)
    qd = qmul(qd_red, np.array([math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))]))
    qe = canonical(qmul(qconj(q), qd))
    return np.array([2.0 * qe[1], 2.0 * qe[2], 2.0 * qe[3]])


@njit(cache=True)
def attitude_control(q: np.ndarray, q_sp: np.ndarray, p: np.ndarray, yaw_weight: float, rate_ff: np.ndarray,
                     rate_max: np.ndarray, yaw_stop_accel: float) -> np.ndarray:
    """Body-rate setpoint (rad/s) from attitude *q* to *q_sp*: K e (PX4), yaw gain ``p[2] / yaw_weight``,
    plus the feed-forward *rate_ff*, clamped to +-*rate_max*. With *yaw_stop_accel* > 0 the yaw rate
    is first limited to sqrt(2 a |e_yaw|): what a yaw deceleration a can still stop on the heading."""
    e = attitude_error(q, q_sp, yaw_weight)
    yw = min(max(yaw_weight, 0.0), 1.0)
    out = np.array([p[0] * e[0], p[1] * e[1], p[2] / max(yw, 1e-3) * e[2]])
    if yaw_stop_accel > 0.0:
        r_stop = math.sqrt(2.0 * yaw_stop_accel * 2.0 * math.asin(min(abs(0.5 * e[2]), 1.0)))
        out[2] = min(max(out[2], -r_stop), r_stop)
    for i in range(3):
        out[i] = min(max(out[i] + rate_ff[i], -rate_max[i]), rate_max[i])
    return out


@njit(cache=True)
def yaw_rate_feedforward(phi: float, theta: float, psi_rate: float) -> np.ndarray:
    """Body rates of a heading rate *psi_rate* about NED z (R^T e_z psi_rate, the PX4 yaw feed-forward)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([-st * psi_rate, sf * ct * psi_rate, cf * ct * psi_rate])
