"""The air and the sensors around the truth model, shared by the in-process simulation
(:func:`quad_offboard.sim.closed_loop.simulate`, :mod:`quad_offboard.sim.batch`, a scenario's ``truth:``)
and the SITL (:mod:`sitl.vehicle`, :mod:`sitl.wind` re-export these): aerodynamic drag, a constant mean
wind plus Dryden turbulence (MIL-F-8785C) and white sensor noise. One copy of each model: the
classes live here, in ``quad_offboard``, because the in-process simulation must not depend on the ``sitl``
package, while the SITL already depends on ``quad_offboard`` (its truth kernels are
:mod:`quad_offboard.vehicle.truth`).

Wind: the Dryden shaping filters, normalised so that unit-intensity white noise gives a gust of standard
deviation sigma on each axis, are

    H_u(s) = sigma_u sqrt(2 L_u / V) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(L_v / V) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2      (w: same with L_w)

with V the speed at which the frozen turbulence field is carried past the vehicle (Taylor's
hypothesis; a hovering vehicle sees the field advected by the mean wind). Each filter is put in state
space with ``scipy.signal.tf2ss`` and discretised *exactly* for the physics step: the state transition
by ``scipy.signal.cont2discrete`` (zero-order hold of the state equation) and the process-noise
covariance of the sampled white noise by Van Loan's matrix exponential, so the discrete gust has the
continuous process's variance and correlation at any step size. The filter starts from its stationary
distribution (no warm-up transient). Axes: u along the mean horizontal wind (north when there is none),
v to its right, w down; the result is returned in local NED.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.config import ConfigError


@dataclass(frozen=True)
class DragConfig:
    """Aerodynamic drag (``physics.drag``, a scenario's ``truth.drag``): off by default, so that the truth
    model is eq. 5 exactly.

    Force in the body frame on the air-relative velocity v_b: ``-linear_n_s_m * v_b -
    quadratic_n_s2_m2 * |v_b| v_b`` (per body axis x, y, z); moment ``-angular_nm_s_rad * (p, q, r)``.
    Wind acts on the vehicle only through this drag.
    """

    linear_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quadratic_n_s2_m2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_nm_s_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("linear_n_s_m", "quadratic_n_s2_m2", "angular_nm_s_rad"):
            if any(c < 0 for c in getattr(self, name)):
                raise ConfigError(f"drag.{name}: coefficients must be >= 0, got {list(getattr(self, name))}")

    @property
    def translational(self) -> bool:
        return any(self.linear_n_s_m) or any(self.quadratic_n_s2_m2)


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of white sensor noise (``physics.noise``, a scenario's ``truth.noise``);
    0 = perfect sensors. In-process (:mod:`quad_offboard.sim.environment`) ``accel_m_s2`` is unused: the
    offboard controllers read no accelerometer."""

    position_m: float = 0.0
    velocity_m_s: float = 0.0
    attitude_rad: float = 0.0
    gyro_rad_s: float = 0.0
    accel_m_s2: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 0:
                raise ConfigError(f"noise.{f.name}: standard deviation must be >= 0, "
                                  f"got {getattr(self, f.name)}")


@dataclass(frozen=True)
class WindConfig:
    """Mean wind and Dryden gust parameters (``physics.wind`` in config/sitl/*.yaml, a scenario's
    ``truth.wind``).

    ``mean_ned_m_s`` is the wind velocity (the direction the air moves to) in local NED;
    ``gust_intensity_m_s`` the standard deviations (sigma_u, sigma_v, sigma_w) of the gusts;
    ``gust_length_scale_m`` the Dryden scale lengths (L_u, L_v, L_w); ``gust_airspeed_m_s`` the V of the
    filters (None: the mean wind speed, at least ``min_airspeed_m_s``).
    """

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_intensity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_length_scale_m: tuple[float, float, float] = (200.0, 200.0, 50.0)
    gust_airspeed_m_s: float | None = None
    min_airspeed_m_s: float = 1.0

    def __post_init__(self) -> None:
        if any(s < 0 for s in self.gust_intensity_m_s):
            raise ConfigError(f"wind.gust_intensity_m_s: must be >= 0, got {list(self.gust_intensity_m_s)}")
        if any(L <= 0 for L in self.gust_length_scale_m):
            raise ConfigError(f"wind.gust_length_scale_m: must be > 0, got {list(self.gust_length_scale_m)}")
        if self.gust_airspeed_m_s is not None and self.gust_airspeed_m_s <= 0:
            raise ConfigError(f"wind.gust_airspeed_m_s: must be > 0, got {self.gust_airspeed_m_s}")
        if self.min_airspeed_m_s <= 0:
            raise ConfigError(f"wind.min_airspeed_m_s: must be > 0, got {self.min_airspeed_m_s}")

    @property
    def active(self) -> bool:
        """True when there is any wind at all."""
        return any(v != 0 for v in self.mean_ned_m_s) or self.gusty

    @property
    def gusty(self) -> bool:
        return any(s > 0 for s in self.gust_intensity_m_s)

    @property
    def airspeed_m_s(self) -> float:
        """V of the Dryden filters (m/s)."""
        if self.gust_airspeed_m_s is not None:
            return self.gust_airspeed_m_s
        return max(float(np.hypot(*self.mean_ned_m_s[:2])), self.min_airspeed_m_s)


def dryden_transfer_functions(cfg: WindConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(num, den) of H_u, H_v, H_w (MIL-F-8785C Dryden forms, unit-variance normalisation)."""
    V = cfg.airspeed_m_s
    (su, sv, sw), (Lu, Lv, Lw) = cfg.gust_intensity_m_s, cfg.gust_length_scale_m
    tu, tv, tw = Lu / V, Lv / V, Lw / V
    h_u = (np.array([su * math.sqrt(2.0 * tu)]), np.array([tu, 1.0]))
    h_v = (sv * math.sqrt(tv) * np.array([math.sqrt(3.0) * tv, 1.0]), np.array([tv * tv, 2.0 * tv, 1.0]))
    h_w = (sw * math.sqrt(tw) * np.array([math.sqrt(3.0) * tw, 1.0]), np.array([tw * tw, 2.0 * tw, 1.0]))
    return [h_u, h_v, h_w]


def discretise_shaping_filter(num: np.ndarray, den: np.ndarray, dt: float
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of dx = A x dt + B dW, y = C x for unit-intensity white noise.

    Returns (Ad, Qd, C, P): Ad = expm(A dt) (``scipy.signal.cont2discrete``), Qd the covariance of the
    integrated noise over one step (Van Loan), C the output row and P the stationary state covariance.
    """
    from scipy import linalg, signal  # only when gusts are configured: the import costs ~0.5 s

    A, B, C, D = signal.tf2ss(num, den)
    if np.any(np.abs(D) > 0):
        raise ValueError("Dryden filters are strictly proper; got a direct feed-through term")
    Ad, _, _, _, _ = signal.cont2discrete((A, B, C, D), dt, method="zoh")
    n = A.shape[0]
    # Van Loan: expm([[-A, B B^T], [0, A^T]] dt) = [[., Ad^-1 Qd], [0, Ad^T]]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = B @ B.T
    M[n:, n:] = A.T
    E = linalg.expm(M * dt)
    Qd = E[n:, n:].T @ E[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    P = linalg.solve_continuous_lyapunov(A, -B @ B.T)
    return Ad, Qd, C, 0.5 * (P + P.T)


def psd_sqrt(M: np.ndarray) -> np.ndarray:
    """A square root L (L L^T = M) of a symmetric positive semi-definite matrix."""
    w, V = np.linalg.eigh(M)
    return V @ np.diag(np.sqrt(np.clip(w, 0.0, None)))


class DrydenWind:
    """Mean wind plus Dryden gusts sampled every ``dt`` seconds, reproducible from the ``rng``."""

    def __init__(self, cfg: WindConfig, dt: float, rng: np.random.Generator) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.cfg = cfg
        self.dt = dt
        self._rng = rng
        self._mean = np.asarray(cfg.mean_ned_m_s, dtype=float)
        heading = math.atan2(self._mean[1], self._mean[0]) if np.hypot(*self._mean[:2]) > 0 else 0.0
        c, s = math.cos(heading), math.sin(heading)
        #: columns: u, v, w axes in NED
        self.axes_ned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._gust = np.zeros(3)
        self._x: np.ndarray | None = None
        if cfg.gusty:
            from scipy import linalg

            # the three filters as one block-diagonal system (one product and one draw per step)
            parts = [discretise_shaping_filter(num, den, dt) for num, den in dryden_transfer_functions(cfg)]
            self._Ad = linalg.block_diag(*[p[0] for p in parts])
            self._Lq = psd_sqrt(linalg.block_diag(*[p[1] for p in parts]))
            # output in NED directly: C (one row per axis u, v, w) rotated into NED
            self._C = self.axes_ned @ linalg.block_diag(*[p[2] for p in parts])
            P_ss = linalg.block_diag(*[p[3] for p in parts])
            self._x = psd_sqrt(P_ss) @ rng.standard_normal(P_ss.shape[0])
            self._gust = self._C @ self._x

    @property
    def velocity_ned(self) -> np.ndarray:
        """Current wind velocity (mean + gust) in NED, m/s."""
        return self._mean + self._gust

    def step(self) -> np.ndarray:
        """Advance the gust filters by ``dt`` and return the wind velocity in NED."""
        if self._x is not None:
            self._x = self._Ad @ self._x + self._Lq @ self._rng.standard_normal(self._x.shape[0])
            self._gust = self._C @ self._x
        return self._mean + self._gust

    def sample(self, n: int) -> np.ndarray:
        """The next *n* wind velocities (n x 3, NED), advancing the filters: the same values as *n*
        calls of :meth:`step` (one draw of n x k normals is the same stream as n draws of k), in one
        C-contiguous array the truth kernels read per sub-step."""
        out = np.empty((n, 3))
        if self._x is None:
            out[:] = self._mean + self._gust
            return out
        noise = self._rng.standard_normal((n, self._x.shape[0]))
        for i in range(n):
            self._x = self._Ad @ self._x + self._Lq @ noise[i]
            self._gust = self._C @ self._x
            out[i] = self._mean + self._gust
        return out


__all__ = ["DragConfig", "DrydenWind", "NoiseConfig", "WindConfig", "discretise_shaping_filter",
           "dryden_transfer_functions", "psd_sqrt"]
