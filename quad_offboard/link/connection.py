"""``MavlinkConnection``: a transport + pymavlink's MAVLink v2 codec + counters + the .tlog.

Framing and CRC are pymavlink's (``MAVLink.parse_char`` with robust parsing, ``MAVLink.send``);
this module only routes frames: to listeners and async iterators on receive, to the transport on
send, and both ways to the .tlog.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Iterable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.signing import SigningState, share
from quad_offboard.link.signing import enable as enable_signing
from quad_offboard.link.stats import LinkStats, Message, Subscription
from quad_offboard.link.tlog import TlogWriter
from quad_offboard.link.transport import LinkUrl, Transport, make_transport, parse_url

log = logging.getLogger(__name__)

Listener = Callable[[Message], None]
#: datagram senders remembered with their own parser (beyond it the oldest is forgotten)
MAX_SENDERS = 16
#: udpin: the autopilot's ids from a new address move the reply address only after this much silence
#: from the old one (s)
PEER_MOVE_AFTER_S = 2.0


async def wait_with_timeout(awaitable, timeout: float | None):
    """``asyncio.wait_for`` raising the builtin ``TimeoutError`` (they differ before Python 3.11)."""
    try:
        return await asyncio.wait_for(awaitable, timeout)
    except asyncio.TimeoutError:
        raise TimeoutError(f"timed out after {timeout:g} s") from None


def _parse(parser: mavlink.MAVLink, data: bytes) -> list[Message]:
    """``parser.parse_buffer(data) or []``: pymavlink's ``parse_char`` until it returns None, but without
    the last call once the parser's buffer is empty (a datagram of one frame is the rule). That call
    could only return None and change nothing: the call that returned the frame has already reset an
    emptied buffer and cleared the prefix-error flag."""
    msgs = []
    msg = parser.parse_char(data)
    while msg is not None:
        msgs.append(msg)
        if parser.buf_len() == 0:
            break
        msg = parser.parse_char(b"")
    return msgs


class _FrameWriter:
    """The ``file`` of pymavlink's encoder: hands each packed frame to the transport and the tlog."""

    def __init__(self, conn: MavlinkConnection) -> None:
        self.conn = conn
        self.last_ok = False

    def write(self, frame: bytes) -> None:
        conn = self.conn
        self.last_ok = conn.transport.write(frame) if conn.transport is not None else False
        if self.last_ok:
            conn.stats.tx_bytes += len(frame)
            if conn.tlog is not None:
                conn.tlog.write(frame)


