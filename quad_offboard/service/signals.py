"""SIGINT / SIGTERM / SIGHUP during a flight: land, confirmed, then exit 130 / 143 / 129 (never silent
in offboard). SIGHUP is what a closed terminal or a dropped SSH session sends: the vehicle is handed
back the same way."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Callable
from typing import Protocol

from quad_offboard.service.supervisor import Trigger


class Stoppable(Protocol):
    """What the handlers need of a flight: whether it is stopping already, and how to stop it."""

    stop_reason: Trigger | None

    def request_stop(self, trig: Trigger, code: int) -> None: ...


def install_signal_handlers(flight: Stoppable) -> Callable[[], None]:
    """Route SIGINT / SIGTERM / SIGHUP to ``flight.request_stop`` (land, exit 128 + signal number) on
    the running event loop; returns the function that puts the previous handlers back."""
    loop = asyncio.get_running_loop()

    def handler(signum: int) -> None:
        name = signal.Signals(signum).name
        if flight.stop_reason is not None:
            return
        flight.request_stop(Trigger("signal", f"{name} received", "land"), 128 + int(signum))

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            previous = signal.getsignal(sig)
            loop.add_signal_handler(sig, handler, sig)
            installed.append((sig, previous))

    def remove() -> None:
        for sig, previous in installed:
            loop.remove_signal_handler(sig)
            with contextlib.suppress(TypeError, ValueError):
                signal.signal(sig, previous)
    return remove
