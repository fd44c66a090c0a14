"""Mixer with desaturation (PX4's control allocation, airmode off, for an X quadrotor of eq. 4).

The wrench u = [F_z, M_x, M_y, M_z] is turned into squared rotor speeds (eq. 4 inverted); when a rotor
would leave [w_min^2, w_max^2], roll/pitch are scaled only if they alone do not fit, the collective is
shifted to make room for them, and yaw gets what is left (PX4 gives roll/pitch priority over yaw). The
achievable wrench is returned with, per torque axis, whether the mixer fell short upwards (+1) or
downwards (-1): the saturation flags the rate controller's anti-windup needs.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.jit import njit


@njit(cache=True)
def mix_kernel(u: np.ndarray, mixer: np.ndarray, mixer_inv: np.ndarray, w2_lo: float, w2_hi: float,
               w2: np.ndarray, out: np.ndarray, limited: np.ndarray) -> None:
    """Desaturate *u* (4) into *out* (4, achievable); squared rotor speeds into *w2* (4) and the torque
    axes the mixer could not give in full into *limited* (3: +1, -1 or 0)."""
    t = mixer_inv[0, 0] * u[0]  # collective: the same for the four rotors of an X quad
    rp = np.empty(4)
    yw = np.empty(4)
    for k in range(4):
        rp[k] = mixer_inv[k, 1] * u[1] + mixer_inv[k, 2] * u[2]
        yw[k] = mixer_inv[k, 3] * u[3]
    span = rp.max() - rp.min()
    if span > w2_hi - w2_lo:
        rp *= (w2_hi - w2_lo) / span
    t = min(max(t, w2_lo - rp.min()), w2_hi - rp.max())
    kmax = 1.0
    for k in range(4):
        b = t + rp[k]
        if yw[k] > 1e-12:
            kmax = min(kmax, (w2_hi - b) / yw[k])
        elif yw[k] < -1e-12:
            kmax = min(kmax, (w2_lo - b) / yw[k])
    kmax = max(kmax, 0.0)
    for k in range(4):
        w2[k] = t + rp[k] + kmax * yw[k]
    for i in range(4):
        s = 0.0
        for k in range(4):
            s += mixer[i, k] * w2[k]
        out[i] = s
    for i in range(3):
        if abs(out[i + 1]) < abs(u[i + 1]) - 1e-9:
            limited[i] = 1.0 if u[i + 1] > 0 else -1.0
        else:
            limited[i] = 0.0


@njit(cache=True)
def net_rotor_speed_w2(w2: np.ndarray) -> float:
    """Omega_r = -w_1 + w_2 - w_3 + w_4 of the gyroscopic moment, from squared rotor speeds."""
    return (-math.sqrt(max(w2[0], 0.0)) + math.sqrt(max(w2[1], 0.0)) - math.sqrt(max(w2[2], 0.0))
            + math.sqrt(max(w2[3], 0.0)))


def gyro_net_rotor_speed(previous: float, w2: np.ndarray, limited: np.ndarray, dt: float,
                         tau_s: float) -> float:
    """The net rotor speed Omega_r the rate loop's gyroscopic compensation uses next period, after the
    mixer commanded the squared speeds *w2* with the saturation report *limited* (roll, pitch, yaw).

    Unsaturated, it is the commanded value: what the rotors are heading for, which tracks body rates
    best on the paper's large J_r. With roll or pitch saturated, it is that command passed through a
    first-order lag of time constant *tau_s* from *previous* (the motors' lag). A saturated mixer puts
    a diagonal pair at full speed and the other at zero, so the commanded Omega_r swings by some
    900 rad/s from one period to the next while the rotors, slewing, follow only part of it; a
    compensation built on the raw command flips sign each period, as strong as the whole torque
    authority on the paper's J_r, and on a velocity reversal during a fast yaw the roll/pitch loop
    ran into a growing limit cycle (the SITL crashed a MAVSDK body-velocity example this way)."""
    target = net_rotor_speed_w2(w2)
    if tau_s <= 0.0 or not (limited[0] or limited[1]):
        return target
    return previous + (target - previous) * (dt / (tau_s + dt))
