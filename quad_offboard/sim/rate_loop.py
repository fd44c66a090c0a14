"""The in-process autopilot's body-rate loop behind ``simulate --plant rates``.

Behind an autopilot the offboard controller commands [F_z, p, q, r]; the autopilot's rate controller
turns the body-rate error into torques and its mixer makes them achievable. This is that loop, and it
is the SITL's (:mod:`sitl.flight_control`): the same law
(:class:`quad_offboard.control.px4.rate_control.RateController`: PX4's ``RateControl`` in normalised
torque, mapped to N m by the estimated vehicle's torque maxima, plus eq. 5's drift compensation), the
same default gains, the same mixer with desaturation and saturation flags, and the same rate. The SITL
runs its rate loop once per control period (``control_period_s`` / ``lockstep.period_s``, 4 ms by
default) and holds the output over the physics sub-steps; :class:`RateLoop` does the same at
``RateLoopGains.rate_hz`` (default 250 Hz), so ``simulate --plant rates`` and ``fly --output rates``
against the SITL fly one autopilot (tests/control/test_px4lib.py checks it call for call).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quad_offboard.control.px4.mixer import gyro_net_rotor_speed, mix_kernel
from quad_offboard.control.px4.rate_control import RateControlGains, RateController, body_rates_kernel
from quad_offboard.vehicle.dynamics import motor_mixer_matrix
from quad_offboard.vehicle.params import VehicleParams


@dataclass(frozen=True)
class RateLoopGains(RateControlGains):
    """:class:`RateControlGains` (PX4 units, normalised torque) plus the rate the loop runs at.

    ``rate_hz``: the autopilot's rate-loop rate; between updates the torque is held (zero-order hold),
    as the SITL holds its output over a control period. ``None``: update on every call.
    """

    rate_hz: float | None = 250.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive (or None), got {self.rate_hz}")


@dataclass
class RateLoop:
    """PX4-like rate loop + mixer stepped from the physics loop;
    ``torques(x_p, pqr_cmd, dt, f_z)`` -> [M_x, M_y, M_z] N m (achievable with thrust *f_z*)."""

    params: VehicleParams
    gains: RateControlGains = field(default_factory=RateLoopGains)

    def __post_init__(self) -> None:
        self.controller = RateController(self.params, self.gains)
        rate_hz = getattr(self.gains, "rate_hz", None)
        self._period = None if rate_hz is None else 1.0 / float(rate_hz)
        self._mixer = motor_mixer_matrix(self.params)
        self._mixer_inv = np.linalg.inv(self._mixer)
        self._w2_lo, self._w2_hi = self.params.rotor_speed_min**2, self.params.rotor_speed_max**2
        self._rate = np.zeros(3)
        self._u = np.zeros(4)
        self._w2 = np.zeros(4)
        self._wrench = np.zeros(4)
        self._limited = np.zeros(3)
        self._out = np.zeros(3)
        self.omega_r = 0.0
        self._since = math.inf

    def reset(self) -> None:
        """Clear the integrator, the derivative memory and the mixer state; the next call updates."""
        self.controller.reset()
        self._out[:] = 0.0
        self.omega_r = 0.0
        self._since = math.inf

    def body_rates(self, x_p: np.ndarray) -> np.ndarray:
        """Measured [p, q, r] from the 12-state x_p (the vehicle's gyro)."""
        out = np.empty(3)
        body_rates_kernel(np.asarray(x_p, dtype=np.float64), out)
        return out

    def _update(self, x_p: np.ndarray, pqr_cmd: np.ndarray, dt: float, f_z: float | None) -> None:
        body_rates_kernel(x_p, self._rate)
        m = self.controller.update(x_p[3], x_p[4], self._rate, np.asarray(pqr_cmd, dtype=np.float64), dt,
                                   False, self.omega_r)
        if f_z is None:  # no thrust known: torques as asked, no gyroscopic term next time
            self._out[:] = m
            return
        self._u[0] = f_z
        self._u[1:4] = m
        mix_kernel(self._u, self._mixer, self._mixer_inv, self._w2_lo, self._w2_hi, self._w2, self._wrench,
                   self._limited)
        self.omega_r = gyro_net_rotor_speed(self.omega_r, self._w2, self._limited, dt,
                                            self.controller.gains.rotor_lag_s)
        self.controller.mixer_limited(self._limited)
        self._out[:] = self._wrench[1:4]

    def torques(self, x_p: np.ndarray, pqr_cmd: np.ndarray, dt: float, f_z: float | None = None) -> np.ndarray:
        """Torques (N m) to apply for the next *dt* seconds, from the 12-state *x_p*, the commanded body
        rates *pqr_cmd* (rad/s) and the commanded thrust *f_z* (N, for the mixer and the net rotor
        speed). Updates when a rate-loop period has passed, else holds the last output."""
        x_p = np.asarray(x_p, dtype=np.float64)
        period = self._period
        if period is None or period <= dt:
            self._update(x_p, pqr_cmd, dt, f_z)
        elif self._since >= period - 1e-9:
            self._update(x_p, pqr_cmd, period, f_z)
            self._since = 0.0
        if period is not None:
            self._since += dt
        return self._out.copy()
