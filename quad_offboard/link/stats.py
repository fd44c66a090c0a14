"""Link counters (:class:`LinkStats`: totals, per-type counts and rates, per-source loss, what was refused)
and :class:`Subscription`, the async iterator over the messages of a
:class:`~quad_offboard.link.connection.MavlinkConnection`."""

from __future__ import annotations

import asyncio
import time
from collections import defaultdict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.transport import Transport

if TYPE_CHECKING:
    from quad_offboard.link.connection import MavlinkConnection


Message = mavlink.MAVLink_message
RATE_WINDOW_S = 2.0


@dataclass
class SourceStats:
    """Per (sysid, compid): messages received and lost (from sequence-number gaps)."""

    received: int = 0
    lost: int = 0
    last_seq: int | None = None

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


@dataclass
class LinkStats:
    """Link counters: totals, per-type counts and rates, per-source loss."""

    rx_messages: int = 0
    tx_messages: int = 0
    rx_bytes: int = 0
    tx_bytes: int = 0
    parse_errors: int = 0
    #: valid messages from a sender other than the autopilot's address that did not move the reply
    #: address (udpin: another system, or a spoofer without the autopilot's ids)
    foreign_rx: int = 0
    #: autopilot heartbeats among those (sysid, compid) -> MAV_AUTOPILOT: a second vehicle on the link
    foreign_autopilots: dict[tuple[int, int], int] = field(default_factory=dict)
    queue_dropped: int = 0
    listener_errors: int = 0
    rx_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    tx_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    sources: dict[tuple[int, int], SourceStats] = field(default_factory=dict)
    _arrivals: dict[str, deque] = field(default_factory=lambda: defaultdict(deque), repr=False)
    _first_seen: dict[str, float] = field(default_factory=dict, repr=False)
    transport: Transport | None = field(default=None, repr=False)

    @property
    def tx_dropped(self) -> int:
        return self.transport.tx_dropped if self.transport else 0

    @property
    def reconnects(self) -> int:
        return self.transport.reconnects if self.transport else 0

    @property
    def loss_fraction(self) -> float:
        lost = sum(s.lost for s in self.sources.values())
        total = lost + sum(s.received for s in self.sources.values())
        return lost / total if total else 0.0

    def _record_rx(self, msg: Message, now: float) -> None:
        mtype = msg.get_type()
        self.rx_messages += 1
        self.rx_by_type[mtype] += 1
        arrivals = self._arrivals[mtype]
        self._first_seen.setdefault(mtype, now)
        arrivals.append(now)
        while arrivals and now - arrivals[0] > RATE_WINDOW_S:
            arrivals.popleft()
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        src = self.sources.get(key)
        if src is None:
            src = self.sources[key] = SourceStats()
        seq = msg.get_seq()
        if src.last_seq is not None:
            src.lost += (seq - src.last_seq - 1) % 256
        src.last_seq = seq
        src.received += 1

    def rates_hz(self, now: float | None = None) -> dict[str, float]:
        """Receive rate per message type over the last 2 s (or since the type was first seen)."""
        now = time.monotonic() if now is None else now
        rates = {}
        for mtype, arrivals in self._arrivals.items():
            while arrivals and now - arrivals[0] > RATE_WINDOW_S:
                arrivals.popleft()
            if not arrivals:
                continue
            span = min(RATE_WINDOW_S, now - self._first_seen[mtype])
            if span >= 0.5:
                rates[mtype] = len(arrivals) / span
            elif len(arrivals) > 1 and arrivals[-1] > arrivals[0]:
                rates[mtype] = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
        return rates


class Subscription:
    """An async iterator over received messages (optionally of some types), with its own queue.

    Registered when created, so no message is missed between creation and iteration."""

    def __init__(self, conn: MavlinkConnection, types: Iterable[str] | None, maxsize: int) -> None:
        self._conn = conn
        self.types = frozenset(types) if types is not None else None
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self._closed = False
        conn._subscriptions.add(self)

    def _offer(self, msg: Message | None) -> None:
        if msg is not None and self.types is not None and msg.get_type() not in self.types:
            return
        if self._queue.full():
            self._queue.get_nowait()
            self._conn.stats.queue_dropped += 1
        self._queue.put_nowait(msg)

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Message:
        if self._closed:
            raise StopAsyncIteration
        msg = await self._queue.get()
        if msg is None:
            self.close()
            raise StopAsyncIteration
        return msg

    def close(self) -> None:
        self._closed = True
        self._conn._subscriptions.discard(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
