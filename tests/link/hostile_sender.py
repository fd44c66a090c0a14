"""A hostile local process for the link tests: from its own UDP port it sends, to the app's port, random
20-byte datagrams, truncated frames, frames with a bad CRC and valid MAVLink 2 heartbeats of another
autopilot (sysid 2) and of a component that is not the autopilot (sysid 1, compid 100), every
``--period`` s for ``--duration`` s; then prints a JSON summary of what it sent and of every datagram
it received back (it must receive nothing once the app has found its autopilot)."""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


class _Buf:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def main() -> int:
    # a test's SIGINT ends the flood with a report even when started from a shell that ignores SIGINT
    # (a background job: Python then keeps SIGINT ignored unless told otherwise)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--go-file", help="start flooding only once this file exists (the test's signal)")
    ap.add_argument("--spoof", action="store_true",
                    help="also send state messages under the autopilot's own ids (1/1) with absurd values: "
                    "NaN, Inf, 1e30, stale and future timestamps (what no check but signing can keep out)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    buf = _Buf()
    other_autopilot = mavlink.MAVLink(buf, srcSystem=2, srcComponent=1)
    camera = mavlink.MAVLink(buf, srcSystem=1, srcComponent=100)
    spoofer = mavlink.MAVLink(buf, srcSystem=1, srcComponent=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    dest = ("127.0.0.1", args.port)
    print(f"PORT {sock.getsockname()[1]}", flush=True)
    if args.go_file:
        while not os.path.exists(args.go_file):
            time.sleep(0.005)
    sent = {"random": 0, "truncated": 0, "bad_crc": 0, "foreign_heartbeat": 0, "camera_heartbeat": 0,
            "spoofed_state": 0}
    t_end = time.monotonic() + args.duration  # from the go signal
    try:
        received, received_bytes = _flood(args, rng, buf, other_autopilot, camera, spoofer, sock, dest, sent,
                                          t_end)
    except KeyboardInterrupt:  # SIGINT: stop and report (the counters live in _STATE)
        received, received_bytes = _STATE["received"], _STATE["received_bytes"]
    print(json.dumps({"sent": sent, "received": received, "received_bytes": received_bytes}), flush=True)
    return 0


_STATE = {"received": 0, "received_bytes": 0}


def _flood(args, rng, buf, other_autopilot, camera, spoofer, sock, dest, sent, t_end) -> tuple[int, int]:
    k = 0
    while time.monotonic() < t_end:
        k += 1
        kind = k % 6 if args.spoof else k % 5
        if kind == 5:
            bad = rng.choice([float("nan"), float("inf"), -float("inf"), 1e30, -1e30])
            stamp = rng.choice([0, 1, 2**63, rng.getrandbits(40)])  # stale, future, random
            spoofer.odometry_send(stamp, 1, 12, bad, bad, bad, [bad, 0, 0, 0], bad, bad, bad, bad, bad, bad,
                                  [bad] * 21, [bad] * 21, 0, 0, 0)
            data, key = buf.frames.pop(), "spoofed_state"
        elif kind == 0:
            data, key = bytes(rng.getrandbits(8) for _ in range(20)), "random"
        else:
            if kind in (1, 2, 3):
                other_autopilot.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                               mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, mavlink.MAV_STATE_ACTIVE)
            else:
                camera.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                      mavlink.MAV_STATE_ACTIVE)
            frame = buf.frames.pop()
            if kind == 1:
                data, key = frame, "foreign_heartbeat"
            elif kind == 2:
                data, key = frame[: rng.randrange(3, len(frame) - 1)], "truncated"
            elif kind == 3:
                data, key = frame[:-1] + bytes([frame[-1] ^ 0x5A]), "bad_crc"
            else:
                data, key = frame, "camera_heartbeat"
        try:
            sock.sendto(data, dest)
            sent[key] += 1
        except OSError:
            pass
        while True:
            try:
                got = sock.recv(4096)
            except BlockingIOError:
                break
            _STATE["received"] += 1
            _STATE["received_bytes"] += len(got)
        time.sleep(args.period)
    return _STATE["received"], _STATE["received_bytes"]


if __name__ == "__main__":
    raise SystemExit(main())
