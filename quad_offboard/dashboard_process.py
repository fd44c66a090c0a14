"""The dashboard drawn by a child process, so that drawing never competes with the control loop.

Laying out and writing a rich frame costs 2-5 ms of pure Python. In the flight's process, even in rich's
own refresh thread, it holds the GIL while the 250 Hz loop wakes up: the loop's jitter p99 became the
frame time's share (1.3-3.6 ms measured). Here the flight's process only takes the snapshot (a pure read
of the flight's state, on the event loop, as before) and writes it, pickled and length-prefixed, into a
pipe through an asyncio write transport (never blocking: if the child falls behind, frames are dropped,
not queued); ``python -m quad_offboard.dashboard_process`` reads the pipe on its stdin and draws the newest
frame with rich's ``Live`` on the terminal it inherited. Keys are still read by the flight's process (the
terminal's stdin is its own). The child ignores SIGINT (Ctrl-C belongs to the flight, which hands the
vehicle back) and ends when the pipe closes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import pickle
import signal
import subprocess
import sys
from collections.abc import Callable

from quad_offboard.dashboard import DashboardSnapshot, KeyReader, render_dashboard

log = logging.getLogger(__name__)

#: frames waiting in the pipe beyond this many bytes are dropped (the child fell behind)
MAX_BACKLOG_BYTES = 256 * 1024


def _frames(data: bytearray) -> list[DashboardSnapshot]:
    """Complete length-prefixed frames at the front of *data* (consumed from it)."""
    out = []
    while len(data) >= 4:
        n = int.from_bytes(data[:4], "little")
        if len(data) < 4 + n:
            break
        out.append(pickle.loads(bytes(data[4:4 + n])))
        del data[:4 + n]
    return out


def child_main(stream=None) -> int:
    """The drawing process: frames from *stream* (default stdin) onto the terminal, until EOF."""
    from rich.console import Console
    from rich.live import Live

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # drawing yields the cores to the flight and the SITL: on two cores it otherwise takes its 2-5 ms a
    # frame from one of them. SCHED_IDLE rather than a nice value: a waking ordinary task preempts an
    # idle-policy one at once, where a nice-10 task may finish its slice first (measured under tmux:
    # loop jitter p99 0.4-4 ms with nice 10)
    idle = getattr(os, "SCHED_IDLE", None)
    try:
        if idle is None:
            raise OSError("no SCHED_IDLE")
        os.sched_setscheduler(0, idle, os.sched_param(0))
    except OSError:
        with contextlib.suppress(OSError):
            os.nice(10)
    fd = (stream or sys.stdin.buffer).fileno()
    console = Console()
    buf = bytearray()
    with Live(console=console, auto_refresh=False) as live:
        while True:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return 0
            buf += chunk
            frames = _frames(buf)
            if frames:  # only the newest is worth drawing
                live.update(render_dashboard(frames[-1]), refresh=True)


class DashboardProcess:
    """``async with DashboardProcess(get_snapshot, refresh_hz=10, on_key=...)``: the interface of
    :class:`quad_offboard.dashboard.Dashboard`, drawn by a child process."""

    def __init__(self, get_snapshot: Callable[[], DashboardSnapshot], refresh_hz: float = 10.0,
                 on_key: Callable[[str], object] | None = None) -> None:
        if refresh_hz < 10.0:
            raise ValueError(f"refresh_hz must be at least 10 (got {refresh_hz:g})")
        self.get_snapshot = get_snapshot
        self.refresh_hz = refresh_hz
        self.keys = KeyReader(on_key) if on_key is not None else None
        self.frames = 0
        self.dropped = 0
        self._proc: subprocess.Popen | None = None
        self._transport: asyncio.WriteTransport | None = None
        self._task: asyncio.Task | None = None

    def _send(self) -> None:
        assert self._transport is not None
        if self._transport.is_closing():
            return
        try:
            snap = self.get_snapshot()
        except Exception:  # a bad snapshot must not kill the flight
            log.exception("dashboard snapshot failed")
            return
        if self._transport.get_write_buffer_size() > MAX_BACKLOG_BYTES:
            self.dropped += 1
            return
        data = pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL)
        self._transport.write(len(data).to_bytes(4, "little") + data)
        self.frames += 1

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.refresh_hz
        next_t = loop.time()
        while True:
            self._send()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def __aenter__(self) -> DashboardProcess:
        loop = asyncio.get_running_loop()
        read_fd, write_fd = os.pipe()
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "quad_offboard.dashboard_process"],
                                          stdin=read_fd, close_fds=True)
        finally:
            os.close(read_fd)
        pipe = os.fdopen(write_fd, "wb", buffering=0)
        self._transport, _ = await loop.connect_write_pipe(asyncio.Protocol, pipe)
        if self.keys is not None:
            self.keys.start()
        self._task = loop.create_task(self._run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.keys is not None:
            self.keys.stop()
        if self._transport is not None:
            self._send()  # the last state on screen
            self._transport.close()
        if self._proc is not None:
            for _ in range(100):  # the child draws the last frame and ends on EOF
                if self._proc.poll() is not None:
                    break
                await asyncio.sleep(0.02)
            if self._proc.poll() is None:
                self._proc.kill()
                self._proc.wait()


if __name__ == "__main__":
    raise SystemExit(child_main())
