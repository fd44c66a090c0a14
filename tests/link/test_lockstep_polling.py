"""Lockstep waiting: both sides poll their sockets for a bounded time before sleeping
(sitl.runner._spin_select, quad_offboard.service.timing.PollingSelector); the budgets are checked
configuration on both sides."""

from __future__ import annotations

import asyncio
import select
import selectors
import socket
import threading
import time

import pytest

from quad_offboard.config import ConfigError
from quad_offboard.link.polling import DEFAULT_SPIN_S, SpinWait, default_spin_s
from quad_offboard.service.config import FlyConfig
from quad_offboard.service.timing import PollingSelector, lockstep_event_loop
from sitl.config import LockstepConfig


@pytest.fixture
def pair():
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    b.setblocking(False)
    yield a, b
    a.close()
    b.close()


def _send_later(sock: socket.socket, to, delay_s: float) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay_s), sock.sendto(b"x", to)))
    t.start()
    return t


@pytest.mark.parametrize("spin_s", [0.0, 0.05])
def test_spin_wait_returns_the_socket_that_became_readable(pair, spin_s):
    a, b = pair
    t = _send_later(a, b.getsockname(), 0.01)
    ready = SpinWait(spin_s).wait(lambda: select.select([b], [], [], 0)[0],
                                  lambda t: select.select([b], [], [], t)[0], 2.0)
    t.join()
    assert ready == [b]
    assert b.recv(10) == b"x"


def test_spin_wait_sleeps_after_its_budget_and_honours_the_timeout(pair):
    _, b = pair
    sw = SpinWait(0.001)
    t0 = time.monotonic()
    assert sw.wait(lambda: select.select([b], [], [], 0)[0], lambda t: select.select([b], [], [], t)[0], 0.02) == []
    assert time.monotonic() - t0 >= 0.02  # nothing came: polled 1 ms, slept the rest, empty


def test_polling_selector_wakes_for_data_arriving_while_polling_and_after(pair):
    a, b = pair
    sel = PollingSelector(0.05)
    sel.register(b, selectors.EVENT_READ)
    try:
        t = _send_later(a, b.getsockname(), 0.005)  # inside the polling budget
        assert [k.fileobj for k, _ in sel.select(2.0)] == [b]
        t.join()
        b.recv(10)
        t = _send_later(a, b.getsockname(), 0.1)  # after it: the sleeping select takes it
        assert [k.fileobj for k, _ in sel.select(2.0)] == [b]
        t.join()
        b.recv(10)
        assert sel.select(0.01) == []  # timeout shorter than the budget: nothing, no hang
        assert sel.select(0) == []
    finally:
        sel.close()


def test_a_lockstep_event_loop_runs_coroutines_and_timers():
    loop = lockstep_event_loop(0.002)
    try:
        assert isinstance(loop._selector, PollingSelector)  # noqa: SLF001 - the selector is the point

        async def main() -> float:
            t0 = loop.time()
            await asyncio.sleep(0.02)
            return loop.time() - t0

        assert loop.run_until_complete(main()) >= 0.02
    finally:
        loop.close()


def test_the_polling_budgets_are_checked_configuration():
    assert default_spin_s(0.0) == 0.0 and default_spin_s(0.001) == 0.001
    assert default_spin_s(None) in (0.0, DEFAULT_SPIN_S)
    assert LockstepConfig(spin_s=0.0).spin_budget_s == 0.0
    assert LockstepConfig().spin_budget_s in (0.0, DEFAULT_SPIN_S)
    with pytest.raises(ConfigError, match="lockstep.spin_s"):
        LockstepConfig(spin_s=-1.0)
    with pytest.raises(ConfigError, match="lockstep_spin_s"):
        FlyConfig(lockstep_spin_s=5.0)


def test_polling_backs_off_while_another_task_wants_the_cpu():
    """A yield that returns late (the CPU went elsewhere) stops the polling and leaves it off."""
    sw = SpinWait(0.05)
    calls = []

    def poll():
        calls.append(time.monotonic())
        if len(calls) == 2:
            time.sleep(0.001)  # as if the yield before this poll had run another task for 1 ms
        return []

    assert sw.wait(poll, lambda t: ["slept"], 1.0) == ["slept"]
    assert sw.contended == 1 and sw.backoff > 0 and len(calls) <= 3
    calls.clear()
    assert sw.wait(poll, lambda t: ["slept"], 1.0) == ["slept"] and calls == []  # backing off: no poll
