"""Small compiled kernels of the controller step (:mod:`quad_offboard.control.fast`): products into
preallocated arrays, the exact integral of the frozen-regressor decay (the normalised-gradient update of
eq. 42-44 integrated over one period), angle wrapping and the first-order-hold filter column."""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.fast_layout import (
    DECAY_TERMS,
)
from quad_offboard.jit import njit


@njit(cache=True)
def _matmul_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b for small square matrices (explicit loops: no BLAS call, no allocation)."""
    m = a.shape[0]
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for q in range(m):
                acc += a[r, q] * b[q, c]
            out[r, c] = acc


@njit(cache=True)
def integral_of_decay(a: np.ndarray, h: float, w: np.ndarray, out: np.ndarray) -> None:
    """int_0^h expm(-A tau) d tau into *out* (m x m), the specification's scaling and squaring
    (:func:`quad_offboard.control.mrac.integral_of_decay`) with explicit loops; *w* is scratch of
    at least 5 m^2 floats."""
    m = a.shape[0]
    mm = m * m
    x = w[0:mm].reshape((m, m))
    term = w[mm : 2 * mm].reshape((m, m))
    e = w[2 * mm : 3 * mm].reshape((m, m))
    j = w[3 * mm : 4 * mm].reshape((m, m))
    tmp = w[4 * mm : 5 * mm].reshape((m, m))
    nrm = 0.0
    for r in range(m):
        s_row = 0.0
        for c in range(m):
            x[r, c] = -a[r, c] * h
            s_row += abs(x[r, c])
        nrm = max(nrm, s_row)
    s = int(math.ceil(math.log2(nrm / 0.25))) if nrm > 0.25 else 0
    scale = 2.0**s
    for r in range(m):
        for c in range(m):
            x[r, c] = x[r, c] / scale
            v = 1.0 if r == c else 0.0
            term[r, c] = v
            e[r, c] = v
            j[r, c] = v
    for k in range(1, DECAY_TERMS + 1):
        _matmul_into(term, x, tmp)
        for r in range(m):
            for c in range(m):
                t = tmp[r, c] / k
                term[r, c] = t
                e[r, c] += t
                j[r, c] += t / (k + 1)
    hs = h / scale
    for r in range(m):
        for c in range(m):
            out[r, c] = hs * j[r, c]
    for _ in range(s):
        # integral = integral + E @ integral; E = E @ E
        _matmul_into(e, out, tmp)
        for r in range(m):
            for c in range(m):
                out[r, c] += tmp[r, c]
        _matmul_into(e, e, tmp)
        for r in range(m):
            for c in range(m):
                e[r, c] = tmp[r, c]


@njit(cache=True)
def _wrap_angle(a: float) -> float:
    """a wrapped to (-pi, pi], as :func:`quad_offboard.control.mrac.wrap_angle`."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@njit(cache=True)
def _foh_column(phi: np.ndarray, g0: np.ndarray, g1: np.ndarray, c: np.ndarray, d: float, w: np.ndarray,
                v_prev: np.ndarray, k: int, v: float, started: bool, tmp: np.ndarray) -> float:
    """Column *k* of a first-order-hold filter (VectorFilter.step): w_k <- Phi w_k + G0 v_prev + G1 (v - v_prev),
    then the output c w_k + d v; the first sample after a reset only records the input."""
    n = phi.shape[0]
    if started:
        vp = v_prev[k]
        dv = v - vp
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += phi[a, b] * w[b, k]
            tmp[a] = acc + g0[a] * vp + g1[a] * dv
        for a in range(n):
            w[a, k] = tmp[a]
    v_prev[k] = v
    acc = 0.0
    for a in range(n):
        acc += c[a] * w[a, k]
    return acc + d * v
