"""Setpoints the SITL's MAVLink endpoint hands to the internal flight controller.

One dataclass per kind of offboard (or built-in mode) input. They validate on construction: a
non-finite or out-of-range value raises :class:`SetpointError` (a ``ValueError``) with a message that
names the field, so the endpoint can reject and count a bad setpoint and keep flying the last good one.

Normalisation (docs/interfaces.md, coded once in :mod:`quad_offboard.interfaces`): actuator
controls are ``[M_x / roll_torque_max_nm, M_y / pitch_torque_max_nm, M_z / yaw_torque_max_nm,
|F_z| / thrust_max_n]`` with torques in [-1, 1] and thrust in [0, 1]; the thrust of attitude and rate
setpoints uses the same 0..1 scale. Frames: positions and velocities are local NED (z down),
quaternions rotate body (FRD) to NED, scalar first (w, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.interfaces import actuator_to_wrench
from quad_offboard.vehicle.params import VehicleParams

#: Largest body rate a setpoint may ask for (rad/s); beyond this a setpoint is rejected as garbage.
MAX_BODY_RATE_RAD_S = 20.0
#: Largest position magnitude (m) and speed (m/s) accepted in a local-NED setpoint.
MAX_POSITION_M = 1.0e5
MAX_SPEED_M_S = 100.0


class SetpointError(ValueError):
    """A setpoint carries a non-finite or out-of-range value (the endpoint rejects and counts it)."""


def _finite_tuple(name: str, value, n: int) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise SetpointError(f"{name}: expected {n} numbers, got {value!r}") from exc
    if len(vals) != n:
        raise SetpointError(f"{name}: expected {n} numbers, got {len(vals)}")
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise SetpointError(f"{name}: values must be finite, got {list(vals)}")
    return vals


def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise SetpointError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise SetpointError(f"{name}: must be finite, got {v}")
    return v


def _thrust(value) -> float:
    v = _finite("thrust", value)
    if not 0.0 <= v <= 1.0:
        raise SetpointError(f"thrust: must be in [0, 1] (|F_z| / thrust_max_n), got {v}")
    return v


def _rates(name: str, value) -> tuple[float, float, float]:
    vals = _finite_tuple(name, value, 3)
    if max(abs(v) for v in vals) > MAX_BODY_RATE_RAD_S:
        raise SetpointError(f"{name}: |rate| must be <= {MAX_BODY_RATE_RAD_S} rad/s, got {list(vals)}")
    return vals  # type: ignore[return-value]


@dataclass(frozen=True)
class ActuatorSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET group 0: ``controls = [roll, pitch, yaw torque (-1..1),
    thrust (0..1)]``."""

    controls: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        c = _finite_tuple("controls", self.controls, 4)
        if max(abs(v) for v in c[:3]) > 1.0:
            raise SetpointError(f"controls: torques must be in [-1, 1], got {list(c[:3])}")
        if not 0.0 <= c[3] <= 1.0:
            raise SetpointError(f"controls: thrust must be in [0, 1], got {c[3]}")
        object.__setattr__(self, "controls", c)

    def wrench(self, params: VehicleParams) -> np.ndarray:
        """u = [F_z, M_x, M_y, M_z] (eq. 4 inputs) for the documented actuator maxima of *params*."""
        return actuator_to_wrench(self.controls, params)


def _unit_quaternion(q_in) -> tuple[float, float, float, float]:
    """*q_in* (w, x, y, z) checked finite and near unit norm, then normalised; else SetpointError."""
    q = np.array(_finite_tuple("q", q_in, 4))
    n = float(np.linalg.norm(q))
    if not 0.5 < n < 1.5:
        raise SetpointError(f"q: quaternion norm must be close to 1, got {n:.3g} for {q.tolist()}")
    return tuple(float(v) for v in q / n)  # type: ignore[return-value]


