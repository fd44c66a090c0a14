"""The quadrotor's equations of motion: the one place where eq. 1-16 live.

State (eq. 6): ``x_p = [x, y, z, phi, theta, psi, xd, yd, zd, phid, thetad, psid]`` in the inertial
NED frame (z down), Euler angles ZYX; input ``u = [F_z, M_x, M_y, M_z]`` with F_z negative (up).
The rate-input plant used behind an autopilot's rate loop has state
``[x, y, z, phi, theta, psi, xd, yd, zd]`` and input ``[F_z, p, q, r]`` (body rates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quad_offboard.vehicle.params import VehicleParams

N_STATES = 12
N_INPUTS = 4
STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "xd", "yd", "zd", "phid", "thetad", "psid")
INPUT_NAMES = ("F_z", "M_x", "M_y", "M_z")
RATE_STATE_NAMES = STATE_NAMES[:9]
RATE_INPUT_NAMES = ("F_z", "p", "q", "r")
#: Output selection of the paper (§2.3): y = [z, y, x, psi].
OUTPUT_INDICES = (2, 1, 0, 5)
OUTPUT_NAMES = ("z", "y", "x", "psi")


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R of eq. 1: maps body-frame vectors to the inertial frame (ZYX Euler angles).

    Scalar angles in ``math`` (the same values as numpy's ufuncs, a tenth of their cost on scalars:
    this runs several times per tick in the SITL and in ``fly``)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp],
            [ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp],
            [-st, sf * ct, cf * ct],
        ]
    )


def motor_mixer_matrix(p: VehicleParams) -> np.ndarray:
    """The 4x4 matrix of eq. 4 mapping squared rotor speeds Omega_i^2 to [F_z, M_x, M_y, M_z]."""
    cf, cm, d = p.c_f, p.c_m, p.arm_length_m
    return np.array(
        [
            [-cf, -cf, -cf, -cf],
            [-cf * d, -cf * d, cf * d, cf * d],
            [cf * d, -cf * d, -cf * d, cf * d],
            [cm, -cm, cm, -cm],
        ]
    )


def motor_map(rotor_speeds: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Eq. 4: rotor speeds Omega_i (rad/s) -> u = [F_z, M_x, M_y, M_z]."""
    w = np.asarray(rotor_speeds, dtype=float)
    return motor_mixer_matrix(p) @ (w * w)


def inverse_motor_map(u: np.ndarray, p: VehicleParams, saturate: bool = True) -> np.ndarray:
    """Inverse of eq. 4: u -> rotor speeds Omega_i (rad/s).

    With ``saturate`` the squared speeds are clipped to the rotor-speed limits, so the returned
    speeds reproduce *u* only when it is achievable (thrust and torques saturate as on a vehicle).
    """
    w2 = np.linalg.solve(motor_mixer_matrix(p), np.asarray(u, dtype=float))
    if saturate:
        w2 = np.clip(w2, p.rotor_speed_min**2, p.rotor_speed_max**2)
    else:
        w2 = np.maximum(w2, 0.0)
    return np.sqrt(w2)


def net_rotor_speed(rotor_speeds: np.ndarray) -> float:
    """Omega_r = -Omega_1 + Omega_2 - Omega_3 + Omega_4 of the gyroscopic moment (§2.2)."""
    w = np.asarray(rotor_speeds, dtype=float)
    return float(-w[0] + w[1] - w[2] + w[3])


def trim_thrust(p: VehicleParams, phi: float = 0.0, theta: float = 0.0) -> float:
    """F_z that cancels gravity at attitude (phi, theta): -m g / (c_phi c_theta) (§2.3)."""
    return -p.mass_kg * p.g / (np.cos(phi) * np.cos(theta))


