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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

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
from quad_offboard.design import NominalDesign, nominal_design
from quad_offboard.design.lds import lds_decomposition, ldu_decomposition
from quad_offboard.design.nominal import DesignError
from quad_offboard.design.plant import LinearPlant
from quad_offboard.jit import njit
from quad_offboard.trajectories import reference_input
from quad_offboard.trajectories.base import ReferenceSample
from quad_offboard.vehicle.dynamics import inverse_motor_map, net_rotor_speed
from quad_offboard.vehicle.params import VehicleParams


@dataclass(frozen=True)
class RobustConfig:
    """Robust modifications of eq. 42-44 (all off by default, i.e. the law as printed).

    * ``sigma``: sigma-modification, leakage (1/s) of Theta, Psi, lambda toward their initial values;
    * ``dead_zone``: no adaptation while |epsilon| / m is below this (units of e_bar);
    * ``theta_bound_rel``: projection of every adapted Theta entry onto
      Theta_0 +- theta_bound_rel * (|Theta_0| of the entry, or the column's largest |Theta_0| where
      Theta_0 is zero); ``bias_bound`` (one per input, in input units) bounds the bias row;
    * ``psi_min_rel``: projection keeping sign(d_i) (Psi P)_ii >= psi_min_rel |(Psi_0 P)_ii| (Psi keeps
      the sign eq. 18 gives D, so K above stays a contraction).
    """

    sigma: float = 0.0
    dead_zone: float = 0.0
    theta_bound_rel: float | None = None
    bias_bound: list[float] | None = None
    psi_min_rel: float | None = None

    def __post_init__(self) -> None:
        if self.sigma < 0 or self.dead_zone < 0:
            raise ConfigError("robust.sigma and robust.dead_zone must be >= 0")
        if self.theta_bound_rel is not None and self.theta_bound_rel <= 0:
            raise ConfigError("robust.theta_bound_rel must be positive (or null for no projection)")
        if self.bias_bound is not None and any(b <= 0 for b in self.bias_bound):
            raise ConfigError("robust.bias_bound entries must be positive (input units)")
        if self.psi_min_rel is not None and not 0 < self.psi_min_rel <= 1:
            raise ConfigError("robust.psi_min_rel must be in (0, 1]")


GammaRule = Literal["hfg", "inverse-hfg"]


