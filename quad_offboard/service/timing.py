"""Drift-free fixed-rate scheduling on the asyncio loop clock, and the loop-timing statistics.

Deadlines are absolute: tick k is due at ``t0 + k * period`` on ``loop.time()``, so a late wake-up
never shifts later ticks (no accumulated drift). A late tick still runs (at once), so the controller's
discrete-time filters see every period; only a loop stalled by more than ``max_lag_s`` (default 0.1 s)
skips the ticks it missed, counts them as overruns and rejoins the grid.

Timer strategy (chosen by measurement, docs/fly.md "Real-time loop"): asyncio's default epoll selector
rounds every timeout *up* to a whole millisecond, so a plain ``asyncio.sleep`` wakes 0.5-1 ms late on
average and a period of 4 ms is quantised. :func:`precise_event_loop` builds the loop on
``select.select``, whose timeout has microsecond resolution (and the app has only a few sockets, so
select's O(n) is nothing); :meth:`FixedRateClock.tick` sleeps on the selector until ``spin_s`` before
the deadline and then yields with ``asyncio.sleep(0)`` (each yield polls the sockets, so telemetry that
arrives meanwhile is still handled) until the deadline. Measured at 250 Hz on the 2-core development
machine: select + 0.3 ms spin p50 0.003 ms / p99 0.02-1.0 ms at about 6 % of a core, against epoll +
``asyncio.sleep`` p50 0.66 ms / p99 1.2-4.8 ms (and epoll + 1 ms spin: p99 similar, 22 % of a core).

Lockstep has no deadlines: each tick waits for the SITL's answer, a few hundred microseconds away. A
process asleep in ``select`` is woken 50-150 us after its datagram arrives on this kind of machine (a
virtual CPU that halted when idle), twice per tick. :func:`lockstep_event_loop` builds the loop on
:class:`PollingSelector`, which polls the sockets for up to ``spin_s`` before it sleeps (the SITL's
``lockstep.spin_s`` is the same on its side; docs/lockstep.md "Waiting").
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import os
import selectors
import sys
from array import array
from dataclasses import dataclass, field

import numpy as np

from quad_offboard.link.polling import SpinWait

#: Spin margin before a deadline on a loop whose selector has microsecond timeouts (select.select).
SPIN_S_PRECISE = 0.0003
#: ... and on one that rounds timeouts up to whole milliseconds (epoll, poll): more than 1 ms.
SPIN_S_COARSE = 0.0012


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """A selector event loop on ``select.select`` (microsecond timeouts, see the module docstring)."""
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


class PollingSelector(selectors.SelectSelector):
    """``select.select`` that polls for up to *spin_s* before it sleeps (:class:`~quad_offboard.link.
    polling.SpinWait`: yielding between polls, and not polling while another task wants the CPU)."""

    def __init__(self, spin_s: float) -> None:
        super().__init__()
        self.spin = SpinWait(spin_s)
        self._poll = lambda: super(PollingSelector, self).select(0)
        self._sleep = super().select

    def select(self, timeout: float | None = None) -> list:
        return self.spin.wait(self._poll, self._sleep, timeout)


def lockstep_event_loop(spin_s: float) -> asyncio.AbstractEventLoop:
    """The event loop of a lockstep flight: :class:`PollingSelector` with *spin_s*."""
    return asyncio.SelectorEventLoop(PollingSelector(spin_s))


def default_spin_s(loop: asyncio.AbstractEventLoop) -> float:
    """The spin margin that fits the timeout resolution of *loop*'s selector."""
    return SPIN_S_PRECISE if isinstance(getattr(loop, "_selector", None), selectors.SelectSelector) \
        else SPIN_S_COARSE


