"""One PX4-like control library for the whole project: the baseline ``pid`` preset
(:mod:`quad_offboard.control.pid`), the in-process autopilot behind ``simulate --plant rates``
(:mod:`quad_offboard.sim.rate_loop`) and the SITL's flight stack (:mod:`sitl.flight_control`) all fly
these laws, so the two rate paths test an offboard controller against the same autopilot.

* :mod:`~quad_offboard.control.px4.rate_control`: PX4's ``RateControl`` (P, I, D on the rate error plus
  feed-forward, normalised torque) -- the one rate law, and why it was chosen;
* :mod:`~quad_offboard.control.px4.attitude`: PX4's ``AttitudeControl`` and quaternion helpers;
* :mod:`~quad_offboard.control.px4.mixer`: eq. 4 mixing with desaturation and saturation flags.

Kernels are compiled with numba through :mod:`quad_offboard.jit` (plain Python when it is off).
"""

from quad_offboard.control.px4.attitude import (
    attitude_control,
    attitude_error,
    bodyz_to_attitude,
    euler_to_quat,
    yaw_rate_feedforward,
)
from quad_offboard.control.px4.mixer import gyro_net_rotor_speed, mix_kernel, net_rotor_speed_w2
from quad_offboard.control.px4.rate_control import (
    RateControlGains,
    RateController,
    body_rates_kernel,
    drift_compensation,
    normalised_gain,
    rate_control_kernel,
    rate_torque_kernel,
)

__all__ = ["RateControlGains", "RateController", "attitude_control", "attitude_error", "body_rates_kernel",
           "bodyz_to_attitude", "drift_compensation", "euler_to_quat", "gyro_net_rotor_speed", "mix_kernel",
           "net_rotor_speed_w2",
           "normalised_gain", "rate_control_kernel", "rate_torque_kernel", "yaw_rate_feedforward"]
