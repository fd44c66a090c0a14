"""The one compiled truth stepper: eq. 5 with the motor map of eq. 4, rotor saturation, motor
lag, per-rotor efficiency, payload mass, drag on the air-relative velocity and RK4, shared by
``quad_offboard.sim.closed_loop.simulate``, the SITL's :class:`sitl.vehicle.TruthVehicle` and the batch
runner.

:mod:`quad_offboard.vehicle.dynamics` stays the readable specification; these kernels compute the same
numbers (tests/sim/test_truth_model.py checks the derivative and the RK4 step against it to 1e-12).

Kernels (numba ``@njit(cache=True)`` via :mod:`quad_offboard.jit`; plain Python when it is off). All
arrays are C-contiguous float64; nothing is allocated inside, so they can be called from other njit
code, e.g. ``for v in prange(n_vehicles): truth_substeps(tc[v], x[v], w[v], u[v], d[v], wind[v], h, n,
out[v])``::

    truth_substeps(tc, x, rotor_speeds, u_cmd, dist_rows, wind_rows, h, n, out) -> int
        Advance x (12, eq. 6) and rotor_speeds (4, rad/s) in place by up to n RK4 sub-steps of h
        seconds with the wrench u_cmd = [F_z, M_x, M_y, M_z] commanded (held). dist_rows (n or 1, 11):
        per sub-step [force_ned(3) N, torque_body(3) N m, mass_factor, efficiency(4)] (1 row = the
        same for every sub-step); wind_rows (n or 1, 3): wind velocity NED, m/s. out (N_OUT): work and
        outputs, out[OUT_U:OUT_U+4] the wrench applied in the last sub-step, out[OUT_ACCEL:+3] its
        mean acceleration dv/h, out[OUT_OMEGA_R] its net rotor speed. Returns the number of sub-steps
        done: it stops *before* committing a sub-step that would end at z >= tc[TC_Z_GUARD] (the
        caller's ground / near-ground logic takes over), and always does n when the guard is +inf.
    truth_motor_command(tc, u_cmd, out) -> None
        Inverse of eq. 4 with saturation at the rotor-speed limits: out[OUT_WCMD:+4] = rotor speeds.
    truth_motor_step(tc, rotor_speeds, dist_row, h, out) -> float
        First-order lag of rotor_speeds toward out[OUT_WCMD:+4] (exact exponential; tau = 0: ideal),
        then eq. 4 with the efficiencies: out[OUT_U:+4] = applied wrench; returns Omega_r.
    truth_derivative(tc, x, u, omega_r, dist_row, wind_row, dst) -> None
        dst[0:12] = dx/dt of eq. 5 (as :func:`quad_offboard.vehicle.dynamics.dynamics`) with the
        external force dist_row[0:3] + drag (NED), torque dist_row[3:6] + drag (body) and mass
        m * dist_row[6].
    truth_rk4(tc, x, u, omega_r, dist_row, wind_row, h, out) -> None
        One classical RK4 step of eq. 5 (inputs held): the new state in out[OUT_XNEW:+12], x untouched.

Constants ``tc`` (N_TC floats, :func:`truth_constants`): TC_MASS m, TC_G g, TC_JX/JY/JZ J, TC_JR J_r,
TC_ARM d, TC_CF c_f, TC_CM c_m, TC_WMIN / TC_WMAX rotor-speed limits, TC_TAU motor time constant,
TC_DRAG_LIN(3) / TC_DRAG_QUAD(3) body-axis drag, TC_DRAG_ANG(3) rate damping, TC_DRAG_TRANS_ON /
TC_DRAG_ANG_ON flags (1.0 / 0.0), TC_Z_GUARD the guard height of :func:`truth_substeps` (NED z).
"""

from __future__ import annotations

import bisect
import math
from typing import Protocol

import numpy as np

from quad_offboard.jit import njit
from quad_offboard.vehicle.events import N_DIST, Event, disturbance_rows
from quad_offboard.vehicle.params import VehicleParams

