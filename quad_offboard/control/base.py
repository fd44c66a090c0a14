"""The controller interface shared by the in-process simulation and the MAVLink service.

One controller object is stepped at a fixed period by whoever carries the loop (``sim`` or ``fly``):
``reset(t, x)`` once at scenario t = 0, then ``step(t, x, ref)`` every period. ``x`` is the state of
the design plant (12 states for thrust+torque, 9 for the rate plant) in the scenario frame;
``ref`` holds the desired outputs y_d = [z, y, x, psi] and their time derivatives.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from quad_offboard.design.plant import LinearPlant
from quad_offboard.trajectories.base import ReferenceSample


@dataclass
class ControlOutput:
    """One controller tick: the absolute plant input and what the loop shows and logs.

    ``u`` is [F_z, M_x, M_y, M_z] (N, N m) for the thrust+torque plant or [F_z, p, q, r]
    (N, rad/s) for the rate plant. ``y_m`` is the reference-model output, ``e = y - y_m``,
    ``r`` the reference input of eq. 24. ``diagnostics`` carries scalar health figures such as
    ``theta_dev_norm`` (||Theta - Theta_0||_F), ``eps_over_m``, ``m2``, ``alarm`` (0/1).
    """

    u: np.ndarray
    y: np.ndarray
    y_m: np.ndarray
    e: np.ndarray
    r: np.ndarray
    diagnostics: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """What the loops need of a controller (MRAC, fixed or PID)."""

    name: str
    period_s: float
    plant: LinearPlant

    def reset(self, t: float, x: np.ndarray) -> None:
        """Start (or restart) at scenario time *t* with plant state *x*."""

    def step(self, t: float, x: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """Compute the input to hold over [t, t + period_s)."""