class MavlinkConnection:
    """An open MAVLink link. Create with ``async with MavlinkConnection.open(url) as conn``."""

    def __init__(self, url: str | LinkUrl, source_system: int = 1, source_component: int = 191,
                 tlog_path: str | Path | None = None, connect_timeout: float = 5.0,
                 signing_key: bytes | None = None, require_signing: bool = False) -> None:
        self.url = url if isinstance(url, LinkUrl) else parse_url(url)
        self.stats = LinkStats()
        self._writer = _FrameWriter(self)
        self.mav = mavlink.MAVLink(self._writer, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        #: MAVLink 2 signing (None: off): every frame sent signed, signed frames checked, with
        #: *require_signing* unsigned / wrongly signed / replayed frames rejected (link/signing.py)
        self.signing: SigningState | None = None
        if signing_key is not None:
            self.signing = SigningState(require=require_signing)
            enable_signing(self.mav, signing_key, self.signing)
        self.mav.send_callback = self._sent
        self.mav.send_callback_args = ()
        self.mav.send_callback_kwargs = {}
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self.tlog: TlogWriter | None = None
        self.connect_timeout = connect_timeout
        self.transport: Transport | None = None
        self._listeners: list[Listener] = []
        self._subscriptions: set[Subscription] = set()
        self._flush_task: asyncio.Task | None = None
        self.closed = False
        #: one parser per datagram sender, so that one sender's bytes never complete or corrupt another's
        #: frame (a stream transport has one sender and uses ``self.mav``)
        self._parsers: dict[tuple, mavlink.MAVLink] = {}
        #: (sysid, compid) whose valid traffic alone moves the udpin reply address (set on discovery)
        self.peer_identity: tuple[int, int] | None = None
        self._peer_heard = -math.inf

    @classmethod
    @contextlib.asynccontextmanager
    async def open(cls, url: str | LinkUrl, source_system: int = 1, source_component: int = 191,
                   tlog_path: str | Path | None = None, connect_timeout: float = 5.0,
                   signing_key: bytes | None = None,
                   require_signing: bool = False) -> AsyncIterator[MavlinkConnection]:
        """Open the link (raises ``LinkUrlError`` / ``LinkError`` with an actionable message)."""
        conn = cls(url, source_system, source_component, tlog_path, connect_timeout, signing_key,
                   require_signing)
        await conn.start()
        try:
            yield conn
        finally:
            await conn.close()

    @property
    def source_system(self) -> int:
        return self.mav.srcSystem

    @property
    def source_component(self) -> int:
        return self.mav.srcComponent

    @property
    def local_address(self) -> tuple | None:
        return self.transport.local_address if self.transport else None

    async def start(self) -> None:
        self.transport = make_transport(self.url, self._on_data, self.connect_timeout)
        self.stats.transport = self.transport
        await self.transport.open()
        if self.tlog_path is not None:
            self.tlog = TlogWriter(self.tlog_path)
            self._flush_task = asyncio.get_running_loop().create_task(self._flush_loop())
        log.info("link open: %s (sysid %d, compid %d)", self.url, self.source_system, self.source_component)

    async def _flush_loop(self) -> None:
        while True:
            await asyncio.sleep(0.1)
            if self.tlog is not None:
                self.tlog.flush()

    async def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._flush_task is not None:
            self._flush_task.cancel()
        if self.transport is not None:
            await self.transport.close()
        if self.tlog is not None:
            self.tlog.close()
        for sub in list(self._subscriptions):
            sub._offer(None)

    # ------------------------------------------------------------------ send
    def send(self, msg: Message) -> bool:
        """Encode ``msg`` with our sysid/compid/sequence and send it; never blocks.

        Returns True if the transport took the frame (False: no peer yet, TCP down, closed)."""
        if self.closed:
            return False
        self._writer.last_ok = False
        self.mav.send(msg)
        return self._writer.last_ok

    def _sent(self, msg: Message) -> None:
        if self._writer.last_ok:
            self.stats.tx_messages += 1
            self.stats.tx_by_type[msg.get_type()] += 1

    # --------------------------------------------------------------- receive
    def lock_peer(self, system: int, component: int) -> None:
        """From now on only valid traffic from (*system*, *component*) moves the udpin reply address
        (MAVSDK keeps one remote per system likewise)."""
        self.peer_identity = (int(system), int(component))

    def _accept_from(self, sender: tuple, msg: Message, now: float) -> bool:
        """udpin: whether a valid message from *sender* is taken, moving the reply address if need be.

        Before discovery any valid MAVLink moves it. Once the autopilot is known, only its
        (sysid, compid) counts, and only from the address it speaks from: the same ids from another
        address are taken (and the address moved) only after the autopilot's address has been silent
        for :data:`PEER_MOVE_AFTER_S` (an autopilot restarted on a new port). Everything else from
        another address is dropped before any listener sees it: a spoofer must forge the source
        address too, or have the signing key."""
        transport = self.transport
        assert transport is not None
        ident = self.peer_identity
        if ident is None:
            transport.set_peer(sender)
            self._peer_heard = now
            return True
        if sender == transport.peer:
            if (msg.get_srcSystem(), msg.get_srcComponent()) == ident:
                self._peer_heard = now
            return True
        if (msg.get_srcSystem(), msg.get_srcComponent()) == ident and (
                transport.peer is None or now - self._peer_heard > PEER_MOVE_AFTER_S):
            transport.set_peer(sender)
            self._peer_heard = now
            return True
        return False

    def _parser_for(self, sender: tuple | None) -> mavlink.MAVLink:
        if sender is None:
            return self.mav
        parser = self._parsers.get(sender)
        if parser is None:
            if len(self._parsers) >= MAX_SENDERS:  # a flood from many ports: forget the oldest
                del self._parsers[next(iter(self._parsers))]
            parser = self._parsers[sender] = mavlink.MAVLink(None, self.source_system, self.source_component)
            parser.robust_parsing = True
            if self.signing is not None:  # one signing state per link: a replay from elsewhere is a replay
                share(parser, self.mav)
        return parser

    def _on_data(self, data: bytes, sender: tuple | None = None) -> None:
        now = time.monotonic()
        stamp = time.time()
        self.stats.rx_bytes += len(data)
        parser = self._parser_for(sender)
        try:
            msgs = _parse(parser, data)
        except Exception as exc:  # pymavlink raises MAVError on some malformed input
            self.stats.parse_errors += 1
            log.debug("parse error on %s: %s", self.url, exc)
            return
        if sender is not None and parser.buf_len() > 0:
            # a datagram carries whole frames: what is left is a truncated frame, never completed later
            self.stats.parse_errors += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            parser.have_prefix_error = False
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.stats.parse_errors += 1
                continue
            if sender is not None and self.transport is not None and not self._accept_from(sender, msg, now):
                self.stats.foreign_rx += 1
                if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1 and \
                        msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and len(self.stats.foreign_autopilots) < 64:
                    self.stats.foreign_autopilots.setdefault((msg.get_srcSystem(), 1), int(msg.autopilot))
                continue
            self.stats._record_rx(msg, now)
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf(), stamp)
            for listener in list(self._listeners):
                try:
                    listener(msg)
                except Exception:
                    self.stats.listener_errors += 1
                    log.exception("listener %r failed on %s", listener, mtype)
            if self._subscriptions:
                for sub in list(self._subscriptions):
                    sub._offer(msg)

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(msg)`` for every received message; returns a function that removes it."""
        self._listeners.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(callback)

        return remove

    def messages(self, types: Iterable[str] | None = None, maxsize: int = 1000) -> Subscription:
        """An async iterator over received messages, all or of the given type names."""
        return Subscription(self, types, maxsize)

    async def recv_match(self, type: str | Iterable[str] | None = None,
                         condition: Callable[[Message], bool] | None = None,
                         timeout: float | None = 1.0) -> Message:
        """The next received message of ``type`` satisfying ``condition``; ``TimeoutError`` if none."""
        types = None if type is None else ({type} if isinstance(type, str) else set(type))
        future: asyncio.Future = asyncio.get_running_loop().create_future()

        def check(msg: Message) -> None:
            if future.done() or (types is not None and msg.get_type() not in types):
                return
            if condition is None or condition(msg):
                future.set_result(msg)

        remove = self.add_listener(check)
        try:
            return await wait_with_timeout(future, timeout)
        finally:
            remove()
