"""In-process checks of the SITL's MAVLink pieces on simulated time: parameter encoding, stream
scheduling, the autopilot's offboard proof of life and failsafe timing, setpoint decoding, config
errors. (The same behaviour over real sockets is in the other test_sitl_mavlink* files.)"""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.config import ConfigError
from quad_offboard.vehicle.params import load_vehicle
from sitl.autopilot import Autopilot, px4_custom_mode
from sitl.cli import _parse_params, build_parser, resolve_config
from sitl.config import LinkConfig, SitlConfig, load_sitl_config
from sitl.endpoint import MAX_PEERS, Link, parse_hostport
from sitl.params import ParamTable, ardupilot_specs, px4_specs
from sitl.setpoints import ActuatorSetpoint, AttitudeSetpoint, IdleSetpoint, LandSetpoint, RatesSetpoint
from sitl.streams import StreamScheduler
from sitl.vehicle import HomeConfig, Measurement

M = mavlink
ENC = mavlink.MAVLink(None, 255, 190)
VEH = load_vehicle("paper")


def table(flavour: str = "px4") -> ParamTable:
    common = dict(hover_throttle_truth=VEH.hover_throttle, rotor_min=0.0, rotor_max=1100.0, motor_tau_s=0.02,
                  thrust_max_n=VEH.thrust_max_n, roll_torque_max=VEH.roll_torque_max_nm,
                  yaw_torque_max=VEH.yaw_torque_max_nm, lockstep_period_s=0.004, sysid=1)
    specs = px4_specs(VEH.hover_throttle, **common) if flavour == "px4" else \
        ardupilot_specs(VEH.hover_throttle, **common)
    return ParamTable(specs, flavour)


def meas(z: float = 0.0, landed: bool = True) -> Measurement:
    return Measurement(0.0, np.array([0.0, 0.0, z]), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]),
                       np.zeros(3), np.array([0.0, 0.0, -9.8]), np.zeros(4), landed)


def att_target(thrust: float = 0.5, mask: int = 0b111, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    msg = ENC.set_attitude_target_encode(0, 1, 1, mask, list(q), *rates, thrust)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(ENC)))  # decoded as the SITL receives it


# --- parameters ---------------------------------------------------------------------------------------


def test_px4_int_params_are_bytewise_and_ardupilot_ones_cast():
    px4, ap = table("px4"), table("ardupilot")
    raw = px4.encode_value("COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", raw))[0] == 4
    assert px4.decode_value("COM_OBL_RC_ACT", raw, M.MAV_PARAM_TYPE_INT32) == 4.0
    assert ap.encode_value("GUID_OPTIONS") == 0.0
    assert ap.get("land_speed_m_s") == pytest.approx(0.5)  # LAND_SPEED 50 cm/s in SI


def test_param_set_checks_range_type_and_read_only():
    p = table()
    seen = []
    p.on_change.append(lambda k, v: seen.append((k, v)))
    assert p.set("COM_OF_LOSS_T", 0.5) is None and p.get("offboard_loss_timeout_s") == 0.5
    assert seen == [("offboard_loss_timeout_s", 0.5)]
    assert "out of range" in p.set("COM_OF_LOSS_T", -1.0)
    assert "finite" in p.set("COM_OF_LOSS_T", math.nan)
    assert "read-only" in p.set("SITL_ROTOR_MAX", 10.0)
    assert "integer" in p.set("COM_OBL_RC_ACT", 2.5)
    assert "unknown" in p.set("NOPE", 1.0)
    assert p.get("offboard_loss_timeout_s") == 0.5


def test_config_param_overrides_are_checked_with_a_hint():
    with pytest.raises(ConfigError, match="did you mean 'COM_OF_LOSS_T'"):
        table().apply_overrides({"COM_OF_LOS_T": 1.0})
    with pytest.raises(ConfigError, match="out of range"):
        table().apply_overrides({"COM_OBL_RC_ACT": 9})


# --- streams ------------------------------------------------------------------------------------------


