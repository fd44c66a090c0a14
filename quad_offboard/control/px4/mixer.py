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
