"""The autopilot session over real datagrams between real processes (sitl/link_peer.py): discovery, commands
and their ACKs, timesync, malformed input, message iterators, the ArduPilot flavour, loss estimates, the
reply address on udpin."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import pytest
from _link_helpers import _frame, peer, run, shutdown_peer
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import (
    AutopilotSession,
    CommandTimeout,
    LinkError,
    MavlinkConnection,
)
from sitl.link_peer import finish_peer

# the link peer's streams and the session's timeouts are on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime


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
        assert lat.rtt_ms_p50 >= 40.0  # the peer holds each reply 40 ms: a round trip cannot be shorter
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
        assert rates["ATTITUDE"] > 0.0  # the rate estimate itself: test_rates_hz_on_given_arrival_times
        assert conn.stats.sources[(1, 1)].received > 60

    run(main())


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


def test_rates_hz_on_given_arrival_times() -> None:
    """The receive-rate estimate on arrival times given to it (no wall clock): 50 Hz for 3 s, read over
    the 2 s window; a type seen for less than 0.5 s from its first and last arrival."""
    conn = MavlinkConnection("udpin://127.0.0.1:0")  # codec and counters only, not opened
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = enc.attitude_encode(0, 0, 0, 0, 0, 0, 0)
    att.pack(enc)
    for k in range(150):
        conn.stats._record_rx(att, 100.0 + k * 0.02)
    assert conn.stats.rates_hz(now=103.0)["ATTITUDE"] == pytest.approx(50.0, rel=0.02)
    hb = enc.heartbeat_encode(0, 0, 0, 0, 0)
    hb.pack(enc)
    for k in range(3):
        conn.stats._record_rx(hb, 102.8 + k * 0.1)
    assert conn.stats.rates_hz(now=103.0)["HEARTBEAT"] == pytest.approx(10.0)
