"""LDS decomposition K_p = L D S (eq. 18): property tests on random matrices; the paper K_p (eq. 60-61)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quad_offboard.design import DesignError, lds_decomposition, leading_principal_minors

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
magnitudes = st.floats(0.05, 20.0, allow_nan=False, allow_infinity=False)


@st.composite
def kp_and_gamma(draw):
    """A random m x m matrix (m = 1..6) with nonzero leading minors, and random gamma_i > 0.

    Built as L0 diag(p) U0 with random unit-triangular L0, U0 and pivots p of random sign and
    magnitude bounded away from zero, so Delta_k = p_1 ... p_k != 0 by construction.
    """
    m = draw(st.integers(1, 6))
    L0 = np.tril(draw(arrays(float, (m, m), elements=finite)), -1) + np.eye(m)
    U0 = np.triu(draw(arrays(float, (m, m), elements=finite)), 1) + np.eye(m)
    signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=m, max_size=m)))
    pivots = signs * np.array(draw(st.lists(magnitudes, min_size=m, max_size=m)))
    gamma = np.array(draw(st.lists(st.floats(1e-2, 1e3), min_size=m, max_size=m)))
    return L0 @ np.diag(pivots) @ U0, gamma


@settings(max_examples=300, deadline=None)
@given(kp_and_gamma())
def test_lds_properties_on_random_matrices(case):
    Kp, gamma = case
    m = Kp.shape[0]
    L, D, S = lds_decomposition(Kp, gamma)
    # L unit lower triangular
    assert np.array_equal(L, np.tril(L))
    assert np.array_equal(np.diag(L), np.ones(m))
    # D diagonal with |D_ii| = gamma_i and signs of eq. 18: sign(Delta_i / Delta_{i-1})
    assert np.array_equal(D, np.diag(np.diag(D)))
    np.testing.assert_allclose(np.abs(np.diag(D)), gamma, rtol=1e-15)
    minors = leading_principal_minors(Kp)
    ratios = minors / np.concatenate([[1.0], minors[:-1]])
    assert np.array_equal(np.sign(np.diag(D)), np.sign(ratios))
    # S symmetric positive definite
    assert np.array_equal(S, S.T)
    assert np.all(np.linalg.eigvalsh(S) > 0)
    np.linalg.cholesky(S)
    # the product reproduces K_p to a tolerance set by the size of the factors (backward stability)
    scale = np.linalg.norm(L) * np.linalg.norm(D) * np.linalg.norm(S)
    assert np.max(np.abs(L @ D @ S - Kp)) <= 1e-12 * max(scale, 1.0)


@settings(max_examples=100, deadline=None)
@given(kp_and_gamma(), st.integers(0, 5))
def test_zero_leading_minor_is_a_clear_error(case, k):
    Kp, _ = case
    m = Kp.shape[0]
    k = k % m
    # make the leading (k+1) x (k+1) block singular: row k := combination of rows 0..k-1 (or zero)
    Kp = Kp.copy()
    if k == 0:
        Kp[0, 0] = 0.0
    else:
        coeffs = np.arange(1, k + 1, dtype=float)
        Kp[k, : k + 1] = coeffs @ Kp[:k, : k + 1]
    with pytest.raises(DesignError, match=rf"Delta_{k + 1} of K_p is zero"):
        lds_decomposition(Kp, np.ones(m))


def test_paper_kp_initialisation_eq_60_61():
    """K_p_hat = diag{1.667, 490, -490, 20}, gamma_i = |k_pi| gives L(0) = I, S(0) = I, D(0) = K_p_hat."""
    Kp = np.diag([1 / 0.6, 490.0, -490.0, 20.0])
    L, D, S = lds_decomposition(Kp, np.abs(np.diag(Kp)))
    np.testing.assert_array_equal(L, np.eye(4))
    np.testing.assert_allclose(S, np.eye(4), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(D, Kp)
    # the default gamma is the same choice
    L2, D2, S2 = lds_decomposition(Kp)
    np.testing.assert_array_equal(D2, D)


def test_gamma_is_free_but_must_be_positive():
    Kp = np.array([[2.0, 1.0], [1.0, -3.0]])
    L, D, S = lds_decomposition(Kp, 7.0)
    np.testing.assert_array_equal(np.diag(D), [7.0, -7.0])  # Delta_1 = 2 > 0, Delta_2 / Delta_1 = -3.5 < 0
    np.testing.assert_allclose(L @ D @ S, Kp, atol=1e-13)
    with pytest.raises(DesignError, match="positive and finite"):
        lds_decomposition(Kp, [1.0, -1.0])
    with pytest.raises(DesignError, match="one entry per row"):
        lds_decomposition(Kp, [1.0, 2.0, 3.0])
    with pytest.raises(DesignError, match="square"):
        lds_decomposition(np.ones((2, 3)))
