"""The lockstep contract of docs/lockstep.md, against ``quad-sitl --lockstep`` as a subprocess with a
minimal pymavlink client: one tick per setpoint, exact simulated time, stale setpoints ignored, time
frozen (but commands answered) while no setpoint arrives, keep-alive re-sends."""

from __future__ import annotations

import re
import signal
import time

import pytest
from _sitl_harness import Client, armed, custom_main, param_int, run_sitl
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
T_US = 4000
HOVER = 0.6 * 9.8 / 14.52


def tick(c: Client, after_ms: int | None, timeout: float = 3.0) -> tuple[mavlink.MAVLink_message, ...]:
    """Wait for a tick burst newer than *after_ms*: returns (ATTITUDE, ODOMETRY, LOCAL_POSITION_NED)."""
    burst: dict[str, mavlink.MAVLink_message] = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.conn.recv_match(type=["ATTITUDE", "ODOMETRY", "LOCAL_POSITION_NED"], blocking=True, timeout=0.2)
        if m is None:
            continue
        stamp = m.time_usec // 1000 if m.get_type() == "ODOMETRY" else m.time_boot_ms
        if after_ms is not None and stamp <= after_ms:
            continue
        burst[m.get_type()] = m
        if m.get_type() == "LOCAL_POSITION_NED":  # the last message of a burst
            return burst.get("ATTITUDE"), burst.get("ODOMETRY"), m
    raise AssertionError(f"no tick burst after {after_ms} ms within {timeout} s")


def setpoint(c: Client, stamp_ms: int, thrust: float = 0.2) -> None:
    c.mav.set_attitude_target_send(stamp_ms, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)


def repeated_bursts(sitl, timeout: float = 5.0) -> int:
    """The SITL's count of repeated tick bursts, from the status line SIGUSR1 makes it log."""
    before = sitl.log().count("repeated bursts")
    sitl.proc.send_signal(signal.SIGUSR1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        log = sitl.log()
        if log.count("repeated bursts") > before:
            return int(re.findall(r"repeated bursts (\d+)", log)[-1])
        time.sleep(0.02)
    raise AssertionError(f"no status line within {timeout} s:\n{sitl.log()[-2000:]}")


@pytest.fixture(scope="module")
def sitl():
    with run_sitl("--lockstep", gcs=False) as s:
        yield s


@pytest.fixture(scope="module")
def client(sitl):
    c = Client(sitl.app_port)
    yield c
    c.close()


@pytest.mark.slow
def test_1000_ticks_advance_exactly_1000_periods(client):
    att, odo, lp = tick(client, None)
    assert lp.time_boot_ms == 0 and odo.time_usec == 0  # nothing advances before the first setpoint
    start = odo.time_usec
    t0 = time.monotonic()
    for k in range(1000):
        setpoint(client, lp.time_boot_ms)
        att, odo, lp = tick(client, lp.time_boot_ms)
        assert att.time_boot_ms == lp.time_boot_ms and odo.time_usec == start + (k + 1) * T_US
    wall = time.monotonic() - t0
    assert odo.time_usec - start == 1000 * T_US and lp.time_boot_ms == 4000
    assert client.param_get("SITL_LOCKSTEP_T").param_value == pytest.approx(0.004)
    print(f"lockstep: 1000 ticks (4.0 s simulated) in {wall:.2f} s wall")


@pytest.mark.slow
def test_stale_or_duplicate_setpoints_do_not_advance_time(client):
    _, odo, lp = tick(client, None)
    now_ms = lp.time_boot_ms
    before = param_int(client.param_get("SITL_LS_STALE"))
    setpoint(client, now_ms - 4)  # the previous tick's stamp: stale
    setpoint(client, now_ms - 8)
    time.sleep(0.3)
    client.drain()
    assert param_int(client.param_get("SITL_LS_STALE")) - before == 2
    setpoint(client, now_ms)  # the expected stamp advances exactly one tick
    _, odo2, lp2 = tick(client, now_ms)
    assert odo2.time_usec == odo.time_usec + T_US
    setpoint(client, now_ms)  # a duplicate of the one just used is stale now
    with pytest.raises(AssertionError):
        tick(client, lp2.time_boot_ms, timeout=0.5)


@pytest.mark.slow
def test_time_is_frozen_without_setpoints_but_commands_are_answered(client):
    client.drain()
    _, odo, lp = tick(client, None, timeout=2.5)  # a keep-alive burst (re-sent every 1 s wall)
    t0 = time.monotonic()
    _, odo_again, _ = tick(client, None, timeout=2.5)
    assert odo_again.time_usec == odo.time_usec and time.monotonic() - t0 > 0.5  # same stamp, ~1 s later
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = client.wait_heartbeat(armed, timeout=1.0)  # sent at once, though time does not move
    assert armed(hb)
    client.mav.timesync_send(0, 777)
    ts = client.recv("TIMESYNC", condition=lambda m: m.ts1 == 777)
    assert ts.tc1 == odo.time_usec * 1000  # simulated time, in ns
    # a lockstep flight: offboard, climb above hover thrust, every stamp in simulated time
    assert client.set_mode_px4(6, armed=True) == M.MAV_RESULT_ACCEPTED
    assert custom_main(client.wait_heartbeat(lambda m: custom_main(m) == 6, timeout=1.0)) == 6
    z0 = lp.z
    for _ in range(250):  # 1 s simulated
        setpoint(client, lp.time_boot_ms, HOVER + 0.15)
        _, _, lp = tick(client, lp.time_boot_ms)
    assert lp.time_boot_ms == odo.time_usec // 1000 + 1000
    assert lp.z < z0 - 0.5  # climbed
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED


@pytest.mark.slow
def test_a_stale_answer_of_the_controller_repeats_the_tick_burst_at_once(client, sitl):
    """A lost tick burst: the client answers the previous tick again and gets burst k again at once,
    not after the 1 s keep-alive (a lost datagram must not end in a telemetry timeout). Asserted on
    the SITL's own count of repeated bursts, not on how soon the burst arrives in wall time."""
    _, _, lp = tick(client, None)
    setpoint(client, lp.time_boot_ms)
    _, _, lp = tick(client, lp.time_boot_ms)  # the client is the controller; now at tick k
    repeats = repeated_bursts(sitl)
    client.drain()
    setpoint(client, lp.time_boot_ms - 4)  # its answer to tick k-1 again: "I never got burst k"
    _, odo, lp2 = tick(client, lp.time_boot_ms - 1)
    assert lp2.time_boot_ms == lp.time_boot_ms and odo.time_usec == lp.time_boot_ms * 1000
    assert repeated_bursts(sitl) == repeats + 1  # sent because of the stale answer, not by the keep-alive


@pytest.mark.slow
def test_the_burst_leaves_out_what_the_client_switched_off(client):
    """A client that reads the state from ODOMETRY switches the other three off: one message a tick."""
    off = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    try:
        for mid in off:
            assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == M.MAV_RESULT_ACCEPTED
        client.drain()
        odo = client.conn.recv_match(type="ODOMETRY", blocking=True, timeout=3.0)  # keep-alive or burst
        assert odo is not None
        now_ms = odo.time_usec // 1000
        setpoint(client, now_ms)
        seen = []
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            m = client.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                                  "ODOMETRY"):
                seen.append((m.get_type(), getattr(m, "time_boot_ms", None) or m.time_usec // 1000))
        assert ("ODOMETRY", now_ms + 4) in seen
        assert not [s for s in seen if s[0] != "ODOMETRY"], seen
    finally:
        for mid in off:  # back to the defaults: the full burst for the other tests of the module
            client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0)
