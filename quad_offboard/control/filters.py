"""Exactly discretised SISO filters for the adaptive law (eq. 24, 34-35, 39).

Every filter of the adaptive law is a rational function with a monic denominator: the reference model
xi_m^{-1}(s) (row i: 1/d_i(s), eq. 24), the filter F(s) = 1/f(s) (eq. 34) and the transformed error
xi_m(s) F(s) (row i: d_i(s)/f(s), eq. 35). They are realised in *derivative coordinates*: for
1/a(s) with a(s) = s^n + a_1 s^{n-1} + ... + a_n the state is w = [q, q', ..., q^{(n-1)}] of q = a^{-1}[v],
so that a numerator b(s) of degree <= n is read off the state (and v itself for the s^n term), and the
reference model can be started at a plant's output derivatives.

The continuous state space is discretised *exactly* (matrix exponential, no forward Euler) for one of
two input holds:

* ``"zoh"`` -- the input is constant over each period (exact for a sampled-data plant input that is
  held), the matrix exponential of the augmented system (what :func:`scipy.signal.cont2discrete`
  computes for ``method="zoh"``, without importing scipy.signal: half a second of every start-up);
* ``"foh"`` -- the input is linear between samples (exact for a piecewise-linear input, second-order
  accurate for a smooth one such as a measured state), via the block matrix exponential
  exp([[A, B, 0], [0, 0, I/h], [0, 0, 0]] h).

A :class:`VectorFilter` applies one SISO filter to many channels at once (the columns of its state).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg

Hold = Literal["zoh", "foh"]


def companion_realisation(den: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of 1/a(s) in derivative coordinates w = [q, q', ..., q^{(n-1)}], q = a^{-1}[v].

    *den* is monic [1, a_1, ..., a_n]; A is the companion matrix with last row -[a_n, ..., a_1].
    """
    den = np.asarray(den, dtype=float)
    if den.ndim != 1 or den.size < 2 or abs(den[0] - 1.0) > 1e-12:
        raise ValueError(f"denominator must be monic of degree >= 1, got {den.tolist()}")
    n = den.size - 1
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -den[:0:-1]
    b = np.zeros((n, 1))
    b[-1, 0] = 1.0
    return A, b


def numerator_output(num: Sequence[float], den: Sequence[float]) -> tuple[np.ndarray, float]:
    """(c, d) with b(s)/a(s) [v] = c w + d v for the derivative-coordinate state w of 1/a(s).

    *num* holds the coefficients of b(s), highest power first, degree <= deg a (proper).
    """
    num = np.trim_zeros(np.asarray(num, dtype=float), "f")
    den = np.asarray(den, dtype=float)
    n = den.size - 1
    if num.size == 0:
        return np.zeros(n), 0.0
    if num.size - 1 > n:
        raise ValueError(f"b(s)/a(s) is improper: deg b = {num.size - 1} > deg a = {n}")
    b = np.zeros(n + 1)  # b[k] multiplies s^k
    b[: num.size] = num[::-1]
    c = b[:n].copy()
    d = float(b[n])
    # s^n q = v - sum_k a_{n-k} s^k q
    if d != 0.0:
        c -= d * den[:0:-1]
    return c, d


def zoh_matrices(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of the zero-order-hold discretisation x+ = Phi x + Gamma v (exact for held v)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))  # [[A, B], [0, 0]]: exp(h M) = [[Phi, Gamma], [0, I]]
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(h * M)
    return E[:n, :n], E[:n, n:]


def foh_matrices(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma0, Gamma1) with x_k = Phi x_{k-1} + Gamma0 v_{k-1} + Gamma1 (v_k - v_{k-1}).

    Exact when v is linear between the samples (first-order hold).
    """
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * h
    M[:n, n : n + m] = B * h
    M[n : n + m, n + m :] = np.eye(m)
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m :]


@dataclass
class VectorFilter:
    """One SISO filter b_j(s)/a(s) (several numerators, one denominator) applied to ``channels`` signals.

    The state ``w`` has shape (n, channels); :meth:`step` advances it from the previous sample to the
    current one and returns the outputs at the current sample, shape (len(numerators), channels).
    """

    den: np.ndarray
    numerators: tuple[np.ndarray, ...]
    channels: int
    period_s: float
    hold: Hold = "foh"
    w: np.ndarray = field(init=False)
    _v_prev: np.ndarray | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        A, b = companion_realisation(self.den)
        self.A, self.b = A, b
        outs = [numerator_output(num, self.den) for num in self.numerators]
        self.C = np.vstack([c for c, _ in outs]) if outs else np.zeros((0, A.shape[0]))
        self.D = np.array([d for _, d in outs])
        if self.hold == "zoh":
            self.Phi, self.G0 = zoh_matrices(A, b, self.period_s)
            self.G1 = np.zeros_like(self.G0)
        elif self.hold == "foh":
            self.Phi, self.G0, self.G1 = foh_matrices(A, b, self.period_s)
        else:
            raise ValueError(f"hold must be 'zoh' or 'foh', got {self.hold!r}")
        self.reset()

    @property
    def order(self) -> int:
        """Degree of the denominator a(s)."""
        return self.A.shape[0]

    def reset(self, w0: np.ndarray | None = None) -> None:
        """Zero state (or *w0*, shape (n, channels)); the next :meth:`step` only reads its input."""
        self.w = np.zeros((self.order, self.channels)) if w0 is None else np.array(w0, dtype=float)
        self._v_prev = None

    def output(self, v: np.ndarray) -> np.ndarray:
        """Outputs b_j(s)/a(s) [v] at the current sample from the state and the current input *v*."""
        return self.C @ self.w + np.outer(self.D, v)

    def advance(self, v_held: np.ndarray) -> np.ndarray:
        """Advance one period with *v_held* constant over it (``zoh`` filters of a held plant input)
        and return the outputs at the new sample; a strictly proper filter needs no current input."""
        v_held = np.asarray(v_held, dtype=float).reshape(self.channels)
        if self.hold != "zoh":
            raise ValueError("advance() is for zero-order-hold filters; use step() with a first-order hold")
        self.w = self.Phi @ self.w + self.G0 @ v_held[None, :]
        return self.C @ self.w

    def step(self, v: np.ndarray) -> np.ndarray:
        """Advance to the current sample with input *v* (shape (channels,)) and return the outputs.

        With ``zoh`` the input of the previous sample is held over the period, with ``foh`` the input
        is interpolated linearly between the previous and the current sample. The first call after
        :meth:`reset` only records the input (the state is the initial one at that instant).
        """
        v = np.asarray(v, dtype=float).reshape(self.channels)
        if self._v_prev is not None:
            vp = self._v_prev
            self.w = self.Phi @ self.w + self.G0 @ vp[None, :] + self.G1 @ (v - vp)[None, :]
        self._v_prev = v.copy()
        return self.output(v)


def monic_power(pole: float, degree: int) -> np.ndarray:
    """Coefficients of (s - pole)^degree, highest power first (the filter polynomial f(s) of eq. 34)."""
    if pole >= 0:
        raise ValueError(f"filter pole {pole} is not stable: choose a negative real number")
    if degree < 1:
        raise ValueError(f"filter degree must be >= 1, got {degree}")
    return np.real(np.poly([pole] * degree))