# --- constants layout ---------------------------------------------------------------------------------
TC_MASS, TC_G, TC_JX, TC_JY, TC_JZ, TC_JR, TC_ARM, TC_CF, TC_CM = 0, 1, 2, 3, 4, 5, 6, 7, 8
TC_WMIN, TC_WMAX, TC_TAU = 9, 10, 11
TC_DRAG_LIN, TC_DRAG_QUAD, TC_DRAG_ANG = 12, 15, 18
TC_DRAG_TRANS_ON, TC_DRAG_ANG_ON, TC_Z_GUARD = 21, 22, 23
N_TC = 24

# --- disturbance row layout (:func:`quad_offboard.vehicle.events.disturbance_rows`) ------------------------
D_FORCE, D_TORQUE, D_MASS, D_EFF = 0, 3, 6, 7
N_WIND = 3

# --- work / output array layout -----------------------------------------------------------------------
OUT_U, OUT_ACCEL, OUT_OMEGA_R, OUT_WCMD = 0, 4, 7, 8
OUT_XNEW, OUT_K1, OUT_K2, OUT_K3, OUT_K4, OUT_STAGE, OUT_SAVE = 12, 24, 36, 48, 60, 72, 84
N_OUT = 92


class DragLike(Protocol):
    """What :func:`truth_constants` reads of a drag description (``sitl.vehicle.DragConfig``)."""

    linear_n_s_m: tuple[float, float, float]
    quadratic_n_s2_m2: tuple[float, float, float]
    angular_nm_s_rad: tuple[float, float, float]


def truth_constants(params: VehicleParams, motor_tau_s: float = 0.0, drag: DragLike | None = None,
                    z_guard: float = math.inf) -> np.ndarray:
    """The flat constants array ``tc`` of the kernels (layout in the module docstring).

    *params* is the true plant (eq. 5 parameters; m before any payload factor); *motor_tau_s* 0 means
    ideal motors; *drag* None means none (eq. 5 exactly); *z_guard* the NED z at which
    :func:`truth_substeps` hands back to the caller (+inf: never).
    """
    if motor_tau_s < 0:
        raise ValueError(f"motor_tau_s must be >= 0, got {motor_tau_s}")
    tc = np.zeros(N_TC)
    tc[TC_MASS], tc[TC_G] = params.mass_kg, params.g
    tc[TC_JX], tc[TC_JY], tc[TC_JZ], tc[TC_JR] = params.jx, params.jy, params.jz, params.jr
    tc[TC_ARM], tc[TC_CF], tc[TC_CM] = params.arm_length_m, params.c_f, params.c_m
    tc[TC_WMIN], tc[TC_WMAX], tc[TC_TAU] = params.rotor_speed_min, params.rotor_speed_max, motor_tau_s
    if drag is not None:
        tc[TC_DRAG_LIN:TC_DRAG_LIN + 3] = drag.linear_n_s_m
        tc[TC_DRAG_QUAD:TC_DRAG_QUAD + 3] = drag.quadratic_n_s2_m2
        tc[TC_DRAG_ANG:TC_DRAG_ANG + 3] = drag.angular_nm_s_rad
        # flags, so that without drag the kernels add nothing (bit-equal to eq. 5 without external terms)
        tc[TC_DRAG_TRANS_ON] = float(any(drag.linear_n_s_m) or any(drag.quadratic_n_s2_m2))
        tc[TC_DRAG_ANG_ON] = float(any(drag.angular_nm_s_rad))
    tc[TC_Z_GUARD] = z_guard
    return tc


# --- kernels --------------------------------------------------------------------------------------------


