"""Transfers between reference states (the pieces of :mod:`quad_offboard.trajectories.targets`): per axis a
degree-11 polynomial matching value, velocity, acceleration, jerk and snap at both ends with the least
integrated squared jerk, its peaks, and the shortest duration within :class:`TargetLimits`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from math import factorial

import numpy as np

from quad_offboard.config import ConfigError
from quad_offboard.trajectories.base import N_DERIVS

#: polynomial degree of a transfer: 12 coefficients for 5 conditions (0..4th derivative) at each end,
#: the two left free chosen to minimise the integral of the squared jerk. Degree 9 (no freedom: the
#: unique polynomial) bulges when it starts moving and accelerating: replanned mid-transfer it could not
#: meet the speed and acceleration limits together at any duration; degree 11 at minimum jerk can, and a
#: rest-to-rest transfer gets faster at the same limits.
DEGREE = 11
#: normalised-time grid on which the limits are checked (the maxima of a degree-11 polynomial of a
#: short duration are smooth: 257 points resolve them to well below a percent)
GRID = np.linspace(0.0, 1.0, 257)
#: transfer durations tried: T0 * GROWTH^k, k = 0 .. MAX_STEPS - 1, then bisected between the last
#: duration that broke a limit and the first that did not
GROWTH = 1.25
MAX_STEPS = 40
BISECTIONS = 8


def _boundary_matrix() -> np.ndarray:
    """M with M @ c = [p(0), p'(0), ..., p''''(0), p(1), ..., p''''(1)] for p(tau) = sum c_j tau^j."""
    m = np.zeros((2 * N_DERIVS, DEGREE + 1))
    for k in range(N_DERIVS):
        m[k, k] = factorial(k)
        for j in range(k, DEGREE + 1):
            m[N_DERIVS + k, j] = factorial(j) / factorial(j - k)
    return m


def _min_jerk_operator() -> np.ndarray:
    """K with c = K @ b: the coefficients meeting the boundary values b (A c = b) with the least
    integral over [0, 1] of the squared third derivative (an equality-constrained quadratic programme,
    solved once through its KKT system; in normalised time it does not depend on the duration)."""
    n, order = DEGREE + 1, 3
    q = np.zeros((n, n))
    for i in range(order, n):
        for j in range(order, n):
            ci = factorial(i) / factorial(i - order)
            cj = factorial(j) / factorial(j - order)
            q[i, j] = ci * cj / (i + j - 2 * order + 1)
    a = _boundary_matrix()
    m = a.shape[0]
    kkt = np.block([[2 * q, a.T], [a, np.zeros((m, m))]])
    rhs = np.vstack([np.zeros((n, m)), np.eye(m)])
    return np.linalg.solve(kkt, rhs)[:n]


_K = _min_jerk_operator()


def _basis(tau: np.ndarray) -> np.ndarray:
    """``(N_DERIVS, len(tau), DEGREE + 1)``: d^k/dtau^k tau^j on the points *tau*."""
    tau = np.atleast_1d(np.asarray(tau, float))
    out = np.zeros((N_DERIVS, tau.size, DEGREE + 1))
    for k in range(N_DERIVS):
        for j in range(k, DEGREE + 1):
            out[k, :, j] = factorial(j) / factorial(j - k) * tau ** (j - k)
    return out


_GRID_BASIS = _basis(GRID)
_SCALE_POWERS = np.arange(N_DERIVS)


@dataclass(frozen=True)
class TargetLimits:
    """Bounds the generated reference respects (norms of the NED vectors; the heading separately).

    The MRAC follows its reference model, so these are the vehicle's motion limits too: a 2 m target
    step at the defaults takes 4.16 s (the snap limit binds; the speed peaks at 0.99 m/s, 2.06 times
    the mean).
    """

    speed_m_s: float = 1.0
    accel_m_s2: float = 1.0
    jerk_m_s3: float = 2.0
    snap_m_s4: float = 5.0
    yaw_rate_deg_s: float = 45.0
    yaw_accel_deg_s2: float = 90.0
    #: a moving target is extrapolated at its velocity for at most this long, then brought to rest
    coast_s: float = 1.5
    #: the shortest transfer (a tiny target change still takes this long)
    min_duration_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "accel_m_s2", "jerk_m_s3", "snap_m_s4", "yaw_rate_deg_s", "yaw_accel_deg_s2",
                     "min_duration_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"target limits: {name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.coast_s) and self.coast_s >= 0):
            raise ConfigError(f"target limits: coast_s must be >= 0, got {self.coast_s!r}")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(position bounds for orders 1..4, heading bounds for orders 1..2 in rad)."""
        pos = np.array([self.speed_m_s, self.accel_m_s2, self.jerk_m_s3, self.snap_m_s4])
        yaw = np.radians([self.yaw_rate_deg_s, self.yaw_accel_deg_s2])
        return pos, yaw


def rest_state(position, yaw: float) -> np.ndarray:
    """``(4, 5)`` state [x, y, z, psi] x derivative order of a reference at rest."""
    s = np.zeros((4, N_DERIVS))
    s[0:3, 0] = np.asarray(position, float)
    s[3, 0] = float(yaw)
    return s


def transfer_coefficients(start: np.ndarray, end: np.ndarray, duration: float) -> np.ndarray:
    """``(DEGREE + 1, 4)`` coefficients in normalised time tau = (t - t0) / duration of the minimum-jerk
    degree-11 polynomials joining the ``(4, 5)`` states *start* and *end* (derivatives 0..4 matched at both ends)."""
    scale = duration ** _SCALE_POWERS  # d^k/dtau^k = T^k d^k/dt^k
    b = np.concatenate([start * scale, end * scale], axis=1)  # (4, 10)
    return _K @ b.T


def transfer_peaks(coeffs: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampled maxima of (speed, acceleration, jerk, snap) of the NED vector and of the heading's
    rate and acceleration of a transfer."""
    pos = np.empty(4)
    yaw = np.empty(2)
    for k in range(1, N_DERIVS):
        d = _GRID_BASIS[k] @ coeffs / duration**k  # (grid, 4)
        pos[k - 1] = float(np.max(np.sqrt(np.sum(d[:, 0:3] ** 2, axis=1))))
        if k <= 2:
            yaw[k - 1] = float(np.max(np.abs(d[:, 3])))
    return pos, yaw


