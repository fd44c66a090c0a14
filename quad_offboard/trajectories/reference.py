"""The reference input of the output-tracking controller: r = xi_m(s)[y_d] (eq. 24).

With y_m = G_c(s)[r] = xi_m^{-1}(s)[r] (eq. 24-25), choosing r = xi_m(s)[y_d] makes the reference-model
output y_m equal to the desired output y_d (once initial conditions have decayed). Row i of xi_m is
d_i(s) = s^l_i + d_i1 s^(l_i-1) + ... + d_il_i, so

    r_i = sum_{j=0}^{l_i} d_ij y_d,i^{(l_i - j)}      (d_i0 = 1)

and only the analytic derivatives of y_d up to order l_i are needed (snap for x and y of the paper's
plant). At rest r_i = d_i(0) y_d,i: the DC gains d_i(0) (4 and 16 for poles at -2) live here and
nowhere else, so a user always commands positions in metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def reference_input(xi_m_coeffs: Sequence[np.ndarray], degrees: Sequence[int],
                    derivs: np.ndarray) -> np.ndarray:
    """r = xi_m(s)[y_d] (eq. 24) from the derivatives of y_d.

    *xi_m_coeffs* holds, per output, the monic coefficients [1, d_i1, ..., d_il_i] of d_i(s) (as in
    :attr:`quad_offboard.design.nominal.NominalDesign.xi_m`); *degrees* the interactor degrees l_i;
    *derivs* the array ``derivs[i, k] = d^k y_d,i / dt^k`` with at least max(l_i) + 1 columns.
    """
    derivs = np.asarray(derivs, dtype=float)
    if len(xi_m_coeffs) != len(degrees) or derivs.shape[0] != len(degrees):
        raise ValueError(
            f"reference_input: {len(xi_m_coeffs)} polynomials, {len(degrees)} degrees and "
            f"{derivs.shape[0]} output rows must agree"
        )
    r = np.zeros(len(degrees))
    for i, (d, l) in enumerate(zip(xi_m_coeffs, degrees)):
        d = np.asarray(d, dtype=float)
        if d.size != l + 1:
            raise ValueError(f"reference_input: d_{i + 1}(s) has {d.size} coefficients, "
                             f"degree l_{i + 1} = {l} needs {l + 1}")
        if derivs.shape[1] < l + 1:
            raise ValueError(f"reference_input: output {i + 1} needs derivatives up to order {l}, "
                             f"got {derivs.shape[1] - 1}")
        # d[j] multiplies the (l - j)-th derivative.
        r[i] = float(np.dot(d, derivs[i, l::-1]))
    return r