@njit(cache=True)
def truth_derivative(tc: np.ndarray, x: np.ndarray, u: np.ndarray, omega_r: float, dist_row: np.ndarray,
                     wind_row: np.ndarray, dst: np.ndarray) -> None:
    """dst[0:12] = dx_p/dt of eq. 5 (R of eq. 1 in the translational part), incl. the gyroscopic
    J_r Omega_r term, external NED force and body torque, payload mass and drag (``sitl/vehicle.py``:
    body-axis linear + quadratic drag on v - wind, rate damping on the body rates p, q, r)."""
    m = tc[TC_MASS] * dist_row[D_MASS]
    g = tc[TC_G]
    jx, jy, jz, jr = tc[TC_JX], tc[TC_JY], tc[TC_JZ], tc[TC_JR]
    phi, theta, psi = x[3], x[4], x[5]
    phid, thetad, psid = x[9], x[10], x[11]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    # third column of R (eq. 1): the thrust direction in NED
    r02 = sf * sp + cf * st * cp
    r12 = -sf * cp + cf * st * sp
    r22 = cf * ct
    fx, fy, fzx = dist_row[D_FORCE], dist_row[D_FORCE + 1], dist_row[D_FORCE + 2]
    tx, ty, tz = dist_row[D_TORQUE], dist_row[D_TORQUE + 1], dist_row[D_TORQUE + 2]
    if tc[TC_DRAG_TRANS_ON] != 0.0:
        r00, r01 = ct * cp, -cf * sp + sf * st * cp
        r10, r11 = ct * sp, cf * cp + sf * st * sp
        r20, r21 = -st, sf * ct
        vx, vy, vz = x[6] - wind_row[0], x[7] - wind_row[1], x[8] - wind_row[2]
        # v_b = R^T v_air
        vb0 = r00 * vx + r10 * vy + r20 * vz
        vb1 = r01 * vx + r11 * vy + r21 * vz
        vb2 = r02 * vx + r12 * vy + r22 * vz
        fb0 = -tc[TC_DRAG_LIN] * vb0 - tc[TC_DRAG_QUAD] * abs(vb0) * vb0
        fb1 = -tc[TC_DRAG_LIN + 1] * vb1 - tc[TC_DRAG_QUAD + 1] * abs(vb1) * vb1
        fb2 = -tc[TC_DRAG_LIN + 2] * vb2 - tc[TC_DRAG_QUAD + 2] * abs(vb2) * vb2
        fx = fx + (r00 * fb0 + r01 * fb1 + r02 * fb2)
        fy = fy + (r10 * fb0 + r11 * fb1 + r12 * fb2)
        fzx = fzx + (r20 * fb0 + r21 * fb1 + r22 * fb2)
    if tc[TC_DRAG_ANG_ON] != 0.0:
        # body rates from Euler rates (dynamics.euler_rates_to_body_rates)
        pb = phid - psid * st
        qb = thetad * cf + psid * sf * ct
        rb = -thetad * sf + psid * cf * ct
        tx = tx + -tc[TC_DRAG_ANG] * pb
        ty = ty + -tc[TC_DRAG_ANG + 1] * qb
        tz = tz + -tc[TC_DRAG_ANG + 2] * rb
    fz = u[0]
    mx, my, mz = u[1] + tx, u[2] + ty, u[3] + tz
    for i in range(6):
        dst[i] = x[6 + i]
    dst[6] = r02 * fz / m + fx / m
    dst[7] = r12 * fz / m + fy / m
    dst[8] = g + r22 * fz / m + fzx / m
    dst[9] = thetad * psid * (jy - jz) / jx - jr / jx * thetad * omega_r + mx / jx
    dst[10] = phid * psid * (jz - jx) / jy + jr / jy * phid * omega_r + my / jy
    dst[11] = phid * thetad * (jx - jy) / jz + mz / jz