def plan_transfer(start: np.ndarray, end_at: Callable[[float], np.ndarray], limits: TargetLimits,
                  ) -> tuple[float, np.ndarray]:
    """The shortest transfer (to within 0.1 %) from *start* to the state ``end_at(T)`` (which
    may depend on the duration: a moving target is met where it will be) within *limits*.

    A bound already exceeded at either end (a reference moving faster than the limit when a new target
    arrives) is relaxed to that end's value: the transfer never goes beyond what it starts or ends with.
    If no duration on the grid satisfies the limits, the one with the smallest excess is returned.
    """
    pos_lim, yaw_lim = limits.bounds()
    end0 = end_at(limits.min_duration_s)
    for edge in (start, end0):
        pos_lim = np.maximum(pos_lim, [np.linalg.norm(edge[0:3, k]) for k in range(1, N_DERIVS)])
        yaw_lim = np.maximum(yaw_lim, np.abs(edge[3, 1:3]))
    # a first guess from rest-to-rest over the distance: |p^(k)| <= D c_k / T^k
    dist = float(np.linalg.norm(end0[0:3, 0] - start[0:3, 0]))
    dpsi = abs(float(end0[3, 0] - start[3, 0]))
    guess = limits.min_duration_s
    for k in range(1, N_DERIVS):
        guess = max(guess, (dist * _REST_PEAKS[k - 1] / pos_lim[k - 1]) ** (1.0 / k))
    for k in (1, 2):
        guess = max(guess, (dpsi * _REST_PEAKS[k - 1] / yaw_lim[k - 1]) ** (1.0 / k))

    def excess(duration: float) -> tuple[float, np.ndarray]:
        coeffs = transfer_coefficients(start, end_at(duration), duration)
        pos, yaw = transfer_peaks(coeffs, duration)
        return max(float(np.max(pos / pos_lim)), float(np.max(yaw / yaw_lim))), coeffs

    t_try = max(limits.min_duration_s, 0.7 * guess)
    best: tuple[float, float, np.ndarray] | None = None
    below = None  # the longest duration tried that broke a limit
    for _ in range(MAX_STEPS):
        ex, coeffs = excess(t_try)
        if ex <= 1.0 + 1e-9:
            if below is None:
                return t_try, coeffs
            lo, hi, hi_coeffs = below, t_try, coeffs
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                ex_mid, c_mid = excess(mid)
                if ex_mid <= 1.0 + 1e-9:
                    hi, hi_coeffs = mid, c_mid
                else:
                    lo = mid
            return hi, hi_coeffs
        if best is None or ex < best[0]:
            best = (ex, t_try, coeffs)
        below = t_try
        t_try *= GROWTH
    assert best is not None
    return best[1], best[2]


def _rest_peaks() -> np.ndarray:
    """max |s^(k)| (k = 1..4) of the rest-to-rest unit transfer over unit time."""
    c = transfer_coefficients(np.zeros((1, N_DERIVS)).repeat(4, 0),
                              np.vstack([np.eye(1, N_DERIVS)] * 4), 1.0)[:, 0]
    return np.array([float(np.max(np.abs(_GRID_BASIS[k] @ c))) for k in range(1, N_DERIVS)])


_REST_PEAKS = _rest_peaks()
