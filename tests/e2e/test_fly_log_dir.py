"""``fly --log DIR`` flown twice into the same DIR: every file holds the last flight only (the .tlog was
appended to while controller_log.csv and fly.log were rewritten, so the three disagreed).

Real processes on loopback: ``quad-sitl --lockstep`` on a free port and ``quad-offboard fly``.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from quad_offboard.service.sitl_process import start_sitl


def _fly(tmp_path, log, n: int) -> None:
    sitl = start_sitl("hover", lockstep=True, log_path=tmp_path / f"sitl{n}.log")
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", "hover",
             "--lockstep", "--headless", "--controller", "fixed", "--duration", "0.5", "--end", "hold",
             "--log", str(log)], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    finally:
        sitl.stop()
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.slow
def test_a_reused_log_dir_holds_only_the_last_flight(tmp_path):
    from pymavlink import mavutil

    log = tmp_path / "log"
    _fly(tmp_path, log, 1)
    t_second = time.time()
    _fly(tmp_path, log, 2)
    tlog = mavutil.mavlink_connection(str(log / "flight.tlog"))
    first_stamp, heartbeats = None, 0
    while (msg := tlog.recv_match()) is not None:
        if first_stamp is None:
            first_stamp = msg._timestamp
        heartbeats += msg.get_type() == "HEARTBEAT"
    assert first_stamp is not None and heartbeats > 0
    assert first_stamp >= t_second, "the .tlog still starts with the first flight"
    assert (log / "fly.log").read_text().count("link open") == 1
