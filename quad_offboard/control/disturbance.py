"""Disturbance observer for the MRAC: constant and slowly varying external forces and torques.

Why. The adaptive law of eq. 42-44 can only cancel what its regressor omega can represent. A torque
disturbance (a weak rotor, a CG offset) is matched to the input, but a horizontal force (wind) enters
eq. 5 at the acceleration, two integrators before the torques: holding the vehicle against it needs a
steady tilt, and no constant entry of Theta makes the error model of eq. 30 exact during the transient,
so a bias regressor only halves the error. A fixed design keeps e = (d_2 / d_4) F / m of steady error
(0.9 m for 0.4 N on the paper's vehicle with poles at -2).

What. The structure of L1 adaptive control with its state predictor replaced by the simplest exact one
(Hovakimyan & Cao, *L1 Adaptive Control Theory*, 2010; for unmatched uncertainty Xargay, Hovakimyan &
Cao, ACC 2010), i.e. a disturbance observer with a first-order Q-filter (Chen, Yang, Guo & Li, *IEEE
TIE* 63(2), 2016): per period h, the measured acceleration (difference of the measured velocities and
Euler-angle rates) minus what eq. 5 predicts from the commanded input, low-pass filtered at a chosen
bandwidth, is the disturbance estimate

    kappa = LPF[ (dv_z/dt - g) / (R(eta) e_3 F_z / m_hat)_z ]       (thrust per unit of the model's)
    d_f = LPF[ dv/dt - g e_3 - kappa R(eta) e_3 F_z / m_hat ]        (horizontal NED acceleration, m/s^2)
    tau = LPF[ J_hat d(eta_dot)/dt - M_applied ]                     (N m, Euler-angle axes as eq. 5)

The vertical mismatch is read as a thrust scale kappa (mass and rotor-efficiency errors, as PX4's hover
thrust estimator reads it), not as a force: with the true mass 10 % above the estimate the thrust
vector is 10 % stronger per N than the model says, and taking that for a horizontal force proportional
to the tilt would make the observer's own tilt feed its estimate (an 11 % overestimate of any wind).

and it is cancelled where it enters: tau is subtracted from the torque command (matched), the
horizontal force is moved into the tilt the controller sees, using the hover linearisation in the
heading-aligned frame (x'' = -g theta' + d_x, y'' = g phi' + d_y): theta'_c = theta' - d_x / g,
phi'_c = phi' + d_y / g. The controller then steers a plant without the disturbance and the vehicle
takes the tilt that holds it. The altitude channel keeps the adaptive thrust bias of eq. 28. The
estimate converges exactly for constant disturbances (integral action, zero steady-state error) and
tracks slowly varying ones up to the filter's bandwidth; the observer is stable for any bandwidth
because it is an open-loop filter of measured signals (the closed loop adds the MRAC's own margins).

The functions are compiled (``quad_offboard.jit``) and shared by the readable controller and the
compiled step: one source for both. Constants ``dc`` (N_DC) and state ``ds`` (N_DS) are flat arrays.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.jit import njit
from quad_offboard.vehicle.params import VehicleParams

# constants
DC_MASS, DC_G, DC_JX, DC_JY, DC_JZ, DC_ALPHA_F, DC_ALPHA_T, DC_H = range(8)
N_DC = 8
# state: force estimate (3, NED m/s^2), torque estimate (3, N m), previous v, attitude, Euler rates,
# thrust and the applied torque without the drift compensation, and whether a previous sample exists
DS_F, DS_TAU, DS_V, DS_ATT, DS_RATES, DS_FZ, DS_M, DS_PREV, DS_KAPPA = 0, 3, 6, 9, 12, 15, 16, 19, 20
N_DS = 21


def observer_constants(vehicle: VehicleParams, period_s: float, force_bandwidth: float,
                       torque_bandwidth: float) -> np.ndarray:
    """``dc`` for the estimated *vehicle*: the filters' pole at -bandwidth (rad/s, 0 = that part off),
    discretised exactly for the period (alpha = 1 - exp(-bandwidth h))."""
    if force_bandwidth < 0 or torque_bandwidth < 0:
        raise ValueError("disturbance observer bandwidths must be >= 0 rad/s")
    dc = np.zeros(N_DC)
    dc[DC_MASS], dc[DC_G] = vehicle.mass_kg, vehicle.g
    dc[DC_JX], dc[DC_JY], dc[DC_JZ] = vehicle.jx, vehicle.jy, vehicle.jz
    dc[DC_ALPHA_F] = 1.0 - math.exp(-force_bandwidth * period_s)
    dc[DC_ALPHA_T] = 1.0 - math.exp(-torque_bandwidth * period_s)
    dc[DC_H] = period_s
    return dc


@njit(cache=True)
def observer_update(dc: np.ndarray, ds: np.ndarray, x: np.ndarray) -> None:
    """Correct the estimates with the new measurement *x* (12 states, eq. 6) against the prediction
    from the previous sample and input (see the module docstring)."""
    if ds[DS_PREV] == 0.0:
        return
    h = dc[DC_H]
    phi, theta, psi = ds[DS_ATT], ds[DS_ATT + 1], ds[DS_ATT + 2]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    fz = ds[DS_FZ] / dc[DC_MASS]
    g = dc[DC_G]
    thrust = ((sf * sp + cf * st * cp) * fz, (-sf * cp + cf * st * sp) * fz, cf * ct * fz)
    af = dc[DC_ALPHA_F]
    az = (x[8] - ds[DS_V + 2]) / h - g
    if abs(thrust[2]) > 0.1 * g:  # not in free fall: the vertical channel tells the thrust scale
        ds[DS_KAPPA] += af * (az / thrust[2] - ds[DS_KAPPA])
    kappa = ds[DS_KAPPA]
    for j in range(2):
        raw = (x[6 + j] - ds[DS_V + j]) / h - kappa * thrust[j]
        ds[DS_F + j] += af * (raw - ds[DS_F + j])
    ds[DS_F + 2] += af * (az - kappa * thrust[2] - ds[DS_F + 2])
    at = dc[DC_ALPHA_T]
    if x.shape[0] < 12 or at == 0.0:  # the rate plant: the autopilot's rate loop holds the torques
        return
    for j in range(3):
        raw = dc[DC_JX + j] * (x[9 + j] - ds[DS_RATES + j]) / h - ds[DS_M + j]
        ds[DS_TAU + j] += at * (raw - ds[DS_TAU + j])


@njit(cache=True)
def observer_record(ds: np.ndarray, x: np.ndarray, u_applied: np.ndarray, m_drift: np.ndarray) -> None:
    """Remember this sample and the input held over the next period: *u_applied* the command sent,
    *m_drift* the part of its torque that cancels the modelled drift (not a disturbance)."""
    full = x.shape[0] >= 12
    for j in range(3):
        ds[DS_V + j] = x[6 + j]
        ds[DS_ATT + j] = x[3 + j]
        ds[DS_RATES + j] = x[9 + j] if full else 0.0
        ds[DS_M + j] = u_applied[1 + j] - m_drift[j]
    ds[DS_FZ] = u_applied[0]
    ds[DS_PREV] = 1.0


@njit(cache=True)
def observer_reset(ds: np.ndarray) -> None:
    """No estimate yet: zero force and torque, the model's thrust scale."""
    for j in range(ds.shape[0]):
        ds[j] = 0.0
    ds[DS_KAPPA] = 1.0


@njit(cache=True)
def tilt_shift(dc: np.ndarray, ds: np.ndarray) -> tuple[float, float]:
    """(d phi', d theta'): what to add to the heading-frame tilt the controller sees so that the
    estimated horizontal force is out of its plant (x'' = -g theta' + d_x, y'' = g phi' + d_y)."""
    if dc[DC_ALPHA_F] == 0.0:
        return 0.0, 0.0
    # the heading frame keeps NED positions: the force acts on north and east as measured
    dx, dy = ds[DS_F], ds[DS_F + 1]
    g = dc[DC_G]
    return dy / g, -dx / g
