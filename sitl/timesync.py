"""TIMESYNC and PING: the SITL's clock as its clients see it (simulated time, not the host's)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoint import Peer

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl


def on_timesync(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """A request (tc1 = 0) is answered with tc1 = the simulated time in ns (:meth:`Sitl.clock_ns`)."""
    if msg.tc1 == 0:
        ls.link.send(ls.link.mav.timesync_encode(sitl.clock_ns(), msg.ts1), to=peer)


def on_ping(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, peer: Peer) -> None:
    """A PING to everyone (target 0) is answered to its sender."""
    if msg.target_system == 0:
        ls.link.send(ls.link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                             msg.get_srcComponent()), to=peer)
