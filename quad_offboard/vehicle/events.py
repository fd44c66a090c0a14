"""Scripted events on the vehicle (a scenario's ``events:``): forces and torques, steps and pulses, a mass
change, a weak rotor. One evaluation, :func:`disturbance_at`, for the in-process simulation and the SITL;
:func:`disturbance_rows` is the same arithmetic vectorised over times, in the row layout the compiled truth
stepper (:mod:`quad_offboard.vehicle.truth`) reads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from quad_offboard.config import ConfigError

EventKind = Literal["force_pulse", "force_step", "torque_pulse", "torque_step", "mass_step", "motor_efficiency"]


@dataclass(frozen=True)
class Event:
    """A scripted event at scenario time ``t_s``.

    kinds and ``value``:
      * ``force_pulse`` / ``force_step``: [Fx, Fy, Fz] N in NED (z down), pulse lasts ``duration_s``;
      * ``torque_pulse`` / ``torque_step``: [Mx, My, Mz] N m in the body frame;
      * ``mass_step``: [factor], true mass multiplied by factor from t_s on (payload);
      * ``motor_efficiency``: [motor index 1..4, efficiency 0..1], thrust and torque of that rotor scaled.
    """

    t_s: float
    kind: EventKind
    value: tuple[float, ...]
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        need = {"force_pulse": 3, "force_step": 3, "torque_pulse": 3, "torque_step": 3,
                "mass_step": 1, "motor_efficiency": 2}[self.kind]
        if len(self.value) != need:
            raise ConfigError(f"event {self.kind} at t={self.t_s}: value needs {need} numbers, got {list(self.value)}")
        if self.kind.endswith("_pulse") and self.duration_s <= 0:
            raise ConfigError(f"event {self.kind} at t={self.t_s}: a pulse needs duration_s > 0")
        if self.kind == "mass_step" and self.value[0] <= 0:
            raise ConfigError(f"event mass_step at t={self.t_s}: factor must be positive")
        if self.kind == "motor_efficiency" and (int(self.value[0]) not in (1, 2, 3, 4) or not 0 <= self.value[1] <= 1):
            raise ConfigError(f"event motor_efficiency at t={self.t_s}: value is [motor 1..4, efficiency 0..1]")


@dataclass(frozen=True)
class Disturbance:
    """What the scripted events impose at one instant."""

    force_ned: np.ndarray
    torque_body: np.ndarray
    mass_factor: float
    motor_efficiency: np.ndarray


def disturbance_at(events: tuple[Event, ...] | list[Event], t: float) -> Disturbance:
    """Evaluate the scripted events at scenario time *t* (the single implementation used by the
    in-process simulation and the SITL)."""
    force = np.zeros(3)
    torque = np.zeros(3)
    mass = 1.0
    eff = np.ones(4)
    for ev in events:
        if t < ev.t_s:
            continue
        active_pulse = t < ev.t_s + ev.duration_s
        if ev.kind == "force_step" or (ev.kind == "force_pulse" and active_pulse):
            force += ev.value
        elif ev.kind == "torque_step" or (ev.kind == "torque_pulse" and active_pulse):
            torque += ev.value
        elif ev.kind == "mass_step":
            mass *= ev.value[0]
        elif ev.kind == "motor_efficiency":
            eff[int(ev.value[0]) - 1] = ev.value[1]
    return Disturbance(force, torque, mass, eff)


#: Width of a row of :func:`disturbance_rows`: force_ned (3), torque_body (3), mass_factor, efficiency (4).
N_DIST = 11


def disturbance_rows(events: tuple[Event, ...] | list[Event], t: np.ndarray) -> np.ndarray:
    """:func:`disturbance_at` at each of the times *t*, vectorised: an (n, 11) C-contiguous array of rows
    [force_ned (3), torque_body (3), mass_factor, motor_efficiency (4)] (the layout the compiled truth
    stepper :mod:`quad_offboard.vehicle.truth` reads). Same arithmetic in the same event order, so the
    rows equal :func:`disturbance_at` exactly."""
    t = np.asarray(t, dtype=float).reshape(-1)
    rows = np.zeros((t.size, N_DIST))
    rows[:, 6:] = 1.0
    for ev in events:
        on = t >= ev.t_s
        if ev.kind.endswith("_pulse"):
            on &= t < ev.t_s + ev.duration_s
        if ev.kind in ("force_step", "force_pulse"):
            rows[on, 0:3] += ev.value
        elif ev.kind in ("torque_step", "torque_pulse"):
            rows[on, 3:6] += ev.value
        elif ev.kind == "mass_step":
            rows[on, 6] *= ev.value[0]
        elif ev.kind == "motor_efficiency":
            rows[on, 6 + int(ev.value[0])] = ev.value[1]
    return rows
