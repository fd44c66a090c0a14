"""The SITL's parts on their own, in process: STATUSTEXT chunking, the FTP refusal, the flavour tables,
the handler table, the setpoint decoding (the protocol tests drive the same code through real sockets)."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink import mavftp_op
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.decoding import attitude_setpoint, attitude_thrust, position_setpoint
from sitl.flavours import FLAVOURS
from sitl.handlers import HANDLERS
from sitl.refusals import FTP_ERR_FILE_NOT_FOUND, FTP_PAYLOAD_BYTES, ftp_reply
from sitl.setpoints import AttitudeSetpoint, RatesSetpoint, SetpointError
from sitl.statustext import CHUNK_BYTES, StatusTextChunker

M = mavlink
MAV = M.MAVLink(None)


def test_statustext_chunks_a_long_text_under_one_id_and_closes_a_full_last_chunk():
    ch = StatusTextChunker()
    assert ch.chunk("short") == (0, [b"short"])
    sid, chunks = ch.chunk("x" * (2 * CHUNK_BYTES))
    assert sid == 1 and chunks == [b"x" * CHUNK_BYTES, b"x" * CHUNK_BYTES, b""]
    sid2, chunks2 = ch.chunk("y" * (CHUNK_BYTES + 1))
    assert sid2 == 2 and [len(c) for c in chunks2] == [CHUNK_BYTES, 1]
    assert ch.chunk("")[1] == [b""]


def _ftp_request(opcode: int, seq: int = 7) -> bytes:
    return bytes(mavftp_op.FTP_OP(seq, 3, opcode, 0, 0, 0, 0, None).pack())


def test_ftp_naks_a_file_request_and_acks_a_session_reset():
    nak = ftp_reply(_ftp_request(mavftp_op.OP_OpenFileRO))
    seq, session, opcode, size, req = struct.unpack("<HBBBB", nak[:6])
    assert len(nak) == FTP_PAYLOAD_BYTES and (seq, session, opcode, size, req) == (8, 3, mavftp_op.OP_Nack, 1,
                                                                                   mavftp_op.OP_OpenFileRO)
    assert nak[12] == FTP_ERR_FILE_NOT_FOUND
    ack = ftp_reply(_ftp_request(mavftp_op.OP_ResetSessions, seq=65535))
    assert struct.unpack("<HBB", ack[:4]) == (0, 3, mavftp_op.OP_Ack)


@pytest.mark.parametrize("name", sorted(FLAVOURS))
def test_each_flavour_names_modes_it_has(name):
    f = FLAVOURS[name]
    assert f.name == name
    assert len({m.custom_mode for m in f.modes}) == len(f.modes) == len(f.by_custom)
    assert f.mode_named(f.boot_mode).kind == f.mode_named(f.hold_mode).kind == "hold"
    assert f.mode_named(f.land_mode).kind == "land" and f.mode_named(f.rtl_mode).kind == "rtl"
    assert any(m.kind in ("offboard", "guided_nogps") for m in f.modes)


def test_the_handler_table_names_real_messages_and_every_setpoint():
    names = {cls.msgname for cls in M.mavlink_map.values()}
    assert set(HANDLERS) <= names, set(HANDLERS) - names
    assert {"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_ACTUATOR_CONTROL_TARGET",
            "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "TIMESYNC"} <= set(HANDLERS)


def _att(mask: int, thrust: float = 0.5, q=(1.0, 0.0, 0.0, 0.0), rates=(0.1, 0.2, 0.3)):
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


def test_attitude_type_mask_as_px4_reads_it():
    assert isinstance(attitude_setpoint(_att(7), 0.5), AttitudeSetpoint)
    assert attitude_setpoint(_att(7), 0.5).body_rates is None
    assert attitude_setpoint(_att(0), 0.5).body_rates == pytest.approx((0.1, 0.2, 0.3))
    rates = attitude_setpoint(_att(128 | 4), 0.5)
    assert isinstance(rates, RatesSetpoint) and rates.body_rates == pytest.approx((0.1, 0.2, 0.0))
    with pytest.raises(SetpointError, match="nothing to fly"):
        attitude_setpoint(_att(128 | 1 | 2), 0.5)
    assert attitude_thrust(_att(64, thrust=0.9), None, 0.4) == 0.4  # keep: hover before any thrust
    assert attitude_thrust(_att(64, thrust=0.9), 0.6, 0.4) == 0.6
    assert attitude_thrust(_att(0, thrust=0.9), 0.6, 0.4) == pytest.approx(0.9)


def _pos(mask: int, frame: int = M.MAV_FRAME_LOCAL_NED, xyz=(1.0, 2.0, -3.0), vel=(0.5, 0.0, 0.0)):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *xyz, *vel, 0, 0, 0, 0.3, 0.0)


def test_position_target_whole_vectors_body_frame_and_the_ground():
    ignore_vel_acc_rate = 0b111000 | 0b111000000 | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    sp = position_setpoint(_pos(ignore_vel_acc_rate), None, 0.0)
    assert sp.position == (1.0, 2.0, -3.0) and sp.velocity is None and sp.yaw == pytest.approx(0.3)
    body = position_setpoint(_pos(ignore_vel_acc_rate, M.MAV_FRAME_BODY_NED, xyz=(1.0, 0.0, -1.0)),
                             [10.0, 0.0, -2.0], math.pi / 2)
    assert body.position == pytest.approx((10.0, 1.0, -3.0))
    with pytest.raises(SetpointError, match="whole vectors"):
        position_setpoint(_pos(0b001), None, 0.0)
    with pytest.raises(SetpointError, match="below the ground"):
        position_setpoint(_pos(ignore_vel_acc_rate, xyz=(0.0, 0.0, 2.0)), None, 0.0)
    with pytest.raises(SetpointError, match="coordinate_frame"):
        position_setpoint(_pos(ignore_vel_acc_rate, frame=M.MAV_FRAME_GLOBAL), None, 0.0)
