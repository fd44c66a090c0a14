"""The autopilot's estimator resets its frame: re-base, do not chase the jump.

When the EKF resets (quad_offboard/vehicle/frames.py) the reported position and heading jump while the
vehicle does not move. Fed to the controller as it comes, the jump is a tracking error of its whole size:
the vehicle is flown the jump's distance away and the adaptive law learns from an error no plant made.
:class:`EstimatorFrame` keeps the composed frame shift since the controller took over and hands the
controller the state in the frame it started in, so the reference, the reference models, the filters of
eq. 35-40 and the adaptive parameters all stay continuous: re-basing them by the jump and re-basing the
state back are the same operation, and the second touches one vector. The commands (thrust, torques,
body rates) are body-frame quantities: no frame shift changes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.vehicle.frames import FrameShift, ResetLimits, detect_reset


@dataclass(frozen=True)
class ResetEvent:
    """One reset seen: the vehicle time it was seen at, the jump, and whether the autopilot counted it."""

    time_s: float
    jump: FrameShift
    counted: bool

    def describe(self) -> str:
        d = self.jump.offset_m
        how = "ODOMETRY reset_counter" if self.counted else "a jump the reported velocity does not explain"
        return (f"estimator reset at vehicle t={self.time_s:.3f} s ({how}): the reported frame moved by "
                f"[{d[0]:+.3f}, {d[1]:+.3f}, {d[2]:+.3f}] m and turned {math.degrees(self.jump.yaw_rad):+.2f} "
                "deg; the controller's state is re-based (reference, filters and parameters continue)")


class EstimatorFrame:
    """Follows the autopilot's frame resets; :meth:`observe` returns the state in the frame before them."""

    def __init__(self, limits: ResetLimits | None = None) -> None:
        self.limits = limits or ResetLimits()
        self.shift = FrameShift()
        self.events: list[ResetEvent] = []
        self._prev: np.ndarray | None = None
        self._prev_t = -math.inf
        self._prev_counter: int | None = None

    def observe(self, x: np.ndarray, time_s: float, reset_counter: int | None = None
                ) -> tuple[np.ndarray, ResetEvent | None]:
        """*x* (eq. 6, the autopilot's frame) at vehicle time *time_s* -> (x in the controller's frame,
        the reset seen at this sample or None). A sample not newer than the last is only transformed."""
        event = None
        if time_s > self._prev_t:
            if self._prev is not None:
                counting = reset_counter is not None and self._prev_counter is not None
                counted = counting and reset_counter != self._prev_counter
                # an autopilot that counts its resets (PX4's ODOMETRY) is believed: the jump test, a few
                # microseconds of small-array arithmetic per tick, runs only for those that do not
                if counted or not counting:
                    jump = detect_reset(self._prev, self._prev_t, x, time_s, counted, self.limits)
                    if jump is not None:
                        self.shift = self.shift.then(jump)
                        event = ResetEvent(time_s, jump, counted)
                        self.events.append(event)
            # the telemetry's samples are read-only and never reused: keeping the reference is safe
            self._prev, self._prev_t, self._prev_counter = x, time_s, reset_counter
        return (x if self.shift.identity else self.shift.to_flight(x)), event
