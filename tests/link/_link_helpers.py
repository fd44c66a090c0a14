"""Helpers of the link tests: a link peer process (sitl/link_peer.py) as a context manager, a free TCP port."""

from __future__ import annotations

import asyncio
import contextlib
import socket

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import (
    AutopilotSession,
)
from sitl.link_peer import start_peer


def run(coro, timeout: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


@contextlib.asynccontextmanager
async def peer(connect: str, *args: str, duration: float = 3.0, pass_fds: tuple = ()):
    proc, port = await start_peer(connect, *args, duration=duration, pass_fds=pass_fds)
    try:
        yield proc, port
    finally:
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()


async def shutdown_peer(session: AutopilotSession) -> None:
    """Ask the peer to exit now (it ACKs MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN with param1 = 2 and stops)."""
    assert await session.command_long(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2) == 0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(enc: mavlink.MAVLink, msg) -> bytes:
    frame = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    return frame
