"""The LDS-MRAC of the paper (eq. 28-46) as a discrete-time stepper, plus the fixed nominal controller.

Control law (eq. 28, 31) in deviation coordinates of the design plant (eq. 8)::

    u = u_hat + Theta^T omega,   omega = [x - x_hat, r (, 1)]

with r = xi_m(s)[y_d - y_hat] (eq. 24) and an optional constant bias entry. The tracking error
e = y - y_m, y_m = xi_m^{-1}(s)[r], is parametrised with K_p = L D S (eq. 32-40)::

    zeta = F[omega],  rho = Theta^T zeta - F[Theta^T omega],  e_bar = xi_m F[e]    (eq. 35, 39)
    eta_i = [e_bar_1, ..., e_bar_{i-1}]                                             (eq. 36)
    epsilon = [0, lambda_i^T eta_i] + e_bar + Psi rho                               (eq. 39)
    m^2 = 1 + zeta^T zeta + rho^T rho + sum_i eta_i^T eta_i                         (eq. 41)
    dTheta^T/dt = -D epsilon zeta^T / m^2                                           (eq. 42)
    dPsi/dt     = -Gamma epsilon rho^T / m^2                                        (eq. 43)
    dlambda_i/dt = -Gamma_lambda epsilon_i eta_i / m^2                              (eq. 44)

F(s) = 1/f(s) with ONE scalar f of degree max l_i (so F commutes with the LDS factors). All filters
are discretised exactly (:mod:`quad_offboard.control.filters`).

Integration of eq. 42-44 over one period. With the regressors frozen over the period and epsilon
affine in the parameters (epsilon depends on Theta through rho, on Psi and on lambda_i), the
normalised gradient flow is a *linear* ODE whose epsilon obeys

    d epsilon / dt = -K epsilon / m^2,
    K = Gamma_theta Psi diag(zeta^T M_j zeta) D_theta + Gamma_psi rho^T rho I
        + Gamma_lambda diag(eta_i^T eta_i),

(M_j the mask of column j of Theta). Its exact solution over one period is applied
(``integrator: exact``): the parameters move by -gain * (integral of epsilon over the period), the
integral being expm-based. For Psi near Psi* = DS, K is similar to a positive semidefinite matrix,
so the step is a contraction for ANY period, however large D is. ``integrator: euler`` is the explicit
step (epsilon held over the period), kept for the ablation that shows it diverge with the paper's D.

Where the parts are: the configuration in :mod:`~quad_offboard.control.mrac_config`, the LDS factors
and gains in :mod:`~quad_offboard.control.lds_gains`, the heading frame and drift compensation in
:mod:`~quad_offboard.control.heading_frame`; here, the controller.
"""

from __future__ import annotations

import numpy as np

from quad_offboard.config import ConfigError
from quad_offboard.control.base import ControlOutput
from quad_offboard.control.disturbance import (
    DS_F,
    DS_TAU,
    N_DS,
    observer_constants,
    observer_record,
    observer_reset,
    observer_update,
    tilt_shift,
)
from quad_offboard.control.filters import VectorFilter, monic_power
from quad_offboard.control.heading_frame import (
    HeadingFrame,
    drift_torque,
    heading_frame_input,
    heading_frame_of,
    heading_frame_state,
    heading_frame_tilt,
    wrap_angle,
)
from quad_offboard.control.lds_gains import (
    LDSFactors,
    choose_gamma,
    controller_design,
    effective_adaptation_rates,
    input_permutation,
    lds_factors,
    lyapunov_function,
)
from quad_offboard.control.mrac_config import GammaRule, MRACConfig, RobustConfig
from quad_offboard.design import NominalDesign
from quad_offboard.design.plant import LinearPlant
from quad_offboard.trajectories import reference_input
from quad_offboard.trajectories.base import ReferenceSample
from quad_offboard.vehicle.params import VehicleParams

__all__ = [
    "HeadingFrame", "drift_torque", "heading_frame_input", "heading_frame_of", "heading_frame_state",
    "heading_frame_tilt", "wrap_angle", "LDSFactors", "choose_gamma", "controller_design",
    "effective_adaptation_rates", "input_permutation", "lds_factors", "lyapunov_function", "GammaRule",
    "MRACConfig", "RobustConfig", "MRACController", "integral_of_decay",
]