@njit(cache=True)
def truth_rk4(tc: np.ndarray, x: np.ndarray, u: np.ndarray, omega_r: float, dist_row: np.ndarray,
              wind_row: np.ndarray, h: float, out: np.ndarray) -> None:
    """One classical RK4 step of eq. 5 over *h* (u, Omega_r, disturbance and wind held, as
    :func:`quad_offboard.vehicle.dynamics.rk4_step`): the new state in out[OUT_XNEW:OUT_XNEW+12]."""
    k1 = out[OUT_K1:OUT_K1 + 12]
    k2 = out[OUT_K2:OUT_K2 + 12]
    k3 = out[OUT_K3:OUT_K3 + 12]
    k4 = out[OUT_K4:OUT_K4 + 12]
    s = out[OUT_STAGE:OUT_STAGE + 12]
    half = 0.5 * h
    truth_derivative(tc, x, u, omega_r, dist_row, wind_row, k1)
    for i in range(12):
        s[i] = x[i] + half * k1[i]
    truth_derivative(tc, s, u, omega_r, dist_row, wind_row, k2)
    for i in range(12):
        s[i] = x[i] + half * k2[i]
    truth_derivative(tc, s, u, omega_r, dist_row, wind_row, k3)
    for i in range(12):
        s[i] = x[i] + h * k3[i]
    truth_derivative(tc, s, u, omega_r, dist_row, wind_row, k4)
    sixth = h / 6.0
    for i in range(12):
        out[OUT_XNEW + i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def _clip(v: float, lo: float, hi: float) -> float:
    """np.clip for one float: a NaN passes through (a NaN command must show as a non-finite state, as
    with the readable inverse_motor_map, not be hidden as a finite rotor speed)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True)
def truth_motor_command(tc: np.ndarray, u_cmd: np.ndarray, out: np.ndarray) -> None:
    """Inverse of eq. 4 (X frame, closed form), squared speeds clipped to [w_min^2, w_max^2]:
    out[OUT_WCMD:+4] = the rotor speeds commanded for u_cmd = [F_z, M_x, M_y, M_z]."""
    cf, cm, d = tc[TC_CF], tc[TC_CM], tc[TC_ARM]
    a = -u_cmd[0] / cf  # sum of Omega_i^2
    b = u_cmd[1] / (cf * d)
    c = u_cmd[2] / (cf * d)
    e = u_cmd[3] / cm
    lo, hi = tc[TC_WMIN] * tc[TC_WMIN], tc[TC_WMAX] * tc[TC_WMAX]
    w2_0 = 0.25 * (a - b + c + e)
    w2_1 = 0.25 * (a - b - c - e)
    w2_2 = 0.25 * (a + b - c + e)
    w2_3 = 0.25 * (a + b + c - e)
    out[OUT_WCMD] = math.sqrt(_clip(w2_0, lo, hi))
    out[OUT_WCMD + 1] = math.sqrt(_clip(w2_1, lo, hi))
    out[OUT_WCMD + 2] = math.sqrt(_clip(w2_2, lo, hi))
    out[OUT_WCMD + 3] = math.sqrt(_clip(w2_3, lo, hi))


@njit(cache=True)
def truth_motor_step(tc: np.ndarray, rotor_speeds: np.ndarray, dist_row: np.ndarray, h: float,
                     out: np.ndarray) -> float:
    """Motors over one sub-step: rotor_speeds lag toward out[OUT_WCMD:+4] (first order, exact
    exponential; tau = 0: they are the command), then eq. 4 on Omega_i sqrt(efficiency_i) gives the
    applied wrench out[OUT_U:+4]; returns (and stores in out[OUT_OMEGA_R]) the net rotor speed Omega_r
    of the unscaled speeds (§2.2)."""
    tau = tc[TC_TAU]
    if tau > 0.0:
        alpha = 1.0 - math.exp(-h / tau)
        for i in range(4):
            rotor_speeds[i] = rotor_speeds[i] + alpha * (out[OUT_WCMD + i] - rotor_speeds[i])
    else:
        for i in range(4):
            rotor_speeds[i] = out[OUT_WCMD + i]
    cf, cm, d = tc[TC_CF], tc[TC_CM], tc[TC_ARM]
    s0 = rotor_speeds[0] * math.sqrt(dist_row[D_EFF])
    s1 = rotor_speeds[1] * math.sqrt(dist_row[D_EFF + 1])
    s2 = rotor_speeds[2] * math.sqrt(dist_row[D_EFF + 2])
    s3 = rotor_speeds[3] * math.sqrt(dist_row[D_EFF + 3])
    q0, q1, q2, q3 = s0 * s0, s1 * s1, s2 * s2, s3 * s3
    # eq. 4, row by row (motor_mixer_matrix)
    out[OUT_U] = -cf * q0 + -cf * q1 + -cf * q2 + -cf * q3
    out[OUT_U + 1] = -cf * d * q0 + -cf * d * q1 + cf * d * q2 + cf * d * q3
    out[OUT_U + 2] = cf * d * q0 + -cf * d * q1 + -cf * d * q2 + cf * d * q3
    out[OUT_U + 3] = cm * q0 + -cm * q1 + cm * q2 + -cm * q3
    omega_r = -rotor_speeds[0] + rotor_speeds[1] - rotor_speeds[2] + rotor_speeds[3]
    out[OUT_OMEGA_R] = omega_r
    return omega_r


@njit(cache=True)
def truth_substeps(tc: np.ndarray, x: np.ndarray, rotor_speeds: np.ndarray, u_cmd: np.ndarray,
                   dist_rows: np.ndarray, wind_rows: np.ndarray, h: float, n: int, out: np.ndarray) -> int:
    """Advance the truth n sub-steps in place (motors of eq. 4 + lag, eq. 5 by RK4); see the module
    docstring. Returns the sub-steps done (< n only when the z guard stopped it)."""
    truth_motor_command(tc, u_cmd, out)
    nd, nw = dist_rows.shape[0], wind_rows.shape[0]
    guard = tc[TC_Z_GUARD]
    u = out[OUT_U:OUT_U + 4]
    for i in range(n):
        d = dist_rows[i if nd > 1 else 0]
        w = wind_rows[i if nw > 1 else 0]
        # keep the last committed motor state: a sub-step stopped by the guard must leave no trace
        for j in range(4):
            out[OUT_SAVE + j] = rotor_speeds[j]
            out[OUT_SAVE + 4 + j] = u[j]
        omega_r = truth_motor_step(tc, rotor_speeds, d, h, out)
        truth_rk4(tc, x, u, omega_r, d, w, h, out)
        if out[OUT_XNEW + 2] >= guard:  # NaN passes: non-finite states are the caller's to detect
            for j in range(4):
                rotor_speeds[j] = out[OUT_SAVE + j]
                u[j] = out[OUT_SAVE + 4 + j]
            return i
        for j in range(3):
            out[OUT_ACCEL + j] = (out[OUT_XNEW + 6 + j] - x[6 + j]) / h
        for j in range(12):
            x[j] = out[OUT_XNEW + j]
    return n


# --- Python-level convenience ---------------------------------------------------------------------------


def no_disturbance_row() -> np.ndarray:
    """One disturbance row (1 x 11) with nothing acting: no force or torque, mass factor 1, efficiency 1."""
    row = np.zeros((1, N_DIST))
    row[0, D_MASS:] = 1.0
    return row


class DisturbanceSchedule:
    """The disturbance rows of scripted events for the sub-steps of one step call, cached.

    The events' effect is piecewise constant between event boundaries (each ``t_s`` and pulse end), so
    when a step's sub-step times share one piece a cached single row (1 x 11) is returned and the
    kernels broadcast it; otherwise :func:`quad_offboard.vehicle.events.disturbance_rows` evaluates each time.
    """

    def __init__(self, events: tuple[Event, ...] | list[Event]) -> None:
        self.events = tuple(events)
        bounds = {ev.t_s for ev in self.events} | {ev.t_s + ev.duration_s for ev in self.events
                                                     if ev.duration_s > 0}
        self._bounds = sorted(bounds)
        self._cache: dict[int, np.ndarray] = {}
        self._none = no_disturbance_row()

    def rows(self, t: np.ndarray) -> np.ndarray:
        """Rows for the increasing scenario times *t* (n or 1 rows, C-contiguous)."""
        if not self.events:
            return self._none
        # the pieces are [b_k, b_k+1): disturbance_at switches on at t >= t_s and a pulse off at t >= end
        first = bisect.bisect_right(self._bounds, float(t[0]))
        if first != bisect.bisect_right(self._bounds, float(t[-1])):
            return disturbance_rows(self.events, t)
        row = self._cache.get(first)
        if row is None:
            row = disturbance_rows(self.events, t[:1])
            self._cache[first] = row
        return row


class TruthStepper:
    """One vehicle's truth kernels with their constants and work array, for Python callers."""

    def __init__(self, params: VehicleParams, motor_tau_s: float = 0.0, drag: DragLike | None = None,
                 z_guard: float = math.inf) -> None:
        self.params = params
        self.tc = truth_constants(params, motor_tau_s, drag, z_guard)
        self.out = np.zeros(N_OUT)
        self._no_wind = np.zeros((1, N_WIND))
        self._no_dist = no_disturbance_row()

    @property
    def u_applied(self) -> np.ndarray:
        """The wrench applied in the last sub-step (a copy)."""
        return self.out[OUT_U:OUT_U + 4].copy()

    @property
    def accel_ned(self) -> np.ndarray:
        """dv/h of the last committed sub-step (a copy)."""
        return self.out[OUT_ACCEL:OUT_ACCEL + 3].copy()

    def substeps(self, x: np.ndarray, rotor_speeds: np.ndarray, u_cmd: np.ndarray, h: float, n: int,
                 dist_rows: np.ndarray | None = None, wind_rows: np.ndarray | None = None) -> int:
        """:func:`truth_substeps` on *x* and *rotor_speeds* (in place); None rows mean none acting."""
        return truth_substeps(self.tc, x, rotor_speeds, np.ascontiguousarray(u_cmd, dtype=float),
                              self._no_dist if dist_rows is None else dist_rows,
                              self._no_wind if wind_rows is None else wind_rows, float(h), int(n), self.out)

    def derivative(self, x: np.ndarray, u: np.ndarray, omega_r: float = 0.0, dist_row: np.ndarray | None = None,
                   wind_row: np.ndarray | None = None) -> np.ndarray:
        """dx/dt of eq. 5 (a new array)."""
        dst = np.zeros(12)
        truth_derivative(self.tc, np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(u, dtype=float),
                         float(omega_r), self._no_dist[0] if dist_row is None else dist_row,
                         self._no_wind[0] if wind_row is None else wind_row, dst)
        return dst

    def rk4(self, x: np.ndarray, u: np.ndarray, omega_r: float, h: float, dist_row: np.ndarray | None = None,
            wind_row: np.ndarray | None = None) -> np.ndarray:
        """One RK4 step of eq. 5 from *x* (a new array; x untouched)."""
        truth_rk4(self.tc, np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(u, dtype=float),
                  float(omega_r), self._no_dist[0] if dist_row is None else dist_row,
                  self._no_wind[0] if wind_row is None else wind_row, float(h), self.out)
        return self.out[OUT_XNEW:OUT_XNEW + 12].copy()

    def motor_command(self, u_cmd: np.ndarray) -> np.ndarray:
        """Rotor speeds for u_cmd (inverse of eq. 4, saturated); also left in the work array."""
        truth_motor_command(self.tc, np.ascontiguousarray(u_cmd, dtype=float), self.out)
        return self.out[OUT_WCMD:OUT_WCMD + 4].copy()

    def motor_step(self, rotor_speeds: np.ndarray, h: float, dist_row: np.ndarray | None = None) -> float:
        """:func:`truth_motor_step` (rotor speeds in place toward the last :meth:`motor_command`)."""
        return truth_motor_step(self.tc, rotor_speeds, self._no_dist[0] if dist_row is None else dist_row,
                                float(h), self.out)


__all__ = [
    "D_EFF", "D_FORCE", "D_MASS", "D_TORQUE", "N_DIST", "N_OUT", "N_TC", "N_WIND", "OUT_ACCEL", "OUT_OMEGA_R",
    "OUT_U", "OUT_WCMD", "OUT_XNEW", "TC_ARM", "TC_CF", "TC_CM", "TC_DRAG_ANG", "TC_DRAG_ANG_ON", "TC_DRAG_LIN",
    "TC_DRAG_QUAD", "TC_DRAG_TRANS_ON", "TC_G", "TC_JR", "TC_JX", "TC_JY", "TC_JZ", "TC_MASS", "TC_TAU",
    "TC_WMAX", "TC_WMIN", "TC_Z_GUARD", "DisturbanceSchedule", "TruthStepper", "no_disturbance_row",
    "truth_constants", "truth_derivative", "truth_motor_command", "truth_motor_step", "truth_rk4",
    "truth_substeps",
]