def test_stream_schedule_is_drift_free_on_the_control_ticks():
    s = StreamScheduler({M.MAVLINK_MSG_ID_ATTITUDE: 50.0, M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
                         M.MAVLINK_MSG_ID_HIGHRES_IMU: 30.0})
    counts: dict[int, int] = {}
    for k in range(2500):  # 10 s of 4 ms ticks
        for mid in s.due(k * 4000):
            counts[mid] = counts.get(mid, 0) + 1
    assert counts[M.MAVLINK_MSG_ID_ATTITUDE] == 500
    assert counts[M.MAVLINK_MSG_ID_HEARTBEAT] == 10
    assert counts[M.MAVLINK_MSG_ID_HIGHRES_IMU] == 300  # 33.3 ms on a 4 ms grid: still 30 per s
    att = M.MAVLINK_MSG_ID_ATTITUDE
    assert s.set_interval(att, -1, 0) and s.interval_us(att) == -1
    assert s.set_interval(att, 0, 0) and s.interval_us(att) == 20000
    assert not s.set_interval(9999, 1000, 0)


# --- autopilot ----------------------------------------------------------------------------------------


def step(ap: Autopilot, t: float, m: Measurement | None = None):
    m = m or meas()
    ap.observe(t, m, m.landed, False)
    return ap.update()


def test_offboard_loss_holds_after_com_of_loss_t_then_lands_after_com_fail_act_t():
    p = table()
    p.set("COM_FAIL_ACT_T", 2.0)
    ap = Autopilot("px4", p, HomeConfig())
    step(ap, 0.0)
    assert ap.handle_setpoint(att_target(0.6)).accepted
    assert ap.arm().result == M.MAV_RESULT_ACCEPTED
    assert ap.request_mode(px4_custom_mode(6)).result == M.MAV_RESULT_ACCEPTED
    air = meas(-5.0, landed=False)
    assert isinstance(step(ap, 0.5, air), AttitudeSetpoint)
    assert ap.mode.name == "OFFBOARD"
    step(ap, 1.0, air)  # exactly COM_OF_LOSS_T after the last setpoint: still live
    assert ap.mode.name == "OFFBOARD" and not ap.failsafe
    ap.heartbeat_due = False
    step(ap, 1.004, air)
    assert ap.mode.name == "AUTO.LOITER" and ap.failsafe and ap.heartbeat_due
    assert ap.system_status == M.MAV_STATE_CRITICAL
    step(ap, 2.9, air)
    assert ap.mode.name == "AUTO.LOITER"
    assert isinstance(step(ap, 3.004, air), LandSetpoint) and ap.mode.name == "AUTO.LAND"
    # touchdown -> auto-disarm after COM_DISARM_LAND
    step(ap, 10.0, meas(0.0, landed=True))
    assert ap.armed
    assert isinstance(step(ap, 12.0, meas(0.0, landed=True)), IdleSetpoint) and not ap.armed


