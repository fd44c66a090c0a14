"""Drift-free fixed-rate scheduling on the asyncio loop clock, and the loop-timing statistics.

Deadlines are absolute: tick k is due at ``t0 + k * period`` on ``loop.time()``, so a late wake-up
never shifts later ticks (no accumulated drift). A late tick still runs (at once), so the controller's
discrete-time filters see every period; only a loop stalled by more than ``max_lag_s`` (default 0.1 s)
skips the ticks it missed, counts them as overruns and rejoins the grid.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TimingStats:
    """Loop jitter (wake-up lateness against the deadline), telemetry-to-setpoint latency and the
    compute time per tick (wake-up to setpoint sent), in s."""

    jitter_s: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    overruns: int = 0

    @staticmethod
    def _pct(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else math.nan

    def summary_ms(self) -> dict[str, float]:
        """p50/p99/max of jitter and latency in milliseconds, plus the overrun count."""
        return {
            "loop_jitter_p50_ms": 1e3 * self._pct(self.jitter_s, 50),
            "loop_jitter_p99_ms": 1e3 * self._pct(self.jitter_s, 99),
            "loop_jitter_max_ms": 1e3 * (max(self.jitter_s) if self.jitter_s else math.nan),
            "latency_p50_ms": 1e3 * self._pct(self.latency_s, 50),
            "latency_p99_ms": 1e3 * self._pct(self.latency_s, 99),
            "latency_max_ms": 1e3 * (max(self.latency_s) if self.latency_s else math.nan),
            "compute_p50_ms": 1e3 * self._pct(self.compute_s, 50),
            "compute_p99_ms": 1e3 * self._pct(self.compute_s, 99),
            "loop_overruns": float(self.overruns),
        }


class FixedRateClock:
    """Absolute-deadline ticker: ``await clock.tick()`` returns the tick index k."""

    def __init__(self, period_s: float, stats: TimingStats | None = None,
                 loop: asyncio.AbstractEventLoop | None = None, max_lag_s: float = 0.1) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.period_s = float(period_s)
        self.max_lag_s = max(float(max_lag_s), self.period_s)
        self.stats = stats if stats is not None else TimingStats()
        self._loop = loop or asyncio.get_running_loop()
        self.t0 = self._loop.time()
        self.k = -1
        #: wake-up lateness of the last tick, s; appended to ``stats.jitter_s`` (and skipped ticks counted
        #: in ``stats.overruns``) while ``record_jitter`` is set
        self.lateness_s = 0.0
        self.record_jitter = True

    def deadline(self, k: int) -> float:
        """Loop time at which tick *k* is due."""
        return self.t0 + k * self.period_s

    async def tick(self) -> int:
        """Sleep until the next deadline and return its index (late ticks run at once; a stall longer
        than ``max_lag_s`` skips the missed ticks)."""
        self.k += 1
        now = self._loop.time()
        if now - self.deadline(self.k) > self.max_lag_s:
            behind = int((now - self.deadline(self.k)) // self.period_s)
            if self.record_jitter:
                self.stats.overruns += behind
            self.k += behind
        due = self.deadline(self.k)
        if due > now:
            await asyncio.sleep(due - now)
        self.lateness_s = max(0.0, self._loop.time() - due)
        if self.record_jitter:
            self.stats.jitter_s.append(self.lateness_s)
        return self.k
