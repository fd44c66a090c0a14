"""COMMAND_LONG / COMMAND_INT: the parameters read (COMMAND_INT's global frames converted), the
commands the SITL itself serves (message intervals and requests, home, reboot/shutdown) answered here,
the rest (arming, modes, take-off, landing, reposition) passed to the autopilot; then the COMMAND_ACK to
the sender and what the command asked for."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoint import Peer
from sitl.streams import BUILDERS

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl

M = mavlink
log = logging.getLogger("sitl")
#: COMMAND_INT frames whose x, y are latitude / longitude in degE7, and those of them with z above home
GLOBAL_FRAMES = frozenset((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
RELATIVE_ALT_FRAMES = frozenset((M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))


@dataclass(frozen=True)
class Answer:
    """A command's outcome: the MAV_RESULT, the messages (ids) to send after the ACK, a STATUSTEXT, and
    1 (reboot) or 2 (shutdown) for what to do once answered."""

    result: int
    send: tuple[int, ...] = ()
    text: str | None = None
    reboot: int = 0


def command_params(msg: mavlink.MAVLink_message, home_alt_m: float) -> list[float]:
    """p1..p7 of a COMMAND_LONG, or of a COMMAND_INT with x, y in degrees and z AMSL for global frames."""
    if msg.get_type() == "COMMAND_LONG":
        return [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
    p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
    if msg.frame in GLOBAL_FRAMES:  # x, y are degE7; relative frames: z above home
        p[4], p[5] = p[4] * 1e-7, p[5] * 1e-7
        if msg.frame in RELATIVE_ALT_FRAMES:
            p[6] = p[6] + home_alt_m
    return p


def _serve(sitl: Sitl, ls: LinkState, cmd: int, p: list[float]) -> Answer:
    """The commands the SITL serves itself; the autopilot answers the others."""
    if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        ok = math.isfinite(p[0]) and math.isfinite(p[1]) and ls.streams.set_interval(int(p[0]), p[1], sitl.time_us)
        if ok:
            return Answer(M.MAV_RESULT_ACCEPTED)
        return Answer(M.MAV_RESULT_DENIED, text=f"SET_MESSAGE_INTERVAL: message {p[0]:g} is not a stream of this SITL")
    if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
        return Answer(M.MAV_RESULT_ACCEPTED)
    if cmd == M.MAV_CMD_REQUEST_MESSAGE:
        mid = int(p[0]) if math.isfinite(p[0]) else -1
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION or mid in BUILDERS:
            return Answer(M.MAV_RESULT_ACCEPTED, (mid,))
        return Answer(M.MAV_RESULT_UNSUPPORTED)
    if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return Answer(M.MAV_RESULT_ACCEPTED, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,))
    if cmd == M.MAV_CMD_GET_HOME_POSITION:
        return Answer(M.MAV_RESULT_ACCEPTED, (M.MAVLINK_MSG_ID_HOME_POSITION,))
    if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
        what = int(p[0]) if math.isfinite(p[0]) else -1
        if what == 0:
            return Answer(M.MAV_RESULT_ACCEPTED)  # "do nothing for the autopilot"
        if what not in (1, 2):
            return Answer(M.MAV_RESULT_UNSUPPORTED,
                          text=f"Reboot: param1 {p[0]:g} not supported (1 reboot, 2 shutdown)")
        if sitl.autopilot.armed:
            return Answer(M.MAV_RESULT_DENIED, text="Reboot denied: vehicle armed, disarm first")
        return Answer(M.MAV_RESULT_ACCEPTED, reboot=what)
    res = sitl.autopilot.handle_command(cmd, p)
    return Answer(res.result, res.send, res.text)


def on_command(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    if not sitl.for_us(msg.target_system, msg.target_component):
        return  # commands for another target get no ACK
    link = ls.link
    cmd = int(msg.command)
    p = command_params(msg, sitl.home.alt_m)
    answer = _serve(sitl, ls, cmd, p)
    link.send(link.mav.command_ack_encode(cmd, answer.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
              to=peer)
    if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
        mid = int(p[0]) if math.isfinite(p[0]) else 0
        link.send(link.mav.message_interval_encode(mid, ls.streams.interval_us(mid)), to=peer)
    sitl.invalidate()
    for mid in answer.send:
        m = sitl.build(link, mid)
        if m is not None:
            link.send(m, to=peer)
    if answer.text:
        sitl.statustext(M.MAV_SEVERITY_WARNING, answer.text)
    sitl.flush_autopilot()
    if answer.reboot == 1:
        sitl.statustext(M.MAV_SEVERITY_INFO, "Rebooting: vehicle reset to its start")
        sitl.reboot()
        sitl.send_heartbeat()
    elif answer.reboot == 2:
        sitl.statustext(M.MAV_SEVERITY_INFO, "Shutting down")
        log.info("shutdown commanded by %s:%d", *peer.addr)
        sitl.running = False
