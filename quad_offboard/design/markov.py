"""Markov parameters of a linear plant: the interactor degrees l_i and the high-frequency gain K_p (eq. 52).

Row i of y has relative degree l_i, the first k with c_i A^{k-1} B != 0, and row i of
K_p = lim_{s->inf} xi(s) G(s) is c_i A^{l_i-1} B. The plant checks (:mod:`quad_offboard.design.checks`)
and the nominal design (:mod:`quad_offboard.design.nominal`) both start from these.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quad_offboard.design.errors import DesignError
from quad_offboard.design.plant import LinearPlant


def interactor_degrees(plant: LinearPlant, tol: float = 1e-9) -> list[int]:
    """Degrees l_i of the diagonal interactor xi(s) = diag{s^l_i}, from the Markov parameters.

    l_i is the smallest k >= 1 with c_i A^{k-1} B != 0 (relative degree of output i). Raises
    :class:`DesignError` if an output is not influenced by any input within n steps.
    """
    degrees = []
    scale = max(1.0, float(np.max(np.abs(plant.B))))
    for i in range(plant.C.shape[0]):
        row = plant.C[i]
        for k in range(1, plant.n + 1):
            if np.max(np.abs(row @ np.linalg.matrix_power(plant.A, k - 1) @ plant.B)) > tol * scale:
                degrees.append(k)
                break
        else:
            raise DesignError(
                f"output {plant.output_names[i]!r} is not reachable from any input "
                "(c_i A^k B = 0 for all k < n): "
                "G(s) has a zero row, so no interactor exists"
            )
    return degrees


def high_frequency_gain(plant: LinearPlant, degrees: Sequence[int] | None = None) -> np.ndarray:
    """K_p = lim_{s->inf} xi(s) G(s) (eq. 52): row i is c_i A^{l_i - 1} B."""
    degrees = list(degrees) if degrees is not None else interactor_degrees(plant)
    A, B, C = plant.A, plant.B, plant.C
    return np.vstack([C[i] @ np.linalg.matrix_power(A, l - 1) @ B for i, l in enumerate(degrees)])
