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

    d_f = LPF[ dv/dt - A_t eta' ]      (horizontal, NED m/s^2; A_t of eq. 11 at hover: x'' = -g theta',
                                         y'' = g phi' in the heading-aligned frame)
    tau = LPF[ J_hat d(eta_dot)/dt - M_applied ]                     (N m, roll and pitch, as eq. 5)

The reference is the design model itself, not eq. 5: what the observer estimates is everything the
linear plant the adaptive law was designed on does not explain -- the external force, and as well the
steady effects of the nonlinearity that no linear regressor can represent (with a steady bank against
a side wind the product of the thrust and roll oscillations of a figure-8 leaves a constant side force:
36 mm of offset when the observer used the nonlinear model, 2 mm with the design model). At hover the
true specific thrust equals g (the thrust bias of eq. 28 holds the altitude), so a mass error does not
leak into the horizontal estimate.

and it is cancelled where it enters: tau is subtracted from the torque command (matched), the
horizontal force is moved into the tilt the controller sees, using the hover linearisation in the
heading-aligned frame (x'' = -g theta' + d_x, y'' = g phi' + d_y): theta'_c = theta' - d_x / g,
phi'_c = phi' + d_y / g. The controller then steers a plant without the disturbance and the vehicle
takes the tilt that holds it. The vertical estimate is taken off the thrust (m_hat d_z, matched). The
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
DS_F, DS_TAU, DS_V, DS_ATT, DS_RATES, DS_FZ, DS_M, DS_PREV = 0, 3, 6, 9, 12, 15, 16, 19
N_DS = 20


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
def observer_update(dc: np.ndarray, ds: np.ndarray, x: np.ndarray, tilt_phi: float, tilt_theta: float) -> None:
    """Correct the estimates with the new measurement *x* (eq. 6) and the heading-frame tilt
    (*tilt_phi*, *tilt_theta*) of this sample, against the design model over the last period."""
    if ds[DS_PREV] == 0.0:
        return
    h = dc[DC_H]
    g = dc[DC_G]
    af = dc[DC_ALPHA_F]
    # the design model in the heading frame (eq. 11 at hover): x'' = -g theta', y'' = g phi', with the
    # tilt averaged over the period as the measured acceleration is
    phi_m = 0.5 * (ds[DS_ATT] + tilt_phi)
    theta_m = 0.5 * (ds[DS_ATT + 1] + tilt_theta)
    raw_x = (x[6] - ds[DS_V]) / h + g * theta_m
    raw_y = (x[7] - ds[DS_V + 1]) / h - g * phi_m
    ds[DS_F] += af * (raw_x - ds[DS_F])
    ds[DS_F + 1] += af * (raw_y - ds[DS_F + 1])
    # vertical (z'' = g + F_z / m_hat, eq. 13): compensated through the thrust
    raw_z = (x[8] - ds[DS_V + 2]) / h - g - ds[DS_FZ] / dc[DC_MASS]
    ds[DS_F + 2] += af * (raw_z - ds[DS_F + 2])
    at = dc[DC_ALPHA_T]
    if x.shape[0] < 12 or at == 0.0:  # the rate plant: the autopilot's rate loop holds the torques
        return
    # roll and pitch only: an offset of the yaw torque costs a small heading error, while the yaw
    # estimate (J_z error times the large yaw torques of a turn, lagged) fed through Omega_r into roll and
    # pitch measurably degraded position tracking (figure8-rotor90: 9.5 mm RMS with it, 4.0 mm without)
    for j in range(2):
        raw = dc[DC_JX + j] * (x[9 + j] - ds[DS_RATES + j]) / h - ds[DS_M + j]
        ds[DS_TAU + j] += at * (raw - ds[DS_TAU + j])


@njit(cache=True)
def observer_record(ds: np.ndarray, x: np.ndarray, tilt_phi: float, tilt_theta: float, u_applied: np.ndarray,
                    m_drift: np.ndarray) -> None:
    """Remember this sample and the input held over the next period: *u_applied* the command sent,
    *m_drift* the part of its torque that cancels the modelled drift of eq. 5 (not a disturbance)."""
    full = x.shape[0] >= 12
    for j in range(3):
        ds[DS_V + j] = x[6 + j]
        ds[DS_RATES + j] = x[9 + j] if full else 0.0
        ds[DS_M + j] = u_applied[1 + j] - m_drift[j]
    ds[DS_ATT] = tilt_phi
    ds[DS_ATT + 1] = tilt_theta
    ds[DS_FZ] = u_applied[0]
    ds[DS_PREV] = 1.0


@njit(cache=True)
def observer_reset(ds: np.ndarray) -> None:
    """No estimate yet."""
    for j in range(ds.shape[0]):
        ds[j] = 0.0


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
