"""Live targets: a reference generator that turns target jumps into references continuous up to snap.

The output-tracking MRAC needs y_d and its derivatives up to the interactor degree l_i (4 for x and y
of the paper's plant) to form the reference input r = xi_m(s)[y_d] (eq. 24): a target that jumps
would make r jump by d_i(0) times the jump (16 m/s^4 per metre with poles at -2), and a stream of
jumps is a stream of impulses for the adaptive law. :class:`TargetGenerator` is a
:class:`~quad_offboard.trajectories.Trajectory` whose plan is a sequence of *pieces*:

* a transfer: per axis (x, y, z, psi) a degree-11 polynomial in normalised time that matches the
  reference's value, velocity, acceleration, jerk and snap at both ends, so every join is continuous
  up to the fourth derivative (rest-to-rest when both end states are at rest, moving-to-moving
  otherwise) with the least integrated squared jerk for those ends; its duration is the shortest on a
  geometric grid (refined by bisection) for which the sampled speed,
  acceleration, jerk and snap (and the heading's rate and acceleration) stay within
  :class:`TargetLimits`;
* a coast at the target's velocity (a moving target is extrapolated), for at most
  ``TargetLimits.coast_s``, then a transfer to rest (a target stream that stops never runs away);
* a hold at rest, or a bundled trajectory followed (:meth:`TargetGenerator.follow`).

A new target replans from the reference's own state at :attr:`TargetGenerator.t_now`, the newest time
any sample was taken at: a loop that samples the next tick's reference in advance (as the service does)
has already fixed that instant, and everything up to it stays as it was, so the reference seen by the
controller is continuous whenever the target changes. Positions are NED metres (z down), headings radians.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.trajectories.base import N_DERIVS, Trajectory
from quad_offboard.trajectories.transfer import (
    _SCALE_POWERS,
    TargetLimits,
    _basis,
    plan_transfer,
    rest_state,
)


class _Piece:
    """One part of a plan, from ``t0`` on (until the next piece starts)."""

    t0: float
    #: when the piece's own motion ends (inf: it moves until the next piece takes over)
    t_end: float

    def state(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class _Transfer(_Piece):
    def __init__(self, t0: float, duration: float, coeffs: np.ndarray, start: np.ndarray, end: np.ndarray) -> None:
        self.t0, self.duration, self.coeffs, self.start, self.end = t0, duration, coeffs, start.copy(), end
        self.t_end = t0 + duration

    def state(self, t: float) -> np.ndarray:
        if t <= self.t0:  # the join itself exactly (not the polynomial's rounding of it)
            return self.start.copy()
        if t >= self.t_end:
            return _coast(self.end, t - self.t_end)
        tau = max(t - self.t0, 0.0) / self.duration
        basis = _basis(np.array([tau]))[:, 0, :]  # (5, 10)
        return (basis @ self.coeffs).T / self.duration ** _SCALE_POWERS


class _Coast(_Piece):
    """Constant velocity from *start* (accelerations and above zero)."""

    def __init__(self, t0: float, start: np.ndarray) -> None:
        self.t0, self.start = t0, start
        self.t_end = t0 if not np.any(start[:, 1]) else math.inf

    def state(self, t: float) -> np.ndarray:
        return _coast(self.start, t - self.t0)


class _Follow(_Piece):
    """A trajectory (its time starts at ``t0``) shifted by *offset* ([x, y, z, psi])."""

    def __init__(self, t0: float, trajectory: Trajectory, offset: np.ndarray, duration: float) -> None:
        self.t0, self.trajectory, self.offset, self.duration = t0, trajectory, offset, duration
        self.t_end = t0 + duration

    def state(self, t: float) -> np.ndarray:
        return trajectory_state(self.trajectory, t - self.t0) + self.offset[:, None] * _VALUE_ONLY


_VALUE_ONLY = np.eye(1, N_DERIVS)[0]


def _coast(start: np.ndarray, dt: float) -> np.ndarray:
    s = np.zeros_like(start)
    s[:, 0] = start[:, 0] + start[:, 1] * dt
    s[:, 1] = start[:, 1]
    return s


def trajectory_state(trajectory: Trajectory, t: float) -> np.ndarray:
    """``(4, 5)`` [x, y, z, psi] state of a bundled trajectory (whose rows are y_d = [z, y, x, psi])."""
    d = trajectory.derivatives(t)
    return d[[2, 1, 0, 3]]


class TargetGenerator(Trajectory):
    """A reference that follows targets set at any time, continuous up to snap (module docstring).

    >>> gen = TargetGenerator((0.0, 0.0, -2.0), yaw=0.0)
    >>> arrival = gen.set_target((2.0, 0.0, -2.0))
    >>> round(float(arrival), 2), float(gen.state(arrival)[0, 0])
    (4.16, 2.0)
    """

    def __init__(self, position, yaw: float = 0.0, limits: TargetLimits | None = None, t0: float = 0.0) -> None:
        self.limits = limits or TargetLimits()
        start = rest_state(position, yaw)
        if not np.all(np.isfinite(start)):
            raise ValueError(f"initial position/yaw must be finite, got {list(position)}, {yaw}")
        self._pieces: list[_Piece] = [_Coast(t0, start)]
        self.t_now = float(t0)
        #: bumped on every replan (lets a waiter tell its plan was replaced)
        self.revision = 0

    # --- evaluation -----------------------------------------------------------------------------

    def _piece(self, t: float) -> _Piece:
        pieces = self._pieces
        for i in range(len(pieces) - 1, -1, -1):
            if pieces[i].t0 <= t:
                return pieces[i]
        return pieces[0]

    def state(self, t: float | None = None) -> np.ndarray:
        """``(4, 5)``: [x, y, z, psi] x derivative order 0..4 at *t* (default :attr:`t_now`)."""
        t = self.t_now if t is None else float(t)
        return self._piece(t).state(t)

    def derivatives(self, t: float) -> np.ndarray:
        t = float(t)
        if t > self.t_now:
            self.t_now = t
            self._prune()
        return self.state(t)[[2, 1, 0, 3]]

    def position_derivatives(self, t: float) -> np.ndarray:
        return self.state(t)[0:3]

    def heading_derivatives(self, t: float) -> np.ndarray:
        return self.state(t)[3]

    def _prune(self) -> None:
        # pieces wholly before the one active at t_now are never sampled again
        pieces = self._pieces
        while len(pieces) > 1 and pieces[1].t0 <= self.t_now:
            pieces.pop(0)

    @property
    def t_settled(self) -> float:
        """When the plan comes to its end: at rest at the last target, or the end of a followed
        trajectory (inf while a moving target is being extrapolated)."""
        last = self._pieces[-1]
        return last.t_end

    @property
    def goal(self) -> np.ndarray:
        """``(4,)`` [x, y, z, psi] where the plan ends (at :attr:`t_settled`)."""
        last = self._pieces[-1]
        return last.state(max(last.t_end, last.t0) if math.isfinite(last.t_end) else self.t_now)[:, 0]

    # --- planning -------------------------------------------------------------------------------

    def _replace_from(self, t: float, pieces: list[_Piece]) -> None:
        self._pieces = [p for p in self._pieces if p.t0 < t] or self._pieces[:1]
        self._pieces.extend(pieces)
        self.revision += 1

    def set_target(self, position, yaw: float | None = None, velocity=(0.0, 0.0, 0.0),
                   yaw_rate: float = 0.0, limits: TargetLimits | None = None) -> float:
        """Fly to *position* (NED m) and heading *yaw* (rad; None: keep the current target heading),
        arriving with *velocity* (a moving target, extrapolated afterwards for ``coast_s``) from the
        reference's state at :attr:`t_now`, within *limits* (default: the generator's). Returns the
        arrival time. Raises ValueError on a non-finite value or a target velocity above the speed limit."""
        lim = limits or self.limits
        t0 = self.t_now
        start = self.state(t0)
        pos = np.asarray(position, float).reshape(3)
        vel = np.asarray(velocity, float).reshape(3)
        psi = float(start[3, 0] if yaw is None else yaw)
        values = np.concatenate([pos, vel, [psi, float(yaw_rate)]])
        if not np.all(np.isfinite(values)):
            raise ValueError(f"target must be finite: position {pos.tolist()}, velocity {vel.tolist()}, "
                             f"yaw {psi}, yaw rate {yaw_rate}")
        if np.linalg.norm(vel) > lim.speed_m_s + 1e-9:
            raise ValueError(f"target velocity {np.linalg.norm(vel):.3g} m/s is above the speed limit "
                             f"{lim.speed_m_s:g} m/s")
        # the heading the shortest way round from the reference's
        psi = start[3, 0] + math.remainder(psi - start[3, 0], 2 * math.pi)

        def end_at(duration: float) -> np.ndarray:
            s = np.zeros((4, N_DERIVS))
            s[0:3, 0] = pos + vel * duration
            s[0:3, 1] = vel
            s[3, 0] = psi + yaw_rate * duration
            s[3, 1] = yaw_rate
            return s

        duration, coeffs = plan_transfer(start, end_at, lim)
        end = end_at(duration)
        pieces: list[_Piece] = [_Transfer(t0, duration, coeffs, start, end)]
        if np.any(end[:, 1]):  # a moving target: coast, then come to rest
            t_coast = t0 + duration + lim.coast_s
            coast_end = _coast(end, lim.coast_s)
            pieces.append(self._stop_piece(t_coast, coast_end, lim))
        self._replace_from(t0, pieces)
        return t0 + duration

    def _stop_piece(self, t0: float, start: np.ndarray, limits: TargetLimits | None = None) -> _Transfer:
        """A transfer from *start* to rest, ending ahead by half the distance it would coast."""
        vel = start[:, 1].copy()

        def end_at(duration: float) -> np.ndarray:
            s = np.zeros((4, N_DERIVS))
            s[:, 0] = start[:, 0] + 0.5 * vel * duration
            return s

        duration, coeffs = plan_transfer(start, end_at, limits or self.limits)
        return _Transfer(t0, duration, coeffs, start, end_at(duration))

    def stop(self) -> float:
        """Come to rest as the limits allow (from the reference's state at :attr:`t_now`); returns the
        time it is at rest."""
        t0 = self.t_now
        piece = self._stop_piece(t0, self.state(t0))
        self._replace_from(t0, [piece])
        return piece.t_end

    def follow(self, trajectory: Trajectory, duration: float, offset=(0.0, 0.0, 0.0, 0.0),
               limits: TargetLimits | None = None) -> tuple[float, float]:
        """Join *trajectory* (shifted by *offset* = [x, y, z, psi]) where it starts, fly it for *duration*
        of its time, then come to rest. Returns (time it starts, time it ends) on this reference's clock."""
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"follow: duration must be a positive number of seconds, got {duration!r}")
        off = np.asarray(offset, float).reshape(4)
        first = trajectory_state(trajectory, 0.0)
        last = trajectory_state(trajectory, duration)
        for name, s in (("start", first), ("end", last)):
            if not np.all(np.isfinite(s)):
                raise ValueError(f"follow: the trajectory's {name} state is not finite: {s.tolist()}")
        t0 = self.t_now
        start = self.state(t0)
        entry = first + off[:, None] * _VALUE_ONLY
        # heading the shortest way round (the whole followed heading shifted by whole turns)
        turns = round((entry[3, 0] - start[3, 0]) / (2 * math.pi))
        off = off - np.array([0.0, 0.0, 0.0, 2 * math.pi * turns])
        entry[3, 0] -= 2 * math.pi * turns
        t_join, coeffs = plan_transfer(start, lambda _d: entry, limits or self.limits)
        follow = _Follow(t0 + t_join, trajectory, off, duration)
        t_exit = follow.t_end
        exit_state = follow.state(t_exit)
        self._replace_from(t0, [_Transfer(t0, t_join, coeffs, start, entry), follow,
                                self._stop_piece(t_exit, exit_state, limits)])
        return t0 + t_join, t_exit
