"""Closed-loop verification of the nominal design (eq. 25, 57-59).

With u = K_x x + K_r r the closed loop is (A_p + B_p K_x, B_p K_r, C) and must satisfy
G_c(s) = C (sI - A_p - B_p K_x)^{-1} B_p K_r = xi_m^{-1}(s) (eq. 24-25). Its characteristic polynomial is
prod_i d_i(s) times the zero polynomial of G(s) (the design cancels the n - sum(l_i) transmission zeros).

The closed-loop matrix has repeated poles in Jordan blocks (all twelve at -2 for the paper), so the
eigenvalues returned by ``numpy.linalg.eigvals`` scatter by about eps^(1/l) around the true value; the
characteristic polynomial (a symmetric function of the eigenvalues) is accurate, and is what is checked.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import reduce

import numpy as np

from quad_offboard.design.nominal import NominalDesign
from quad_offboard.design.plant import LinearPlant

#: Points where G_c(s) is compared with xi_m^{-1}(s) by default (away from the poles at -2).
DEFAULT_TEST_POINTS: tuple[complex, ...] = (0.0, 0.5, 1j, -1 + 2j, 3 - 1j, 10j)


def closed_loop_plant(design: NominalDesign) -> LinearPlant:
    """(A_p + B_p K_x, B_p K_r, C) of eq. 25 as a :class:`LinearPlant` (input r)."""
    p = design.plant
    return dataclasses.replace(p, A=p.A + p.B @ design.Kx, B=p.B @ design.Kr,
                               input_names=tuple(f"r_{name}" for name in p.output_names))


def closed_loop_poles(design: NominalDesign) -> np.ndarray:
    """Eigenvalues of A_p + B_p K_x (see the module note on their accuracy for repeated poles)."""
    return np.sort_complex(np.linalg.eigvals(closed_loop_plant(design).A))


def expected_characteristic_polynomial(design: NominalDesign, zeros: Sequence[complex] = ()) -> np.ndarray:
    """prod_i d_i(s) * prod_k (s - z_k): the closed-loop characteristic polynomial the design must give."""
    poly = reduce(np.polymul, design.xi_m, np.array([1.0]))
    if len(zeros):
        poly = np.polymul(poly, np.real_if_close(np.poly(np.asarray(zeros, dtype=complex)), tol=1e6).real)
    return np.asarray(poly, dtype=float)


def characteristic_polynomial_deviation(design: NominalDesign, zeros: Sequence[complex] = ()) -> float:
    """max |a_k - a*_k| / max |a*_k| between det(sI - A_p - B_p K_x) and the expected polynomial."""
    actual = np.real(np.poly(closed_loop_plant(design).A))
    expected = expected_characteristic_polynomial(design, zeros)
    if actual.size != expected.size:
        return float("inf")
    return float(np.max(np.abs(actual - expected)) / np.max(np.abs(expected)))


def reference_model_transfer(design: NominalDesign, s: complex) -> np.ndarray:
    """xi_m^{-1}(s) = diag{1 / d_i(s)} (eq. 24)."""
    return np.diag([1.0 / np.polyval(d, s) for d in design.xi_m]).astype(complex)


def gc_deviation(design: NominalDesign, points: Sequence[complex] = DEFAULT_TEST_POINTS) -> float:
    """max over *points* and entries of |G_c(s) - xi_m^{-1}(s)| (eq. 25 against eq. 24 / 59)."""
    cl = closed_loop_plant(design)
    return float(max(np.max(np.abs(cl.transfer_matrix(s) - reference_model_transfer(design, s)))
                     for s in points))


def pole_scatter(poles: np.ndarray, design: NominalDesign, zeros: Sequence[complex] = ()) -> float:
    """Largest distance from a computed closed-loop pole to the nearest root of the expected polynomial."""
    targets = np.concatenate([np.roots(d) for d in design.xi_m] + [np.asarray(zeros, dtype=complex)])
    if targets.size == 0 or poles.size == 0:
        return 0.0
    return float(max(np.min(np.abs(targets - p)) for p in poles))
