"""Plant input u -> MAVLink setpoint, for the two output paths of the service.

* ``thrust-torque``: SET_ACTUATOR_CONTROL_TARGET group 0, controls[0..3] =
  [M_x / roll_torque_max, M_y / pitch_torque_max, M_z / yaw_torque_max, -F_z / thrust_max]
  (docs/interfaces.md, :mod:`quad_offboard.interfaces`, the copy the SITL uses too);
* ``rates``: SET_ATTITUDE_TARGET with type_mask ATTITUDE_IGNORE (128): body rates [p, q, r] and
  thrust |F_z| / thrust_max (quadrotor: thrust_body z = -thrust).

The functions here are pure: they map u (eq. 5 input [F_z, M_x, M_y, M_z], or [F_z, p, q, r] for
the rate plant) to a :class:`Setpoint`, clipping to the actuator range and saying which channels
saturated. A non-finite u never becomes a setpoint: :class:`NonFiniteSetpoint` is raised instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from quad_offboard.interfaces import thrust_force, thrust_fraction, wrench_to_actuator_values
from quad_offboard.vehicle.params import VehicleParams

OutputKind = Literal["thrust-torque", "rates"]

#: SET_ATTITUDE_TARGET type_mask bit: ignore the attitude quaternion (body rates + thrust).
ATTITUDE_IGNORE = 128
#: SET_ACTUATOR_CONTROL_TARGET control group 0 (roll, pitch, yaw, throttle, ...).
CONTROL_GROUP_0 = 0


class NonFiniteSetpoint(ValueError):
    """The controller produced NaN or Inf; such a setpoint must never be sent."""


@dataclass(frozen=True)
class OutputLimits:
    """Limits applied to every setpoint (a thrust window and a body-rate bound)."""

    #: Normalised thrust window [min, max] of 0..1 (thrust limit of the supervisor).
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    #: Largest commanded body rate magnitude per axis, rad/s (rates output only).
    body_rate_max_rad_s: tuple[float, float, float] = (3.8, 3.8, 3.5)


@dataclass(frozen=True)
class Setpoint:
    """One setpoint ready for the wire.

    ``kind`` selects the message; ``controls`` are the 8 group-0 controls (thrust-torque) and
    ``body_rates``/``thrust`` the SET_ATTITUDE_TARGET fields (rates). ``normalised`` is the 4-vector
    shown on the dashboard ([roll, pitch, yaw, thrust] in actuator units) and ``saturated`` flags,
    per input channel of u, whether it was clipped.
    """

    kind: OutputKind
    normalised: np.ndarray
    saturated: tuple[bool, bool, bool, bool]
    controls: tuple[float, ...] = ()
    body_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust: float = 0.0

    @property
    def any_saturated(self) -> bool:
        """True when at least one channel was clipped."""
        return any(self.saturated)


def _finite_floats(u: np.ndarray) -> list[float]:
    """The 4 entries of u as floats (ValueError for another size, :class:`NonFiniteSetpoint` for NaN/Inf)."""
    a = np.asarray(u, dtype=float).reshape(-1)
    if a.shape != (4,):
        raise ValueError(f"plant input must have 4 entries, got shape {a.shape}")
    values = a.tolist()
    u0, u1, u2, u3 = values
    if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3)):
        raise NonFiniteSetpoint(f"non-finite plant input u = {values}")
    return values


def _clip(value: float, lo: float, hi: float) -> tuple[float, bool]:
    clipped = min(max(value, lo), hi)
    return clipped, clipped != value


def actuator_controls(u: np.ndarray, p: VehicleParams, limits: OutputLimits | None = None) -> Setpoint:
    """u = [F_z, M_x, M_y, M_z] -> SET_ACTUATOR_CONTROL_TARGET group-0 controls (docs/interfaces.md)."""
    limits = limits or OutputLimits()
    c_roll, c_pitch, c_yaw, c_thrust = wrench_to_actuator_values(*_finite_floats(u), p)
    roll, s0 = _clip(c_roll, -1.0, 1.0)
    pitch, s1 = _clip(c_pitch, -1.0, 1.0)
    yaw, s2 = _clip(c_yaw, -1.0, 1.0)
    thrust, s3 = _clip(c_thrust, limits.thrust_min, limits.thrust_max)
    controls = (roll, pitch, yaw, thrust, 0.0, 0.0, 0.0, 0.0)
    return Setpoint(kind="thrust-torque", normalised=np.array([roll, pitch, yaw, thrust]),
                    saturated=(s3, s0, s1, s2), controls=controls)


def attitude_rate_target(u: np.ndarray, p: VehicleParams, limits: OutputLimits | None = None) -> Setpoint:
    """u = [F_z, p, q, r] -> SET_ATTITUDE_TARGET body rates + thrust (type_mask 128)."""
    limits = limits or OutputLimits()
    fz, rp, rq, rr = _finite_floats(u)
    thrust, s0 = _clip(thrust_fraction(fz, p) if fz < 0 else 0.0, limits.thrust_min, limits.thrust_max)
    s0 = s0 or fz > 0  # a downward F_z cannot be produced by the rotors
    bmax = limits.body_rate_max_rad_s
    rates = []
    sat = []
    for value, lim in zip((rp, rq, rr), bmax):
        c, s = _clip(value, -lim, lim)
        rates.append(c)
        sat.append(s)
    return Setpoint(kind="rates", normalised=np.array([*rates, thrust]),
                    saturated=(s0, sat[0], sat[1], sat[2]), body_rates=(rates[0], rates[1], rates[2]),
                    thrust=thrust)


def make_setpoint(kind: OutputKind, u: np.ndarray, p: VehicleParams,
                  limits: OutputLimits | None = None) -> Setpoint:
    """Dispatch on the output path."""
    if kind == "thrust-torque":
        return actuator_controls(u, p, limits)
    if kind == "rates":
        return attitude_rate_target(u, p, limits)
    raise ValueError(f"unknown output {kind!r}; use 'thrust-torque' or 'rates'")


def hover_setpoint(kind: OutputKind, p: VehicleParams, throttle: float | None = None,
                   limits: OutputLimits | None = None) -> Setpoint:
    """The safe setpoint streamed before the controller takes over: level, no rates or torques,
    thrust at the estimated hover throttle (m g / thrust_max) unless *throttle* is given."""
    thr = p.hover_throttle if throttle is None else float(throttle)
    return make_setpoint(kind, np.array([thrust_force(thr, p), 0.0, 0.0, 0.0]), p, limits)


def encode_setpoint(mav, sp: Setpoint, target_system: int, target_component: int,
                    time_boot_ms: int, time_usec: int):
    """Build the pymavlink message for *sp* with the connection's codec *mav* (``MAVLink`` object)."""
    norm = sp.normalised
    values = np.asarray(norm, dtype=float).ravel().tolist()
    if not (all(map(math.isfinite, values)) and all(map(math.isfinite, sp.controls))):
        raise NonFiniteSetpoint(f"non-finite setpoint {sp}")  # belt and braces: never a NaN on the wire
    if sp.kind == "thrust-torque":
        return mav.set_actuator_control_target_encode(
            int(time_usec), CONTROL_GROUP_0, target_system, target_component, [float(c) for c in sp.controls])
    return mav.set_attitude_target_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, ATTITUDE_IGNORE,
        [1.0, 0.0, 0.0, 0.0], float(sp.body_rates[0]), float(sp.body_rates[1]), float(sp.body_rates[2]),
        float(sp.thrust))
