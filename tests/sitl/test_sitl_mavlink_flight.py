"""Flights against the SITL subprocess with a pymavlink client, in real time: offboard loss
failsafe (hold within COM_OF_LOSS_T + 0.2 s, then land and auto-disarm), a scenario spawned in the
air and held until offboard engages, and the ArduPilot flavour (GUIDED_NOGPS, GUID_TIMEOUT, LAND)."""

from __future__ import annotations

import re
import time

import pytest
from _sitl_harness import Client, armed, custom_main, run_sitl
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# flights against the SITL on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

M = mavlink
HOVER = 0.6 * 9.8 / 14.52
HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


def stream(c: Client, thrust: float, seconds: float | None = None, until=None, timeout: float = 10.0,
           rate_hz: float = 50.0):
    """Send level-attitude setpoints at *rate_hz* while reading LOCAL_POSITION_NED, for *seconds* or
    until ``until(local_position)``; returns the last LOCAL_POSITION_NED."""
    t0 = time.monotonic()
    nxt = t0
    last = None
    while True:
        now = time.monotonic()
        if now >= nxt:
            c.mav.set_attitude_target_send(0, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)
            nxt += 1.0 / rate_hz
        m = c.conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True,
                              timeout=max(0.0, min(nxt - time.monotonic(), 0.02)))
        if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            c.heartbeat = m
        elif m is not None and m.get_type() == "LOCAL_POSITION_NED":
            last = m
            if until is not None and until(m):
                return m
        if seconds is not None and now - t0 >= seconds:
            return last
        if now - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s (last {last})")


def mode_change_time(sitl, mode: str, after: str, timeout: float = 3.0) -> float:
    """Simulated time of the SITL's logged change from *after* into *mode* ("mode A -> B at sim t=T s";
    PX4 names HOLD AUTO.LOITER)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.findall(rf"mode {re.escape(after)} -> {re.escape(mode)} at sim t=([0-9.]+) s", sitl.log())
        if found:
            return float(found[-1])
        time.sleep(0.02)
    raise AssertionError(f"no change into {mode} in the SITL log:\n{sitl.log()[-2000:]}")


@pytest.mark.slow
def test_offboard_loss_fails_safe_to_hold_then_lands_and_disarms():
    with run_sitl("--param", "COM_FAIL_ACT_T=0.5", "--param", "MPC_LAND_SPEED=1.5",
                     "--param", "COM_DISARM_LAND=0.5", gcs=False) as sitl:
        c = Client(sitl.app_port)
        stream(c, HOVER * 0.5, seconds=0.5)  # a live stream before OFFBOARD, as PX4 wants
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert c.set_mode_px4(6, armed=True) == M.MAV_RESULT_ACCEPTED
        stream(c, HOVER + 0.1, until=lambda m: m.z < -1.5)
        lp = stream(c, HOVER, seconds=0.5)
        # simulated time, not wall time: the newest telemetry stamp when the last setpoint went out (the
        # SITL got that setpoint at this time or later) against the SITL's own log of the mode change
        t_last = lp.time_boot_ms / 1000.0
        hb = c.wait_heartbeat(lambda m: custom_main(m) != 6, timeout=3.0)
        t_hold = mode_change_time(sitl, "AUTO.LOITER", after="OFFBOARD")
        # the telemetry read after the last setpoint may be up to a stream period (20 ms) newer than it
        assert t_hold - t_last >= 1.0 - 0.025, "must not fail safe before COM_OF_LOSS_T (1 s)"
        assert t_hold - t_last <= 1.0 + 0.2, f"left OFFBOARD {t_hold - t_last:.3f} s after the last setpoint"
        assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_CRITICAL and armed(hb)
        assert c.wait_heartbeat(lambda m: m.custom_mode == LAND, timeout=2.0)
        hb = c.wait_heartbeat(lambda m: not armed(m), timeout=15.0)
        lp = c.recv("LOCAL_POSITION_NED")
        assert abs(lp.z) < 0.05 and abs(lp.vz) < 0.05
        assert c.recv("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
        c.close()
        assert sitl.alive()


@pytest.mark.slow
def test_scenario_spawns_in_the_air_and_holds_until_armed_and_offboard():
    with run_sitl("--scenario", "hover", gcs=False) as sitl:
        assert "scenario=hover" in sitl.ready_line
        c = Client(sitl.app_port)
        a = c.recv("LOCAL_POSITION_NED")
        att = c.recv("ATTITUDE")
        assert (a.x, a.y, a.z) == (0.3, -0.3, -9.7) or abs(a.z + 9.7) < 1e-4  # origin 10 m up + initial_state
        assert abs(att.yaw - 0.17453) < 1e-3
        assert c.recv("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
        stream(c, 0.0, seconds=0.6)  # zero thrust, but held: nothing moves until offboard engages
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        b = stream(c, 0.0, seconds=0.6)
        assert abs(b.z - a.z) < 1e-4 and abs(b.vz) < 1e-6
        assert c.set_mode_px4(6, armed=True) == M.MAV_RESULT_ACCEPTED
        d = stream(c, 0.0, seconds=0.5)  # released at scenario t = 0: free fall
        assert d.vz > 3.0 and d.z > a.z + 0.5
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
        c.close()
        assert "scenario t = 0" in sitl.log()


@pytest.mark.slow
def test_ardupilot_flavour_guided_nogps_timeout_and_land():
    with run_sitl("--flavour", "ardupilot", "--param", "GUID_TIMEOUT=0.5", "--param", "DISARM_DELAY=1",
                     "--param", "LAND_SPEED=150", "--speed", "2", gcs=False) as sitl:
        c = Client(sitl.app_port)
        hb = c.wait_heartbeat()
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 5  # LOITER
        # (how closely --speed 2 keeps twice real time is a figure of bench/bench_sitl.py, not asserted here)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 20) == M.MAV_RESULT_ACCEPTED
        assert c.wait_heartbeat(lambda m: m.custom_mode == 20, timeout=0.5)
        stream(c, HOVER * 0.5, seconds=0.3)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        stream(c, HOVER + 0.1, until=lambda m: m.z < -2.0)
        stream(c, HOVER, seconds=0.3)
        # stop sending: after GUID_TIMEOUT it levels and holds altitude, staying in GUIDED_NOGPS
        text = c.recv("STATUSTEXT", timeout=2.0, condition=lambda m: "timed out" in m.text)
        assert text is not None
        time.sleep(1.0)
        c.drain()
        z1 = c.recv("LOCAL_POSITION_NED", timeout=8.0, condition=lambda m: abs(m.vz) < 0.1).z
        time.sleep(0.5)  # 1 s of simulated time at --speed 2
        c.drain()
        held = c.recv("LOCAL_POSITION_NED")
        assert c.wait_heartbeat().custom_mode == 20
        assert z1 < -2.0 and abs(held.z - z1) < 0.3 and abs(held.vz) < 0.3, (z1, held)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED
        assert c.wait_heartbeat(lambda m: not armed(m), timeout=15.0).custom_mode == 9
        c.close()
        assert sitl.alive()
