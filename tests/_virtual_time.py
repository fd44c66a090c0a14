"""An asyncio event loop on simulated time, for tests of code that reads ``loop.time()`` and sleeps:
time stands still while callbacks run and jumps to the next timer when nothing is ready, so a test
asserts on exact deadlines instead of wall-clock windows a loaded machine breaks. No I/O is polled."""

from __future__ import annotations

import asyncio
import selectors


class _NoIoSelector(selectors.DefaultSelector):
    def __init__(self, loop: VirtualTimeLoop) -> None:
        super().__init__()
        self._virtual = loop

    def select(self, timeout: float | None = None):
        self._virtual._jump()
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """``time()`` is simulated seconds from 0; :meth:`stall` stands for a loop blocked for *dt* s."""

    def __init__(self) -> None:
        self._now = 0.0
        super().__init__(_NoIoSelector(self))

    def time(self) -> float:
        return self._now

    def stall(self, dt: float) -> None:
        """The loop was busy for *dt* s (a blocking call): time moves on without running anything."""
        self._now += dt

    def _jump(self) -> None:
        if not self._ready and self._scheduled:
            self._now = max(self._now, min(h.when() for h in self._scheduled if not h.cancelled()))


def run_virtual(coro):
    """Run *coro* to completion on a fresh :class:`VirtualTimeLoop`."""
    loop = VirtualTimeLoop()
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()
