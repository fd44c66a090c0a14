"""End to end, the supervisor and the watchdogs: the SITL killed, telemetry frozen, the geofence, the
adaptation alarm, the demo on SIGTERM, the real-time deadline grid (fly and the SITL as real processes)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _fly_harness import (
    FLY_TIMEOUT_S,
    SUPERVISED,
    fly_command,
    run_fly,
    wait_rows,
)

from quad_offboard.logs.controller_log import read_controller_log


@pytest.mark.slow
def test_sitl_killed_mid_flight_is_detected_by_the_link_watchdog(sitl_factory, tmp_path):
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        os.kill(sitl.proc.pid, signal.SIGKILL)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 4, err[-2000:]
    assert "link to the autopilot lost" in err and "telemetry timeout" in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe_kind"] == "telemetry"
    # the watchdog's own account (lockstep: wall silence against lockstep_link_timeout_s, polled every
    # 10 ms): it fired on the silence, not earlier, and at its first look past the limit
    silent, limit = map(float, re.search(r"nothing from the autopilot for ([0-9.]+) s of wall time in lockstep "
                                         r"\(limit ([0-9.]+) s\)", err).groups())
    assert limit < silent < limit + 0.1, (silent, limit)
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")  # complete: summary written
    assert rec.summary["failsafe"].startswith("telemetry") and len(rec) == doc["ticks"] >= 300
    assert "telemetry timeout" in (tmp_path / "log" / "fly.log").read_text()
    from pymavlink import mavutil  # the .tlog reads to its end, with the flight's setpoints in it

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    types = set()
    while (msg := tlog.recv_match()) is not None:
        types.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG"} <= types


@pytest.mark.slow
def test_frozen_telemetry_makes_the_supervisor_land(sitl_factory, tmp_path):
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        os.kill(sitl.proc.pid, signal.SIGSTOP)  # the autopilot freezes: no telemetry, no answers
        time.sleep(0.8)
        os.kill(sitl.proc.pid, signal.SIGCONT)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
        os.kill(sitl.proc.pid, signal.SIGCONT)
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert fly.returncode == 3, err[-2000:]
    assert doc["failsafe_kind"] == "telemetry" and doc["hand_back_confirmed"] is True
    assert "LAND confirmed" in (tmp_path / "log" / "fly.log").read_text() or "land confirmed" in \
        (tmp_path / "log" / "fly.log").read_text()


@pytest.mark.slow
def test_geofence_breach_commands_hold(sitl_factory, tmp_path):
    cfg = tmp_path / "tight.yaml"
    cfg.write_text("safety:\n  geofence_half_extent_m: [2.0, 0.3]\n")
    sitl = sitl_factory("circle")
    proc, doc = run_fly(sitl, "circle", tmp_path, "--config", str(cfg), controller=SUPERVISED)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert doc["failsafe_kind"] == "geofence"
    east = float(re.search(r"east ([+-]\d+\.\d+) m", doc["failsafe"]).group(1))
    assert abs(east) >= 0.295
    assert doc["hand_back_confirmed"] is True
    assert "hold" in doc["failsafe"]
    assert "mode HOLD confirmed" in (tmp_path / "log" / "fly.log").read_text()


def _processes_with(text: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.slow
def test_demo_on_sigterm_lands_and_stops_its_sitl(tmp_path):
    log = tmp_path / "demo"
    demo = subprocess.Popen([sys.executable, "-m", "quad_offboard", "demo", "--headless", "--lockstep",
                             "--controller", SUPERVISED, "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        wait_rows(log / "controller_log.csv", 200, 60, demo)
        ready = next(line for line in (log / "fly.log").read_text().splitlines() if "link open" in line)
        port = re.search(r"udpin://127\.0\.0\.1:(\d+)", ready).group(1)
        assert _processes_with(f"--offboard-remote {port}"), "the SITL child should be running"
        demo.send_signal(signal.SIGTERM)
        out, err = demo.communicate(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 143, err[-2000:]
    text = (log / "fly.log").read_text()
    assert "SIGTERM received" in text and "mode LAND confirmed in the heartbeat" in text
    assert not _processes_with(f"--offboard-remote {port}"), "the SITL child must be stopped"


@pytest.mark.realtime
@pytest.mark.slow
def test_real_time_flight_keeps_its_deadline_grid(sitl_factory, tmp_path):
    """Not lockstep: the SITL runs on the wall clock, the loop on absolute deadlines (no drift)."""
    sitl = sitl_factory("hover", lockstep=False)
    cmd = [a for a in fly_command(sitl, "hover", tmp_path, "--duration", "2", controller=SUPERVISED)
           if a != "--lockstep"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=FLY_TIMEOUT_S,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["lockstep"] is False and doc["failsafe"] is None
    assert doc["ticks"] + doc["timing"]["loop_overruns"] == 501  # t = 0, 4 ms, ..., 2 s
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    span_ms = float(np.nansum(rec.timing["loop_dt_ms"]))  # wall time from the first to the last tick
    assert span_ms == pytest.approx(2000.0, abs=15.0)  # the grid, not 500 x (4 ms + lateness)


@pytest.mark.slow
def test_adaptation_bound_alarm_holds_when_configured(sitl_factory, tmp_path):
    """||Theta - Theta_0|| above ``theta_dev_max`` is an adaptation alarm; here configured to hold."""
    cfg = tmp_path / "alarm.yaml"
    cfg.write_text("safety:\n  theta_dev_max: 0.005\n  on_adaptation_alarm: hold\n")
    sitl = sitl_factory("circle")
    proc, doc = run_fly(sitl, "circle", tmp_path, "--config", str(cfg))
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert doc["failsafe_kind"] == "adaptation" and "above 0.005" in doc["failsafe"]
    assert doc["hand_back_confirmed"] is True and doc["ticks"] < 1000
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    # the tick whose parameters crossed the bound was not sent: every flown tick is within it
    assert 0 < rec.diagnostics["theta_dev_norm"].max() <= 0.005
