"""``quad-offboard fly`` on an ArduPilot vehicle standing on the ground: GUIDED, arm, MAV_CMD_NAV_TAKEOFF,
the autopilot's climb, a GUIDED position target to the scenario's start point, then GUIDED_NOGPS and the
controller (the bundled SITL's ArduPilot flavour as a separate process, lockstep, real datagrams)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from quad_offboard.logs.controller_log import read_controller_log
from quad_offboard.service.sitl_process import running_sitl

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_fly_takes_off_in_guided_then_flies_guided_nogps(tmp_path: Path) -> None:
    scenario = tmp_path / "low-hover.yaml"  # start point 0.3 m north, 0.2 m east of home, 2 m up
    scenario.write_text("duration_s: 1.0\nmetrics: path\nspawn_altitude_m: 2.0\n"
                        "initial_state: {position_m: [0.3, 0.2, 0.0]}\nreference: {type: hover}\n")
    with running_sitl(None, lockstep=True, extra=("--flavour", "ardupilot"), log_path=tmp_path / "sitl.log") as sitl:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        proc = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario",
                               str(scenario), "--output", "rates", "--lockstep", "--headless", "--log",
                               str(tmp_path / "log"), "--json", str(tmp_path / "fly.json")],
                              capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    fly_log = (tmp_path / "log" / "fly.log").read_text()
    assert "take-off to 2.00 m accepted (GUIDED)" in fly_log and "take-off done" in fly_log
    sitl_log = (tmp_path / "sitl.log").read_text()
    guided, nogps = sitl_log.index("LOITER -> GUIDED at"), sitl_log.index("GUIDED -> GUIDED_NOGPS")
    assert guided < sitl_log.index("Armed") < nogps
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")  # t = 0 at the start point
    assert abs(rec.x[0, 0] - 0.3) < 0.1 and abs(rec.x[0, 1] - 0.2) < 0.1 and abs(rec.x[0, 2]) < 0.1  # scenario frame
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["completed"] and doc["ticks"] == 251
