"""MAVLink 2 signing (quad_offboard/link/signing.py): key files, the codec-level rules (unsigned, wrong
key, replay, a forged future timestamp), the SITL requiring it against real clients over loopback, and
``fly`` flying a signing SITL and refusing an unsigned one."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import time

import pytest
from _sitl_harness import run_sitl
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.signing import (
    SigningError,
    SigningState,
    enable,
    generate_key,
    key_id,
    load_key,
    now_timestamp,
)

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


class _Buf:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def sender(key: bytes | None, sysid: int = 255) -> tuple[mavlink.MAVLink, _Buf]:
    buf = _Buf()
    mav = mavlink.MAVLink(buf, srcSystem=sysid, srcComponent=190)
    if key is not None:
        enable(mav, key, SigningState(require=False))
    return mav, buf


def receiver(require: bool = True) -> tuple[mavlink.MAVLink, SigningState]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    state = SigningState(require=require)
    enable(mav, KEY, state)
    return mav, state


def heartbeat(mav: mavlink.MAVLink, buf: _Buf) -> bytes:
    mav.heartbeat_send(6, 8, 0, 0, 4)
    return buf.frames.pop()


def parsed(rx: mavlink.MAVLink, frame: bytes) -> str:
    msgs = rx.parse_buffer(frame) or []
    return msgs[0].get_type() if msgs else "nothing"


# --- key files --------------------------------------------------------------------------------------------

def test_key_files_hex_or_raw_mode_600_never_overwritten(tmp_path):
    p = generate_key(tmp_path / "k")
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    key = load_key(p)
    assert len(key) == 32 and len(key_id(key)) == 8 and key.hex() not in key_id(key)
    with pytest.raises(FileExistsError):
        generate_key(p)
    raw = tmp_path / "raw"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_key(raw) == KEY
    loose = tmp_path / "loose"
    loose.write_text(KEY.hex())
    loose.chmod(0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        load_key(loose)
    short = tmp_path / "short"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(SigningError, match="64 hex digits or 32 raw bytes"):
        load_key(short)
    with pytest.raises(SigningError, match="keygen"):
        load_key(tmp_path / "missing")


@pytest.mark.slow
def test_keygen_command_prints_the_fingerprint_not_the_key(tmp_path):
    out = subprocess.run([sys.executable, "-m", "quad_offboard", "keygen", str(tmp_path / "k")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    key = load_key(tmp_path / "k")
    assert key_id(key) in out.stdout and key.hex() not in out.stdout
    again = subprocess.run([sys.executable, "-m", "quad_offboard", "keygen", str(tmp_path / "k")],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "never overwritten" in again.stderr


# --- codec rules ------------------------------------------------------------------------------------------

def test_signed_accepted_unsigned_wrong_key_and_replay_rejected_with_reasons():
    rx, state = receiver(require=True)
    good, gbuf = sender(KEY)
    frame = heartbeat(good, gbuf)
    assert parsed(rx, frame) == "HEARTBEAT"
    assert parsed(rx, frame) == "BAD_DATA"                       # the same frame again: a replay
    unsigned, ubuf = sender(None, sysid=200)
    assert parsed(rx, heartbeat(unsigned, ubuf)) == "BAD_DATA"
    wrong, wbuf = sender(OTHER, sysid=201)
    assert parsed(rx, heartbeat(wrong, wbuf)) == "BAD_DATA"
    assert parsed(rx, heartbeat(good, gbuf)) == "HEARTBEAT"      # the next genuine frame still passes
    assert state.rejected == {"replayed (timestamp not newer than the stream's last)": 1, "unsigned": 1,
                              "wrong signature": 1}
    assert state.rejected_ids[("unsigned", mavlink.MAVLINK_MSG_ID_HEARTBEAT)] == 1


def test_unsigned_accepted_when_signing_is_not_required_and_radio_status_always():
    rx, state = receiver(require=False)
    unsigned, ubuf = sender(None)
    assert parsed(rx, heartbeat(unsigned, ubuf)) == "HEARTBEAT"
    rx2, _ = receiver(require=True)
    unsigned.radio_status_send(200, 190, 50, 40, 0, 0, 0)
    assert parsed(rx2, ubuf.frames.pop()) == "RADIO_STATUS"  # the spec lets a radio inject it unsigned
    assert state.accepted_unsigned == 1


def test_a_forged_frame_with_a_future_timestamp_does_not_lock_out_the_genuine_stream():
    # pymavlink alone records a frame's timestamp before checking its signature: one forged frame from
    # the future would make every later genuine frame of that stream "old"
    rx, state = receiver(require=True)
    good, gbuf = sender(KEY)
    forger, fbuf = sender(OTHER)  # same sysid/compid/link id: the genuine stream's key in the table
    forger.signing.timestamp = now_timestamp() + 10**9
    assert parsed(rx, heartbeat(forger, fbuf)) == "BAD_DATA"
    assert parsed(rx, heartbeat(good, gbuf)) == "HEARTBEAT"
    assert state.rejected == {"wrong signature": 1}


# --- the SITL requiring signing, real clients ---------------------------------------------------------------

def _key_file(tmp_path) -> str:
    p = tmp_path / "signing.key"
    p.write_text(KEY.hex())
    p.chmod(0o600)
    return str(p)


def _ack(sock: socket.socket, rx: mavlink.MAVLink, command: int, timeout: float = 1.5):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data = sock.recv(65535)
        except TimeoutError:
            break
        for m in rx.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                return m
    return None


@pytest.mark.realtime
@pytest.mark.slow
def test_the_sitl_requiring_signing_rejects_unsigned_wrong_and_replayed_commands_and_says_why(tmp_path):
    with run_sitl("--signing-key", _key_file(tmp_path), "--require-signing", gcs=False) as s:
        port = int(__import__("re").search(r"offboard=127\.0\.0\.1:(\d+)->", s.ready_line).group(1))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", s.app_port))  # where the SITL sends
        rx, _ = receiver(require=True)
        try:
            def send(mav, buf, command=mavlink.MAV_CMD_REQUEST_MESSAGE) -> bytes:
                mav.command_long_send(1, 1, command, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
                frame = buf.frames.pop()
                sock.sendto(frame, ("127.0.0.1", port))
                return frame

            good, gbuf = sender(KEY)
            frame = send(good, gbuf)
            ack = _ack(sock, rx, mavlink.MAV_CMD_REQUEST_MESSAGE, 5.0)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            sock.sendto(frame, ("127.0.0.1", port))  # the captured frame again
            assert _ack(sock, rx, mavlink.MAV_CMD_REQUEST_MESSAGE) is None
            send(*sender(None, sysid=200))
            assert _ack(sock, rx, mavlink.MAV_CMD_REQUEST_MESSAGE) is None
            send(*sender(OTHER, sysid=201))
            assert _ack(sock, rx, mavlink.MAV_CMD_REQUEST_MESSAGE) is None
            time.sleep(0.3)
            log = s.log()
        finally:
            sock.close()
    for reason in ("replayed", "unsigned", "wrong signature"):
        assert f"rejected 1 COMMAND_LONG frame(s) on link offboard: {reason}" in log, log[-3000:]
    assert KEY.hex() not in log and "signing on (key " in log


@pytest.mark.slow
def test_fly_with_the_key_flies_a_signing_sitl_and_refuses_an_unsigned_one(tmp_path):
    from quad_offboard.service.sitl_process import start_sitl

    key = _key_file(tmp_path)
    sitl = start_sitl("elevation", lockstep=True, extra=("--signing-key", key, "--require-signing"),
                      log_path=tmp_path / "sitl.log")
    try:
        fly = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario",
                              "elevation", "--lockstep", "--headless", "--controller", "fixed", "--duration", "3",
                              "--end", "hold", "--signing-key", key, "--require-signing"],
                             capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    finally:
        sitl.stop()
    assert fly.returncode == 0, fly.stderr[-3000:]
    assert "signing: rejected" not in (tmp_path / "sitl.log").read_text()

    unsigned = start_sitl("elevation", lockstep=True, log_path=tmp_path / "sitl2.log")
    try:
        env = dict(os.environ)
        cfg = tmp_path / "quick.yaml"
        cfg.write_text("connect_timeout_s: 3.0\n")
        fly = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", unsigned.url,
                              "--scenario", "elevation", "--lockstep", "--headless", "--config", str(cfg),
                              "--signing-key", key, "--require-signing"],
                             capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL, env=env)
    finally:
        unsigned.stop()
    assert fly.returncode == 4, fly.stderr[-3000:]
    assert "rejected by signing" in fly.stderr and "unsigned" in fly.stderr