def test_rejected_setpoints_are_counted_and_change_nothing():
    p = table()
    ap = Autopilot("px4", p, HomeConfig())
    step(ap, 0.0)
    assert ap.handle_setpoint(att_target(0.5)).accepted
    good = ap.setpoint
    for bad in (att_target(math.nan), att_target(1.5), att_target(0.5, q=(0.0, 0.0, 0.0, 0.0)),
                att_target(0.5, q=(math.inf, 0.0, 0.0, 0.0)), att_target(0.5, mask=0b10000111),
                att_target(0.5, mask=128, rates=(100.0, 0.0, 0.0))):
        step(ap, 0.5)
        res = ap.handle_setpoint(bad)
        assert not res.accepted and res.error
    assert ap.rejected == 6 and p.value("SITL_REJ_CNT") == 6
    assert ap.setpoint is good and ap.setpoint_time == 0.0  # a rejected setpoint is not proof of life
    other = ENC.set_attitude_target_encode(0, 2, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    # another target system: ignored, not counted
    assert ap.handle_setpoint(mavlink.MAVLink(None).decode(bytearray(other.pack(ENC)))).ignored
    assert ap.rejected == 6


def test_type_mask_selects_attitude_or_body_rates_as_px4_reads_it():
    ap = Autopilot("px4", table(), HomeConfig())
    ap.handle_setpoint(att_target(0.4, mask=0b111))  # MAVSDK set_attitude
    assert isinstance(ap.setpoint, AttitudeSetpoint) and ap.setpoint.body_rates is None
    ap.handle_setpoint(att_target(0.4, mask=128, q=(0, 0, 0, 0), rates=(0.1, 0.2, 0.3)))  # set_attitude_rate
    assert isinstance(ap.setpoint, RatesSetpoint) and ap.setpoint.body_rates == (
        pytest.approx(0.1), pytest.approx(0.2), pytest.approx(0.3))
    ap.handle_setpoint(att_target(0.4, mask=0, rates=(0.1, 0.0, 0.0)))  # attitude + rate feed-forward
    assert isinstance(ap.setpoint, AttitudeSetpoint) and ap.setpoint.body_rates is not None
    act = ENC.set_actuator_control_target_encode(0, 0, 1, 1, [0.1, 0.0, 0.0, 0.5, 0, 0, 0, 0])
    assert ap.handle_setpoint(mavlink.MAVLink(None).decode(bytearray(act.pack(ENC)))).accepted
    assert isinstance(ap.setpoint, ActuatorSetpoint)
    grp1 = ENC.set_actuator_control_target_encode(0, 1, 1, 1, [0.0] * 8)
    assert "group" in ap.handle_setpoint(mavlink.MAVLink(None).decode(bytearray(grp1.pack(ENC)))).error


def test_ardupilot_guided_timeout_levels_and_holds_in_mode():
    p = table("ardupilot")
    ap = Autopilot("ardupilot", p, HomeConfig())
    step(ap, 0.0)
    assert ap.mode.name == "LOITER" and ap.autopilot_type == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert not ap.handle_setpoint(att_target(0.5)).used  # outside GUIDED: not taken
    assert ap.request_mode(20).result == M.MAV_RESULT_ACCEPTED and ap.mode.name == "GUIDED_NOGPS"
    assert ap.arm().result == M.MAV_RESULT_ACCEPTED
    air = meas(-3.0, landed=False)
    step(ap, 0.1, air)
    assert ap.handle_setpoint(att_target(0.5)).used
    assert isinstance(step(ap, 0.2, air), AttitudeSetpoint)
    sp = step(ap, 0.1 + 3.01, air)  # GUID_TIMEOUT 3 s
    assert ap.mode.name == "GUIDED_NOGPS" and ap.guided_timed_out
    assert sp.position == (0.0, 0.0, -3.0)  # levels and holds where it was
    assert ap.request_mode(99).result == M.MAV_RESULT_DENIED
    assert ap.request_mode(0).result == M.MAV_RESULT_DENIED  # STABILIZE needs RC while armed


def test_arming_rules():
    ap = Autopilot("px4", table(), HomeConfig())
    step(ap, 0.0)
    assert ap.handle_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1, math.nan] + [math.nan] * 5).result == 0
    air = meas(-2.0, landed=False)
    step(ap, 0.1, air)
    disarm = [0.0] + [math.nan] * 6
    assert ap.handle_command(M.MAV_CMD_COMPONENT_ARM_DISARM, disarm).result == M.MAV_RESULT_DENIED  # in air
    assert ap.handle_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0, 21196] + [math.nan] * 5).result == 0
    assert not ap.armed
    ap.request_mode(px4_custom_mode(4, 6))
    assert ap.arm().result == M.MAV_RESULT_DENIED  # not in LAND
    assert ap.handle_command(M.MAV_CMD_DO_SET_SERVO, [math.nan] * 7).result == M.MAV_RESULT_UNSUPPORTED


