"""Lower-triangular interactor xi(s) = diag{s^l_i} T for plants whose diagonal interactor fails.

At a tilted operating point the thrust F_z accelerates x and y directly, so z, y and x all have relative
degree 2 with high-frequency rows along the same column: K_p of the diagonal interactor is singular.
Tao's general interactor is lower triangular; when the dependent rows have the *same* degree it is
xi(s) = diag{s^l_i} T with a constant unit lower-triangular T (Wolovich-Falb elimination), i.e. the
diagonal design applied to the outputs y~ = T y: y~_2 = y - (b_y / b_z) z no longer sees the thrust at
degree 2 and its degree rises to 4. Then G_c(s) = xi_m^{-1}(s) with xi_m(s) = diag{d_i(s)} T, so
the closed loop from r to y is T^{-1} diag{1 / d_i(s)}, and y -> y_d whenever r = diag{d_i(s)} T y_d.

Rows that depend on rows of a *different* degree need polynomial entries in T (derivatives of other
outputs); that case is reported as a :class:`DesignError`, not designed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quad_offboard.design.errors import DesignError
from quad_offboard.design.plant import LinearPlant


def _row_degree(c: np.ndarray, A: np.ndarray, B: np.ndarray, tol: float) -> tuple[int, np.ndarray] | None:
    """(l, c A^{l-1} B) for the first l with a nonzero Markov parameter, or None."""
    scale = max(1.0, float(np.max(np.abs(B))))
    v = c.copy()
    for k in range(1, A.shape[0] + 1):
        row = v @ B
        if np.max(np.abs(row)) > tol * scale * max(1.0, float(np.max(np.abs(v)))):
            return k, row
        v = v @ A
    return None


def triangular_interactor(plant: LinearPlant, tol: float = 1e-9) -> tuple[np.ndarray, list[int]]:
    """(T, degrees): xi(s) = diag{s^l_i} T with T constant unit lower triangular, K_p = lim xi G nonsingular.

    For each output in order, while its high-frequency row depends on the rows of earlier outputs
    with the same degree, subtract that combination (which raises its degree). Raises
    :class:`DesignError` when an output reaches no input or when a polynomial T would be needed.
    """
    A, B, C = plant.A, plant.B, plant.C
    p = C.shape[0]
    if p != plant.m:
        raise DesignError(f"G(s) is {p} x {plant.m}: an interactor needs a square plant")
    T = np.eye(p)
    Ct = C.astype(float).copy()
    degrees: list[int] = []
    rows: list[np.ndarray] = []
    for i in range(p):
        for _ in range(plant.n + 1):
            found = _row_degree(Ct[i], A, B, tol)
            if found is None:
                raise DesignError(f"output {plant.output_names[i]!r} (after eliminating earlier outputs) "
                                  "reaches no input: G(s) is not full rank, no interactor exists")
            l_i, k_i = found
            same = [j for j in range(i) if degrees[j] == l_i]
            if not same:
                break
            K = np.vstack([rows[j] for j in same])
            alpha, *_ = np.linalg.lstsq(K.T, k_i, rcond=None)
            if np.linalg.norm(k_i - alpha @ K) > 1e-9 * max(1.0, float(np.linalg.norm(k_i))):
                break
            Ct[i] -= alpha @ Ct[same]
            T[i] -= alpha @ T[same]
        degrees.append(l_i)
        rows.append(k_i)
    Kp = np.vstack(rows)
    norms = np.linalg.norm(Kp, axis=1)
    sv = np.linalg.svd(Kp / norms[:, None], compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise DesignError(
            "K_p stays singular after eliminating same-degree rows: a lower-triangular interactor with "
            "polynomial entries (derivatives of other outputs) would be needed, which is not implemented"
        )
    T[np.abs(T) < 1e-14] = 0.0
    return T, degrees


def transformed_plant(plant: LinearPlant, T: np.ndarray) -> LinearPlant:
    """The plant with outputs y~ = T y (C~ = T C), output names showing the combination."""
    names = []
    for i, row in enumerate(T):
        name = plant.output_names[i]
        for j in range(i):
            if row[j] != 0:
                name += f" {'+' if row[j] > 0 else '-'} {abs(row[j]):.4g} {plant.output_names[j]}"
        names.append(name)
    return dataclasses.replace(plant, C=T @ plant.C, output_names=tuple(names))
