"""The SITL's MAVLink surface against a real pymavlink client: quad-sitl runs as a subprocess on free
loopback ports (PX4 flavour, real time), every datagram is real."""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from _sitl_harness import Client, armed, custom_main, run_sitl
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.service.sitl_process import diagnostics

# the SITL's streams on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

M = mavlink
HOLD = (4 << 16) | (3 << 24)


@pytest.fixture(scope="module")
def sitl():
    with run_sitl("--param", "COM_DISARM_PRFLT=-1") as s:
        yield s
        assert s.alive(), s.log()


@pytest.fixture(scope="module")
def api(sitl):
    c = Client(sitl.app_port)
    yield c
    c.close()


@pytest.fixture(scope="module")
def gcs(sitl):
    c = Client(sitl.gcs_port)
    yield c
    c.close()


def count(client: Client, msg_type: str, seconds: float) -> int:
    """How many *msg_type* the SITL sends in the next *seconds* of its simulated time: the ATTITUDE stamps
    of the same link are the clock, so a loaded machine that runs the SITL late changes nothing."""
    client.drain()
    t0, n = None, 0
    deadline = time.monotonic() + 10 * seconds + 10  # only against a dead SITL
    while time.monotonic() < deadline:
        m = client.conn.recv_match(type=list({msg_type, "ATTITUDE"}), blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            t = m.time_boot_ms / 1000.0
            if t0 is None:
                t0 = t
            elif t - t0 >= seconds - 1e-9:
                return n
        if t0 is not None and m.get_type() == msg_type:
            n += 1
    raise AssertionError(f"the SITL's ATTITUDE stamps did not advance {seconds} s\n{diagnostics()}")


@pytest.mark.slow
def test_heartbeat_identifies_a_px4_quadrotor_at_1_hz(api):
    hb = api.wait_heartbeat()
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # disarmed
    assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert 2 <= count(api, "HEARTBEAT", 3.2) <= 4


@pytest.mark.slow
def test_both_links_stream_at_their_own_rates(api, gcs):
    assert gcs.wait_heartbeat().autopilot == M.MAV_AUTOPILOT_PX4
    n_api, n_gcs = count(api, "ATTITUDE", 1.0), count(gcs, "ATTITUDE", 1.0)
    assert 40 <= n_api <= 60, n_api  # 50 Hz on the offboard API link
    assert 14 <= n_gcs <= 26, n_gcs  # 20 Hz on the GCS link


@pytest.mark.slow
def test_telemetry_on_the_ground_is_consistent(api):
    lp = api.recv("LOCAL_POSITION_NED")
    assert abs(lp.z) < 1e-6 and abs(lp.vz) < 1e-6
    att = api.recv("ATTITUDE")
    assert abs(att.roll) < 1e-6 and abs(att.pitch) < 1e-6
    gp = api.recv("GLOBAL_POSITION_INT")
    assert gp.lat == round(47.397742e7) and gp.lon == round(8.545594e7)
    assert gp.alt == 488000 and gp.relative_alt == 0
    assert api.recv("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    imu = api.recv("HIGHRES_IMU")
    assert imu.zacc == pytest.approx(-9.8, abs=0.05)  # specific force at rest
    od = api.recv("ODOMETRY")
    assert od.frame_id == M.MAV_FRAME_LOCAL_NED and od.child_frame_id == M.MAV_FRAME_BODY_FRD
    # all stamps are simulated time since boot and agree with each other
    a2 = api.recv("ATTITUDE")
    assert a2.time_boot_ms > att.time_boot_ms


@pytest.mark.slow
def test_arm_and_disarm_are_acked_and_shown_in_the_heartbeat(api):
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = api.wait_heartbeat(timeout=0.5)  # sent at once after the change, not a second later
    assert armed(hb) and hb.system_status == M.MAV_STATE_ACTIVE
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    hb = api.wait_heartbeat(timeout=0.5)
    assert not armed(hb) and hb.system_status == M.MAV_STATE_STANDBY


@pytest.mark.slow
def test_offboard_needs_a_live_stream_when_armed_but_not_when_disarmed(api):
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert api.set_mode_px4(6, armed=True) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert api.wait_heartbeat().custom_mode == HOLD
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert api.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED  # disarmed: mode changes are free
    assert custom_main(api.wait_heartbeat(timeout=0.5)) == 6
    # arming in OFFBOARD without a setpoint stream is refused
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    assert api.set_mode_px4(4, 3) == M.MAV_RESULT_ACCEPTED
    assert api.wait_heartbeat(timeout=0.5).custom_mode == HOLD


@pytest.mark.slow
def test_unknown_and_foreign_commands(api):
    assert api.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED
    with pytest.raises(AssertionError):  # another target system: no ACK at all
        api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=42, timeout=1.2)
    with pytest.raises(AssertionError):  # another component of our system: no ACK either
        api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=25, timeout=0.8)
    assert not armed(api.wait_heartbeat())
    # COMMAND_INT is served too (broadcast target component 0)
    api.drain()
    api.mav.command_int_send(1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                             M.MAVLINK_MSG_ID_HOME_POSITION, math.nan, math.nan, math.nan, 0, 0, math.nan)
    ack = api.recv("COMMAND_ACK", condition=lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = api.recv("HOME_POSITION")
    assert home.latitude == round(47.397742e7) and home.altitude == 488000


@pytest.mark.slow
def test_message_intervals_and_requested_messages(api):
    imu, interval = M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAV_CMD_SET_MESSAGE_INTERVAL
    assert api.command(interval, imu, 10_000.0) == M.MAV_RESULT_ACCEPTED  # 100 Hz
    n = count(api, "HIGHRES_IMU", 1.0)
    assert 80 <= n <= 115, n
    assert api.command(interval, imu, -1) == M.MAV_RESULT_ACCEPTED
    time.sleep(0.1)
    assert count(api, "HIGHRES_IMU", 0.5) == 0
    assert api.command(interval, imu, 0) == M.MAV_RESULT_ACCEPTED
    assert 40 <= count(api, "HIGHRES_IMU", 1.0) <= 60  # back to the configured 50 Hz
    assert api.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE) == M.MAV_RESULT_ACCEPTED
    assert api.recv("MESSAGE_INTERVAL").interval_us == 20_000
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == M.MAV_RESULT_DENIED
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    ver = api.recv("AUTOPILOT_VERSION")
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert ver.flight_sw_version >> 24 == 1
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_UNSUPPORTED


