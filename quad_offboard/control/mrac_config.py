"""The configuration of the LDS-MRAC (:mod:`quad_offboard.control.mrac`): :class:`MRACConfig`, the preset
file's keys (reference-model poles, filter, gamma rule, adaptation gains, bias, mask, integrator, heading
frame, drift compensation, disturbance observer), and :class:`RobustConfig`, the robust modifications."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from quad_offboard.config import ConfigError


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
