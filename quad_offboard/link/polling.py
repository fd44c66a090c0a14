"""Waiting for a lockstep peer: poll for a bounded time, then sleep (docs/lockstep.md "Waiting").

In lockstep the SITL and its client take turns, each waiting a few hundred microseconds while the other
computes. A process asleep in ``select`` is woken 50-150 us after its datagram arrives on a virtual
machine whose idle CPU halted, twice per tick; polling the socket instead answers within microseconds.
Polling is only free while nobody else wants the CPU, so :class:`SpinWait` polls with ``sched_yield``
between polls and watches how long each yield took: a yield that returns late gave the CPU to another
runnable task (another flight, a test worker, the peer itself on a shared CPU), and then polling is
stopped at once and left off for :data:`BACKOFF_WAITS` waits. On a busy machine the wait is the plain
sleeping one; on an idle one, the peer's answer is seen as it lands.

Both sides use it: the SITL's ``select`` loop (:meth:`sitl.runner.Sitl.poll`) and ``fly``'s event loop
(:class:`quad_offboard.service.timing.PollingSelector`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from quad_offboard.config import ConfigError

T = TypeVar("T")

#: Default polling budget per wait with two or more usable CPUs (wall s): several ticks' worth.
DEFAULT_SPIN_S = 0.002
#: A poll-and-yield round longer than this means the CPU went to another task (uncontended: ~5 us; a
#: timer interrupt or a virtual-CPU hiccup stays well under it, a preemption by another task does not).
CONTENDED_S = 2e-4
#: Waits without polling after contention was seen (then polling is tried again).
BACKOFF_WAITS = 50


def check_spin_s(spin_s: float | None, where: str) -> None:
    """A configured polling budget must be None (the default) or within [0, 0.1] s."""
    if spin_s is not None and not 0.0 <= spin_s <= 0.1:
        raise ConfigError(f"{where}: {spin_s:g} s is outside [0, 0.1] (0: never poll)")


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_spin_s(configured: float | None) -> float:
    """*configured*, or :data:`DEFAULT_SPIN_S` when two or more CPUs are usable (one CPU: 0, a poller
    would only take the time its peer needs)."""
    if configured is not None:
        return configured
    return DEFAULT_SPIN_S if usable_cpus() >= 2 else 0.0


@dataclass
class SpinWait:
    """Poll-then-sleep waiting with a contention back-off (module docstring)."""

    spin_s: float
    #: waits left that sleep at once (after contention)
    backoff: int = 0
    #: waits answered while polling / polls given up because the CPU was wanted elsewhere
    answered: int = 0
    contended: int = 0

    def wait(self, poll: Callable[[], T], sleep: Callable[[float | None], T], timeout: float | None) -> T:
        """``poll()`` (a zero-timeout check, falsy when nothing is ready) repeatedly for up to
        :attr:`spin_s`, then ``sleep(rest of timeout)`` (None: no limit)."""
        if self.spin_s <= 0.0 or (timeout is not None and timeout <= 0.0):
            return sleep(timeout)
        if self.backoff > 0:
            self.backoff -= 1
            return sleep(timeout)
        start = time.monotonic()
        budget = self.spin_s if timeout is None else min(self.spin_s, timeout)
        yielded = start
        while True:
            ready = poll()
            if ready:
                self.answered += 1
                return ready
            now = time.monotonic()
            waited = now - start
            if now - yielded > CONTENDED_S:
                self.contended += 1
                self.backoff = BACKOFF_WAITS
            if waited >= budget or self.backoff:
                return sleep(None if timeout is None else max(0.0, timeout - waited))
            yielded = time.monotonic()
            os.sched_yield()
