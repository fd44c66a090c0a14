"""Nominal output-tracking design for any square plant with a diagonal interactor (eq. 24-27, 52).

For row i of y the interactor degree l_i is the relative degree: the first k with c_i A^{k-1} B != 0.
Then y_i^{(l_i)} = c_i A^{l_i} x + k_pi u with k_pi = c_i A^{l_i-1} B the i-th row of the
high-frequency gain K_p = lim_{s->inf} xi(s) G(s) (eq. 52). With the desired closed-loop polynomials
d_i(s) of degree l_i (xi_m = diag{d_i}), K_0 of eq. 27, K_x = K_p^{-1} K_0 and K_r = K_p^{-1} (eq. 26)
give G_c(s) = xi_m^{-1}(s) (eq. 24-25).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quad_offboard.design.checks import NOMINAL_CHECKS, plant_checks, require_plant_checks
from quad_offboard.design.errors import DesignError
from quad_offboard.design.markov import high_frequency_gain, interactor_degrees
from quad_offboard.design.plant import LinearPlant

__all__ = ["DesignError", "NominalDesign", "high_frequency_gain", "interactor_degrees", "k0_matrix",
           "modified_interactor", "nominal_design", "pole_polynomial"]


def pole_polynomial(poles: Sequence[complex]) -> np.ndarray:
    """Monic polynomial coefficients [1, d_1, ..., d_l] with the given roots (real if roots are conjugate)."""
    c = np.poly(np.asarray(poles, dtype=complex))
    return np.real_if_close(c, tol=1e6).astype(float)


def modified_interactor(degrees: Sequence[int], poles: Sequence[float] | float = -2.0) -> list[np.ndarray]:
    """xi_m(s) = diag{d_i(s)}: for each l_i the polynomial with all roots at *poles* (eq. 54-56).

    *poles* is one real pole for every row (the paper: -2) or one pole per row.
    """
    if np.isscalar(poles):
        poles = [float(poles)] * len(degrees)  # type: ignore[list-item]
    if len(poles) != len(degrees):  # type: ignore[arg-type]
        raise DesignError(f"need one pole per output ({len(degrees)}), got {len(poles)}")  # type: ignore[arg-type]
    out = []
    for l, p in zip(degrees, poles):  # type: ignore[arg-type]
        if float(p) >= 0:
            raise DesignError(f"reference-model pole {p} is not stable: choose a negative real pole")
        out.append(pole_polynomial([float(p)] * l))
    return out


def k0_matrix(plant: LinearPlant, degrees: Sequence[int], xi_m: Sequence[np.ndarray]) -> np.ndarray:
    """K_0 of eq. 27: row i = -c_i A^{l_i} - d_i1 c_i A^{l_i-1} - ... - d_il_i c_i."""
    rows = []
    for i, (l, d) in enumerate(zip(degrees, xi_m)):
        c = plant.C[i]
        row = np.zeros(plant.n)
        for j in range(l + 1):  # d[0] = 1 multiplies c A^l
            row -= d[j] * (c @ np.linalg.matrix_power(plant.A, l - j))
        rows.append(row)
    return np.vstack(rows)


@dataclass(frozen=True)
class NominalDesign:
    """The nominal output-tracking controller u = u_hat + K_x (x - x_hat) + K_r r (eq. 20, 26).

    ``xi_m`` holds the coefficient arrays [1, d_i1, ..., d_il_i] of the modified interactor.
    """

    plant: LinearPlant
    degrees: tuple[int, ...]
    xi_m: tuple[np.ndarray, ...]
    Kp: np.ndarray
    K0: np.ndarray
    Kx: np.ndarray
    Kr: np.ndarray

    @property
    def theta(self) -> np.ndarray:
        """Theta = [K_x^T, K_r^T]^T of eq. 31, shape (n + m, m)."""
        return np.vstack([self.Kx.T, self.Kr.T])

    @property
    def dc_gains(self) -> np.ndarray:
        """d_i(0) for each row: the DC gain the reference r must carry (r_i = d_i(0) y_d,i at rest)."""
        return np.array([d[-1] for d in self.xi_m])


def nominal_design(plant: LinearPlant, poles: Sequence[float] | float = -2.0,
                   degrees: Sequence[int] | None = None, check: bool = True) -> NominalDesign:
    """Compute K_p, K_0, K_x, K_r (eq. 26-27, 52) for *plant* with reference-model *poles*.

    With ``check`` (default) the plant assumptions (1)-(3) of §3.1 that the nominal design needs are
    verified first (:func:`quad_offboard.design.checks.plant_checks`) and the first failure raises
    :class:`DesignError` with its diagnostic. Condition (4), the leading minors of K_p, matters only for
    the LDS factorisation of the adaptive law and is checked by ``lds_decomposition``.
    """
    if check:
        require_plant_checks([r for r in plant_checks(plant, degrees) if r.name in NOMINAL_CHECKS])
    degrees = list(degrees) if degrees is not None else interactor_degrees(plant)
    Kp = high_frequency_gain(plant, degrees)
    if abs(np.linalg.det(Kp)) < 1e-12 * max(1.0, np.max(np.abs(Kp))) ** Kp.shape[0]:
        raise DesignError(
            "K_p = lim xi(s) G(s) is singular: the diagonal interactor does not apply to this plant "
            f"(degrees {degrees}); a non-diagonal interactor or another output choice is needed"
        )
    xi_m = modified_interactor(degrees, poles)
    K0 = k0_matrix(plant, degrees, xi_m)
    Kp_inv = np.linalg.inv(Kp)
    return NominalDesign(plant=plant, degrees=tuple(degrees), xi_m=tuple(xi_m), Kp=Kp, K0=K0,
                         Kx=Kp_inv @ K0, Kr=Kp_inv)
