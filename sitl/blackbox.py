"""The SITL's flight recorder: a ring of coarse samples of the last seconds of flight, written to the log
when the vehicle crashes, so that a crash seen by a client (STATUSTEXT "Crash detected") can be
explained from the SITL's own log: which mode, which setpoint, how the attitude and thrust went.

A sample is taken every ``every`` control periods (0.1 s of simulated time at 250 Hz) and costs a few
microseconds; the ring keeps ``seconds`` of them."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Sample:
    """One flight-recorder line: simulated time (s), mode, setpoint kind, NED position (m), NED velocity
    (m/s), roll/pitch/yaw (deg), commanded F_z (N) and whether offboard setpoints are fresh."""

    t: float
    mode: str
    setpoint: str
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    euler_deg: tuple[float, float, float]
    thrust_n: float
    offboard_age_s: float

    def line(self) -> str:
        p, v, e = self.position, self.velocity, self.euler_deg
        age = "-" if not math.isfinite(self.offboard_age_s) else f"{self.offboard_age_s:.2f}"
        return (f"t={self.t:7.2f} {self.mode:<10} {self.setpoint:<22} "
                f"ned=({p[0]:6.2f},{p[1]:6.2f},{p[2]:6.2f}) v=({v[0]:5.2f},{v[1]:5.2f},{v[2]:5.2f}) "
                f"rpy=({e[0]:6.1f},{e[1]:6.1f},{e[2]:6.1f}) Fz={self.thrust_n:5.2f} sp_age={age}")


class BlackBox:
    """Ring buffer of :class:`Sample`; :meth:`dump` returns the lines oldest first."""

    def __init__(self, period_s: float, seconds: float = 4.0, sample_every_s: float = 0.1) -> None:
        self.every = max(1, round(sample_every_s / period_s))
        self.samples: deque[Sample] = deque(maxlen=max(1, round(seconds / sample_every_s)))
        self._n = 0

    def due(self) -> bool:
        """True on the ticks a sample is taken (count the tick either way)."""
        self._n += 1
        return self._n % self.every == 0

    def record(self, sample: Sample) -> None:
        self.samples.append(sample)

    def dump(self) -> list[str]:
        return [s.line() for s in self.samples]
