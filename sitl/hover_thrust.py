"""PX4's hover-thrust estimator (``mc_hover_thrust_estimator``), which refines MPC_THR_HOVER in flight."""

from __future__ import annotations

from sitl.flight_control_gains import FlightControlGains


class HoverThrustEstimator:
    """PX4's ``mc_hover_thrust_estimator``: a one-state Kalman filter of the hover thrust h from the
    vertical acceleration and the collective thrust, with the model a_up = g (T_up / h - 1)
    (T_up: normalised thrust along the vertical; the controller computes it from the measured rotor
    speeds, as with ESC telemetry, so the motor lag does not bias the estimate). The state is a
    random walk (``hte_noise``); innovations beyond ``hte_acc_gate`` standard deviations are rejected."""

    def __init__(self, hover_thrust: float, gains: FlightControlGains, g: float) -> None:
        self.gains = gains
        self.g = g
        self.reset(hover_thrust)

    #: this many rejected samples in a row mean the estimate is wrong: learn again from it
    RELEARN_AFTER = 50

    def reset(self, hover_thrust: float) -> None:
        self.hover_thrust = float(hover_thrust)
        self.variance = self.gains.hte_err_init**2
        self.rejected = 0
        self._rejected_in_a_row = 0

    def update(self, dt: float, thrust_up: float, acc_up: float) -> float:
        """Fuse one sample (normalised vertical thrust, vertical acceleration m/s^2, up positive)."""
        g, h = self.g, self.hover_thrust
        self.variance += self.gains.hte_noise**2 * dt
        H = -g * thrust_up / (h * h)
        innov = acc_up - g * (thrust_up / h - 1.0)
        S = H * H * self.variance + self.gains.hte_acc_noise**2
        if innov * innov > self.gains.hte_acc_gate**2 * S:
            self.rejected += 1
            self._rejected_in_a_row += 1
            if self._rejected_in_a_row >= self.RELEARN_AFTER:  # (PX4 inflates the variance likewise)
                self.variance = self.gains.hte_err_init**2
                self._rejected_in_a_row = 0
            return h
        self._rejected_in_a_row = 0
        K = self.variance * H / S
        self.hover_thrust = min(max(h + K * innov, 0.05), 0.95)
        self.variance = max((1.0 - K * H) * self.variance, 1e-12)
        return self.hover_thrust

