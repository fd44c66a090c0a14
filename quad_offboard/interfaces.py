"""The actuator normalisation of docs/interfaces.md, the one copy the app's output path
(:mod:`quad_offboard.service.outputs`) and the SITL (:mod:`sitl.setpoints`) both use.

SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..3] = [M_x / roll_torque_max_nm, M_y / pitch_torque_max_nm,
M_z / yaw_torque_max_nm, -F_z / thrust_max_n] of u = [F_z, M_x, M_y, M_z] (eq. 5's input; F_z < 0 lifts).
SET_ATTITUDE_TARGET thrust is the same scale, |F_z| / thrust_max_n. The maxima are the
:class:`~quad_offboard.vehicle.params.VehicleParams` properties. No clipping here: the sender clips
(and says what saturated), the receiver rejects what is out of range.
"""

from __future__ import annotations

import numpy as np

from quad_offboard.vehicle.params import VehicleParams


def wrench_to_actuator(u, params: VehicleParams) -> np.ndarray:
    """u = [F_z, M_x, M_y, M_z] -> normalised group-0 controls [roll, pitch, yaw, thrust]."""
    u = np.asarray(u, dtype=float)
    return np.array(wrench_to_actuator_values(u[0], u[1], u[2], u[3], params))


def wrench_to_actuator_values(fz: float, mx: float, my: float, mz: float,
                              params: VehicleParams) -> tuple[float, float, float, float]:
    """:func:`wrench_to_actuator` on four numbers, as a tuple (the output path's, once per tick)."""
    return (mx / params.roll_torque_max_nm, my / params.pitch_torque_max_nm, mz / params.yaw_torque_max_nm,
            -fz / params.thrust_max_n)


def actuator_to_wrench(controls, params: VehicleParams) -> np.ndarray:
    """Normalised group-0 controls -> u = [F_z, M_x, M_y, M_z] (the inverse of :func:`wrench_to_actuator`)."""
    c = np.asarray(controls, dtype=float)
    return np.array([
        -c[3] * params.thrust_max_n,
        c[0] * params.roll_torque_max_nm,
        c[1] * params.pitch_torque_max_nm,
        c[2] * params.yaw_torque_max_nm,
    ])


def thrust_fraction(fz: float, params: VehicleParams) -> float:
    """The normalised thrust -F_z / thrust_max_n of a body-z force F_z (N, negative lifts)."""
    return -fz / params.thrust_max_n


def thrust_force(fraction: float, params: VehicleParams) -> float:
    """F_z = -fraction * thrust_max_n (the inverse of :func:`thrust_fraction`)."""
    return -fraction * params.thrust_max_n
