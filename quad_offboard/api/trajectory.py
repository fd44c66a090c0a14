"""Trajectories a script hands to :meth:`~quad_offboard.api.vehicle.Vehicle.follow`: a bundled
reference type, a ``{"type": ...}`` mapping, a built :class:`Trajectory` or a user function."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from quad_offboard.trajectories import N_DERIVS, Trajectory


class CallableTrajectory(Trajectory):
    """A user function ``f(t) -> (4, n)`` array-like as a trajectory: rows x, y, z (NED m), yaw (rad),
    columns the value and its time derivatives 0..n-1 (n <= 5; missing orders are zero: give them up to
    snap, or the reference input of eq. 24 misses their terms)."""

    def __init__(self, fn: Callable[[float], Any]) -> None:
        self.fn = fn

    def _state(self, t: float) -> np.ndarray:
        a = np.asarray(self.fn(float(t)), float)
        if a.ndim == 1:
            a = a[:, None]
        if a.shape[0] != 4 or not 1 <= a.shape[1] <= N_DERIVS:
            raise ValueError(f"a trajectory function must return a (4, n) array, n in 1..{N_DERIVS} (rows x, "
                             f"y, z, yaw; columns value and derivatives), got shape {a.shape}")
        out = np.zeros((4, N_DERIVS))
        out[:, : a.shape[1]] = a
        return out

    def position_derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[0:3]

    def heading_derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[3]

    def derivatives(self, t: float) -> np.ndarray:
        return self._state(t)[[2, 1, 0, 3]]


def as_trajectory(trajectory: Any, heading_deg: float) -> tuple[Trajectory, float | None]:
    """(trajectory, natural duration or None) of a bundled trajectory type (a reference dataclass such
    as :class:`~quad_offboard.trajectories.Figure8Reference`, a ``{"type": ...}`` mapping), a built
    :class:`Trajectory`, or a callable; headings not given default to *heading_deg*."""
    if isinstance(trajectory, Trajectory):
        return trajectory, None
    spec = trajectory
    if isinstance(trajectory, Mapping):
        from quad_offboard.trajectories import parse_reference

        spec = parse_reference(trajectory, "follow")
    if hasattr(spec, "build") and dataclasses.is_dataclass(spec):
        duration = getattr(spec, "period_s", None)
        if hasattr(spec, "knot_times"):
            duration = float(spec.knot_times()[-1])
        return spec.build(heading_deg), (float(duration) if duration is not None else None)
    if callable(trajectory):
        return CallableTrajectory(trajectory), None
    raise TypeError(f"follow: expected a trajectory type (e.g. Figure8Reference(...)), a {{'type': ...}} "
                    f"mapping, a Trajectory or a callable, got {type(trajectory).__name__}")
