"""Benchmark: the link layer's cost per message and the loopback TIMESYNC round trip.

1. receive path: parse (pymavlink) + counters + session routing + TelemetryState for
   LOCAL_POSITION_NED/ATTITUDE pairs, one frame per datagram, without and with a .tlog;
2. send path: SET_ATTITUDE_TARGET encode + sendto over a real loopback UDP socket;
3. TIMESYNC round trip over loopback UDP to the pymavlink test peer (sitl/link_peer.py) in another
   process (its poll loop sleeps 0.5 ms, so the RTT includes up to that much of the peer's wait).

Writes ``bench/results/bench_link.json``.

    .venv/bin/python bench/bench_link.py [--messages 20000] [--duration 5]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import socket
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import AutopilotSession, MavlinkConnection, TelemetryState
from sitl.link_peer import finish_peer, start_peer


def _frames(n_pairs: int) -> list[bytes]:
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = [enc.heartbeat_encode(2, 12, 1, 0, 3).pack(enc)]
    for k in range(n_pairs):
        out.append(enc.local_position_ned_encode(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(enc))
        out.append(enc.attitude_encode(k, 0.1, -0.2, 0.7, 0.3, -0.15, 0.25).pack(enc))
    return out


async def receive_cost(n_messages: int, tlog: Path | None) -> dict:
    conn = MavlinkConnection("udpin://127.0.0.1:0", tlog_path=tlog)
    if tlog is not None:
        from quad_offboard.link.tlog import TlogWriter

        conn.tlog = TlogWriter(tlog)
    session = AutopilotSession(conn, heartbeat_hz=0, timesync_hz=0)
    await session.start()
    frames = _frames(n_messages // 2)
    conn._on_data(frames[0])
    telemetry = TelemetryState(session)
    t0 = time.perf_counter()
    for frame in frames[1:]:
        conn._on_data(frame)
    dt = time.perf_counter() - t0
    assert telemetry.ticks == n_messages // 2, telemetry.ticks
    await session.close()
    if conn.tlog is not None:
        conn.tlog.close()
    return {"messages": len(frames) - 1, "us_per_message": dt / (len(frames) - 1) * 1e6,
            "messages_per_s": (len(frames) - 1) / dt}


async def send_cost(n_messages: int) -> dict:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    port = sink.getsockname()[1]
    try:
        async with MavlinkConnection.open(f"udpout://127.0.0.1:{port}") as conn:
            t0 = time.perf_counter()
            for k in range(n_messages):
                conn.send(conn.mav.set_attitude_target_encode(k, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.4))
                if k % 500 == 499:
                    await asyncio.sleep(0)  # let the transport drain
            dt = time.perf_counter() - t0
            sent = conn.stats.tx_messages
    finally:
        sink.close()
    return {"messages": sent, "us_per_message": dt / n_messages * 1e6}


async def timesync_rtt(duration: float, hz: float) -> dict:
    async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
        proc, _ = await start_peer(f"udpout:127.0.0.1:{conn.local_address[1]}", duration=duration + 1.5)
        try:
            async with AutopilotSession(conn, timesync_hz=hz) as session:
                await session.wait_autopilot(timeout=10.0)
                await asyncio.sleep(duration)
                lat = session.latency
            await finish_peer(proc)
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
    return {"samples": lat.count, "rtt_ms_p50": lat.rtt_ms_p50, "rtt_ms_p99": lat.rtt_ms_p99,
            "latency_ms_p50": lat.latency_ms_p50, "latency_ms_p99": lat.latency_ms_p99}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--timesync-hz", type=float, default=20.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "bench_link.json")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rx = asyncio.run(receive_cost(args.messages, None))
        rx_tlog = asyncio.run(receive_cost(args.messages, Path(tmp) / "bench.tlog"))
    tx = asyncio.run(send_cost(args.messages))
    rtt = asyncio.run(asyncio.wait_for(timesync_rtt(args.duration, args.timesync_hz), args.duration + 30))
    result = {
        "benchmark": "bench_link", "receive": rx, "receive_with_tlog": rx_tlog, "send_udp": tx,
        "timesync_loopback": rtt,
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"receive (parse+session+telemetry): {rx['us_per_message']:.1f} us/msg "
          f"({rx['messages_per_s']:.0f} msg/s); with .tlog {rx_tlog['us_per_message']:.1f} us/msg")
    print(f"send SET_ATTITUDE_TARGET over UDP: {tx['us_per_message']:.1f} us/msg")
    print(f"TIMESYNC loopback RTT ({rtt['samples']} samples): p50 {rtt['rtt_ms_p50']:.2f} ms, "
          f"p99 {rtt['rtt_ms_p99']:.2f} ms")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