def dynamics(
    x_p: np.ndarray,
    u: np.ndarray,
    p: VehicleParams,
    omega_r: float = 0.0,
    force_ned: np.ndarray | None = None,
    torque_body: np.ndarray | None = None,
) -> np.ndarray:
    """Nonlinear equations of motion, eq. 5: returns dx_p/dt.

    ``omega_r`` is the net rotor speed of the gyroscopic term; ``force_ned`` an external force (N) in
    the inertial frame (disturbances, drag, wind) and ``torque_body`` an external moment (N m)
    added to M_x, M_y, M_z.
    """
    x_p = np.asarray(x_p, dtype=float)
    fz, mx, my, mz = np.asarray(u, dtype=float)
    phi, theta, psi = x_p[3:6]
    phid, thetad, psid = x_p[9:12]
    m, g = p.mass_kg, p.g
    jx, jy, jz, jr = p.jx, p.jy, p.jz, p.jr
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    if torque_body is not None:
        mx, my, mz = mx + torque_body[0], my + torque_body[1], mz + torque_body[2]
    acc = np.array(
        [
            (sf * sp + cf * st * cp) * fz / m,
            (-sf * cp + cf * st * sp) * fz / m,
            g + (cf * ct) * fz / m,
        ]
    )
    if force_ned is not None:
        acc = acc + np.asarray(force_ned, dtype=float) / m
    ang = np.array(
        [
            thetad * psid * (jy - jz) / jx - jr / jx * thetad * omega_r + mx / jx,
            phid * psid * (jz - jx) / jy + jr / jy * phid * omega_r + my / jy,
            phid * thetad * (jx - jy) / jz + mz / jz,
        ]
    )
    return np.concatenate([x_p[6:12], acc, ang])


def rk4_step(f, x: np.ndarray, dt: float) -> np.ndarray:
    """One classical Runge-Kutta step of dx/dt = f(x) (inputs held over the step)."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


# --- body rates <-> Euler-angle rates (telemetry gives p, q, r) -----------------------------------


def body_rates_to_euler_rates(phi: float, theta: float, pqr: np.ndarray) -> np.ndarray:
    """[p, q, r] (body) -> [phid, thetad, psid] for ZYX Euler angles."""
    p_, q_, r_ = pqr
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), np.tan(theta)  # numpy's tan: math.tan differs from it in the last bit
    return np.array([p_ + (q_ * sf + r_ * cf) * tt, q_ * cf - r_ * sf, (q_ * sf + r_ * cf) / ct])


def euler_rates_to_body_rates(phi: float, theta: float, euler_rates: np.ndarray) -> np.ndarray:
    """[phid, thetad, psid] -> [p, q, r] (body) for ZYX Euler angles."""
    phid, thetad, psid = euler_rates
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([phid - psid * st, thetad * cf + psid * sf * ct, -thetad * sf + psid * cf * ct])


def rate_plant_dynamics(x: np.ndarray, u: np.ndarray, p: VehicleParams,
                        force_ned: np.ndarray | None = None) -> np.ndarray:
    """The plant an autopilot's rate loop presents: x = [pos, att, vel] (9), u = [F_z, p, q, r].

    Translational dynamics are those of eq. 5; the attitude follows the commanded body rates
    through the Euler kinematics (an ideal inner rate loop).
    """
    x = np.asarray(x, dtype=float)
    fz = float(u[0])
    phi, theta, psi = x[3:6]
    full = np.concatenate([x, np.zeros(3)])
    acc = dynamics(full, [fz, 0.0, 0.0, 0.0], p, force_ned=force_ned)[6:9]
    return np.concatenate([x[6:9], body_rates_to_euler_rates(phi, theta, np.asarray(u[1:4])), acc])


# --- linearisation (eq. 7-16) ----------------------------------------------------------------------


@dataclass(frozen=True)
class OperatingPoint:
    """An operating point (x_hat_p, u_hat) of eq. 7. ``omega_r`` is the net rotor speed (§4.1: 0)."""

    x: np.ndarray
    u: np.ndarray
    omega_r: float = 0.0

    def is_equilibrium(self, p: VehicleParams, tol: float = 1e-9) -> bool:
        """True when f(x_hat, u_hat) = 0 (eq. 8 reduces to dx = A dx + B du)."""
        return bool(np.max(np.abs(dynamics(self.x, self.u, p, self.omega_r))) < tol)


def hover_operating_point(p: VehicleParams, psi: float = 0.0,
                          position: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> OperatingPoint:
    """Hover (§2.3): level, at rest, heading *psi*, u_hat = [-m g, 0, 0, 0]."""
    x = np.zeros(N_STATES)
    x[0:3] = position
    x[5] = psi
    return OperatingPoint(x=x, u=np.array([trim_thrust(p), 0.0, 0.0, 0.0]))


def translational_submatrices(x_hat: np.ndarray, fz: float, p: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """A_t (eq. 11) and B_t (eq. 13) at attitude x_hat[3:6] and thrust *fz*."""
    phi, theta, psi = x_hat[3:6]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    a_t = np.array(
        [
            [cf * sp - sf * st * cp, cf * ct * cp, sf * cp - cf * st * sp],
            [-cf * cp - sf * st * sp, cf * ct * sp, sf * sp + cf * st * cp],
            [-sf * ct, -cf * st, 0.0],
        ]
    ) * (fz / p.mass_kg)
    b_t = np.array([sf * sp + cf * st * cp, -sf * cp + cf * st * sp, cf * ct]) / p.mass_kg
    return a_t, b_t


def rotational_submatrices(x_hat: np.ndarray, p: VehicleParams, omega_r: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A_r (eq. 12) and B_r (eq. 14) at Euler rates x_hat[9:12] and net rotor speed *omega_r*."""
    phid, thetad, psid = x_hat[9:12]
    jx, jy, jz, jr = p.jx, p.jy, p.jz, p.jr
    a_r = np.array(
        [
            [0.0, psid * (jy - jz) / jx - jr / jx * omega_r, thetad * (jy - jz) / jx],
            [psid * (jz - jx) / jy + jr / jy * omega_r, 0.0, phid * (jz - jx) / jy],
            [thetad * (jx - jy) / jz, phid * (jx - jy) / jz, 0.0],
        ]
    )
    b_r = np.diag([1.0 / jx, 1.0 / jy, 1.0 / jz])
    return a_r, b_r


