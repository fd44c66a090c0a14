"""Link layer over real datagrams/streams between real processes (sitl/link_peer.py, pymavlink)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _link_helpers import free_tcp_port, peer, run, shutdown_peer
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import (
    AutopilotSession,
    LinkError,
    LinkUrlError,
    MavlinkConnection,
    parse_url,
)
from sitl.link_peer import finish_peer, start_peer

# the link peer streams on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime


# ------------------------------------------------------------------------------- URLs
@pytest.mark.parametrize(("url", "fragment"), [
    ("udpin://:14540", "give a host, e.g. udpin://127.0.0.1:14540"),
    ("udpout://127.0.0.1", "give host and port"),
    ("udpout://127.0.0.1:abc", "'abc' is not a number"),
    ("udpout://127.0.0.1:70000", "out of range"),
    ("tcp://127.0.0.1:0", "out of range 1..65535"),
    ("udp://127.0.0.1:14540", "did you mean udpin://127.0.0.1:14540"),
    ("serial:///dev/ttyACM0", "give a device and a baud rate"),
    ("serial:///dev/ttyACM0:12345", "unsupported baud rate 12345"),
    ("serial://ttyACM0:57600", "absolute path"),
    ("127.0.0.1:14540", "not a connection URL"),
])
def test_bad_urls_are_explained(url: str, fragment: str) -> None:
    with pytest.raises(LinkUrlError) as err:
        parse_url(url)
    assert fragment in str(err.value)
    assert str(err.value).startswith(url) or "not a connection URL" in str(err.value)


def test_good_urls() -> None:
    u = parse_url("udpin://0.0.0.0:14540")
    assert (u.scheme, u.host, u.port) == ("udpin", "0.0.0.0", 14540)
    u = parse_url("serial:///dev/ttyUSB0:921600")
    assert (u.scheme, u.device, u.baud) == ("serial", "/dev/ttyUSB0", 921600)
    u = parse_url("tcp://[::1]:5760")
    assert (u.host, u.port) == ("::1", 5760)


def test_tcp_refused_is_a_clear_error() -> None:
    port = free_tcp_port()

    async def main() -> None:
        with pytest.raises(LinkError, match=r"cannot connect to 127\.0\.0\.1:\d+ within 0\.6 s"):
            async with MavlinkConnection.open(f"tcp://127.0.0.1:{port}", connect_timeout=0.6):
                pass

    run(main())


def test_udpin_port_in_use_is_a_clear_error() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as first:
            port = first.local_address[1]
            with pytest.raises(LinkError, match="another program using that port"):
                async with MavlinkConnection.open(f"udpin://127.0.0.1:{port}"):
                    pass

    run(main())


# ------------------------------------------------------------------------- round trips
async def _round_trip(conn: MavlinkConnection, proc) -> dict:
    """Session against the peer: discovery, our heartbeats seen, a command acknowledged."""
    async with AutopilotSession(conn, heartbeat_hz=10.0, timesync_hz=0) as session:
        info = await session.wait_autopilot(timeout=10.0)
        assert (info.system, info.component, info.flavour) == (1, 1, "px4")
        result = await session.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        hb = await session.wait_for(lambda h: h.armed, timeout=3.0)
        assert hb.armed and hb.mode == "POSCTL" and hb.system_status_name == "ACTIVE"
        assert session.heartbeat_age() < 1.0
        await shutdown_peer(session)
    summary = await finish_peer(proc)
    ours = summary["heartbeats"][0]
    assert (ours["type"], ours["autopilot"], ours["sysid"], ours["compid"]) == (
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 1, 191)
    assert conn.stats.rx_by_type["HEARTBEAT"] >= 2  # discovery, then the armed one
    assert conn.stats.tx_by_type["COMMAND_LONG"] == 2  # arm, shutdown
    return summary


@pytest.mark.slow
def test_udpin_round_trip() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", duration=6.0) as (proc, _):
                await _round_trip(conn, proc)

    run(main())


@pytest.mark.slow
def test_udpout_round_trip() -> None:
    async def main() -> None:
        async with peer("udpin:127.0.0.1:0", duration=6.0) as (proc, port):
            async with MavlinkConnection.open(f"udpout://127.0.0.1:{port}") as conn:
                await _round_trip(conn, proc)

    run(main())


@pytest.mark.slow
def test_tcp_round_trip() -> None:
    async def main() -> None:
        async with peer("tcpin:127.0.0.1:0", duration=6.0) as (proc, port):
            async with MavlinkConnection.open(f"tcp://127.0.0.1:{port}") as conn:
                await _round_trip(conn, proc)

    run(main())


@pytest.mark.slow
def test_serial_over_pty_round_trip() -> None:
    master, slave = os.openpty()
    device = os.ttyname(slave)

    async def main() -> None:
        async with peer(f"fd:{master}", duration=6.0, pass_fds=(master,)) as (proc, _):
            async with MavlinkConnection.open(f"serial://{device}:115200") as conn:
                await _round_trip(conn, proc)

    try:
        run(main())
    finally:
        os.close(master)
        os.close(slave)


# ----------------------------------------------------------------------------------- tlog
@pytest.mark.slow
def test_tlog_readable_by_pymavlink_and_mavlogdump(tmp_path: Path) -> None:
    tlog = tmp_path / "logs" / "flight.tlog"

    async def main() -> MavlinkConnection:
        async with MavlinkConnection.open("udpin://127.0.0.1:0", tlog_path=tlog) as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--telemetry", "local",
                            duration=1.5) as (proc, _):
                async with AutopilotSession(conn, heartbeat_hz=5.0, timesync_hz=0) as session:
                    await session.wait_autopilot(timeout=10.0)
                    await asyncio.sleep(0.5)
                    assert tlog.stat().st_size > 0  # flushed while running, not only on close
                await finish_peer(proc)
        return conn

    conn = run(main())
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[tuple[str, int], int] = {}
    total = 0
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        total += 1
        key = (msg.get_type(), msg.get_srcComponent())
        counts[key] = counts.get(key, 0) + 1
    assert total == conn.stats.rx_messages + conn.stats.tx_messages
    assert counts[("HEARTBEAT", 191)] == conn.stats.tx_by_type["HEARTBEAT"] >= 2
    assert counts[("ATTITUDE", 1)] == conn.stats.rx_by_type["ATTITUDE"]

    dump = Path(sys.executable).with_name("mavlogdump.py")
    out = subprocess.run([sys.executable, str(dump), "--types", "HEARTBEAT", str(tlog)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if "HEARTBEAT" in ln]
    assert len(lines) == counts[("HEARTBEAT", 191)] + counts[("HEARTBEAT", 1)]
    assert any("'type' : 18" in ln or "type : 18" in ln for ln in lines)


@pytest.mark.slow
def test_tcp_reconnects_after_the_peer_restarts() -> None:
    async def main() -> None:
        proc1, port = await start_peer("tcpin:127.0.0.1:0", duration=1.0)
        try:
            async with MavlinkConnection.open(f"tcp://127.0.0.1:{port}") as conn:
                async with AutopilotSession(conn, heartbeat_hz=10.0, timesync_hz=0) as session:
                    await session.wait_autopilot(timeout=10.0)
                    first = await finish_peer(proc1)
                    assert first["received"]["HEARTBEAT"] >= 1
                    await asyncio.sleep(0.3)
                    assert conn.stats.tx_dropped > 0 and conn.stats.reconnects == 0  # down: sends counted
                    async with peer(f"tcpin:127.0.0.1:{port}", duration=1.2) as (proc2, _):
                        for _ in range(100):
                            if conn.stats.reconnects:
                                break
                            await asyncio.sleep(0.05)
                        assert conn.stats.reconnects == 1
                        before = session.heartbeat.count
                        await session.wait_for(lambda h: h.count > before, timeout=2.0)
                        second = await finish_peer(proc2)
            assert second["received"]["HEARTBEAT"] >= 1  # our heartbeats flow again
        finally:
            if proc1.returncode is None:
                proc1.kill()
                await proc1.wait()

    run(main())


APP_WITH_TLOG = """
import asyncio, sys
from quad_offboard.link import AutopilotSession, MavlinkConnection