@dataclass
class TimingStats:
    """Loop jitter (wake-up lateness against the deadline), telemetry-to-setpoint latency and the
    compute time per tick (wake-up to setpoint sent), in s.

    Kept in ``array('d')`` rather than lists: an append stores the C double and keeps no float object,
    so a long flight adds nothing for the garbage collector to walk."""

    jitter_s: array = field(default_factory=lambda: array("d"))
    latency_s: array = field(default_factory=lambda: array("d"))
    compute_s: array = field(default_factory=lambda: array("d"))
    overruns: int = 0

    @staticmethod
    def _pct(values, q: float) -> float:
        return float(np.percentile(np.asarray(values), q)) if len(values) else math.nan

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
                 loop: asyncio.AbstractEventLoop | None = None, max_lag_s: float = 0.1,
                 spin_s: float | None = None) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.period_s = float(period_s)
        self.max_lag_s = max(float(max_lag_s), self.period_s)
        self.stats = stats if stats is not None else TimingStats()
        self._loop = loop or asyncio.get_running_loop()
        #: the last stretch before a deadline is spent yielding, not sleeping (module docstring)
        self.spin_s = min(default_spin_s(self._loop) if spin_s is None else max(0.0, float(spin_s)),
                          0.5 * self.period_s)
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
        loop = self._loop
        self.k += 1
        now = loop.time()
        if now - self.deadline(self.k) > self.max_lag_s:
            behind = int((now - self.deadline(self.k)) // self.period_s)
            if self.record_jitter:
                self.stats.overruns += behind
            self.k += behind
        due = self.deadline(self.k)
        if due - now > self.spin_s:
            await asyncio.sleep(due - now - self.spin_s)
        while loop.time() < due:
            await asyncio.sleep(0)  # one selector poll with timeout 0: sockets are served while spinning
        self.lateness_s = max(0.0, loop.time() - due)
        if self.record_jitter:
            self.stats.jitter_s.append(self.lateness_s)
        return self.k


class GcGuard:
    """Keeps the garbage collector's pauses out of the real-time loop.

    A full collection walks every tracked object: after start-up (numpy, scipy, numba, pymavlink's
    dialect, the controller) that is hundreds of thousands and several milliseconds, a whole period.
    :meth:`start` collects once and ``gc.freeze()``s the survivors into the permanent generation, and
    :meth:`tick` freezes again every ``refreeze_ticks`` ticks, so what the flight keeps (the recorder's
    rows) never piles up in generation 2: the collections that still run (generation 0 every
    ``gen0_threshold`` allocations) only ever see the last second's young objects, tens of microseconds.
    :meth:`stop` unfreezes, so whatever is garbage among the frozen objects is collected after the
    flight. Cyclic garbage made during the flight lives until then: the loop makes almost none.

    It also shortens the interpreter's GIL switch interval (5 ms by default) to ``switch_interval_s``
    for the flight: the dashboard renders its frames in a worker thread, and a loop thread that wakes
    while the renderer holds the GIL used to wait up to 5 ms for it (jitter p99 above 2 ms with the
    dashboard); with no other thread running the setting costs nothing."""

    def __init__(self, refreeze_ticks: int = 250, gen0_threshold: int = 2000,
                 switch_interval_s: float = 0.0005) -> None:
        self.refreeze_ticks = max(1, int(refreeze_ticks))
        self.gen0_threshold = int(gen0_threshold)
        self.switch_interval_s = float(switch_interval_s)
        self.active = False
        self._n = 0
        self._saved: tuple[int, int, int] | None = None
        self._saved_switch: float | None = None

    def start(self) -> None:
        if self.active:
            return
        gc.collect()
        gc.freeze()
        self._saved = gc.get_threshold()
        gc.set_threshold(self.gen0_threshold, self._saved[1], self._saved[2])
        self._saved_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.switch_interval_s)
        self.active = True

    def tick(self) -> None:
        if self.active:
            self._n += 1
            if self._n >= self.refreeze_ticks:
                self._n = 0
                gc.freeze()  # O(1): the young generations are spliced onto the permanent one

    def stop(self) -> None:
        if not self.active:
            return
        self.active = False
        gc.unfreeze()
        if self._saved is not None:
            gc.set_threshold(*self._saved)
        if self._saved_switch is not None:
            sys.setswitchinterval(self._saved_switch)


class RealtimePriority:
    """SCHED_FIFO for this process while the flight runs (``rt_priority``); the previous policy is
    restored by :meth:`release`. A refusal (no permission, no such policy) is reported, not raised: the
    loop then runs with ordinary scheduling."""

    def __init__(self, priority: int) -> None:
        self.priority = int(priority)
        self._saved: tuple[int, int] | None = None

    def acquire(self) -> str | None:
        """Switch to SCHED_FIFO; returns why not (None: done, or not asked for)."""
        if self.priority <= 0 or self._saved is not None:
            return None
        if not hasattr(os, "sched_setscheduler"):
            return "SCHED_FIFO is not available on this platform"
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except (OSError, ValueError) as exc:
            return f"SCHED_FIFO priority {self.priority} refused ({exc}); needs root or CAP_SYS_NICE"
        self._saved = saved
        return None

    def release(self) -> None:
        if self._saved is None:
            return
        policy, prio = self._saved
        self._saved = None
        with contextlib.suppress(OSError, ValueError):
            os.sched_setscheduler(0, policy, os.sched_param(prio))


class PhaseLock:
    """Puts the real-time loop's deadlines just after the telemetry arrives.

    The autopilot streams the state at its own tick and the loop wakes on its own grid: with the two
    phases unrelated, a sample waits a uniformly distributed 0..T before it is used (p50 about 2 ms at
    250 Hz). The arrival phase of each new telemetry tick against the clock's grid is kept (a ring of
    ``window`` values, no allocation); every ``window`` arrivals the grid is moved so the deadline falls
    ``margin_s`` after their median. Before the controller runs it jumps there at once; while it runs it
    moves at most ``max_step_s`` per adjustment, so the controller's period is never visibly disturbed
    (and a slowly drifting autopilot clock is followed)."""

    def __init__(self, period_s: float, margin_s: float = 0.0005, window: int = 125,
                 max_step_s: float = 5e-5) -> None:
        self.period_s = float(period_s)
        self.margin_s = min(float(margin_s), 0.5 * self.period_s)
        self.max_step_s = float(max_step_s)
        self._phases = array("d", bytes(8 * max(8, int(window))))
        self._n = 0
        self._last_arrival = -math.inf
        self.shifts = 0

    def observe(self, arrival: float, clock: FixedRateClock, free: bool) -> None:
        """*arrival*: loop time at which the newest telemetry tick arrived; *free*: the loop is not
        controlling yet (the grid may jump)."""
        if arrival <= self._last_arrival:
            return  # not a new tick
        self._last_arrival = arrival
        p = self.period_s
        # lag of the deadline after this arrival, wrapped to (-T/2, T/2]: positive = deadline after arrival
        lag = (clock.deadline(clock.k) - arrival) % p
        if lag > 0.5 * p:
            lag -= p
        self._phases[self._n] = lag
        self._n += 1
        if self._n < len(self._phases):
            return
        self._n = 0
        median = sorted(self._phases)[len(self._phases) // 2]
        move = self.margin_s - median  # > 0: deadlines move later
        if abs(move) < 0.1 * self.margin_s:
            return
        if not free:
            move = max(-self.max_step_s, min(self.max_step_s, move))
        clock.t0 += move
        self.shifts += 1
