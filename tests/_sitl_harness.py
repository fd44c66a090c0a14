"""Test harness for the SITL tests: start ``python -m sitl`` as a real subprocess on free loopback ports
and talk to it with a real pymavlink client. Every wait is bounded; the process is always killed."""

from __future__ import annotations

import ctypes
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 1 unless told otherwise

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
READY_RE = re.compile(r"quad-sitl ready: .*")
LINK_RE = re.compile(r"(\w+)=127\.0\.0\.1:(\d+)->127\.0\.0\.1:(\d+)")


#: SITL processes alive, so that a failed wait can append their state to its message
RUNNING: list[SitlProcess] = []


def _diagnostics() -> str:
    """SIGUSR1 makes a SITL log its counters; return the tail of every running SITL's log."""
    out = []
    for s in RUNNING:
        if s.alive():
            s.proc.send_signal(signal.SIGUSR1)
    time.sleep(0.3)
    for s in RUNNING:
        out.append(f"--- SITL {s.ready_line} alive={s.alive()}\n{s.log()[-2500:]}")
    return "\n".join(out)


def _die_with_parent() -> None:
    """Linux: the SITL gets SIGTERM if the test process dies without tearing down (no orphans
    left spinning on a shared machine). Elsewhere a no-op."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def free_udp_port() -> int:
    """A currently free UDP port on 127.0.0.1 (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlProcess:
    """``python -m sitl`` with its links on free ports; ``offboard_remote`` / ``gcs_remote`` are the
    ports the SITL sends to (where the test's clients listen)."""

    def __init__(self, *args: str, gcs: bool = True, ready_timeout: float = 120.0) -> None:
        self.offboard_remote = free_udp_port()
        self.gcs_remote = free_udp_port() if gcs else None
        cmd = [sys.executable, "-m", "sitl", "--offboard-port", "0", "--offboard-remote",
               str(self.offboard_remote)]
        if gcs:
            cmd += ["--gcs-port", "0", "--gcs-remote", str(self.gcs_remote)]
        else:
            cmd += ["--no-gcs"]
        cmd += list(args)
        self.stderr_file = tempfile.NamedTemporaryFile("w+", prefix="sitl-", suffix=".log", delete=False)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=self.stderr_file,
                                     stdin=subprocess.DEVNULL, text=True, env=env,
                                     preexec_fn=_die_with_parent)
        self.ready_line = ""
        self.ready_line = self._wait_ready(ready_timeout)
        RUNNING.append(self)
        self.ports = {m.group(1): (int(m.group(2)), int(m.group(3)))
                      for m in LINK_RE.finditer(self.ready_line)}

    def _wait_ready(self, timeout: float) -> str:
        box: list[str] = []

        def reader() -> None:
            box.append(self.proc.stdout.readline())

        t = threading.Thread(target=reader, daemon=True)
        t.start()
        t.join(timeout)
        line = box[0] if box else ""
        if not READY_RE.search(line):
            self.stop()
            raise RuntimeError(f"SITL did not become ready within {timeout} s: {line!r}\n{self.log()}")
        return line.strip()

    def log(self) -> str:
        self.stderr_file.flush()
        return Path(self.stderr_file.name).read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        if self in RUNNING:
            RUNNING.remove(self)
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        return self.proc.returncode

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        try:
            os.unlink(self.stderr_file.name)
        except OSError:
            pass


class Client:
    """A minimal pymavlink GCS/offboard client listening where the SITL sends (udpin)."""

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                               source_component=source_component, dialect="ardupilotmega")
        self.mav: mavlink.MAVLink = self.conn.mav
        self.heartbeat: mavlink.MAVLink_message | None = None
        self.wait_heartbeat(timeout=10.0)  # also teaches the udpin connection where the SITL is

    def close(self) -> None:
        self.conn.close()

    def drain(self) -> None:
        """Discard everything already received. Call it before a request whose reply matters: a
        client that has not read for a while has a full socket buffer (the SITL streams hundreds of
        messages a second), and the kernel drops the reply."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def recv(self, types: str | list[str] | None = None, timeout: float = 3.0,
             condition: Callable[[mavlink.MAVLink_message], bool] | None = None) -> mavlink.MAVLink_message:
        """The next message of *types* satisfying *condition*; AssertionError after *timeout*."""
        deadline = time.monotonic() + timeout
        want = {types} if isinstance(types, str) else set(types) if types else None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {want} (condition) within {timeout} s\n{_diagnostics()}")
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.heartbeat = m
            if (want is None or m.get_type() in want) and (condition is None or condition(m)):
                return m

    def wait_heartbeat(self, condition: Callable[[mavlink.MAVLink_message], bool] | None = None,
                       timeout: float = 3.0) -> mavlink.MAVLink_message:
        return self.recv("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1 and
                         (condition is None or condition(m)))

    def command(self, command: int, *params: float, timeout: float = 2.0, target_system: int = 1,
                target_component: int = 1) -> int:
        """COMMAND_LONG (unused params NaN, as MAVSDK sends them); returns the ACK's result."""
        p = list(params) + [float("nan")] * (7 - len(params))
        self.drain()
        self.mav.command_long_send(target_system, target_component, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == command)
        assert ack.get_srcComponent() == 1, "ACK must come from component 1"
        return ack.result

    def set_mode_px4(self, main: int, sub: int = 0, armed: bool = False) -> int:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)

    def param_set(self, name: str, value: float, timeout: float = 2.0) -> float:
        self.drain()
        self.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name).param_value

    def param_get(self, name: str, timeout: float = 2.0) -> mavlink.MAVLink_message:
        self.drain()
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)


def param_int(msg: mavlink.MAVLink_message) -> int:
    """An INT32 PARAM_VALUE as PX4 encodes it (the int's bytes in the float)."""
    return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]


def custom_main(hb: mavlink.MAVLink_message) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def armed(hb: mavlink.MAVLink_message) -> bool:
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
