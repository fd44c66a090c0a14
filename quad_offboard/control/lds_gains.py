"""The high-frequency-gain factorisation the adaptive law is built on: K_p = L D S (eq. 17-20) with the
inputs permuted where a leading minor vanishes, the free gamma_i of eq. 18, the adaptation rates they
give, the Lyapunov function of eq. 45 and the nominal design the controller starts from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_offboard.config import ConfigError
from quad_offboard.control.mrac_config import GammaRule
from quad_offboard.design import NominalDesign, nominal_design
from quad_offboard.design.lds import lds_decomposition, ldu_decomposition
from quad_offboard.design.nominal import DesignError
from quad_offboard.design.plant import LinearPlant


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
