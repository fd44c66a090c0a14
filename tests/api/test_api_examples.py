"""The three example scripts of quad_offboard/examples, run as a user runs them (``python -m
quad_offboard.examples.NAME``) against the bundled SITL process (PX4 and ArduPilot flavours) over real
MAVLink datagrams on loopback, in lockstep and in real time. Asserted on the flight's own records (the
controller log, in vehicle time) and on the SITL's log of its modes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quad_offboard.logs.controller_log import read_controller_log
from quad_offboard.service.sitl_process import running_sitl

REPO = Path(__file__).resolve().parents[2]
EXAMPLE_TIMEOUT_S = 420.0

LOCKSTEP = [(name, flavour) for name in ("square", "figure8", "moving_target") for flavour in ("px4", "ardupilot")]
REALTIME = [("figure8", "px4"), ("square", "ardupilot")]


def run_example(name: str, flavour: str, lockstep: bool, tmp: Path) -> tuple[subprocess.CompletedProcess, str]:
    extra = ("--flavour", flavour) if flavour == "ardupilot" else ()
    with running_sitl(None, lockstep=lockstep, extra=extra, log_path=tmp / "sitl.log") as sitl:
        cmd = [sys.executable, "-m", f"quad_offboard.examples.{name}", "--connect", sitl.url,
               "--autopilot", flavour, "--log", str(tmp / "log")]
        if lockstep:
            cmd.append("--lockstep")
        # on a loaded 2-core machine a starved SITL is slow, not lost: a 1 s telemetry timeout (as the fly
        # tests use for flights that do not test the watchdog) and 2 s of lockstep wall silence
        lenient = tmp / "lenient-watchdog.yaml"
        lenient.write_text("safety:\n  telemetry_timeout_s: 1.0\n  lockstep_link_timeout_s: 2.0\n")
        cmd += ["--config", str(lenient)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=EXAMPLE_TIMEOUT_S,
                              stdin=subprocess.DEVNULL, env=env, cwd=tmp)
    return proc, (tmp / "sitl.log").read_text()


def check_flight(name: str, flavour: str, proc: subprocess.CompletedProcess, sitl_log: str, tmp: Path,
                 max_error_m: float = 0.02) -> None:
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:] + sitl_log[-2000:]
    fly_log = (tmp / "log" / "fly.log").read_text()
    offboard = "GUIDED_NOGPS" if flavour == "ardupilot" else "OFFBOARD"
    assert f"armed and in {offboard} (heartbeat)" in fly_log
    if flavour == "ardupilot":  # taken off in GUIDED by the autopilot, then the loop in GUIDED_NOGPS
        assert "take-off to 2.50 m accepted (GUIDED)" in fly_log
        assert sitl_log.index("-> GUIDED at") < sitl_log.index("GUIDED -> GUIDED_NOGPS")
    rec = read_controller_log(tmp / "log" / "controller_log.csv")
    pos = rec.x[:, 0:3]
    err = np.linalg.norm(rec.y[:, 0:3] - rec.y_d[:, 0:3], axis=1)
    assert err.max() < max_error_m, f"max tracking error {err.max():.4f} m"
    np.testing.assert_allclose(-pos[:, 2].mean(), 2.5, atol=0.05)
    if name == "square":
        for corner in ((2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)):
            dist = np.hypot(pos[:, 0] - corner[0], pos[:, 1] - corner[1]).min()
            assert dist < 0.1, f"corner {corner} missed by {dist:.3f} m"
        assert "-- flight completed" in proc.stdout
    if name == "figure8":
        assert pos[:, 0].max() > 0.9 and pos[:, 0].min() < -0.9, "figure-8 north extent"
        assert pos[:, 1].max() > 0.4 and pos[:, 1].min() < -0.4, "figure-8 east extent"
        hold = "AUTO.LOITER" if flavour == "px4" else "LOITER"
        assert f"-> {hold}" in sitl_log.split(offboard)[-1], "handed back to the autopilot's hold"
        assert "hold confirmed" in fly_log
        assert "(supervisor ok)" in proc.stdout  # the controller state read at the hold
    if name == "moving_target":
        assert proc.stdout.count("-- target seen") == 12
    if name in ("square", "moving_target"):
        assert "landed and disarmed" in fly_log
        assert "Disarmed" in sitl_log.split("LAND")[-1]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "flavour"), LOCKSTEP)
def test_example_lockstep(name: str, flavour: str, tmp_path: Path) -> None:
    proc, sitl_log = run_example(name, flavour, True, tmp_path)
    check_flight(name, flavour, proc, sitl_log, tmp_path)


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize(("name", "flavour"), REALTIME)
def test_example_real_time(name: str, flavour: str, tmp_path: Path) -> None:
    proc, sitl_log = run_example(name, flavour, False, tmp_path)
    # real time on a shared machine: at load 6 on 2 cores stalls of the loop (23 ms) and of the SITL's
    # pacing (60-180 ms late) moved the vehicle 10-36 cm off its reference; in lockstep the same flights
    # stay within millimetres. Here the flight must complete, reach every corner and stay within 0.5 m.
    check_flight(name, flavour, proc, sitl_log, tmp_path, max_error_m=0.5)
