"""End to end, hostile senders and takeovers: an intruder on the app's port, a ground station taking the
vehicle over, kill -9 of fly mid-flight, absurd state spoofed under the autopilot's ids."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from _fly_harness import (
    FLY_TIMEOUT_S,
    HOSTILE_SENDER,
    SUPERVISED,
    assert_metrics_agree,
    fly_command,
    simulate_metrics,
    wait_rows,
)

from quad_offboard.logs.controller_log import read_controller_log


@pytest.mark.slow
def test_an_intruder_on_the_app_port_cannot_take_the_link(sitl_factory, tmp_path):
    """While ``fly`` flies, another local process sends the app's udpin port random bytes, truncated and
    bad-CRC frames and valid heartbeats of another autopilot and of a camera (tests/link/hostile_sender.py):
    the flight completes with the same figures as ``simulate`` (lockstep is deterministic) and the
    intruder receives nothing."""
    sitl = sitl_factory("elevation")
    fly = subprocess.Popen(fly_command(sitl, "elevation", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    intruder = None
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 50, 60, fly)
        port = int(sitl.url.rsplit(":", 1)[1])
        intruder = subprocess.Popen([sys.executable, str(HOSTILE_SENDER),
                                     "--port", str(port), "--duration", "60", "--period", "0.005"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _, err = fly.communicate(timeout=FLY_TIMEOUT_S)
    finally:
        if fly.poll() is None:
            fly.kill()
        if intruder is not None:
            intruder.send_signal(signal.SIGINT)
    out, ierr = intruder.communicate(timeout=10)
    assert fly.returncode == 0, err[-3000:]
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe"] is None and doc["completed"] and doc["hand_back_confirmed"], doc
    assert_metrics_agree(doc, simulate_metrics("elevation", SUPERVISED))
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, ierr[-2000:]
    summary = json.loads(lines[-1])
    assert sum(summary["sent"].values()) > 200 and summary["received"] == 0, summary


@pytest.mark.slow
def test_a_ground_station_taking_over_mid_flight_stops_the_app(sitl_factory, tmp_path):
    """A ground station switches the autopilot to HOLD mid-flight: ``fly`` freezes adaptation (no
    controller row after it), commands nothing (no hand-back), never re-engages, exits 6 and says why."""
    from pymavlink import mavutil

    sitl = sitl_factory("circle")
    sitl_port = int(re.search(r"offboard=127\.0\.0\.1:(\d+)->", sitl.ready_line).group(1))
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl_port}", source_system=255, source_component=190,
                                     dialect="common")
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        m = gcs.mav
        m.heartbeat_send(m.MAV_TYPE_GCS if hasattr(m, "MAV_TYPE_GCS") else 6, 8, 0, 0, 4)
        # DO_SET_MODE: custom mode, PX4 main mode 4 (AUTO) sub mode 3 (LOITER = Hold)
        m.command_long_send(1, 1, 176, 0, 1 | 128, 4, 3, 0, 0, 0, 0)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
        gcs.close()
    assert fly.returncode == 6, err[-3000:]
    assert "the autopilot left OFFBOARD (now LOITER)" in err and "nothing commanded since" in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe"] is None and doc["stopped_by"].startswith("takeover:")
    assert doc["hand_back_confirmed"] is None and not doc["completed"]
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    assert len(rec) == doc["ticks"] and rec.summary["stopped_by"].startswith("takeover:")
    assert "handed back" not in (tmp_path / "log" / "fly.log").read_text()
    modes = re.findall(r"mode (\S+) -> (\S+) at sim", (tmp_path / "sitl0.log").read_text())
    after = modes[modes.index(("OFFBOARD", "AUTO.LOITER")) + 1:]
    assert all(dst != "OFFBOARD" for _src, dst in after), modes  # never re-engaged


@pytest.mark.slow
def test_kill_9_of_fly_mid_flight_leaves_every_log_readable_to_its_last_row(sitl_factory, tmp_path):
    """Crash safety: ``fly`` killed with SIGKILL mid-flight (no handler, no flush at exit). The controller
    log reads back (no summary, as the flight never ended) with every row written before the kill
    complete, the .tlog reads to its end, fly.log has what came before the kill."""
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    log_csv = tmp_path / "log" / "controller_log.csv"
    try:
        wait_rows(log_csv, 600, 60, fly)
        seen = log_csv.read_text().count("\n")
        os.kill(fly.pid, signal.SIGKILL)
        fly.wait(timeout=10)
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == -signal.SIGKILL
    rec = read_controller_log(log_csv)
    assert len(rec) >= 500
    assert not rec.summary  # the summary row is written at the end of a flight, which never came
    assert np.all(np.isfinite(rec.t)) and np.all(np.diff(rec.t) > 0)
    text = log_csv.read_text()
    assert text.endswith("\n") and text.count("\n") >= seen  # rows are written whole, line by line
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    n = 0
    while tlog.recv_match() is not None:
        n += 1
    assert n > 1000
    assert "scenario t = 0" in (tmp_path / "log" / "fly.log").read_text()


@pytest.mark.slow
def test_absurd_state_spoofed_under_the_autopilot_ids_fails_safe_never_a_nonfinite_setpoint(sitl_factory,
                                                                                         tmp_path):
    """App-end fuzz: besides garbage and foreign heartbeats, ODOMETRY under the autopilot's own ids from
    another address with NaN / Inf / 1e30 and stale or future stamps. ``fly`` never sends a non-finite
    setpoint, and the flight's figures are those of ``simulate`` (the spoofer is dropped)."""
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    go = tmp_path / "go"
    port = int(sitl.url.rsplit(":", 1)[1])
    # started now (its imports take a while), flooding once the flight is under way
    intruder = subprocess.Popen([sys.executable, str(HOSTILE_SENDER),
                                 "--port", str(port), "--duration", "60", "--period", "0.002", "--spoof",
                                 "--go-file", str(go)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 100, 60, fly)
        go.touch()
        _, err = fly.communicate(timeout=FLY_TIMEOUT_S)
    finally:
        if fly.poll() is None:
            fly.kill()
        intruder.send_signal(signal.SIGINT)
    out, _ = intruder.communicate(timeout=10)
    summary = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert summary["sent"]["spoofed_state"] >= 50, (summary, err[-1500:])
    # the autopilot's ids from another address are dropped before any listener: the flight goes on as if
    # nothing were sent, and the spoofer gets nothing back
    assert fly.returncode == 0, err[-3000:]
    assert summary["received"] == 0 and "Traceback" not in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert_metrics_agree(doc, simulate_metrics("circle", SUPERVISED))
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    setpoints = 0
    while (msg := tlog.recv_match(type="SET_ACTUATOR_CONTROL_TARGET")) is not None:
        setpoints += 1
        assert all(math.isfinite(c) for c in msg.controls), msg
    assert setpoints > 100
