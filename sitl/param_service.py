"""The PARAM protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE) over the
flavour's :class:`~sitl.params.ParamTable`. Requests come from :data:`sitl.handlers.HANDLERS`."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoint import Link, Peer

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl

M = mavlink
log = logging.getLogger("sitl")


def param_value(sitl: Sitl, link: Link, name: str) -> mavlink.MAVLink_message:
    """PARAM_VALUE of *name*, its value encoded as the flavour sends it (bytewise or C cast)."""
    p = sitl.params
    return link.mav.param_value_encode(name.encode(), p.encode_value(name), p.param_type(name), len(p),
                                       p.index_of(name))


def on_param_request_list(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    if sitl.for_us(msg.target_system, msg.target_component):
        for i in range(len(sitl.params)):
            ls.link.send(param_value(sitl, ls.link, sitl.params.name_at(i)), to=peer)


def on_param_request_read(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    if sitl.for_us(msg.target_system, msg.target_component):
        name = sitl.params.name_at(msg.param_index) if msg.param_index >= 0 else msg.param_id
        if name is not None and sitl.params.index_of(name) is not None:
            ls.link.send(param_value(sitl, ls.link, name), to=peer)


def on_param_set(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """Set a parameter (refusals said in a STATUSTEXT); the new or unchanged value goes to every link,
    as PX4 broadcasts it."""
    if not sitl.for_us(msg.target_system, msg.target_component):
        return
    params = sitl.params
    name = msg.param_id
    if params.index_of(name) is None:
        sitl.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name}")
        return
    err = params.set(name, params.decode_value(name, msg.param_value, msg.param_type))
    if err:
        sitl.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET refused: {err}")
    else:
        log.info("param %s = %g", name, params.value(name))
    for other in sitl.links:
        other.link.send(param_value(sitl, other.link, name))