@dataclass(frozen=True)
class MRACConfig:
    """A controller preset (``config/controllers/*.yaml`` with ``type: mrac``).

    ``gamma`` selects the free gains gamma_i of eq. 18: ``hfg`` = |Delta_i/Delta_{i-1}| (= |k_pi| for a
    diagonal K_p, the paper's §4.2 choice D(0) = K_p_hat), ``inverse-hfg`` = the reciprocal (equal
    effective adaptation rate on every channel), or a list of four numbers. ``theta_gain``,
    ``filter_unit_dc`` uses F(s) = f(0)/f(s) (unit DC gain) instead of the monic 1/f(s): a constant
    scale commutes with everything, but it keeps zeta, rho, e_bar of order of the signals whatever the
    filter pole, so the 1 of m^2 (eq. 41) does not swamp a fast filter.
    ``bias`` appends a constant entry to omega (``bias_value``, default f(0) / F's DC gain, so that its
    filtered regressor F[bias] settles at 1).
    ``bias_inputs`` lists the inputs (0-based) whose bias entry adapts (default: all).
    ``regressor_scaling: nominal`` uses Gamma_theta = theta_gain diag(c_i^2) in eq. 42 instead of a
    scalar, with c_i = max_l |(Theta_0 K_p_hat^T)_il| (what omega_i contributes to y_l^(l_l) under the
    nominal design; for the bias entry max |K_p_hat u_hat|, the trim's share): every regressor then
    carries a comparable share of the error, so the weakly excited (velocity, attitude-rate)
    directions no longer adapt orders of magnitude slower.
    ``psi_gain`` and ``lambda_gain`` scale eq. 42 (D is multiplied by it), Gamma and Gamma_lambda_i
    (both a multiple of I). ``psi_init``: ``identity-S`` = S(0) = I, L(0) = I (the paper), or ``hfg`` =
    Psi(0) = L_hat^{-1} K_p_hat and lambda(0) from L_hat (the LDS of the estimated K_p for this gamma).
    ``heading_frame``: the controller works in the heading-aligned frame of :func:`heading_frame_state`
    (design at heading 0, roll/pitch and their torques or rates rotated by the measured heading), so
    it is valid at every heading and through heading changes; the design heading is then ignored.
    ``drift_compensation`` (thrust-torque plant; ignored on the rate plant): add the torque that cancels what the hover
    linearisation leaves out of the rotational dynamics, :func:`drift_torque` (eq. 5's inertial and
    rotor-gyroscopic terms, and in the heading frame the terms of its rotation), on the estimated
    parameters; the adaptive law then sees the linear plant it was designed for.
    ``dob_force_bandwidth`` / ``dob_torque_bandwidth`` (rad/s, 0 = off): the disturbance observer of
    :mod:`quad_offboard.control.disturbance` (horizontal force moved into the tilt the controller sees,
    vertical force taken off the thrust, roll/pitch torque subtracted from the command; needs
    ``heading_frame``; the torque part only on the thrust-torque plant).
    """

    type: Literal["mrac"] = "mrac"
    description: str = ""
    adapt: bool = True
    poles: float | list[float] = -2.0
    filter_pole: float = -2.0
    filter_unit_dc: bool = False
    gamma: GammaRule | list[float] = "hfg"
    theta_gain: float = 1.0
    psi_gain: float = 1.0
    lambda_gain: float = 1.0
    psi_init: Literal["identity-S", "hfg"] = "identity-S"
    bias: bool = False
    bias_value: float | None = None
    mask: Literal["full", "nominal-support"] = "full"
    bias_inputs: list[int] | None = None
    regressor_scaling: Literal["none", "nominal"] = "none"
    reference_model_init: Literal["rest", "plant"] = "rest"
    integrator: Literal["exact", "euler"] = "exact"
    heading_frame: bool = False
    drift_compensation: bool = False
    dob_force_bandwidth: float = 0.0
    dob_torque_bandwidth: float = 0.0
    robust: RobustConfig = field(default_factory=RobustConfig)
    alarm_theta_rel: float = 1.0

    def __post_init__(self) -> None:
        for name in ("theta_gain", "psi_gain", "lambda_gain"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.filter_pole >= 0:
            raise ConfigError(f"filter_pole must be negative (a stable f(s)), got {self.filter_pole}")
        poles = [self.poles] if isinstance(self.poles, float) else list(self.poles)
        if any(p >= 0 for p in poles):
            raise ConfigError(f"poles must be negative (a stable reference model), got {self.poles}")
        if isinstance(self.gamma, list) and any(g <= 0 for g in self.gamma):
            raise ConfigError(f"gamma entries must be positive (eq. 18), got {self.gamma}")
        if self.alarm_theta_rel <= 0:
            raise ConfigError("alarm_theta_rel must be positive")
        if self.dob_force_bandwidth < 0 or self.dob_torque_bandwidth < 0:
            raise ConfigError("dob_force_bandwidth and dob_torque_bandwidth must be >= 0 rad/s (0 = off)")
        if (self.dob_force_bandwidth > 0 or self.dob_torque_bandwidth > 0) and not self.heading_frame:
            raise ConfigError("the disturbance observer (dob_*_bandwidth) works in the heading-aligned frame: "
                              "set heading_frame: true")


@dataclass(frozen=True)
class LDSFactors:
    """The LDS quantities the adaptive law needs for one estimated K_p (eq. 18, 60-61).

    ``perm`` is the input permutation P with K_p P = L D S (identity unless a leading principal minor
    of K_p itself is zero, e.g. the heading-90 deg design where x is driven by M_x); the Theta update
    uses ``D_theta`` = P D and Psi estimates Psi* = L^{-1} K_p = D S P^T.
    """

    L: np.ndarray
    D: np.ndarray
    S: np.ndarray
    perm: np.ndarray

    @property
    def D_theta(self) -> np.ndarray:
        """P D: the gain matrix of eq. 42 in the plant's own input order."""
        return self.perm @ self.D

    @property
    def psi_star(self) -> np.ndarray:
        """D S P^T (= L^{-1} K_p): what Psi of eq. 43 estimates."""
        return self.D @ self.S @ self.perm.T

    @property
    def lambda_star(self) -> list[np.ndarray]:
        """lambda_i* of eq. 36: row i of L^{-1} - I below the diagonal."""
        Li = np.linalg.inv(self.L)
        return [Li[i, :i].copy() for i in range(self.L.shape[0])]


def input_permutation(Kp: np.ndarray, keep_identity: float = 0.1) -> np.ndarray:
    """P (a permutation matrix) such that K_p P has well-conditioned nonzero leading principal minors.

    Condition (4) of §3.1 needs every leading minor of K_p nonzero; at a heading of 90 deg the x
    output is driven by M_x and y by M_y, so Delta_2 of K_p itself vanishes and reordering the inputs
    restores the LDS decomposition (eq. 18). Each permutation is scored by its smallest pivot relative
    to max|K_p|; the identity is kept unless some ordering scores more than 1/*keep_identity* times
    better. Raises :class:`DesignError` if no permutation works (K_p singular).
    """
    import itertools

    m = Kp.shape[0]
    scale = float(np.max(np.abs(Kp)))
    scores = {}
    for perm in itertools.permutations(range(m)):
        try:
            _, piv, _ = ldu_decomposition(Kp[:, list(perm)])
        except DesignError:
            continue
        scores[perm] = float(np.min(np.abs(piv))) / scale
    if not scores:
        raise DesignError("no input ordering gives K_p nonzero leading principal minors: K_p is singular")
    best = max(scores, key=scores.__getitem__)
    ident = tuple(range(m))
    chosen = ident if scores.get(ident, 0.0) >= keep_identity * scores[best] else best
    return np.eye(m)[:, list(chosen)]


def choose_gamma(Kp: np.ndarray, rule: GammaRule | list[float], perm: np.ndarray) -> np.ndarray:
    """The free gains gamma_i of eq. 18 for *rule* (see :class:`MRACConfig`)."""
    _, pivots, _ = ldu_decomposition(Kp @ perm)
    if isinstance(rule, list):
        g = np.asarray(rule, dtype=float)
        if g.shape != pivots.shape:
            raise ConfigError(f"gamma needs {pivots.size} entries (one per output), got {len(rule)}")
        return g
    if rule == "hfg":
        return np.abs(pivots)
    if rule == "inverse-hfg":
        return 1.0 / np.abs(pivots)
    raise ConfigError(f"gamma: unknown rule {rule!r}; use 'hfg', 'inverse-hfg' or a list of numbers")


def lds_factors(Kp: np.ndarray, rule: GammaRule | list[float]) -> LDSFactors:
    """The LDS decomposition (eq. 18) of K_p (after input permutation, if needed) for the gamma *rule*."""
    P = input_permutation(Kp)
    gamma = choose_gamma(Kp, rule, P)
    L, D, S = lds_decomposition(Kp @ P, gamma)
    return LDSFactors(L=L, D=D, S=S, perm=P)


def effective_adaptation_rates(Kp_true: np.ndarray, factors: LDSFactors, theta_gain: float) -> np.ndarray:
    """Per-channel rate (1/s) at which eq. 42 removes epsilon_i for a unit normalised regressor.

    With epsilon = Psi* Theta_tilde^T zeta and dTheta^T/dt = -gain D_theta epsilon zeta^T / m^2, the
    error decays as d epsilon/dt = -gain Psi* D_theta (zeta^T zeta / m^2) epsilon; zeta^T zeta / m^2 < 1,
    so the eigenvalues of gain L^{-1} K_p D_theta bound the rates. Explicit Euler at period h is
    stable only while h * rate < 2.
    """
    L = factors.L
    k = theta_gain * np.linalg.solve(L, Kp_true) @ factors.D_theta
    if np.allclose(k, np.diag(np.diag(k))):
        return np.abs(np.diag(k))
    return np.sort(np.abs(np.linalg.eigvals(k)))[::-1]


def lyapunov_function(theta_tilde: np.ndarray, S: np.ndarray, psi_tilde: np.ndarray, psi_gain: float,
                      lambda_tilde: list[np.ndarray], lambda_gain: float, theta_gain: float = 1.0) -> float:
    """V of eq. 45: tr[Theta~ S Theta~^T]/gain + tr[Psi~^T Gamma^-1 Psi~] + sum lambda~^T Gamma_l^-1 lambda~.

    (Eq. 45 prints tr[Theta~^T S Theta~]; with Theta of size (n+m) x m the product that is defined and
    whose derivative is eq. 46 is Theta~ S Theta~^T.) Gamma = psi_gain I, Gamma_lambda = lambda_gain I.
    """
    v = float(np.trace(theta_tilde @ S @ theta_tilde.T)) / theta_gain
    v += float(np.sum(psi_tilde**2)) / psi_gain
    v += sum(float(lt @ lt) for lt in lambda_tilde) / lambda_gain
    return v


def controller_design(plant: LinearPlant, poles: float | list[float]) -> NominalDesign:
    """The nominal design (eq. 26-27) with the plant checks of §3.1; a failure of condition (4) alone
    (a zero leading minor of K_p) is accepted because :func:`input_permutation` reorders the inputs."""
    try:
        return nominal_design(plant, poles)
    except DesignError as exc:
        if "leading" not in str(exc):
            raise
        return nominal_design(plant, poles, check=False)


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
