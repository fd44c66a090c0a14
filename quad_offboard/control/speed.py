"""Is this controller fast enough for real time? (the compiled path or a clear reason why not)

Without numba (not installable, or ``QUAD_OFFBOARD_NO_JIT=1``) the readable controller runs: about 1 ms a
step on the development machine, several times more on a companion computer, against a 4 ms period at
250 Hz, and a held torque during a stall is what throws the vehicle. ``simulate`` only warns (time is
simulated); real-time ``fly`` refuses a controller whose measured step takes too much of its period unless
the user forces it.
"""

from __future__ import annotations

import time

import numpy as np

from quad_offboard.control.base import Controller
from quad_offboard.jit import JIT_AVAILABLE, jit_disabled_reason
from quad_offboard.trajectories.base import ReferenceSample

#: share of the period a controller step may take at p99 in real time
MAX_SHARE_OF_PERIOD = 0.25


def compiled(controller: Controller) -> bool:
    """True when *controller* runs the compiled step (or is not an MRAC controller)."""
    from quad_offboard.control.fast import FastMRACController
    from quad_offboard.control.mrac import MRACController

    if isinstance(controller, FastMRACController):
        return JIT_AVAILABLE
    return not isinstance(controller, MRACController)


def plain_path_warning() -> str | None:
    """The warning ``simulate`` prints when the compiled path is off (None when it is on)."""
    if JIT_AVAILABLE:
        return None
    return (f"compiled path unavailable ({jit_disabled_reason()}); running the readable controller and truth "
            "(about 100x slower; install numba: pip install numba)")


def step_cost_us(controller: Controller, x: np.ndarray, steps: int = 200) -> tuple[float, float]:
    """(median, p99) of *controller*.step in microseconds on the hover state *x* (the controller is reset
    before and after, so it can be used afterwards)."""
    derivs = np.zeros((controller.plant.m, 5))
    derivs[:, 0] = controller.plant.C @ x
    ref = ReferenceSample(0.0, derivs)
    controller.reset(0.0, x)
    times = []
    for k in range(steps):
        t0 = time.perf_counter()
        controller.step(k * controller.period_s, x, ref)
        times.append((time.perf_counter() - t0) * 1e6)
    controller.reset(0.0, x)
    return float(np.median(times)), float(np.percentile(times, 99))


def realtime_refusal(controller: Controller, allow_slow: bool = False) -> str | None:
    """Why *controller* must not fly in real time (None when it may): a step p99 above
    MAX_SHARE_OF_PERIOD of the period, measured here, unless *allow_slow*."""
    x = np.array(controller.plant.x_hat, dtype=float)
    med, p99 = step_cost_us(controller, x)
    budget = MAX_SHARE_OF_PERIOD * controller.period_s * 1e6
    if p99 <= budget or allow_slow:
        return None
    why = "" if compiled(controller) else f" (the compiled path is off: {jit_disabled_reason()})"
    return (f"the controller step takes {med:.0f} us median, {p99:.0f} us p99 on this machine, more than "
            f"{MAX_SHARE_OF_PERIOD:.0%} of the {controller.period_s * 1e3:.1f} ms period{why}; install numba "
            "(pip install numba), lower --rate, fly --lockstep, or pass --allow-slow to fly anyway")
