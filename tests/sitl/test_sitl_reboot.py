"""MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN against the SITL subprocess with a real pymavlink client: a reboot
clears a crash (as restarting PX4 SITL does) and is refused while armed; shutdown ends the process."""

from __future__ import annotations

import pytest
from _sitl_harness import Client, armed, run_sitl
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# the SITL on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

M = mavlink
FORCE = 21196  # ARM_DISARM param2: force


@pytest.fixture
def sitl():
    with run_sitl("--speed", "4", "--param", "COM_DISARM_PRFLT=-1", gcs=False) as s:
        yield s


@pytest.mark.slow
def test_reboot_clears_a_crash_and_is_refused_while_armed(sitl):
    api = Client(sitl.app_port)
    try:
        assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert api.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_DENIED
        text = api.recv("STATUSTEXT", 3.0, lambda m: "Reboot denied" in m.text)
        assert "disarm first" in text.text
        assert api.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        api.recv("LOCAL_POSITION_NED", 20.0, lambda m: m.z < -2.0)
        # motors off in the air: the vehicle falls and crashes
        assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE) == M.MAV_RESULT_ACCEPTED
        api.recv("STATUSTEXT", 10.0, lambda m: "Crash detected" in m.text)
        assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
        # reboot: the crash is cleared, the vehicle is back at home on the ground, arming works again
        assert api.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
        hb = api.wait_heartbeat(lambda m: m.system_status == M.MAV_STATE_STANDBY, timeout=5.0)
        assert not armed(hb)
        pos = api.recv("LOCAL_POSITION_NED", 3.0)
        assert abs(pos.x) < 0.05 and abs(pos.y) < 0.05 and abs(pos.z) < 0.05, pos
        assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        assert "rebooted at sim t=" in sitl.log()
    finally:
        api.close()


@pytest.mark.slow
def test_shutdown_ends_the_sitl(sitl):
    api = Client(sitl.app_port)
    try:
        assert api.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 7) == M.MAV_RESULT_UNSUPPORTED
        assert api.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2) == M.MAV_RESULT_ACCEPTED
        assert sitl.proc.wait(timeout=10) == 0, sitl.log()
    finally:
        api.close()