@dataclass(frozen=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET with attitude: ``q`` (w, x, y, z, body to NED), ``thrust`` 0..1, optional
    body-rate feed-forward (rad/s). ``q`` is normalised on construction; a zero quaternion is rejected."""

    q: tuple[float, float, float, float]
    thrust: float
    body_rates: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _unit_quaternion(self.q))
        object.__setattr__(self, "thrust", _thrust(self.thrust))
        if self.body_rates is not None:
            object.__setattr__(self, "body_rates", _rates("body_rates", self.body_rates))


@dataclass(frozen=True)
class AttitudeClimbSetpoint:
    """Attitude with a climb rate instead of a thrust (ArduPilot GUIDED_NOGPS, where SET_ATTITUDE_TARGET
    thrust 0.5 means "hold altitude"): ``q`` (w, x, y, z), ``climb_rate`` m/s (up positive), optional
    body-rate feed-forward. The collective thrust comes from the internal vertical-velocity loop."""

    q: tuple[float, float, float, float]
    climb_rate: float
    body_rates: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _unit_quaternion(self.q))
        c = _finite("climb_rate", self.climb_rate)
        if abs(c) > MAX_SPEED_M_S:
            raise SetpointError(f"climb_rate: must be within {MAX_SPEED_M_S:g} m/s, got {c}")
        object.__setattr__(self, "climb_rate", c)
        if self.body_rates is not None:
            object.__setattr__(self, "body_rates", _rates("body_rates", self.body_rates))


@dataclass(frozen=True)
class RatesSetpoint:
    """SET_ATTITUDE_TARGET with body rates only: ``body_rates`` (p, q, r) rad/s, ``thrust`` 0..1."""

    body_rates: tuple[float, float, float]
    thrust: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "body_rates", _rates("body_rates", self.body_rates))
        object.__setattr__(self, "thrust", _thrust(self.thrust))


@dataclass(frozen=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED (and HOLD / TAKEOFF): position and/or velocity in local NED.

    With ``position`` the vehicle holds it (``velocity`` then is a feed-forward); with ``velocity``
    only it flies that velocity. ``yaw`` (rad) is held; with ``yaw`` None and ``yaw_rate`` given, the
    heading turns at that rate; with both None the heading at the time the setpoint starts is held.
    """

    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None = None
    yaw: float | None = None
    yaw_rate: float | None = None

    def __post_init__(self) -> None:
        if self.position is None and self.velocity is None:
            raise SetpointError("position setpoint: needs a position, a velocity or both")
        if self.position is not None:
            p = _finite_tuple("position", self.position, 3)
            if max(abs(v) for v in p) > MAX_POSITION_M:
                raise SetpointError(f"position: must be within {MAX_POSITION_M:g} m of home, got {list(p)}")
            object.__setattr__(self, "position", p)
        if self.velocity is not None:
            v = _finite_tuple("velocity", self.velocity, 3)
            if max(abs(c) for c in v) > MAX_SPEED_M_S:
                raise SetpointError(f"velocity: must be within {MAX_SPEED_M_S:g} m/s, got {list(v)}")
            object.__setattr__(self, "velocity", v)
        if self.yaw is not None:
            object.__setattr__(self, "yaw", _finite("yaw", self.yaw))
        if self.yaw_rate is not None:
            yr = _finite("yaw_rate", self.yaw_rate)
            if abs(yr) > MAX_BODY_RATE_RAD_S:
                raise SetpointError(f"yaw_rate: must be <= {MAX_BODY_RATE_RAD_S} rad/s, got {yr}")
            object.__setattr__(self, "yaw_rate", yr)


@dataclass(frozen=True)
class LandSetpoint:
    """AUTO.LAND: descend at ``descent_rate`` (m/s, positive down) holding ``hold_xy`` (NED) or, if None,
    the horizontal position where landing began."""

    descent_rate: float = 0.7
    hold_xy: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        d = _finite("descent_rate", self.descent_rate)
        if not 0.0 < d <= 10.0:
            raise SetpointError(f"descent_rate: must be in (0, 10] m/s, got {d}")
        object.__setattr__(self, "descent_rate", d)
        if self.hold_xy is not None:
            object.__setattr__(self, "hold_xy", _finite_tuple("hold_xy", self.hold_xy, 2))


@dataclass(frozen=True)
class IdleSetpoint:
    """Disarmed: motors at rest (zero wrench)."""


Setpoint = (ActuatorSetpoint | AttitudeSetpoint | AttitudeClimbSetpoint | RatesSetpoint | PositionSetpoint
            | LandSetpoint | IdleSetpoint)