class MRACController:
    """The multivariable LDS-MRAC (eq. 28-46); with ``adapt: false`` the fixed nominal controller.

    Implements the :class:`~quad_offboard.control.base.Controller` protocol.
    """

    def __init__(self, name: str, config: MRACConfig, plant: LinearPlant, rate_hz: float = 250.0,
                 design: NominalDesign | None = None, vehicle: VehicleParams | None = None) -> None:
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz must be positive, got {rate_hz}")
        # behind a rate loop (the rate plant) the autopilot compensates the drift itself
        self.drift = bool(config.drift_compensation and plant.kind == "thrust-torque")
        if self.drift and vehicle is None:
            raise ConfigError("drift_compensation needs the estimated vehicle parameters (MRACController(..., "
                              "vehicle=...))")
        self.vehicle = vehicle
        self.dob_dc: np.ndarray | None = None
        if config.dob_force_bandwidth > 0 or config.dob_torque_bandwidth > 0:
            if vehicle is None:
                raise ConfigError("the disturbance observer needs the estimated vehicle parameters")
            self.dob_dc = observer_constants(vehicle, 1.0 / float(rate_hz), config.dob_force_bandwidth,
                                             config.dob_torque_bandwidth if plant.kind == "thrust-torque" else 0.0)
        self.dob_ds = np.zeros(N_DS)
        observer_reset(self.dob_ds)
        self.name = name
        self.config = config
        self.plant = plant
        self.period_s = 1.0 / float(rate_hz)
        self.design = design or controller_design(plant, config.poles)
        d = self.design
        self.degrees = list(d.degrees)
        self.m = plant.m
        self.n = plant.n
        self.n_omega = self.n + self.m + (1 if config.bias else 0)
        self.factors = lds_factors(d.Kp, config.gamma)
        self.theta0 = np.zeros((self.n_omega, self.m))
        self.theta0[: self.n + self.m] = d.theta
        if config.psi_init == "identity-S":
            self.psi0 = self.factors.D @ self.factors.perm.T
            self.lambda0 = [np.zeros(i) for i in range(self.m)]
        else:
            self.psi0 = self.factors.psi_star.copy()
            self.lambda0 = self.factors.lambda_star
        self.mask = self._build_mask()
        self.gamma_theta = self._regressor_gains()
        self._theta_scale = self._projection_scale()
        self.frame = heading_frame_of(plant) if config.heading_frame else None
        self.psi_index = plant.state_names.index("psi") if "psi" in plant.state_names else None
        self.psi_output = plant.output_names.index("psi") if "psi" in plant.output_names else None
        self.y_hat = plant.C @ plant.x_hat
        f = monic_power(config.filter_pole, max(self.degrees))
        h = self.period_s
        self.f = f
        gain = float(f[-1]) if config.filter_unit_dc else 1.0
        self.bias_value = float(f[-1]) / gain if config.bias_value is None else float(config.bias_value)
        num = (np.array([gain]),)
        self.zeta_filter = VectorFilter(f, num, self.n_omega, h, hold="foh")
        self.phi_filter = VectorFilter(f, num, self.m, h, hold="zoh")
        self.ebar_filters = [VectorFilter(f, (gain * np.asarray(di),), 1, h, hold="foh") for di in d.xi_m]
        one = (np.array([1.0]),)
        self.ref_models = [VectorFilter(np.asarray(di), one, 1, h, hold="foh") for di in d.xi_m]
        self.reset(0.0, plant.x_hat.copy())

    # -- structure -----------------------------------------------------------------------------------

    def _build_mask(self) -> np.ndarray:
        """Which entries of Theta adapt: all (``full``) or the nominal support (``nominal-support``):
        the entries where Theta_0 is nonzero, plus the bias row (the channel structure of eq. 26)."""
        if self.config.mask == "full":
            mask = np.ones((self.n_omega, self.m), dtype=bool)
        else:
            tol = 1e-9 * np.max(np.abs(self.theta0), axis=0, keepdims=True)
            mask = np.abs(self.theta0) > tol
        if self.config.bias:
            mask[-1, :] = True
            if self.config.bias_inputs is not None:
                bad = [i for i in self.config.bias_inputs if not 0 <= i < self.m]
                if bad:
                    raise ConfigError(f"bias_inputs: {bad} are not input indices 0..{self.m - 1}")
                mask[-1, :] = False
                mask[-1, self.config.bias_inputs] = True
        return mask

    def _regressor_gains(self) -> np.ndarray:
        """Diagonal of Gamma_theta / theta_gain: ones, or c_i^2 for ``regressor_scaling: nominal``."""
        if self.config.regressor_scaling == "none":
            return np.ones(self.n_omega)
        c = np.max(np.abs(self.theta0 @ self.design.Kp.T), axis=1)
        if self.config.bias:
            # the bias stands in for a trim error: scale it by what the trim contributes, |K_p u_hat|
            c[-1] = float(np.max(np.abs(self.design.Kp @ self.plant.u_hat)))
        c[c <= 1e-12 * max(1.0, float(np.max(c)))] = 1.0
        return c**2

    def _projection_scale(self) -> np.ndarray:
        """|Theta_0| per entry, or the column's largest |Theta_0| where Theta_0 is zero."""
        a = np.abs(self.theta0)
        colmax = np.max(a[: self.n + self.m], axis=0, keepdims=True)
        return np.where(a > 1e-9 * colmax, a, colmax)

    # -- Controller protocol ------------------------------------------------------------------------

    def reset(self, t: float, x: np.ndarray) -> None:
        """Start at scenario time *t*: parameters to their initial values (§4.2), filters at rest,
        the reference model at rest or at the plant's output derivatives."""
        self.theta = self.theta0.copy()
        self.psi = self.psi0.copy()
        self.lambdas = [v.copy() for v in self.lambda0]
        for flt in (self.zeta_filter, self.phi_filter, *self.ebar_filters):
            flt.reset()
        x = np.asarray(x, dtype=float)
        if self.frame is not None:
            x = heading_frame_state(x, self.frame)
        x_dev = self._deviation(x, None)
        for i, (rm, l) in enumerate(zip(self.ref_models, self.degrees)):
            if self.config.reference_model_init == "plant":
                c = self.plant.C[i]
                w0 = np.array([[c @ np.linalg.matrix_power(self.plant.A, j) @ x_dev] for j in range(l)])
                rm.reset(w0)
            else:
                rm.reset()
        self._u_prev_dev: np.ndarray | None = None
        self._alarm_latched = False
        observer_reset(self.dob_ds)
        self.t0 = float(t)

    def _deviation(self, x: np.ndarray, psi_ref: float | None) -> np.ndarray:
        x_dev = x - self.plant.x_hat
        if self.psi_index is not None:
            ref = self.plant.x_hat[self.psi_index] if psi_ref is None else psi_ref
            psi = ref + wrap_angle(x[self.psi_index] - ref)
            x_dev[self.psi_index] = psi - self.plant.x_hat[self.psi_index]
        return x_dev

    def reference(self, ref: ReferenceSample) -> np.ndarray:
        """r = xi_m(s)[y_d - y_hat] (eq. 24) in deviation coordinates."""
        derivs = np.array(ref.derivs, dtype=float)
        derivs[:, 0] = derivs[:, 0] - self.y_hat
        return reference_input(self.design.xi_m, self.degrees, derivs)

    def step(self, t: float, x: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """One period: signals of eq. 35-41 at t, update of eq. 42-44 over the last period, input u."""
        cfg = self.config
        x = x_in = np.asarray(x, dtype=float)
        psi_meas = float(x[self.psi_index]) if self.psi_index is not None else 0.0
        dob = self.dob_dc
        if self.frame is not None:
            x = heading_frame_state(x, self.frame)
        if dob is not None:
            tilt = (float(x[self.frame.att[0]]), float(x[self.frame.att[1]]))
            observer_update(dob, self.dob_ds, np.ascontiguousarray(x_in), tilt[0], tilt[1])
            # the estimated horizontal force out of the plant the controller sees (disturbance.py)
            dphi, dtheta = tilt_shift(dob, self.dob_ds)
            x[self.frame.att[0]] += dphi
            x[self.frame.att[1]] += dtheta
        psi_ref = None
        if self.psi_output is not None:
            psi_ref = float(ref.derivs[self.psi_output, 0])
        x_dev = self._deviation(x, psi_ref)
        r = self.reference(ref)
        omega = np.concatenate([x_dev, r, [self.bias_value]]) if cfg.bias else np.concatenate([x_dev, r])
        y_dev = self.plant.C @ x_dev
        y_m = np.array([rm.step(r[i : i + 1])[0, 0] for i, rm in enumerate(self.ref_models)])
        e = y_dev - y_m
        diag: dict[str, float] = {}
        if cfg.adapt:
            diag = self._adapt(omega, e)
        u_dev = self.theta.T @ omega
        if not np.all(np.isfinite(u_dev)):
            u_dev = np.nan_to_num(u_dev, nan=0.0, posinf=0.0, neginf=0.0)
            diag["alarm"] = 1.0
        self._u_prev_dev = u_dev
        diag.setdefault("theta_dev_norm", float(np.linalg.norm(self.theta - self.theta0)))
        diag.setdefault("alarm", 0.0)
        u = self.plant.u_hat + u_dev
        if self.frame is not None:
            u = heading_frame_input(u, psi_meas, self.frame)
        m_drift = np.zeros(3)
        if self.drift:
            # the physical drift of eq. 5 (what the observer must not take for a disturbance), then the
            # terms of the heading frame's rotation (part of the command the controller means)
            m_drift = drift_torque(x_in, u, self.vehicle, False)
            m_all = drift_torque(x_in, u, self.vehicle, self.frame is not None)
            u = u + np.concatenate([[0.0], m_all])
        if dob is not None:
            if self.plant.kind == "thrust-torque":
                u[1:4] -= self.dob_ds[DS_TAU : DS_TAU + 3]
            # the vertical part through the thrust (matched): what the thrust bias of eq. 28 would take
            # the adaptation's time to learn (coupling of a steady bank with the thrust, a vertical gust)
            u[0] -= self.vehicle.mass_kg * self.dob_ds[DS_F + 2]
            observer_record(self.dob_ds, np.ascontiguousarray(x_in), tilt[0], tilt[1], u, m_drift)
        return ControlOutput(u=u, y=y_dev + self.y_hat, y_m=y_m + self.y_hat, e=e, r=r,
                             diagnostics=diag)

    # -- adaptive law -------------------------------------------------------------------------------

    def _adapt(self, omega: np.ndarray, e: np.ndarray) -> dict[str, float]:
        cfg = self.config
        h = self.period_s
        m = self.m
        zeta = self.zeta_filter.step(omega)[0]
        if self._u_prev_dev is None:
            phi = np.zeros(m)
        else:
            phi = self.phi_filter.advance(self._u_prev_dev)[0]
        rho = self.theta.T @ zeta - phi
        e_bar = np.array([flt.step(e[i : i + 1])[0, 0] for i, flt in enumerate(self.ebar_filters)])
        etas = [e_bar[:i] for i in range(m)]
        lam_eta = np.array([self.lambdas[i] @ etas[i] for i in range(m)])
        eps = lam_eta + e_bar + self.psi @ rho
        zg = self.gamma_theta * zeta
        m2 = 1.0 + zeta @ zg + rho @ rho + sum(float(v @ v) for v in etas)
        eps_over_m = float(np.linalg.norm(eps) / np.sqrt(m2))
        adapting = eps_over_m > cfg.robust.dead_zone
        if adapting:
            gt, gp, gl = cfg.theta_gain, cfg.psi_gain, cfg.lambda_gain
            Dt = self.factors.D_theta
            if cfg.integrator == "exact":
                G = (self.mask * zg[:, None]).T @ zeta
                K = gt * self.psi @ np.diag(G) @ Dt + gp * float(rho @ rho) * np.eye(m)
                K += gl * np.diag([float(v @ v) for v in etas])
                eps_int = integral_of_decay(K / m2, h) @ eps
            else:
                eps_int = h * eps
            if np.all(np.isfinite(eps_int)):
                self.theta -= gt * self.mask * np.outer(zg, Dt @ eps_int) / m2
                self.psi -= gp * np.outer(eps_int, rho) / m2
                for i in range(1, m):
                    self.lambdas[i] = self.lambdas[i] - gl * eps_int[i] * etas[i] / m2
        self._robustify(h)
        dev = float(np.linalg.norm(self.theta - self.theta0))
        alarm = dev > cfg.alarm_theta_rel * float(np.linalg.norm(self.theta0)) or not np.isfinite(dev)
        self._alarm_latched = self._alarm_latched or alarm
        return {
            "theta_dev_norm": dev,
            "eps_over_m": eps_over_m,
            "m2": float(m2),
            "alarm": float(alarm or self._hit_bound),
            "psi_norm": float(np.linalg.norm(self.psi)),
            "lambda_norm": float(np.sqrt(sum(float(v @ v) for v in self.lambdas))),
        }

    def _robustify(self, h: float) -> None:
        rb = self.config.robust
        self._hit_bound = False
        if rb.sigma > 0:
            decay = np.exp(-rb.sigma * h)
            self.theta = self.theta0 + decay * (self.theta - self.theta0)
            self.psi = self.psi0 + decay * (self.psi - self.psi0)
            self.lambdas = [l0 + decay * (lv - l0) for lv, l0 in zip(self.lambdas, self.lambda0)]
        if rb.theta_bound_rel is not None:
            lo = self.theta0 - rb.theta_bound_rel * self._theta_scale
            hi = self.theta0 + rb.theta_bound_rel * self._theta_scale
            if self.config.bias:
                lo[-1], hi[-1] = -np.inf, np.inf
            clipped = np.clip(self.theta, lo, hi)
            self._hit_bound |= bool(np.any(clipped != self.theta))
            self.theta = clipped
        if rb.bias_bound is not None and self.config.bias:
            b = np.asarray(rb.bias_bound, dtype=float)
            if b.shape != (self.m,):
                raise ConfigError(f"robust.bias_bound needs {self.m} entries (one per input), got {b.size}")
            clipped = np.clip(self.theta[-1], -b, b)
            self._hit_bound |= bool(np.any(clipped != self.theta[-1]))
            self.theta[-1] = clipped
        if rb.psi_min_rel is not None:
            # the entries of Psi that carry the sign of D: (Psi P)_ii = (D S)_ii, S_ii > 0
            cols = np.argmax(self.factors.perm, axis=0)
            rows = np.arange(self.m)
            sign = np.sign(np.diag(self.factors.D))
            floor = rb.psi_min_rel * np.abs(self.psi0[rows, cols])
            low = self.psi[rows, cols] * sign < floor
            if np.any(low):
                self._hit_bound = True
                self.psi[rows[low], cols[low]] = sign[low] * floor[low]


def integral_of_decay(A: np.ndarray, h: float, terms: int = 14) -> np.ndarray:
    """int_0^h expm(-A tau) d tau: the exact integral of epsilon over one period (per unit eps_0).

    Scaling and squaring on the pair (E, I) = (expm(-A t), int_0^t expm(-A tau) d tau): a Taylor series
    on t = h / 2^s with ||A t|| <= 1/4 (truncation below 1e-16), then s doublings
    E(2t) = E(t)^2, I(2t) = I(t) + E(t) I(t). No inverse of A is needed, so A may be singular, and
    for the large ||A h|| of the paper's D (about 1e3) the doublings keep it a contraction. (Same
    result as the block exponential expm([[-A h, I h], [0, 0]]) to round-off, which the tests check;
    scipy's expm was two orders slower on these nearly nilpotent blocks.)
    """
    m = A.shape[0]
    X = -np.asarray(A, dtype=float) * h
    nrm = float(np.max(np.sum(np.abs(X), axis=1))) if m else 0.0
    s = int(np.ceil(np.log2(nrm / 0.25))) if nrm > 0.25 else 0
    X = X / 2.0**s
    eye = np.eye(m)
    term = eye
    E = eye.copy()
    J = eye.copy()
    for k in range(1, terms + 1):
        term = term @ X / k
        E += term
        J += term / (k + 1)
    integral = (h / 2.0**s) * J
    for _ in range(s):
        integral = integral + E @ integral
        E = E @ E
    return integral
