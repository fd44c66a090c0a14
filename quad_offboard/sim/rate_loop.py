"""The in-process autopilot's body-rate loop behind ``simulate --plant rates``.

Behind an autopilot the offboard controller commands [F_z, p, q, r]; the autopilot's rate controller
turns the body-rate error into torques. This is that loop, and it is the SITL's: the same law
(:mod:`quad_offboard.control.px4.rate_control`, PX4's ``RateControl`` in normalised torque, mapped to
N m by the estimated vehicle's torque maxima), the same default gains, and the same rate. The SITL
runs its rate loop once per control period (``control_period_s`` / ``lockstep.period_s``, 4 ms by
default) and holds the torque over the physics sub-steps; :class:`RateLoop` does the same at
``RateLoopGains.rate_hz`` (default 250 Hz), so ``simulate --plant rates`` and ``fly --output rates``
against the SITL fly one autopilot (tests/test_px4lib.py checks it call for call).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quad_offboard.control.px4.rate_control import STATE_SIZE, RateControlGains, rate_loop_kernel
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
    """PX4 rate loop stepped from the physics loop; ``torques(x_p, pqr_cmd, dt)`` -> [M_x, M_y, M_z] N m."""

    params: VehicleParams
    gains: RateControlGains = field(default_factory=RateLoopGains)

    def __post_init__(self) -> None:
        p = self.params
        self._g = self.gains.as_array()
        self._cut = float(self.gains.d_cutoff_hz)
        self._tmax = np.array([p.roll_torque_max_nm, p.pitch_torque_max_nm, p.yaw_torque_max_nm])
        rate_hz = getattr(self.gains, "rate_hz", None)
        self._period = None if rate_hz is None else 1.0 / float(rate_hz)
        self.state = np.zeros(STATE_SIZE)
        self._work = np.zeros(12)
        self._out = np.zeros(3)
        self._since = math.inf

    def reset(self) -> None:
        """Clear the integrator and the derivative memory; the next call updates."""
        self.state[:] = 0.0
        self._out[:] = 0.0
        self._since = math.inf

    def torques(self, x_p: np.ndarray, pqr_cmd: np.ndarray, dt: float) -> np.ndarray:
        """Torques (N m) to apply for the next *dt* seconds, from the 12-state *x_p* and the commanded body
        rates *pqr_cmd* (rad/s). Updates the law when a rate-loop period has passed, else holds."""
        period = self._period
        if period is None or period <= dt:
            rate_loop_kernel(x_p, np.asarray(pqr_cmd, dtype=np.float64), self._g, self._cut, dt, self._tmax,
                             self.state, self._work, self._out)
        elif self._since >= period - 1e-9:
            rate_loop_kernel(x_p, np.asarray(pqr_cmd, dtype=np.float64), self._g, self._cut, period, self._tmax,
                             self.state, self._work, self._out)
            self._since = 0.0
        if period is not None:
            self._since += dt
        return self._out.copy()
