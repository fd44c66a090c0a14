"""What the SITL does not offer, refused at once so that clients move on instead of timing out:
MAVLink FTP (every request NAKed, so MAVProxy falls back to the PARAM protocol) and missions (an empty
plan to download, clearing it accepted, an upload refused, so MAVSDK's mission plugins report an error
instead of hanging)."""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from pymavlink import mavftp_op
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoint import Peer

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl

M = mavlink
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10
#: FTP requests naming a file or directory: answered "file not found" (the others a plain failure)
FTP_FILE_OPS = (mavftp_op.OP_OpenFileRO, mavftp_op.OP_ListDirectory, mavftp_op.OP_OpenFileWO,
                mavftp_op.OP_CalcFileCRC32, mavftp_op.OP_RemoveFile)
#: FILE_TRANSFER_PROTOCOL's payload length
FTP_PAYLOAD_BYTES = 251


def ftp_reply(payload: bytes) -> bytes:
    """The FTP reply payload to a request payload: an ACK for resetting or terminating sessions, a NAK
    (file not found, or fail) for everything else."""
    seq, session, opcode, _size, _req, _burst, _pad, _off = struct.unpack("<HBBBBBBI", payload[:12])
    if opcode in (mavftp_op.OP_TerminateSession, mavftp_op.OP_ResetSessions):
        op = mavftp_op.FTP_OP((seq + 1) % 65536, session, mavftp_op.OP_Ack, 0, opcode, 0, 0, None)
    else:
        err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPS else FTP_ERR_FAIL
        op = mavftp_op.FTP_OP((seq + 1) % 65536, session, mavftp_op.OP_Nack, 1, opcode, 0, 0, bytearray([err]))
    data = bytes(op.pack())
    return data + bytes(FTP_PAYLOAD_BYTES - len(data))


def on_ftp(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    if sitl.for_us(msg.target_system, msg.target_component):
        link = ls.link
        link.send(link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                         list(ftp_reply(bytes(msg.payload)))), to=peer)


def on_mission_request_list(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    if sitl.for_us(msg.target_system, msg.target_component):
        ls.link.send(ls.link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                      getattr(msg, "mission_type", 0)), to=peer)


def on_mission_upload(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """MISSION_CLEAR_ALL (or an upload of 0 items) accepted, MISSION_COUNT of a real plan UNSUPPORTED."""
    if sitl.for_us(msg.target_system, msg.target_component):
        result = M.MAV_MISSION_ACCEPTED if msg.get_type() == "MISSION_CLEAR_ALL" or msg.count == 0 \
            else M.MAV_MISSION_UNSUPPORTED
        ls.link.send(ls.link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                    getattr(msg, "mission_type", 0)), to=peer)
