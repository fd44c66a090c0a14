"""Trajectories: desired outputs y_d = [z, y, x, psi] with analytic derivatives up to snap.

Every trajectory computes the NED position derivatives ``(3, 5)`` (rows x, y, z; columns 0..4) and the
heading derivatives ``(5,)``; :meth:`Trajectory.derivatives` arranges them in the paper's output
order y = [z, y, x, psi] (§2.3). Positions are metres in the scenario frame, headings radians.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

#: Number of derivative orders carried (0..4: position to snap; l_i <= 4 for the paper's plant).
N_DERIVS = 5


@dataclass(frozen=True)
class ReferenceSample:
    """Desired outputs at time t: ``derivs[i, k]`` = d^k y_d,i / dt^k for k = 0..4 (snap for x, y)."""

    t: float
    derivs: np.ndarray

    @property
    def y_d(self) -> np.ndarray:
        """Desired outputs [z, y, x, psi]."""
        return self.derivs[:, 0]


class Trajectory(ABC):
    """A reference trajectory evaluated at any scenario time t."""

    @abstractmethod
    def position_derivatives(self, t: float) -> np.ndarray:
        """``(3, 5)``: d^k [x, y, z] / dt^k for k = 0..4 (NED, metres)."""

    @abstractmethod
    def heading_derivatives(self, t: float) -> np.ndarray:
        """``(5,)``: d^k psi / dt^k for k = 0..4 (radians)."""

    def derivatives(self, t: float) -> np.ndarray:
        """``(4, 5)``: derivs[i, k] = d^k y_d,i / dt^k with y_d = [z, y, x, psi]."""
        pos = self.position_derivatives(float(t))
        out = np.empty((4, N_DERIVS))
        out[0] = pos[2]
        out[1] = pos[1]
        out[2] = pos[0]
        out[3] = self.heading_derivatives(float(t))
        return out

    def sample(self, t: float) -> ReferenceSample:
        """The :class:`ReferenceSample` handed to a controller at time *t*."""
        return ReferenceSample(t=float(t), derivs=self.derivatives(t))

    def position(self, t: float) -> np.ndarray:
        """Desired NED position [x, y, z] at *t*."""
        return self.position_derivatives(float(t))[:, 0]


def constant_derivatives(value: float) -> np.ndarray:
    """``(5,)`` derivatives of a constant: [value, 0, 0, 0, 0]."""
    out = np.zeros(N_DERIVS)
    out[0] = value
    return out


def harmonic_derivatives(amplitude: float, omega: float, phase: float, t: float) -> np.ndarray:
    """``(5,)`` derivatives of a cos(omega t + phase) for k = 0..4
    (d^k/dt^k cos = omega^k cos(. + k pi/2))."""
    k = np.arange(N_DERIVS)
    return amplitude * omega**k * np.cos(omega * t + phase + k * np.pi / 2)
