"""A small fake autopilot on pymavlink's mavutil, run as a separate process by the link tests and
``bench/bench_link.py``: the app's link layer checked against an implementation that shares none of its code.

It speaks real MAVLink over a real socket/pty: heartbeats from the autopilot (sysid 1, compid 1,
PX4 or ArduPilot), distractor heartbeats from a camera (1, 100) and from another vehicle (2, 1),
COMMAND_LONG handling (drops the first N attempts of each command, sends decoy ACKs first),
delayed TIMESYNC replies, telemetry of a fixed known state, and optional garbage bytes; it exits
after --duration s or at once on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN with param1 = 2. On exit it
prints one JSON line summarising what it received from the app.

Usage: python -m sitl.link_peer --connect udpout:127.0.0.1:PORT [options]; for listening URLs
(udpin:127.0.0.1:0, tcpin:127.0.0.1:0) it first prints "PORT <n>". ``--connect fd:N`` uses an
inherited file descriptor (a pty master). The helpers ``start_peer``/``finish_peer``
spawn it with timeouts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

#: The known state the peer reports (NED position/velocity, ZYX Euler, body rates).
STATE = {"x": 1.5, "y": -2.0, "z": -3.25, "vx": 0.4, "vy": -0.3, "vz": 0.2,
         "roll": 0.1, "pitch": -0.2, "yaw": 0.7, "p": 0.3, "q": -0.15, "r": 0.25}


def euler_to_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler -> [w, x, y, z] (independent of the app's code, written out for the test peer)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def body_to_ned(v: list[float], roll: float, pitch: float, yaw: float) -> list[float]:
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    r = [[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
         [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
         [-st, sf * ct, cf * ct]]
    return [sum(r[i][j] * v[j] for j in range(3)) for i in range(3)]


def ned_to_body(v: list[float], roll: float, pitch: float, yaw: float) -> list[float]:
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    r = [[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
         [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
         [-st, sf * ct, cf * ct]]
    return [sum(r[j][i] * v[j] for j in range(3)) for i in range(3)]


class FdLink(mavutil.mavfile):
    """mavutil connection on an inherited file descriptor (the master side of a pty pair)."""

    def __init__(self, fd: int) -> None:
        os.set_blocking(fd, False)
        super().__init__(fd, f"fd:{fd}", source_system=1, source_component=1)

    def recv(self, n: int | None = None) -> bytes:
        try:
            return os.read(self.fd, n or 4096)
        except (BlockingIOError, OSError):
            return b""

    def write(self, buf: bytes) -> None:
        os.write(self.fd, buf)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--baud", type=int, default=57600)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--flavour", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--drop-first", type=int, default=0, help="ignore the first N attempts of each command")
    ap.add_argument("--no-ack", type=int, action="append", default=[], help="never ACK this command id")
    ap.add_argument("--timesync-delay", type=float, default=0.0)
    ap.add_argument("--telemetry", choices=["none", "local", "quat", "odometry", "odometry-badframe"],
                    default="none")
    ap.add_argument("--telemetry-hz", type=float, default=50.0)
    ap.add_argument("--freeze-after", type=float, default=None, help="stop telemetry after this many s")
    ap.add_argument("--garbage", action="store_true")
    ap.add_argument("--distractors", action="store_true")
    ap.add_argument("--heartbeat-hz", type=float, default=10.0)
    ap.add_argument("--deny-arming", action="store_true",
                    help="answer arming with DENIED and a STATUSTEXT, as an autopilot whose pre-arm checks fail")
    args = ap.parse_args()

    if args.connect.startswith("fd:"):
        conn = FdLink(int(args.connect[3:]))
    else:
        conn = mavutil.mavlink_connection(args.connect, baud=args.baud, source_system=1, source_component=1,
                                          dialect="common")
    if args.connect.startswith(("udpin:", "tcpin:")):
        sock = getattr(conn, "listen", None) or conn.port
        print(f"PORT {sock.getsockname()[1]}", flush=True)
    else:
        print("PORT 0", flush=True)
    mav = conn.mav
    camera = mavlink.MAVLink(conn, srcSystem=1, srcComponent=100)
    other = mavlink.MAVLink(conn, srcSystem=2, srcComponent=1)
    autopilot_type = (mavlink.MAV_AUTOPILOT_PX4 if args.flavour == "px4"
                      else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    custom_mode = (3 << 16) if args.flavour == "px4" else 0  # POSCTL / STABILIZE
    armed = False
    attempts: Counter = Counter()
    received: Counter = Counter()
    heartbeats: list[dict] = []
    commands: list[dict] = []
    timesync_pending: list[tuple[float, int]] = []
    t0 = time.monotonic()
    boot = time.monotonic()
    next_hb = next_tel = t0
    next_garbage = t0 + 0.2
    tel_period = 1.0 / args.telemetry_hz
    s = STATE
    while True:
        now = time.monotonic()
        if now - t0 > args.duration:
            break
        if now >= next_hb:
            next_hb += 1.0 / args.heartbeat_hz
            if args.distractors:
                camera.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
            status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, autopilot_type, base, custom_mode, status)
            if args.distractors:
                other.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, autopilot_type,
                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128,
                                     (4 << 16) | (6 << 24), 4)
                other.attitude_send(int((now - boot) * 1000), 1.0, 1.0, 1.0, 0, 0, 0)
        frozen = args.freeze_after is not None and now - t0 > args.freeze_after
        if args.telemetry != "none" and now >= next_tel and not frozen:
            next_tel += tel_period
            tb = int((now - boot) * 1000)
            q = euler_to_quat(s["roll"], s["pitch"], s["yaw"])
            if args.telemetry == "local":
                mav.local_position_ned_send(tb, s["x"], s["y"], s["z"], s["vx"], s["vy"], s["vz"])
                mav.attitude_send(tb, s["roll"], s["pitch"], s["yaw"], s["p"], s["q"], s["r"])
            elif args.telemetry == "quat":
                mav.local_position_ned_send(tb, s["x"], s["y"], s["z"], s["vx"], s["vy"], s["vz"])
                mav.attitude_quaternion_send(tb, *q, s["p"], s["q"], s["r"])
            else:
                frame = (mavlink.MAV_FRAME_LOCAL_NED if args.telemetry == "odometry"
                         else mavlink.MAV_FRAME_GLOBAL)
                vb = ned_to_body([s["vx"], s["vy"], s["vz"]], s["roll"], s["pitch"], s["yaw"])
                mav.odometry_send(tb * 1000, frame, mavlink.MAV_FRAME_BODY_FRD, s["x"], s["y"], s["z"], q,
                                  vb[0], vb[1], vb[2], s["p"], s["q"], s["r"], [math.nan] * 21,
                                  [math.nan] * 21)
            mav.extended_sys_state_send(0, mavlink.MAV_LANDED_STATE_IN_AIR if armed
                                        else mavlink.MAV_LANDED_STATE_ON_GROUND)
        if args.garbage and now >= next_garbage:
            next_garbage += 0.2
            conn.write(bytes(range(7, 90)) + b"\xfd\x05\x00\x00\x00\x01\x01\x00\x00\x00garbage")
            # a well-framed heartbeat with a broken CRC
            frame = bytearray(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav))
            frame[-1] ^= 0xFF
            conn.write(bytes(frame))
        while timesync_pending and timesync_pending[0][0] <= now:
            _, ts1 = timesync_pending.pop(0)
            mav.timesync_send(time.monotonic_ns(), ts1)
        msg = conn.recv_match(blocking=False)
        if msg is None:
            time.sleep(0.0005)
            continue
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            continue
        received[mtype] += 1
        if mtype == "HEARTBEAT" and len(heartbeats) < 3:
            heartbeats.append({"type": msg.type, "autopilot": msg.autopilot, "sysid": msg.get_srcSystem(),
                               "compid": msg.get_srcComponent(), "t": round(now - t0, 3)})
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            timesync_pending.append((now + args.timesync_delay, msg.ts1))
        elif mtype == "COMMAND_LONG":
            if msg.target_system != 1 or msg.target_component not in (1, 0):
                continue
            cmd = msg.command
            attempts[cmd] += 1
            commands.append({"command": cmd, "confirmation": msg.confirmation,
                             "params": [msg.param1, msg.param2, msg.param3],
                             "target": [msg.target_system, msg.target_component]})
            if cmd in args.no_ack or attempts[cmd] <= args.drop_first:
                continue
            # decoys: an ACK from another component and one for another command
            camera.command_ack_send(cmd, mavlink.MAV_RESULT_DENIED)
            mav.command_ack_send(cmd + 1, mavlink.MAV_RESULT_FAILED)
            result = mavlink.MAV_RESULT_ACCEPTED
            if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and args.deny_arming and msg.param1 > 0.5:
                result = mavlink.MAV_RESULT_DENIED
                mav.statustext_send(mavlink.MAV_SEVERITY_CRITICAL, b"Arming denied: pre-arm check failed")
            elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                armed = msg.param1 > 0.5
            elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
                if args.flavour == "px4":
                    custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                else:
                    custom_mode = int(msg.param2)
            elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                if msg.param2 > 0:
                    tel_period = msg.param2 * 1e-6
            elif cmd == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(msg.param1) == 2:
                mav.command_ack_send(cmd, result)
                break  # "shut down": the test is done with us
            elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
                if int(msg.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    mav.autopilot_version_send(0, 1, 2, 3, 4, [0] * 8, [0] * 8, [0] * 8, 0, 0, 42)
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            mav.command_ack_send(cmd, result)
    summary = {"received": dict(received), "heartbeats": heartbeats, "commands": commands}
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())


# ---------------------------------------------------------------- test-side helpers
PEER = os.path.abspath(__file__)


async def start_peer(connect: str, *args: str, duration: float = 3.0, pass_fds: tuple = ()):
    """Spawn the peer; returns (process, port it listens on or 0)."""
    import asyncio

    proc = await asyncio.create_subprocess_exec(
        sys.executable, PEER, "--connect", connect, "--duration", str(duration), *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, pass_fds=pass_fds)
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), 15)
    except BaseException:
        proc.kill()
        await proc.wait()
        raise
    if not line.startswith(b"PORT "):
        proc.kill()
        err = await proc.stderr.read()
        raise RuntimeError(f"peer failed to start: {line!r} {err.decode()[-2000:]}")
    return proc, int(line.split()[1])


async def finish_peer(proc, timeout: float = 20.0) -> dict:
    """Wait for the peer to exit (killing it after ``timeout``) and return its JSON summary."""
    import asyncio

    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except BaseException:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        raise
    if proc.returncode != 0:
        raise RuntimeError(f"peer exited {proc.returncode}: {err.decode()[-2000:]}")
    return json.loads(out.decode().strip().splitlines()[-1])
