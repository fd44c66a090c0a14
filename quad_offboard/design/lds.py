"""The LDS decomposition of the high-frequency gain K_p (eq. 18, §3.1; initialisation eq. 60-61).

Any K_p whose leading principal minors Delta_1, ..., Delta_m are all nonzero can be written
K_p = L D S with L unit lower triangular, S = S^T > 0 and
D = diag{sign(Delta_1) gamma_1, ..., sign(Delta_m / Delta_{m-1}) gamma_m} for *any* gamma_i > 0.

Construction (proved by the property tests in ``tests/control/test_design_lds.py``): nonzero leading minors
are exactly the condition for the unpivoted factorisation K_p = L_1 D* U (L_1 unit lower, U unit upper
triangular, D* = diag{Delta_1, Delta_2/Delta_1, ..., Delta_m/Delta_{m-1}} the pivots). Given gamma,
let D = diag{sign(D*_i) gamma_i} and D_s = D^{-1} D* (a positive diagonal matrix). Then

    S = U^T D_s U                (symmetric; positive definite because D_s > 0 and U is invertible)
    L = L_1 D U^{-T} D^{-1}      (unit lower triangular: D U^{-T} D^{-1} is unit lower triangular)

and L D S = L_1 D U^{-T} D^{-1} D U^T D^{-1} D* U = L_1 D* U = K_p.

For the diagonal K_p of eq. 53 with gamma_i = |k_pi| this gives L = I, S = I, D = K_p, which is the
initialisation L(0) = I, S(0) = I, D(0) = K_p_hat of eq. 60-61.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg
from scipy.linalg import solve_triangular

from quad_offboard.design.errors import DesignError


def leading_principal_minors(K: np.ndarray) -> np.ndarray:
    """Delta_1, ..., Delta_m: determinants of the leading k x k blocks of *K* (condition (4), eq. 18)."""
    K = _square(K, "K")
    return np.array([np.linalg.det(K[:k, :k]) for k in range(1, K.shape[0] + 1)])


def ldu_decomposition(K: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unpivoted K = L_1 diag(pivots) U with L_1 unit lower and U unit upper triangular.

    ``scipy.linalg.lu`` pivots rows, which destroys the leading-minor structure eq. 18 relies on, so
    the elimination is done here without pivoting. Pivot k equals Delta_k / Delta_{k-1}; a pivot
    below ``tol * max|K|`` means a leading principal minor is zero and raises :class:`DesignError`.
    """
    K = _square(K, "K")
    m = K.shape[0]
    scale = float(np.max(np.abs(K))) if K.size else 0.0
    W = K.copy()
    L1 = np.eye(m)
    for k in range(m):
        pivot = W[k, k]
        if abs(pivot) <= tol * scale:
            with np.errstate(all="ignore"):
                minors = leading_principal_minors(K)
            shown = ", ".join(f"Delta_{i + 1} = {d:.6g}" for i, d in enumerate(minors))
            rel = abs(pivot) / scale if scale else 0.0
            raise DesignError(
                f"leading principal minor Delta_{k + 1} of K_p is zero (pivot {pivot:.3g}, relative "
                f"{rel:.2g} <= tol {tol:g}); minors: {shown}. The LDS decomposition of eq. 18 "
                "needs all leading minors nonzero: reorder the outputs (rows of C) or the inputs so that the "
                "leading blocks of K_p are nonsingular"
            )
        L1[k + 1:, k] = W[k + 1:, k] / pivot
        W[k + 1:, k:] -= np.outer(L1[k + 1:, k], W[k, k:])
        W[k + 1:, k] = 0.0
    pivots = np.diag(W).copy()
    U = W / pivots[:, None]
    return L1, pivots, U


def lds_decomposition(Kp: np.ndarray, gamma: Sequence[float] | float | None = None,
                      tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K_p = L D S of eq. 18 with the free gains *gamma* (one per row, or one for all rows).

    Returns (L, D, S): L unit lower triangular, D = diag{sign(Delta_i / Delta_{i-1}) gamma_i},
    S = S^T > 0. ``gamma=None`` takes gamma_i = |Delta_i / Delta_{i-1}| (for a diagonal K_p this is
    |k_pi|, the paper's choice of §4.2, giving L = S = I and D = K_p). Raises :class:`DesignError` when
    a leading principal minor is zero or a gamma_i is not a positive finite number.
    """
    L1, pivots, U = ldu_decomposition(Kp, tol)
    m = pivots.size
    if gamma is None:
        g = np.abs(pivots)
    else:
        g = np.asarray(gamma, dtype=float)
        if g.ndim == 0:
            g = np.full(m, float(g))
        if g.shape != (m,):
            raise DesignError(
                f"gamma must have one entry per row of K_p ({m}), got {g.size}: {list(np.ravel(g))}"
            )
        bad = [i + 1 for i, v in enumerate(g) if not (np.isfinite(v) and v > 0)]
        if bad:
            raise DesignError(
                f"gamma_i must be positive and finite (eq. 18), got gamma = {list(g)} (bad entries: {bad})"
            )
    d = np.sign(pivots) * g
    D = np.diag(d)
    Ds = np.diag(pivots / d)  # positive by construction
    S = U.T @ Ds @ U
    S = 0.5 * (S + S.T)
    U_inv_T = solve_triangular(U, np.eye(m), lower=False, unit_diagonal=True).T
    L = L1 @ (np.diag(d) @ U_inv_T @ np.diag(1.0 / d))
    L = np.tril(L)
    np.fill_diagonal(L, 1.0)
    return L, D, S


def lds_input_order(Kp: np.ndarray) -> list[int] | None:
    """A column (input) order P with nonzero leading minors of K_p P, or None if K_p is singular.

    From the partially pivoted LU of K_p^T (scipy.linalg.lu): K_p^T = P L U gives K_p P = U^T L^T,
    whose leading minors are the products of the diagonal of U.
    """
    Kp = _square(Kp, "K_p")
    P, _, U = scipy.linalg.lu(Kp.T)
    if np.min(np.abs(np.diag(U))) <= 1e-12 * max(np.max(np.abs(Kp)), 1e-300):
        return None
    return [int(np.argmax(P[:, k])) for k in range(Kp.shape[0])]


def lds_signs(Kp: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    """sign(Delta_1), sign(Delta_2/Delta_1), ..., the signs D must carry (eq. 18)."""
    _, pivots, _ = ldu_decomposition(Kp, tol)
    return np.sign(pivots)


def _square(K: np.ndarray, name: str) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.ndim != 2 or K.shape[0] != K.shape[1]:
        raise DesignError(f"{name} must be a square matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise DesignError(f"{name} contains NaN or infinite entries")
    return K
