"""Why state tracking is not used: the matching condition A_m = A_p + B_p K_x (eq. 19-23) fails.

For state tracking the closed loop must equal a chosen stable reference model, A_p + B_p K_x = A_m,
which needs every column of A_m - A_p in the column space of B_p (rank B_p = m = 4 here). Rows of
A_p without input (the kinematic rows of eq. 21: position -> velocity, attitude -> rate) are fixed; the
others can only change along B_p. :func:`decoupled_reference_model` builds the model one would ask for
(every coordinate its own stable second-order system, eq. 21 structure), and
:func:`matching_condition` measures by least squares how far it is from being reachable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_offboard.design.plant import LinearPlant


@dataclass(frozen=True)
class MatchingResult:
    """Least-squares attempt at A_m - A_p = B_p K_x.

    ``residual`` is ||(I - B_p B_p^+)(A_m - A_p)||_F (zero iff K_x exists), ``relative_residual`` that
    divided by ||A_m - A_p||_F; ``rank_B`` = rank B_p, ``rank_required`` = rank(A_m - A_p) and
    ``rank_augmented`` = rank [B_p, A_m - A_p] (> rank_B means no K_x exists); ``row_residuals`` the
    residual of each state row (which accelerations cannot be assigned).
    """

    residual: float
    relative_residual: float
    rank_B: int
    rank_required: int
    rank_augmented: int
    Kx_least_squares: np.ndarray
    row_residuals: np.ndarray

    @property
    def satisfiable(self) -> bool:
        """True when a K_x with A_p + B_p K_x = A_m exists."""
        return self.rank_augmented == self.rank_B


def decoupled_reference_model(plant: LinearPlant, pole: float = -2.0) -> np.ndarray:
    """A stable A_m with the structure of eq. 21: kinematic rows of A_p kept, every coordinate decoupled.

    Kinematic rows are pure integrators (one entry 1 in A_p, no input: x' = xd, phi' = phid). Every
    other row j is desired dynamics: if j is the derivative of a kinematic state k (A_p[k, j] = 1) it
    gets xdd_k = -w^2 x_k - 2 w xd_k with w = -pole (a double pole at *pole*, like A_mt, A_mr of
    eq. 21); otherwise (the attitude rows of the rate plant) x_j' = pole x_j.
    """
    if pole >= 0:
        raise ValueError(f"reference-model pole must be negative, got {pole}")
    w = -float(pole)
    A_m = plant.A.copy()
    kinematic = [k for k in range(plant.n) if not np.any(plant.B[k] != 0)
                 and np.count_nonzero(plant.A[k]) == 1 and np.max(plant.A[k]) == 1.0]
    for j in (j for j in range(plant.n) if j not in kinematic):
        A_m[j] = 0.0
        parents = [k for k in kinematic if plant.A[k, j] == 1.0]
        if parents:
            A_m[j, parents[0]] = -w * w
            A_m[j, j] = -2.0 * w
        else:
            A_m[j, j] = -w
    return A_m


def matching_condition(plant: LinearPlant, A_m: np.ndarray, rank_tol: float = 1e-9) -> MatchingResult:
    """Solve A_m - A_p = B_p K_x in the least-squares sense (eq. 21-22) and report residual and ranks."""
    delta = np.asarray(A_m, dtype=float) - plant.A
    Kx, *_ = np.linalg.lstsq(plant.B, delta, rcond=None)
    res = delta - plant.B @ Kx

    def rank(M: np.ndarray) -> int:
        sv = np.linalg.svd(M, compute_uv=False)
        return int(np.sum(sv > rank_tol * sv[0])) if sv.size and sv[0] > 0 else 0

    norm = float(np.linalg.norm(delta))
    return MatchingResult(
        residual=float(np.linalg.norm(res)),
        relative_residual=float(np.linalg.norm(res) / norm) if norm > 0 else 0.0,
        rank_B=rank(plant.B), rank_required=rank(delta), rank_augmented=rank(np.hstack([plant.B, delta])),
        Kx_least_squares=Kx, row_residuals=np.linalg.norm(res, axis=1),
    )
