"""In-process closed-loop simulation: nonlinear eq. 5 truth, RK4 at 1 kHz, the
sampled-data controller at 250 Hz, scripted events, and a PX4-like rate loop for the rate plant."""

from quad_offboard.sim.closed_loop import (
    MAX_POSITION_M,
    MAX_TILT_DEG,
    SimConfig,
    actuate,
    controller_state,
    divergence,
    simulate,
    true_params,
)
from quad_offboard.sim.rate_loop import RateLoop, RateLoopGains

__all__ = ["MAX_POSITION_M", "MAX_TILT_DEG", "RateLoop", "RateLoopGains", "SimConfig", "actuate",
           "controller_state", "divergence", "simulate", "true_params"]