async def main():
    async with MavlinkConnection.open("udpin://127.0.0.1:0", tlog_path=sys.argv[1]) as conn:
        print(conn.local_address[1], flush=True)
        async with AutopilotSession(conn, heartbeat_hz=10.0):
            await asyncio.sleep(60)

asyncio.run(main())
"""


@pytest.mark.slow
def test_tlog_survives_a_hard_kill(tmp_path: Path) -> None:
    tlog = tmp_path / "crash.tlog"

    async def main() -> dict:
        app = await asyncio.create_subprocess_exec(sys.executable, "-c", APP_WITH_TLOG, str(tlog),
                                                   stdout=asyncio.subprocess.PIPE)
        try:
            port = int(await asyncio.wait_for(app.stdout.readline(), 15))
            async with peer(f"udpout:127.0.0.1:{port}", "--telemetry", "local", duration=1.2) as (proc, _):
                summary = await finish_peer(proc)
            await asyncio.sleep(0.25)  # > the 0.1 s flush interval
            app.kill()  # SIGKILL: no close(), no atexit
            await app.wait()
            return summary
        finally:
            if app.returncode is None:
                app.kill()
                await app.wait()

    summary = run(main())
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[str, int] = {}
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts.get("ATTITUDE", 0) >= 45  # the peer sent ~60 at 50 Hz after the link came up
    assert counts.get("HEARTBEAT", 0) >= summary["received"]["HEARTBEAT"]


def test_datagram_parse_equals_pymavlink_parse_buffer_message_for_message_and_state_for_state() -> None:
    """The receive path's parse (pymavlink's parse_char, without the last call on an emptied buffer)
    gives what parse_buffer gives and leaves the parser as parse_buffer leaves it: whole frames, several
    frames, garbage before and between frames, a truncated frame completed by the next datagram."""
    import random

    from quad_offboard.link.connection import _parse

    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [enc.heartbeat_encode(2, 12, 0, 0, 4).pack(enc),
              enc.attitude_encode(100, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(enc),
              enc.odometry_encode(4_000, 1, 12, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0, 0, 0,
                                  [0.0] * 21, [0.0] * 21, 0, 0, 0).pack(enc),
              enc.timesync_encode(0, 12345).pack(enc)]
    rng = random.Random(5)
    ours, theirs = mavlink.MAVLink(None), mavlink.MAVLink(None)
    for p in (ours, theirs):
        p.robust_parsing = True
    state = ("buf", "buf_index", "expected_length", "have_prefix_error", "total_packets_received",
             "total_bytes_received", "total_receive_errors")
    for _ in range(3000):
        data = b"".join(rng.choice(frames) if rng.random() < 0.8 else bytes(rng.randrange(256) for _ in
                        range(rng.randrange(1, 9))) for _ in range(rng.randrange(1, 4)))
        if rng.random() < 0.2:
            data = data[:rng.randrange(1, len(data) + 1)]
        got, want = _parse(ours, data), theirs.parse_buffer(data) or []
        assert [m.get_msgbuf() if m.get_type() != "BAD_DATA" else bytes(m.data) for m in got] == \
            [m.get_msgbuf() if m.get_type() != "BAD_DATA" else bytes(m.data) for m in want]
        assert [getattr(ours, a) for a in state] == [getattr(theirs, a) for a in state]