@pytest.mark.slow
def test_parameter_protocol(gcs):
    gcs.drain()
    gcs.mav.param_request_list_send(1, 1)
    first = gcs.recv("PARAM_VALUE")
    values = {first.param_id: first}
    while len(values) < first.param_count:
        m = gcs.recv("PARAM_VALUE", timeout=2.0)
        values[m.param_id] = m
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T", "MPC_THR_HOVER", "SITL_REJ_CNT",
            "SITL_ROTOR_MAX", "SITL_LOCKSTEP_T"} <= set(values)
    assert sorted(m.param_index for m in values.values()) == list(range(first.param_count))
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(0.6 * 9.8 / 14.52, abs=1e-4)
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    # PX4 encodes int32 parameters bytewise in the float
    rc = values["COM_OBL_RC_ACT"]
    assert rc.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", rc.param_value))[0] == 4
    assert gcs.param_set("COM_OF_LOSS_T", 1.5) == pytest.approx(1.5)
    assert gcs.param_get("COM_OF_LOSS_T").param_value == pytest.approx(1.5)
    assert gcs.param_set("COM_OF_LOSS_T", 1.0) == pytest.approx(1.0)
    # out of range and read-only values are refused: the unchanged value comes back, with a reason
    assert gcs.param_set("COM_OF_LOSS_T", 1000.0) == pytest.approx(1.0)
    gcs.drain()
    gcs.mav.param_set_send(1, 1, b"SITL_ROTOR_MAX", 5.0, M.MAV_PARAM_TYPE_REAL32)
    text = gcs.recv("STATUSTEXT", condition=lambda m: "read-only" in m.text)  # sent before the value
    assert "SITL_ROTOR_MAX" in text.text
    assert gcs.recv("PARAM_VALUE", condition=lambda m: m.param_id == "SITL_ROTOR_MAX").param_value == 1100.0
    gcs.drain()
    gcs.mav.param_request_read_send(1, 1, b"", 0)  # by index
    assert gcs.recv("PARAM_VALUE", condition=lambda m: m.param_index == 0).param_count == first.param_count


@pytest.mark.slow
def test_timesync_ping_ftp_and_missions(api):
    api.drain()
    api.mav.timesync_send(0, 123456789)
    ts = api.recv("TIMESYNC", condition=lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0
    api.mav.ping_send(42, 7, 0, 0)
    ping = api.recv("PING", condition=lambda m: m.seq == 7)
    assert ping.time_usec == 42 and ping.target_system == 255 and ping.target_component == 190
    # MAVLink FTP: open the parameter file -> NAK (no FTP), so MAVProxy falls back to PARAM at once
    req = bytes(struct.pack("<HBBBBBBI", 11, 0, 4, 15, 0, 0, 0, 0) + b"@PARAM/param.pck")
    api.mav.file_transfer_protocol_send(0, 1, 1, list(req + bytes(251 - len(req))))
    ftp = api.recv("FILE_TRANSFER_PROTOCOL")
    seq, _sess, opcode, size, req_opcode = struct.unpack("<HBBBB", bytes(ftp.payload[:6]))
    assert (seq, opcode, size, req_opcode) == (12, 129, 1, 4)
    assert ftp.payload[12] == 10  # FileNotFound
    api.mav.mission_request_list_send(1, 1, 0)
    assert api.recv("MISSION_COUNT").count == 0


def _raw_peer(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def _frames(sock: socket.socket, seconds: float) -> list[bytes]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            out.append(sock.recv(65535))
        except TimeoutError:
            pass
    return out


@pytest.mark.slow
def test_several_clients_and_mavlink1_peers(sitl):
    """A MAVLink 1 peer is answered in MAVLink 1; a MAVLink 2 peer beside it keeps getting MAVLink 2."""
    bind_port = sitl.ports["offboard"][0]
    enc1 = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    enc2 = mavlink.MAVLink(None, srcSystem=251, srcComponent=190)
    p1, p2 = _raw_peer(bind_port), _raw_peer(bind_port)
    try:
        hb = enc1.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        p1.sendto(hb.pack(enc1, force_mavlink1=True), ("127.0.0.1", bind_port))
        p2.sendto(enc2.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc2),
                  ("127.0.0.1", bind_port))
        cmd = enc1.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                       0, 0, 0, 0, 0, 0)
        p1.sendto(cmd.pack(enc1, force_mavlink1=True), ("127.0.0.1", bind_port))
        f1, f2 = _frames(p1, 1.2), _frames(p2, 0.3)
        assert f1 and f2
        assert all(f[0] == mavlink.PROTOCOL_MARKER_V1 for f in f1)
        assert all(f[0] == mavlink.PROTOCOL_MARKER_V2 for f in f2)
        parser = mavlink.MAVLink(None)
        msgs = [m for f in f1 for m in (parser.parse_buffer(f) or [])]
        types = {m.get_type() for m in msgs}
        assert {"HEARTBEAT", "ATTITUDE", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= types
        assert "ODOMETRY" not in types  # id 331 does not exist in MAVLink 1
    finally:
        p1.close()
        p2.close()
