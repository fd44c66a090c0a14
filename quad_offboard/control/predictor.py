"""Delay compensation for a slow link: the state the vehicle will have when the command now computed
reaches it, predicted from the delayed measurement with the commands already on their way.

Over a link with one-way delays d_down (telemetry) and d_up (setpoints) the controller at wall time t
sees x(t - d_down), and what it sends acts from t + d_up. Every command sent in the last
H = d_down + d_up (the TIMESYNC round trip, plus the age of the sample) is still to act, in order, on the
vehicle between those two instants; integrating the model of the plant over H with those inputs gives
x(t + d_up), the state the new command meets. This is the classical predictor for input and output
delay (Smith's predictor in state form; for MRAC: Yildiz, Annaswamy, Kolmanovsky, Yanakiev, "Adaptive
posicast controller for time-delay systems with relative degree n* <= 2", Automatica 2010), here on the
nonlinear eq. 5 (thrust + torque plant) or the rate plant the autopilot's rate loop presents.

The model is the *estimated* vehicle (the one the controller is designed on): its error over the short
horizon is what the adaptive law sees as a plant mismatch. The readable and compiled controllers take
the predicted state the same way: the predictor sits in front of the controller, not inside it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from quad_offboard.jit import njit
from quad_offboard.vehicle.params import VehicleParams
from quad_offboard.vehicle.truth import N_OUT, OUT_XNEW, no_disturbance_row, truth_constants, truth_rk4

#: integration step of the prediction (s): at most this, so a 50 ms horizon is ~13 RK4 steps
STEP_S = 0.004


@njit(cache=True)
def _rate_plant_derivative(m: float, g: float, x: np.ndarray, u: np.ndarray, dst: np.ndarray) -> None:
    """dx/dt of the rate plant (vehicle/dynamics.rate_plant_dynamics): x = [pos, euler, vel], u = [F_z,
    p, q, r]; the attitude follows the commanded body rates through the Euler kinematics."""
    phi, theta, psi = x[3], x[4], x[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    fz, p, q, r = u[0], u[1], u[2], u[3]
    for i in range(3):
        dst[i] = x[6 + i]
    dst[3] = p + (q * sf + r * cf) * st / ct
    dst[4] = q * cf - r * sf
    dst[5] = (q * sf + r * cf) / ct
    dst[6] = (sf * sp + cf * st * cp) * fz / m
    dst[7] = (-sf * cp + cf * st * sp) * fz / m
    dst[8] = g + cf * ct * fz / m


@njit(cache=True)
def _rate_plant_rk4(m: float, g: float, x: np.ndarray, u: np.ndarray, h: float, work: np.ndarray) -> None:
    """One RK4 step of the rate plant, in place on x (work: 5 x 9 scratch)."""
    k1, k2, k3, k4, s = work[0], work[1], work[2], work[3], work[4]
    _rate_plant_derivative(m, g, x, u, k1)
    for i in range(9):
        s[i] = x[i] + 0.5 * h * k1[i]
    _rate_plant_derivative(m, g, s, u, k2)
    for i in range(9):
        s[i] = x[i] + 0.5 * h * k2[i]
    _rate_plant_derivative(m, g, s, u, k3)
    for i in range(9):
        s[i] = x[i] + h * k3[i]
    _rate_plant_derivative(m, g, s, u, k4)
    for i in range(9):
        x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def predict_kernel(kind: int, tc: np.ndarray, x: np.ndarray, us: np.ndarray, durations: np.ndarray,
                   step: float, dist: np.ndarray, wind: np.ndarray, out: np.ndarray, work: np.ndarray) -> None:
    """Integrate *x* in place through the input segments (us[k] held for durations[k] s), in RK4 steps
    of at most *step*. kind 0: eq. 5, 12 states (thrust + torque); 1: the rate plant, 9 states."""
    for k in range(us.shape[0]):
        left = durations[k]
        while left > 1e-9:
            h = step if left > step else left
            if kind == 0:
                truth_rk4(tc, x, us[k], 0.0, dist, wind, h, out)
                for i in range(12):
                    x[i] = out[OUT_XNEW + i]
            else:
                _rate_plant_rk4(tc[0], tc[1], x, us[k], h, work)
            left -= h


class DelayPredictor:
    """Predicts the state a command now computed will meet, from the measured state, the commands sent
    in the last horizon and the horizon (the round trip, s). One per flight."""

    def __init__(self, params: VehicleParams, plant_kind: str, max_horizon_s: float = 0.25) -> None:
        if plant_kind not in ("thrust-torque", "rates"):
            raise ValueError(f"plant_kind must be 'thrust-torque' or 'rates', got {plant_kind!r}")
        self.kind = 0 if plant_kind == "thrust-torque" else 1
        self.n = 12 if self.kind == 0 else 9
        self.max_horizon_s = float(max_horizon_s)
        self._tc = truth_constants(params) if self.kind == 0 else np.array([params.mass_kg, params.g])
        self._sent: deque[tuple[float, np.ndarray]] = deque()
        self._out = np.zeros(N_OUT)
        self._work = np.zeros((5, 9))
        self._dist = no_disturbance_row()[0]
        self._wind = np.zeros(3)
        self._x = np.zeros(self.n)

    def reset(self) -> None:
        self._sent.clear()

    def sent(self, t: float, u: np.ndarray) -> None:
        """Command *u* left at time *t* (s, the clock of :meth:`predict`)."""
        self._sent.append((float(t), np.array(u[:4], dtype=np.float64)))
        while self._sent and t - self._sent[0][0] > self.max_horizon_s + 0.1:
            self._sent.popleft()

    def predict(self, x: np.ndarray, t: float, horizon_s: float) -> np.ndarray:
        """x (measured, the first ``n`` entries used) advanced by *horizon_s* under the commands sent in
        [t - horizon, t] (before the first of them: the last one sent before the window)."""
        h = min(max(float(horizon_s), 0.0), self.max_horizon_s)
        xp = self._x
        xp[:] = x[: self.n]
        if h <= 0.0 or not self._sent:
            return xp.copy()
        start = t - h
        times = [ts for ts, _ in self._sent]
        # the command acting at the start of the window: the last one sent at or before it
        first = 0
        for i, ts in enumerate(times):
            if ts <= start:
                first = i
        seg_u, seg_d = [], []
        for i in range(first, len(times)):
            # the window opens on the command active then (the first one known, if none was before)
            a = start if i == first else max(times[i], start)
            b = times[i + 1] if i + 1 < len(times) else t
            if b > a:
                seg_u.append(self._sent[i][1])
                seg_d.append(b - a)
        if not seg_u:
            return xp.copy()
        predict_kernel(self.kind, self._tc, xp, np.array(seg_u), np.array(seg_d), STEP_S, self._dist,
                       self._wind, self._out, self._work)
        return xp.copy()
