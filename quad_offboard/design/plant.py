"""Linear plants (eq. 17) built from the vehicle model at an operating point.

A :class:`LinearPlant` is a small state-space object in the spirit of python-control's ``StateSpace``:
it holds (A_p, B_p, C) with names and the operating point it was linearised at, so that the controller
works on deviations dx_p = x_p - x_hat_p and du = u - u_hat (eq. 8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_offboard.vehicle.dynamics import (
    INPUT_NAMES,
    N_STATES,
    OUTPUT_INDICES,
    OUTPUT_NAMES,
    RATE_INPUT_NAMES,
    RATE_STATE_NAMES,
    STATE_NAMES,
    OperatingPoint,
    hover_operating_point,
    linearise,
    linearise_rate_plant,
    trim_thrust,
)
from quad_offboard.vehicle.params import VehicleParams


@dataclass(frozen=True)
class LinearPlant:
    """dx/dt = A x + B u, y = C x (eq. 17), linearised at (x_hat, u_hat).

    ``kind`` is ``"thrust-torque"`` (u = [F_z, M_x, M_y, M_z], 12 states) or ``"rates"``
    (u = [F_z, p, q, r], 9 states: the plant behind an autopilot's body-rate loop).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x_hat: np.ndarray
    u_hat: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    kind: str = "thrust-torque"

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs (= number of outputs for the square plants designed here)."""
        return self.B.shape[1]

    def transfer_matrix(self, s: complex) -> np.ndarray:
        """G(s) = C (sI - A_p)^{-1} B_p evaluated at the complex frequency *s* (eq. 48)."""
        return self.C @ np.linalg.solve(s * np.eye(self.n) - self.A, self.B.astype(complex))

    def markov_parameter(self, k: int) -> np.ndarray:
        """C A^k B, the (k+1)-th Markov parameter."""
        return self.C @ np.linalg.matrix_power(self.A, k) @ self.B


def output_matrix(indices: tuple[int, ...], n_states: int) -> np.ndarray:
    """C selecting the states *indices* as outputs."""
    C = np.zeros((len(indices), n_states))
    for i, j in enumerate(indices):
        C[i, j] = 1.0
    return C


def quadrotor_plant(p: VehicleParams, op: OperatingPoint | None = None) -> LinearPlant:
    """The thrust+torque plant of eq. 9-16 at *op* (default: hover at psi = 0), y = [z, y, x, psi]."""
    op = op or hover_operating_point(p)
    A, B = linearise(p, op)
    return LinearPlant(
        A=A, B=B, C=output_matrix(OUTPUT_INDICES, N_STATES), x_hat=np.array(op.x, dtype=float),
        u_hat=np.array(op.u, dtype=float), state_names=STATE_NAMES, input_names=INPUT_NAMES,
        output_names=OUTPUT_NAMES, kind="thrust-torque",
    )


def rate_plant(p: VehicleParams, psi: float = 0.0, phi: float = 0.0, theta: float = 0.0,
               thrust: float | None = None,
               body_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> LinearPlant:
    """The body-rate plant (states without body rates, u = [F_z, p, q, r]) at a level/tilted attitude.

    Its interactor degrees are [2, 3, 3, 1]: the autopilot's rate loop removes one integrator from
    x and y and the angular-acceleration stage from psi. ``thrust`` is F_z (N, negative up; default
    the trim thrust at (phi, theta)) and ``body_rates`` the operating p, q, r (rad/s).
    """
    x_hat = np.zeros(9)
    x_hat[3:6] = (phi, theta, psi)
    fz = trim_thrust(p, phi, theta) if thrust is None else float(thrust)
    u_hat = np.array([fz, *body_rates], dtype=float)
    A, B = linearise_rate_plant(p, x_hat, u_hat)
    return LinearPlant(
        A=A, B=B, C=output_matrix(OUTPUT_INDICES, 9), x_hat=x_hat, u_hat=u_hat,
        state_names=RATE_STATE_NAMES, input_names=RATE_INPUT_NAMES, output_names=OUTPUT_NAMES, kind="rates",
    )