# --- configuration and CLI ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["default", "px4", "ardupilot"])
def test_bundled_sitl_configs_load(name):
    cfg = load_sitl_config(name)
    assert cfg.flavour == ("ardupilot" if name == "ardupilot" else "px4")
    assert set(cfg.links) == {"offboard", "gcs"}


def test_config_errors_are_actionable(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("flavor: px4\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*flavor.*did you mean 'flavour'"):
        load_sitl_config(bad)
    bad.write_text("links: {offboard: {bind: '127.0.0.1:14580', streams: {ATTITUD: 10}}}\n")
    with pytest.raises(ConfigError, match="did you mean 'ATTITUDE'"):
        load_sitl_config(bad)
    bad.write_text("lockstep: {period_s: 0.0000015}\n")
    with pytest.raises(ConfigError, match="whole number of microseconds"):
        load_sitl_config(bad)
    with pytest.raises(ConfigError, match="not a loopback address"):
        SitlConfig(links={"offboard": LinkConfig("0.0.0.0:14580", "192.168.1.10:14540")})
    with pytest.raises(ConfigError, match="HOST:PORT"):
        parse_hostport("localhost", "links.x.bind")
    with pytest.raises(ConfigError, match="NAME=VALUE"):
        _parse_params(["COM_OF_LOSS_T"])
    with pytest.raises(ConfigError, match="exclude each other"):
        resolve_config(build_parser().parse_args(["--lockstep", "--speed", "2"]))


def test_cli_reports_errors_and_exits_2(capsys):
    from sitl.cli import main

    assert main(["--scenario", "hovr", "--offboard-port", "0", "--no-gcs"]) == 2
    assert "did you mean 'hover'" in capsys.readouterr().err
    assert main(["--param", "COM_OF_LOSS_T=99", "--offboard-port", "0", "--no-gcs"]) == 2
    assert "out of range" in capsys.readouterr().err


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds():
    ap = Autopilot("px4", table(), HomeConfig())
    step(ap, 0.0)
    assert ap.handle_command(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 7).result == M.MAV_RESULT_ACCEPTED
    assert ap.mode.name == "AUTO.TAKEOFF"
    assert isinstance(step(ap, 0.1), IdleSetpoint)  # disarmed: waits
    ap.arm()
    sp = step(ap, 0.2)
    assert sp.position == (0.0, 0.0, -2.5)  # MIS_TAKEOFF_ALT above home
    assert ap.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    step(ap, 1.0, meas(-1.0, landed=False))
    assert ap.landed_state == M.MAV_LANDED_STATE_TAKEOFF
    sp = step(ap, 3.0, meas(-2.4, landed=False))
    assert ap.mode.name == "AUTO.LOITER" and sp.position == (0.0, 0.0, -2.5)
    # AMSL altitude in param7 (home at 488 m): 10 m above home
    ap.handle_command(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 6 + [498.0])
    assert step(ap, 3.1, meas(-2.5, landed=False)).position[2] == -10.0


def test_ardupilot_guided_position_targets():
    ap = Autopilot("ardupilot", table("ardupilot"), HomeConfig())
    step(ap, 0.0)
    ap.request_mode(4)
    ap.arm()
    assert ap.handle_command(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 6 + [3.0]).result == M.MAV_RESULT_ACCEPTED
    assert step(ap, 0.1).position == (0.0, 0.0, -3.0)
    msg = ENC.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                  1.0, 2.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ap.handle_setpoint(mavlink.MAVLink(None).decode(bytearray(msg.pack(ENC)))).used
    assert step(ap, 0.2, meas(-3.0, landed=False)).position == (1.0, 2.0, -4.0)
    below = ENC.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                    0.0, 0.0, 3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    res = ap.handle_setpoint(mavlink.MAVLink(None).decode(bytearray(below.pack(ENC))))
    assert "below the ground" in res.error


def test_a_crash_disarms_is_reported_and_blocks_arming():
    ap = Autopilot("px4", table(), HomeConfig())
    step(ap, 0.0)
    ap.arm()
    ap.messages.clear()
    m = meas(0.0, landed=True)
    ap.observe(1.0, m, True, True, "touchdown at 5.00 m/s vertical")
    assert not ap.armed and ap.system_status == M.MAV_STATE_CRITICAL and ap.heartbeat_due
    assert any(sev == M.MAV_SEVERITY_CRITICAL and "touchdown" in text for sev, text in ap.messages)
    assert ap.arm(force=True).result == M.MAV_RESULT_DENIED


@pytest.mark.realtime
def test_link_sends_only_to_mavlink_peers_and_caps_their_number():
    link = Link("t", "127.0.0.1:0", "", 1, 1)
    socks = []
    try:
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk.bind(("127.0.0.1", 0))
        socks.append(junk)
        junk.sendto(b"\x00garbage", ("127.0.0.1", link.port))
        for _ in range(MAX_PEERS + 3):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            s.sendto(ENC.heartbeat_encode(6, 8, 0, 0, 0).pack(ENC), ("127.0.0.1", link.port))
        time.sleep(0.1)
        got = link.read()
        assert len(got) == MAX_PEERS + 3 and link.stats.bad_frames == 1
        dests = [a for a, _v2 in link.destinations()]
        assert len(link.peers) == MAX_PEERS and junk.getsockname() not in dests
        assert all(v2 for _a, v2 in link.destinations())
    finally:
        link.close()
        for s in socks:
            s.close()


@pytest.mark.realtime
@pytest.mark.slow
def test_quad_sitl_console_script_runs_for_a_simulated_duration():
    exe = Path(sys.executable).parent / "quad-sitl"
    if not exe.exists():
        pytest.skip("quad-sitl console script not installed in this environment")
    out = subprocess.run([str(exe), "--offboard-port", "0", "--no-gcs", "--offboard-remote", "9",
                          "--speed", "10", "--duration", "0.5"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("quad-sitl ready: flavour=px4 sysid=1 realtime speed=10")
    assert "sim 0.500 s" in out.stderr  # the summary line on exit


@pytest.mark.realtime
def test_lockstep_bursts_go_to_the_controllers_link_and_the_gcs_keeps_its_streams():
    from sitl.runner import Sitl

    cfg = load_sitl_config("default")
    clients = {name: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for name in cfg.links}
    for s in clients.values():
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.5)
    links = {name: LinkConfig("127.0.0.1:0", f"127.0.0.1:{clients[name].getsockname()[1]}", dict(lc.streams))
             for name, lc in cfg.links.items()}
    sim = Sitl(cfg.replace(links=links), VEH, lockstep=True)
    parser = {name: mavlink.MAVLink(None) for name in clients}

    def received(name: str) -> list:
        out = []
        clients[name].setblocking(False)
        while True:
            try:
                out += parser[name].parse_buffer(clients[name].recv(65535)) or []
            except BlockingIOError:
                return out

    try:
        sim.send_heartbeat()
        sim.send_due_streams(with_burst=True)
        api_port = sim.links[0].link.port
        for k in range(30):
            clients["offboard"].sendto(ENC.set_attitude_target_encode(
                k * 4, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.0).pack(ENC), ("127.0.0.1", api_port))
            time.sleep(0.002)
            sim.poll(0.2)
        assert sim.time_us == 30 * 4000 and sim.ls.advances == 30
        api = [m.get_type() for m in received("offboard")]
        gcs = [m.get_type() for m in received("gcs")]
        assert api.count("LOCAL_POSITION_NED") == 31 and api.count("ODOMETRY") == 31  # a burst per tick
        # the GCS link got the start-up burst (no controller yet), then only its own streams
        assert gcs.count("ODOMETRY") == 1
        assert 2 <= gcs.count("ATTITUDE") <= 4  # burst + 20 Hz of simulated time over 0.12 s
        assert 2 <= gcs.count("LOCAL_POSITION_NED") <= 3  # burst + 10 Hz
    finally:
        sim.close()
        for s in clients.values():
            s.close()