def linearise(p: VehicleParams, op: OperatingPoint) -> tuple[np.ndarray, np.ndarray]:
    """Analytic A_p, B_p of eq. 9-14 at any operating point (not only hover).

    Returns the Jacobians of :func:`dynamics` with respect to x_p and u at (op.x, op.u).
    """
    a_t, b_t = translational_submatrices(op.x, float(op.u[0]), p)
    a_r, b_r = rotational_submatrices(op.x, p, op.omega_r)
    A = np.zeros((N_STATES, N_STATES))
    A[0:3, 6:9] = np.eye(3)
    A[3:6, 9:12] = np.eye(3)
    A[6:9, 3:6] = a_t
    A[9:12, 9:12] = a_r
    B = np.zeros((N_STATES, N_INPUTS))
    B[6:9, 0] = b_t
    B[9:12, 1:4] = b_r
    return A, B


def linearise_rate_plant(p: VehicleParams, x_hat: np.ndarray, u_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of :func:`rate_plant_dynamics` at (x_hat (9), u_hat = [F_z, p, q, r])."""
    phi, theta = x_hat[3], x_hat[4]
    fz, q_, r_ = float(u_hat[0]), float(u_hat[2]), float(u_hat[3])
    a_t, b_t = translational_submatrices(x_hat, fz, p)
    sf, cf = np.sin(phi), np.cos(phi)
    ct, st, tt = np.cos(theta), np.sin(theta), np.tan(theta)
    # d(W^{-1} pqr)/d(phi, theta): the attitude kinematics depend on the attitude when rates are nonzero.
    dk = np.array(
        [
            [(q_ * cf - r_ * sf) * tt, (q_ * sf + r_ * cf) / ct**2],
            [-q_ * sf - r_ * cf, 0.0],
            [(q_ * cf - r_ * sf) / ct, (q_ * sf + r_ * cf) * st / ct**2],
        ]
    )
    w_inv = np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])
    A = np.zeros((9, 9))
    A[0:3, 6:9] = np.eye(3)
    A[3:6, 3:5] = dk
    A[6:9, 3:6] = a_t
    B = np.zeros((9, 4))
    B[6:9, 0] = b_t
    B[3:6, 1:4] = w_inv
    return A, B


def numeric_jacobian(f, x0: np.ndarray, u0: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians (df/dx, df/du) of f(x, u) at (x0, u0), for checking eq. 9-14."""
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    f0 = np.asarray(f(x0, u0))
    A = np.zeros((f0.size, x0.size))
    B = np.zeros((f0.size, u0.size))
    for j in range(x0.size):
        dx = np.zeros_like(x0)
        dx[j] = eps
        A[:, j] = (np.asarray(f(x0 + dx, u0)) - np.asarray(f(x0 - dx, u0))) / (2 * eps)
    for j in range(u0.size):
        du = np.zeros_like(u0)
        du[j] = eps
        B[:, j] = (np.asarray(f(x0, u0 + du)) - np.asarray(f(x0, u0 - du))) / (2 * eps)
    return A, B


@dataclass(frozen=True)
class OutputMap:
    """C of eq. 17 as a selection of state indices (y = C x_p)."""

    indices: tuple[int, ...] = OUTPUT_INDICES
    names: tuple[str, ...] = OUTPUT_NAMES
    n_states: int = N_STATES
    matrix: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        C = np.zeros((len(self.indices), self.n_states))
        for i, j in enumerate(self.indices):
            C[i, j] = 1.0
        object.__setattr__(self, "matrix", C)
