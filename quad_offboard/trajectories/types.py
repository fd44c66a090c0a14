"""The trajectory types of a scenario's ``reference:`` block.

``hover`` holds a point; ``step`` jumps at t_step_s (the paper's §5 elevation change: y_d jumps and
all its derivatives are zero, so r = d_i(0) y_d and the reference model shapes the response);
``smooth_step`` blends with the 9th-order rest-to-rest polynomial (derivatives up to snap are zero at
both ends, so r is continuous); ``circle`` and ``figure8`` are harmonic paths; ``waypoints`` joins
[x, y, z, psi] points by piecewise polynomials continuous up to snap (scipy's Bernstein-basis
``BPoly.from_derivatives``, 9th order per segment). Positions are NED metres in the scenario frame
(z down: z = -1 is one metre above the origin); headings are given in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from quad_offboard.config import ConfigError
from quad_offboard.trajectories.base import N_DERIVS, Trajectory, constant_derivatives, harmonic_derivatives

if TYPE_CHECKING:  # scipy.interpolate is imported by the waypoints type alone, when it is built
    from scipy.interpolate import BPoly

Vec3 = tuple[float, float, float]


def _heading(value: float | None, default_deg: float) -> float:
    return np.radians(default_deg if value is None else value)


def rest_to_rest_blend(t: float, t0: float, duration: float) -> np.ndarray:
    """``(5,)`` derivatives of the 9th-order blend s(t) from 0 at t0 to 1 at t0 + duration.

    s(tau) = 126 tau^5 - 420 tau^6 + 540 tau^7 - 315 tau^8 + 70 tau^9, the unique degree-9 polynomial
    with s, s', s'', s''', s'''' zero at tau = 0 and s = 1, the rest zero at tau = 1 (a minimum-snap
    rest-to-rest motion); constant outside the interval.
    """
    out = np.zeros(N_DERIVS)
    if t <= t0:
        return out
    if t >= t0 + duration:
        out[0] = 1.0
        return out
    poly = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
    tau = (t - t0) / duration
    for k in range(N_DERIVS):
        out[k] = poly.deriv(k)(tau) / duration**k if k else poly(tau)
    return out


@dataclass(frozen=True)
class HoverReference:
    """Hold ``position_m`` (NED) at ``heading_deg`` (default: the scenario's heading)."""

    type: Literal["hover"] = "hover"
    position_m: Vec3 = (0.0, 0.0, 0.0)
    heading_deg: float | None = None

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        return _Blend(np.asarray(self.position_m, float), np.zeros(3),
                      _heading(self.heading_deg, default_heading_deg), 0.0, None)


@dataclass(frozen=True)
class StepReference:
    """y_d jumps from ``start_m`` to ``end_m`` (and heading to ``end_heading_deg``) at ``t_step_s``.

    All derivatives are zero: the reference input is r = d_i(0) y_d (paper §5, elevation change).
    """

    type: Literal["step"] = "step"
    t_step_s: float = 1.0
    start_m: Vec3 = (0.0, 0.0, 0.0)
    end_m: Vec3 = (0.0, 0.0, -1.0)
    heading_deg: float | None = None
    end_heading_deg: float | None = None

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        psi0 = _heading(self.heading_deg, default_heading_deg)
        psi1 = psi0 if self.end_heading_deg is None else np.radians(self.end_heading_deg)
        start = np.asarray(self.start_m, float)
        return _Blend(start, np.asarray(self.end_m, float) - start, psi0, psi1 - psi0, (self.t_step_s, 0.0))


@dataclass(frozen=True)
class SmoothStepReference:
    """Like ``step`` but blended over ``duration_s`` by the 9th-order rest-to-rest polynomial."""

    type: Literal["smooth_step"] = "smooth_step"
    t_step_s: float = 1.0
    duration_s: float = 2.0
    start_m: Vec3 = (0.0, 0.0, 0.0)
    end_m: Vec3 = (0.0, 0.0, -1.0)
    heading_deg: float | None = None
    end_heading_deg: float | None = None

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise ConfigError(f"smooth_step: duration_s must be positive, got {self.duration_s}")

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        psi0 = _heading(self.heading_deg, default_heading_deg)
        psi1 = psi0 if self.end_heading_deg is None else np.radians(self.end_heading_deg)
        start = np.asarray(self.start_m, float)
        return _Blend(start, np.asarray(self.end_m, float) - start, psi0, psi1 - psi0,
                      (self.t_step_s, self.duration_s))


class _Blend(Trajectory):
    """start + s(t) * delta for position and heading; s is a step (duration 0) or the 9th-order blend."""

    def __init__(self, start: np.ndarray, delta: np.ndarray, psi0: float, dpsi: float,
                 timing: tuple[float, float] | None) -> None:
        self.start, self.delta, self.psi0, self.dpsi, self.timing = start, delta, psi0, dpsi, timing

    def _s(self, t: float) -> np.ndarray:
        if self.timing is None:
            return np.zeros(N_DERIVS)
        t0, dur = self.timing
        if dur == 0.0:
            return constant_derivatives(1.0 if t >= t0 else 0.0)
        return rest_to_rest_blend(t, t0, dur)

    def position_derivatives(self, t: float) -> np.ndarray:
        s = self._s(t)
        out = np.outer(self.delta, s)
        out[:, 0] += self.start
        return out

    def heading_derivatives(self, t: float) -> np.ndarray:
        out = self.dpsi * self._s(t)
        out[0] += self.psi0
        return out


@dataclass(frozen=True)
class CircleReference:
    """A circle of ``radius_m`` about ``centre_m`` (north, east) at NED height ``z_m``, one lap per
    ``period_s``, starting at angle ``phase_deg`` (0 = due north of the centre).

    ``direction`` is as seen from above: ``clockwise`` goes north -> east (psi-positive sense).
    The reference moves from t = 0 at full speed (the paper's §5 loiter).
    """

    type: Literal["circle"] = "circle"
    radius_m: float = 0.5
    period_s: float = 4.0
    centre_m: tuple[float, float] = (0.0, 0.0)
    z_m: float = 0.0
    direction: Literal["clockwise", "counterclockwise"] = "clockwise"
    phase_deg: float = 0.0
    heading_deg: float | None = None

    def __post_init__(self) -> None:
        if self.radius_m <= 0 or self.period_s <= 0:
            raise ConfigError(f"circle: radius_m and period_s must be positive, "
                              f"got {self.radius_m}, {self.period_s}")

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        omega = 2 * np.pi / self.period_s * (1.0 if self.direction == "clockwise" else -1.0)
        phase = np.radians(self.phase_deg)
        cx, cy = self.centre_m
        psi = _heading(self.heading_deg, default_heading_deg)
        r = self.radius_m
        axes = [(cx, r, omega, phase), (cy, r, omega, phase - np.pi / 2), (self.z_m, 0.0, 0.0, 0.0)]
        return _Harmonic(axes, psi)

    def start_position(self) -> np.ndarray:
        """Where the circle starts (t = 0), NED."""
        return self.build().position(0.0)


@dataclass(frozen=True)
class Figure8Reference:
    """A 1:2 Lissajous figure-8 about ``centre_m``: x = cx + a_x sin(w t), y = cy + a_y sin(2 w t),
    one figure per ``period_s``, at NED height ``z_m``."""

    type: Literal["figure8"] = "figure8"
    amplitude_x_m: float = 1.0
    amplitude_y_m: float = 1.0
    period_s: float = 8.0
    centre_m: tuple[float, float] = (0.0, 0.0)
    z_m: float = 0.0
    heading_deg: float | None = None

    def __post_init__(self) -> None:
        if self.period_s <= 0:
            raise ConfigError(f"figure8: period_s must be positive, got {self.period_s}")

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        w = 2 * np.pi / self.period_s
        cx, cy = self.centre_m
        # sin(a) = cos(a - pi/2)
        axes = [(cx, self.amplitude_x_m, w, -np.pi / 2), (cy, self.amplitude_y_m, 2 * w, -np.pi / 2),
                (self.z_m, 0.0, 0.0, 0.0)]
        return _Harmonic(axes, _heading(self.heading_deg, default_heading_deg))


class _Harmonic(Trajectory):
    """Each axis = offset + amplitude cos(omega t + phase); constant heading."""

    def __init__(self, axes: list[tuple[float, float, float, float]], psi: float) -> None:
        self.axes, self.psi = axes, psi
        # :meth:`derivatives` in one pass over the three axes, rows already in the output order z, y, x:
        # the same floating-point operations as harmonic_derivatives per axis, so the same numbers
        k = np.arange(N_DERIVS)
        rows = axes[::-1]
        self._amp = np.array([a * w**k for (_, a, w, _) in rows])  # amplitude omega^k
        self._omega = np.array([[w] for (_, _, w, _) in rows], float)
        self._phase = np.array([[ph] for (_, _, _, ph) in rows], float)
        self._quarter = k * np.pi / 2
        self._centre = np.array([c for (c, _, _, _) in rows], float)
        self._heading = constant_derivatives(psi)

    def derivatives(self, t: float) -> np.ndarray:
        out = np.empty((4, N_DERIVS))
        out[:3] = self._amp * np.cos(self._omega * float(t) + self._phase + self._quarter)
        out[:3, 0] += self._centre
        out[3] = self._heading
        return out

    def position_derivatives(self, t: float) -> np.ndarray:
        out = np.vstack([harmonic_derivatives(a, w, ph, t) for (_, a, w, ph) in self.axes])
        out[:, 0] += [c for (c, _, _, _) in self.axes]
        return out

    def heading_derivatives(self, t: float) -> np.ndarray:
        return constant_derivatives(self.psi)


@dataclass(frozen=True)
class WaypointsReference:
    """Waypoints ``points`` = [[x, y, z, psi_deg], ...] (NED metres, degrees) joined by 9th-order
    polynomial segments continuous up to snap.

    Timing: either ``times_s`` (one time per point, increasing) or ``speed_m_s`` (segment duration
    = distance / speed, at least ``min_segment_s``, the first point at ``start_s``). Velocities at
    interior points are the shape-preserving (PCHIP, Fritsch-Carlson) slopes of each axis, so the path
    never overshoots a point along any axis and an axis that holds still between two points stays
    still (zero with ``stop_at_points``); accelerations, jerks and snaps at the points are zero.
    Before the first time the first point is held, after the last time the last.
    """

    type: Literal["waypoints"] = "waypoints"
    points: list[tuple[float, float, float, float]] = field(default_factory=list)
    times_s: list[float] | None = None
    speed_m_s: float | None = None
    start_s: float = 0.0
    min_segment_s: float = 1.0
    stop_at_points: bool = False

    def __post_init__(self) -> None:
        if len(self.points) < 2:
            raise ConfigError("waypoints: points needs at least two [x, y, z, psi_deg] entries")
        if (self.times_s is None) == (self.speed_m_s is None):
            raise ConfigError("waypoints: give exactly one of times_s (one per point) or speed_m_s")
        if self.times_s is not None:
            if len(self.times_s) != len(self.points):
                raise ConfigError(f"waypoints: times_s has {len(self.times_s)} entries "
                                  f"for {len(self.points)} points")
            if np.any(np.diff(self.times_s) <= 0):
                raise ConfigError(f"waypoints: times_s must increase strictly, got {list(self.times_s)}")
        if self.speed_m_s is not None and self.speed_m_s <= 0:
            raise ConfigError(f"waypoints: speed_m_s must be positive, got {self.speed_m_s}")
        if self.min_segment_s <= 0:
            raise ConfigError("waypoints: min_segment_s must be positive")

    def knot_times(self) -> np.ndarray:
        """The time at which each point is reached."""
        if self.times_s is not None:
            return np.asarray(self.times_s, float)
        pts = np.asarray(self.points, float)[:, :3]
        dist = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        seg = np.maximum(dist / float(self.speed_m_s), self.min_segment_s)
        return self.start_s + np.concatenate([[0.0], np.cumsum(seg)])

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        from scipy.interpolate import BPoly, PchipInterpolator

        pts = np.asarray(self.points, float).copy()
        pts[:, 3] = np.unwrap(np.radians(pts[:, 3]))
        t = self.knot_times()
        vel = np.zeros_like(pts)
        if not self.stop_at_points and len(pts) > 2:
            vel[1:-1] = PchipInterpolator(t, pts, axis=0).derivative()(t[1:-1])
        # yi[k] = [value, d/dt, d2, d3, d4] at knot k, per axis
        polys = []
        for axis in range(4):
            yi = [[pts[k, axis], vel[k, axis], 0.0, 0.0, 0.0] for k in range(len(pts))]
            polys.append(BPoly.from_derivatives(t, yi))
        return _Piecewise(polys, t[0], t[-1])


class _Piecewise(Trajectory):
    """Piecewise polynomials per axis [x, y, z, psi], clamped (held) outside [t0, t1]."""

    def __init__(self, polys: list[BPoly], t0: float, t1: float) -> None:
        self.t0, self.t1 = t0, t1
        self.derivs = [[p] + [p.derivative(k) for k in range(1, N_DERIVS)] for p in polys]

    def _axis(self, axis: int, t: float) -> np.ndarray:
        if t <= self.t0 or t >= self.t1:
            return constant_derivatives(float(self.derivs[axis][0](min(max(t, self.t0), self.t1))))
        return np.array([float(d(t)) for d in self.derivs[axis]])

    def position_derivatives(self, t: float) -> np.ndarray:
        return np.vstack([self._axis(a, t) for a in range(3)])

    def heading_derivatives(self, t: float) -> np.ndarray:
        return self._axis(3, t)


@dataclass(frozen=True)
class LoiterCyclesReference:
    """Hover, then loiter, again and again (a long flight's pattern): ``hover_s`` held at the centre,
    the radius grown to ``radius_m`` over ``blend_s`` by the 9th-order rest-to-rest blend, ``circle_s``
    on the circle (one lap per ``period_s``), the radius blended back to zero over ``blend_s``; repeat.

    x = c_x + r(t) cos(omega t), y = c_y + r(t) sin(omega t) with r(t) = radius_m s(t): the derivatives
    up to snap by Leibniz's rule, continuous everywhere (s is C4 at the blend ends), so hover and
    circle alternate with no jump in the reference input r = xi_m(s)[y_d] of eq. 24.
    """

    type: Literal["loiter_cycles"] = "loiter_cycles"
    radius_m: float = 1.0
    period_s: float = 8.0
    hover_s: float = 30.0
    circle_s: float = 50.0
    blend_s: float = 5.0
    centre_m: tuple[float, float] = (0.0, 0.0)
    z_m: float = 0.0
    heading_deg: float | None = None

    def __post_init__(self) -> None:
        if min(self.radius_m, self.period_s, self.blend_s) <= 0 or min(self.hover_s, self.circle_s) < 0:
            raise ConfigError("loiter_cycles: radius_m, period_s and blend_s must be positive, hover_s and "
                              "circle_s non-negative")

    def build(self, default_heading_deg: float = 0.0) -> Trajectory:
        return _LoiterCycles(self, _heading(self.heading_deg, default_heading_deg))


class _LoiterCycles(Trajectory):
    def __init__(self, spec: LoiterCyclesReference, psi: float) -> None:
        self.spec, self.psi = spec, psi
        self.cycle_s = spec.hover_s + 2 * spec.blend_s + spec.circle_s
        self.omega = 2 * np.pi / spec.period_s
        k = np.arange(N_DERIVS)
        from math import comb

        self._binom = np.array([[comb(n, j) for j in range(N_DERIVS)] for n in k], float)

    def _s(self, t: float) -> np.ndarray:
        sp = self.spec
        tau = t % self.cycle_s
        up = sp.hover_s
        down = up + sp.blend_s + sp.circle_s
        return rest_to_rest_blend(tau, up, sp.blend_s) - rest_to_rest_blend(tau, down, sp.blend_s)

    def position_derivatives(self, t: float) -> np.ndarray:
        r = self.spec.radius_m * self._s(t)
        c = harmonic_derivatives(1.0, self.omega, 0.0, t)            # cos(omega t) and derivatives
        s = harmonic_derivatives(1.0, self.omega, -np.pi / 2, t)     # sin(omega t) = cos(omega t - pi/2)
        out = np.zeros((3, N_DERIVS))
        for n in range(N_DERIVS):  # (r c)^(n) = sum_j C(n, j) r^(j) c^(n - j)
            js = np.arange(n + 1)
            out[0, n] = np.sum(self._binom[n, : n + 1] * r[js] * c[n - js])
            out[1, n] = np.sum(self._binom[n, : n + 1] * r[js] * s[n - js])
        out[0, 0] += self.spec.centre_m[0]
        out[1, 0] += self.spec.centre_m[1]
        out[2, 0] = self.spec.z_m
        return out

    def heading_derivatives(self, t: float) -> np.ndarray:
        return constant_derivatives(self.psi)


REFERENCE_TYPES: dict[str, type] = {
    "hover": HoverReference,
    "step": StepReference,
    "smooth_step": SmoothStepReference,
    "circle": CircleReference,
    "figure8": Figure8Reference,
    "waypoints": WaypointsReference,
    "loiter_cycles": LoiterCyclesReference,
}
