"""What the SITL does with each incoming message: :data:`HANDLERS`, a table from message type to a
handler ``(sitl, link state, message, peer) -> None``, the mirror of the table of pure builders of
outgoing messages in :mod:`sitl.streams`. A message type not in the table is read and dropped.

A new message the SITL answers is one handler here (or in the service module it belongs to:
:mod:`sitl.param_service`, :mod:`sitl.refusals`, :mod:`sitl.timesync`, :mod:`sitl.commands`) and one
row of the table; a setpoint it flies is decoded in :mod:`sitl.decoding`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl import param_service, refusals, timesync
from sitl.commands import on_command
from sitl.endpoint import Peer
from sitl.schedulers import lockstep_admits, lockstep_advance

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl

M = mavlink
log = logging.getLogger("sitl")
#: At most one STATUSTEXT about rejected setpoints per this many wall seconds.
REJECT_TEXT_INTERVAL_S = 1.0

Handler = Callable[["Sitl", "LinkState", mavlink.MAVLink_message, Peer], None]


def on_setpoint(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED / SET_ACTUATOR_CONTROL_TARGET: to the
    autopilot (in lockstep only from the controlling client and for the current tick, and a valid one
    advances the clock); a rejected one is said in a STATUSTEXT, at most every
    :data:`REJECT_TEXT_INTERVAL_S`."""
    if not sitl.for_us(msg.target_system, msg.target_component):
        return
    key = (ls.link.name, peer.addr)
    if sitl.lockstep and not lockstep_admits(sitl, ls, msg, key):
        return
    sitl.autopilot.now = sitl.time_s
    res = sitl.autopilot.handle_setpoint(msg)
    if res.ignored:
        return
    if res.error:
        now = time.monotonic()
        if now - sitl.reject_text_at >= REJECT_TEXT_INTERVAL_S:
            sitl.reject_text_at = now
            sitl.statustext(M.MAV_SEVERITY_WARNING,
                            f"Setpoint rejected ({sitl.autopilot.rejected} so far): {res.error}")
        return
    if sitl.lockstep:
        lockstep_advance(sitl, ls, key)


def on_set_mode(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """SET_MODE (message 11): custom_mode as DO_SET_MODE would set it; a refusal said in a STATUSTEXT."""
    if msg.target_system == sitl.cfg.system_id:
        res = sitl.autopilot.request_mode(int(msg.custom_mode))
        if res.text:
            sitl.statustext(M.MAV_SEVERITY_WARNING, res.text)


HANDLERS: dict[str, Handler] = {
    "SET_ATTITUDE_TARGET": on_setpoint,
    "SET_POSITION_TARGET_LOCAL_NED": on_setpoint,
    "SET_ACTUATOR_CONTROL_TARGET": on_setpoint,
    "COMMAND_LONG": on_command,
    "COMMAND_INT": on_command,
    "SET_MODE": on_set_mode,
    "PARAM_REQUEST_LIST": param_service.on_param_request_list,
    "PARAM_REQUEST_READ": param_service.on_param_request_read,
    "PARAM_SET": param_service.on_param_set,
    "TIMESYNC": timesync.on_timesync,
    "PING": timesync.on_ping,
    "FILE_TRANSFER_PROTOCOL": refusals.on_ftp,
    "MISSION_REQUEST_LIST": refusals.on_mission_request_list,
    "MISSION_COUNT": refusals.on_mission_upload,
    "MISSION_CLEAR_ALL": refusals.on_mission_upload,
}
