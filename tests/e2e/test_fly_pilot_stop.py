"""A pilot's stop is not a failsafe: Ctrl-C (SIGINT) mid-flight lands, exits 130, and the JSON, the
controller log's summary and ``quad-offboard report`` (exit 1 = failsafe) all say so.

Real processes on loopback: ``quad-sitl --lockstep`` on a free port and ``quad-offboard fly``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from _fly_harness import wait_rows

from quad_offboard.logs.controller_log import read_controller_log
from quad_offboard.service.sitl_process import start_sitl


@pytest.mark.slow
def test_sigint_mid_flight_is_a_pilot_stop_not_a_failsafe(tmp_path):
    sitl = start_sitl("hover", lockstep=True, log_path=tmp_path / "sitl.log")
    log = tmp_path / "log"
    fly = subprocess.Popen(
        [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", "hover",
         "--lockstep", "--headless", "--controller", "fixed", "--log", str(log),
         "--json", str(tmp_path / "fly.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        wait_rows(log / "controller_log.csv", 200, 60, fly)
        fly.send_signal(signal.SIGINT)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
        sitl.stop()
    assert fly.returncode == 130, err[-2000:]
    assert "interrupted (SIGINT received): land confirmed" in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe"] is None and doc["failsafe_kind"] is None
    assert doc["stopped_by"].startswith("signal: SIGINT received")
    rec = read_controller_log(log / "controller_log.csv")
    assert rec.summary["failsafe"] is None and rec.summary["stopped_by"].startswith("signal: SIGINT")
    rep = subprocess.run([sys.executable, "-m", "quad_offboard", "report", str(log / "controller_log.csv"),
                          "--json", "-"], capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert json.loads(rep.stdout)["failsafe"] is None
