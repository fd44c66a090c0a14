"""The heading-aligned frame and the drift compensation of ``recommended`` (docs/controller.md): the roll
and pitch a vehicle at heading 0 would need for the same thrust direction, the inputs rotated back, and
the rotational drift of eq. 5 (inertial, rotor-gyroscopic) on the estimated parameters."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.design.plant import LinearPlant
from quad_offboard.jit import njit
from quad_offboard.vehicle.dynamics import inverse_motor_map, net_rotor_speed
from quad_offboard.vehicle.params import VehicleParams


def wrap_angle(a: float) -> float:
    """a wrapped to (-pi, pi]."""
    w = (a + np.pi) % (2 * np.pi) - np.pi
    return np.pi if w == -np.pi else float(w)


@dataclass(frozen=True)
class HeadingFrame:
    """Where the heading-aligned frame reads and writes: state and input indices, inertia ratio.

    ``att`` = (phi, theta) state indices, ``att_rate`` = (phid, thetad) (None for the rate plant),
    ``psi`` / ``psi_rate`` the heading and its rate (None for the rate plant), ``inputs`` = the two
    inputs that act on roll and pitch ((M_x, M_y) or (p, q)), ``ratio`` = b_theta / b_phi of the
    design plant's B (J_x / J_y for torques, 1 for rates).
    """

    att: tuple[int, int]
    att_rate: tuple[int, int] | None
    psi: int
    psi_rate: int | None
    inputs: tuple[int, int]
    ratio: float


def heading_frame_of(plant: LinearPlant) -> HeadingFrame:
    """The :class:`HeadingFrame` of a design plant (thrust-torque or rate plant)."""
    names = plant.state_names
    att = (names.index("phi"), names.index("theta"))
    att_rate = (names.index("phid"), names.index("thetad")) if "phid" in names else None
    psi_rate = names.index("psid") if "psid" in names else None
    rows = att_rate if att_rate is not None else att
    ratio = float(plant.B[rows[1], 2] / plant.B[rows[0], 1])
    return HeadingFrame(att=att, att_rate=att_rate, psi=names.index("psi"), psi_rate=psi_rate, inputs=(1, 2),
                        ratio=ratio)


@njit(cache=True)
def heading_frame_tilt(phi: float, theta: float, psi: float, phid: float, thetad: float,
                       psid: float) -> tuple[float, float, float, float]:
    """(phi', theta', dphi'/dt, dtheta'/dt): the tilt of the heading-aligned frame, exactly.

    The thrust acts along the body z axis b = R(phi, theta, psi) e_3 (eq. 1), NED. At heading 0 the
    plant sees b = [c phi' s theta', -s phi', c phi' c theta']; so phi' = asin(-b_y) and
    theta' = atan2(b_x, b_z) are the roll and pitch a vehicle at heading 0 would need for the same
    thrust direction: every heading's translational dynamics (eq. 5) are then the heading-0 ones, not
    only to first order (to first order phi' = c phi - s theta, theta' = s phi + c theta, psi the
    heading). The rates are the exact time derivatives, from db/dt = R (omega x e_3) = R [q, -p, 0].
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    bx = cf * st * cp + sf * sp
    by = cf * st * sp - sf * cp
    bz = cf * ct
    php = math.asin(max(-1.0, min(1.0, -by)))
    thp = math.atan2(bx, bz)
    # body rates p, q of the Euler-angle rates (ZYX)
    p = phid - psid * st
    q = thetad * cf + psid * sf * ct
    # db/dt = R [q, -p, 0]: columns 1 and 2 of R of eq. 1
    r11, r21, r31 = ct * cp, ct * sp, -st
    r12, r22, r32 = -cf * sp + sf * st * cp, cf * cp + sf * st * sp, sf * ct
    dbx = r11 * q - r12 * p
    dby = r21 * q - r22 * p
    dbz = r31 * q - r32 * p
    cphp = math.cos(php)
    dphp = -dby / cphp if cphp > 1e-9 else 0.0
    den = bx * bx + bz * bz
    dthp = (dbx * bz - bx * dbz) / den if den > 1e-18 else 0.0
    return php, thp, dphp, dthp


def heading_frame_state(x: np.ndarray, hf: HeadingFrame) -> np.ndarray:
    """The state in the heading-aligned frame: (phi, theta) replaced by the tilt of
    :func:`heading_frame_tilt` (the heading-0 roll and pitch of the same thrust direction).

    Linearised at hover (eq. 11) the horizontal accelerations are -g R(psi) [theta, -phi]: the plant at
    heading psi is the plant at heading 0 seen through these tilts. Positions and velocities stay in NED,
    so nothing depends on how far from the origin the vehicle is; the rates are the exact time
    derivatives of phi', theta', so the frame may turn at any yaw rate.
    """
    out = np.array(x, dtype=float)
    i, j = hf.att
    if hf.att_rate is not None:
        a, b = hf.att_rate
        r = x[hf.psi_rate] if hf.psi_rate is not None else 0.0
        out[i], out[j], out[a], out[b] = heading_frame_tilt(x[i], x[j], x[hf.psi], x[a], x[b], r)
    else:
        out[i], out[j], _, _ = heading_frame_tilt(x[i], x[j], x[hf.psi], 0.0, 0.0, 0.0)
    return out


def heading_frame_input(u: np.ndarray, psi: float, hf: HeadingFrame) -> np.ndarray:
    """The vehicle's input from the heading-frame input: roll/pitch torques (or rates) rotated back,
    [M_x, M_y] = J R(psi)^T J^-1 [M_x', M_y'] (J the estimated inertia; the identity ratio for rates)."""
    out = np.array(u, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    a, b = hf.inputs
    ua, ub = u[a], u[b]
    out[a] = c * ua + s * hf.ratio * ub
    out[b] = -s / hf.ratio * ua + c * ub
    return out


def drift_torque(x: np.ndarray, u: np.ndarray, p: VehicleParams, frame: bool) -> np.ndarray:
    """The torque [M_x, M_y, M_z] to add to the command *u* so that the roll/pitch/yaw accelerations are
    those of the hover linearisation (eq. 12 and 14 with Omega_r = 0 and the vehicle at rest).

    Eq. 5 adds to d2phi/dt2 the drift dtheta dpsi (J_y - J_z)/J_x - (J_r/J_x) dtheta Omega_r (and alike
    for theta and psi); Omega_r is that of the rotor speeds *u* commands (inverse of eq. 4, saturated, on
    the estimated *p*). A yaw torque needs rotor-speed differences, so Omega_r is large exactly when the
    heading changes: on the paper's vehicle J_r Omega_r / J_x couples roll and pitch at ~8 1/s, as fast
    as the loop. With *frame* (the heading-aligned frame of :func:`heading_frame_state`) the terms of the
    frame's rotation are cancelled too: with phi' = c phi - s theta, theta' = s phi + c theta,
    d2phi'/dt2 = (c d2phi - s d2theta) - 2 dpsi (s dphi + c dtheta) - d2psi theta' - dpsi^2 phi', and
    alike for theta' (d2psi from the commanded M_z / J_z).
    """
    w = inverse_motor_map(u, p, saturate=True)
    omega_r = net_rotor_speed(w)
    phi, theta, psi = x[3], x[4], x[5]
    phid, thetad, psid = x[9], x[10], x[11]
    jx, jy, jz, jr = p.jx, p.jy, p.jz, p.jr
    out = -np.array([
        jx * (thetad * psid * (jy - jz) / jx - jr / jx * thetad * omega_r),
        jy * (phid * psid * (jz - jx) / jy + jr / jy * phid * omega_r),
        jz * (phid * thetad * (jx - jy) / jz),
    ])
    if frame:
        c, s = np.cos(psi), np.sin(psi)
        php, thp = c * phi - s * theta, s * phi + c * theta
        psidd = u[3] / jz
        dmx = jx * (2.0 * psid * (s * phid + c * thetad) + psidd * thp + psid * psid * php)
        dmy = -jy * (2.0 * psid * (c * phid - s * thetad) + psidd * php - psid * psid * thp)
        out[0] += c * dmx + s * (jx / jy) * dmy
        out[1] += -s * (jy / jx) * dmx + c * dmy
    return out
