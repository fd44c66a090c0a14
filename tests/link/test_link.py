"""Link layer over real datagrams/streams between real processes (sitl/link_peer.py, pymavlink)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import (
    AutopilotSession,
    CommandTimeout,
    LinkError,
    LinkUrlError,
    MavlinkConnection,
    parse_url,
)
from sitl.link_peer import finish_peer, start_peer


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


# --------------------------------------------------------------------- session behaviour
@pytest.mark.slow
def test_discovery_ignores_other_components_and_systems() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--distractors",
                            duration=6.0) as (proc, _):
                async with AutopilotSession(conn, timesync_hz=0) as session:
                    info = await session.wait_autopilot(timeout=10.0)
                    await asyncio.sleep(0.5)
                    # the camera (1/100) heartbeats first, sysid 2 is another autopilot in LOITER armed
                    assert (info.system, info.component) == (1, 1)
                    assert session.heartbeat.mode == "POSCTL" and not session.heartbeat.armed
                    assert session.ignored.get((1, 100), 0) >= 3
                    assert session.ignored.get((2, 1), 0) >= 6  # heartbeats and attitude
                    await shutdown_peer(session)
                await finish_peer(proc)

    run(main())


@pytest.mark.slow
def test_command_retries_and_ack_matching() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--drop-first", "2",
                            "--no-ack", str(mavlink.MAV_CMD_DO_REPOSITION), duration=8.0) as (proc, _):
                async with AutopilotSession(conn, timesync_hz=0) as session:
                    await session.wait_autopilot(timeout=10.0)
                    # first two tries dropped; decoy DENIED from compid 100 and FAILED for cmd+1 ignored
                    result = await session.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, timeout=0.3)
                    assert result == mavlink.MAV_RESULT_ACCEPTED
                    await session.wait_for(lambda h: h.mode == "OFFBOARD", timeout=2.0)
                    with pytest.raises(CommandTimeout, match="DO_REPOSITION .* after 4 tries"):
                        await session.command_long(mavlink.MAV_CMD_DO_REPOSITION, timeout=0.2)
                    with conn.messages({"AUTOPILOT_VERSION"}) as versions:
                        result = await session.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                               timeout=0.3)
                        assert result == mavlink.MAV_RESULT_ACCEPTED
                        version = await asyncio.wait_for(anext(versions), 2.0)
                    assert version.uid == 42
                    assert await session.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, timeout=0.3) == \
                        mavlink.MAV_RESULT_UNSUPPORTED
                    await shutdown_peer(session)
                summary = await finish_peer(proc)
        mode_tries = [c for c in summary["commands"] if c["command"] == mavlink.MAV_CMD_DO_SET_MODE]
        assert [c["confirmation"] for c in mode_tries] == [0, 1, 2]
        assert mode_tries[0]["params"] == [1.0, 6.0, 0.0] and mode_tries[0]["target"] == [1, 1]
        repo = [c for c in summary["commands"] if c["command"] == mavlink.MAV_CMD_DO_REPOSITION]
        assert [c["confirmation"] for c in repo] == [0, 1, 2, 3]

    run(main())


@pytest.mark.slow
def test_timesync_latency_measured() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--timesync-delay", "0.04",
                            duration=6.0) as (proc, _):
                async with AutopilotSession(conn, timesync_hz=10.0) as session:
                    await session.wait_autopilot(timeout=10.0)
                    await asyncio.sleep(1.2)
                    lat = session.latency
                    await shutdown_peer(session)
                await finish_peer(proc)
        assert lat.count >= 5
        assert 40.0 <= lat.rtt_ms_p50 < 200.0  # the peer holds each reply 40 ms
        assert lat.rtt_ms_p99 >= lat.rtt_ms_p50
        assert lat.latency_ms_p50 == pytest.approx(lat.rtt_ms_p50 / 2)

    run(main())


@pytest.mark.slow
def test_malformed_bytes_are_counted_not_fatal() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--garbage", "--telemetry", "local",
                            duration=1.5) as (proc, _):
                await finish_peer(proc)
        assert conn.stats.parse_errors >= 5
        assert conn.stats.rx_by_type["ATTITUDE"] >= 40
        assert conn.stats.rx_by_type["HEARTBEAT"] >= 10
        assert conn.stats.loss_fraction == 0.0

    run(main())


@pytest.mark.slow
def test_messages_iterator_and_rates() -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            got = []
            with conn.messages({"ATTITUDE"}) as sub:
                async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--telemetry", "local",
                                duration=1.5) as (proc, _):
                    async for msg in sub:
                        got.append(msg)
                        if len(got) == 30:
                            break
                    rates = conn.stats.rates_hz()
                    await finish_peer(proc)
        assert {m.get_type() for m in got} == {"ATTITUDE"}
        assert 35.0 <= rates["ATTITUDE"] <= 65.0  # the peer sends at 50 Hz
        assert conn.stats.sources[(1, 1)].received > 60

    run(main())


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


@pytest.mark.slow
def test_ardupilot_flavour_modes_and_message_interval() -> None:
    async def main() -> dict:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            async with peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--flavour", "ardupilot",
                            "--telemetry", "local", duration=6.0) as (proc, _):
                async with AutopilotSession(conn, timesync_hz=0) as session:
                    info = await session.wait_autopilot(timeout=10.0)
                    assert info.flavour == "ardupilot"
                    await session.wait_for(lambda h: h.mode == "STABILIZE", timeout=2.0)
                    assert await session.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 20) == 0
                    await session.wait_for(lambda h: h.mode == "GUIDED_NOGPS", timeout=2.0)
                    assert await session.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 100.0) == 0
                    await asyncio.sleep(0.3)
                    with conn.messages({"ATTITUDE"}) as sub:
                        first = await asyncio.wait_for(anext(sub), 1.0)
                        for _ in range(49):
                            last = await asyncio.wait_for(anext(sub), 1.0)
                    await shutdown_peer(session)
                return first, last, await finish_peer(proc)

    first, last, summary = run(main())
    interval = [c for c in summary["commands"] if c["command"] == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert interval[0]["params"][:2] == [float(mavlink.MAVLINK_MSG_ID_ATTITUDE), 10000.0]
    rate = 49 / ((last.time_boot_ms - first.time_boot_ms) / 1e3)
    assert 80.0 <= rate <= 110.0  # the peer now streams ATTITUDE at 100 Hz


def _frame(enc: mavlink.MAVLink, msg) -> bytes:
    frame = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    return frame


def test_sequence_gaps_give_a_loss_estimate_per_source() -> None:
    conn = MavlinkConnection("udpin://127.0.0.1:0")  # codec and counters only, not opened
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    cam = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)
    for k in range(300):  # wraps the 8-bit sequence
        conn._on_data(_frame(cam, cam.heartbeat_encode(30, 8, 0, 0, 4)))
        if k % 10 == 9:
            ap.seq = (ap.seq + 1) % 256  # one frame of the autopilot's lost every 10
        conn._on_data(_frame(ap, ap.attitude_encode(k, 0, 0, 0, 0, 0, 0)))
    assert conn.stats.sources[(1, 100)].lost == 0
    autopilot = conn.stats.sources[(1, 1)]
    assert autopilot.received == 300 and autopilot.lost == 30
    assert autopilot.loss_fraction == pytest.approx(30 / 330)
    assert conn.stats.loss_fraction == pytest.approx(30 / 630)


def test_wait_autopilot_timeout_says_what_was_heard() -> None:
    async def main() -> None:
        conn = MavlinkConnection("udpin://127.0.0.1:0")
        cam = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)
        async with AutopilotSession(conn, heartbeat_hz=0, timesync_hz=0) as session:
            conn._on_data(_frame(cam, cam.heartbeat_encode(30, 12, 0, 0, 4)))  # PX4 camera: not compid 1
            gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=1)
            conn._on_data(_frame(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4)))  # compid 1 but no autopilot
            with pytest.raises(TimeoutError, match=r"no autopilot heartbeat .* 1/100, 255/1"):
                await session.wait_autopilot(timeout=0.2)
            assert session.target is None

    run(main())


def test_serial_open_errors_are_clear(tmp_path: Path) -> None:
    async def main() -> None:
        with pytest.raises(LinkError, match=r"cannot open /nonexistent/ttyX: No such file"):
            async with MavlinkConnection.open("serial:///nonexistent/ttyX:57600"):
                pass
        plain = tmp_path / "not-a-tty"
        plain.write_bytes(b"")
        with pytest.raises(LinkError, match="is not a serial port"):
            async with MavlinkConnection.open(f"serial://{plain}:57600"):
                pass

    run(main())


# ---------------------------------------------------------------------------- hijack

@pytest.mark.slow
def test_udpin_reply_address_follows_only_the_discovered_autopilot() -> None:
    """Another local process floods the app's udpin port with garbage, truncated and bad-CRC frames and
    valid heartbeats of a second autopilot and of a camera: the app keeps talking to its autopilot
    (heartbeats and commands reach it, acks come back) and sends the intruder nothing."""
    hostile = str(Path(__file__).with_name("hostile_sender.py"))

    async def main() -> tuple[dict, dict, MavlinkConnection]:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            port = conn.local_address[1]
            async with peer(f"udpout:127.0.0.1:{port}", "--telemetry", "local", duration=8.0) as (proc, ap_port):
                async with AutopilotSession(conn, heartbeat_hz=10.0, timesync_hz=0) as session:
                    await session.wait_autopilot(timeout=10.0)
                    autopilot_addr = conn.transport.peer
                    intruder = await asyncio.create_subprocess_exec(
                        sys.executable, hostile, "--port", str(port), "--duration", "2.5",
                        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
                    line = await asyncio.wait_for(intruder.stdout.readline(), 15)
                    assert line.startswith(b"PORT "), line
                    for _ in range(4):  # commands keep working through the flood
                        await asyncio.sleep(0.4)
                        assert conn.transport.peer == autopilot_addr
                        result = await session.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, timeout=0.5)
                        assert result == mavlink.MAV_RESULT_ACCEPTED
                    out, err = await asyncio.wait_for(intruder.communicate(), 15)
                    assert intruder.returncode == 0, err.decode()[-2000:]
                    assert conn.transport.peer == autopilot_addr
                    await shutdown_peer(session)
                summary = await finish_peer(proc)
        return json.loads(out.decode().strip().splitlines()[-1]), summary, conn

    intruder, autopilot, conn = run(main())
    assert sum(intruder["sent"].values()) > 100 and intruder["sent"]["foreign_heartbeat"] > 20, intruder
    assert intruder["received"] == 0, intruder  # not one of our heartbeats, commands or setpoints
    assert autopilot["received"].get("HEARTBEAT", 0) >= 15  # ours, 10 Hz, all along
    assert autopilot["received"].get("COMMAND_LONG", 0) >= 4
    assert conn.stats.foreign_rx > 20  # the intruder's valid frames, counted and ignored
    assert conn.stats.parse_errors > 20  # its garbage, truncated and bad-CRC frames


def test_udpin_on_every_interface_is_warned_about(caplog) -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://0.0.0.0:0"):
            pass
        async with MavlinkConnection.open("udpin://127.0.0.1:0"):
            pass

    with caplog.at_level("WARNING", logger="quad_offboard.link.transport"):
        run(main())
    warned = [r.getMessage() for r in caplog.records if "every network interface" in r.getMessage()]
    assert len(warned) == 1 and "udpin://127.0.0.1:0" in warned[0], warned
