"""Byte transports for the MAVLink link: UDP in/out, TCP client and serial, all on asyncio.

Nothing here knows MAVLink: a transport delivers received bytes to ``on_data`` (with the sender's
address for UDP, None for a stream) and writes bytes without blocking. Framing, CRC and parsing are
pymavlink's (see ``connection.py``). On ``udpin`` the reply address is not the last sender: the
connection moves it (:meth:`UdpTransport.set_peer`) only for valid MAVLink from the autopilot, so that
garbage or another system on the port cannot take the link over.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import socket
import termios
import tty
from collections.abc import Callable

from quad_offboard.link.url import BAUD_RATES, WILDCARD_HOSTS, LinkError, LinkUrl, LinkUrlError, parse_url

__all__ = ["DataCallback", "LinkError", "LinkUrl", "LinkUrlError", "Transport", "UdpTransport", "TcpTransport",
           "SerialTransport", "make_transport", "parse_url"]

log = logging.getLogger(__name__)



DataCallback = Callable[[bytes, "tuple | None"], None]


class Transport:
    """Base class: ``write`` never blocks; received bytes go to ``on_data``."""

    url: LinkUrl

    def __init__(self, url: LinkUrl, on_data: DataCallback) -> None:
        self.url = url
        self.on_data = on_data
        self.tx_dropped = 0
        self.reconnects = 0
        self.errors = 0
        self.closed = False

    async def open(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def write(self, data: bytes) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    async def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    @property
    def local_address(self) -> tuple | None:
        return None

    #: where writes go (a datagram transport's reply address; None for a stream)
    peer: tuple | None = None

    def set_peer(self, addr: tuple) -> None:
        """Reply to *addr* (datagram transports only; a stream has one peer)."""


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # e.g. ICMP port unreachable while the peer is not up yet: counted, never fatal
        self.owner.errors += 1
        log.debug("udp error on %s: %s", self.owner.url, exc)


class UdpTransport(Transport):
    """``udpin`` binds and replies to the peer the connection chose (:meth:`set_peer`); ``udpout``
    sends to a fixed address."""

    def __init__(self, url: LinkUrl, on_data: DataCallback) -> None:
        super().__init__(url, on_data)
        self._transport: asyncio.DatagramTransport | None = None
        self.peer: tuple | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        if self.url.scheme == "udpin" and self.url.host in WILDCARD_HOSTS:
            log.warning("%s — bound to every network interface: any host that reaches port %d can talk to "
                        "the app (MAVLink has no authentication without signing). Bind the interface of "
                        "the autopilot link instead, e.g. udpin://127.0.0.1:%d for a SITL or a local "
                        "autopilot.", self.url, self.url.port, self.url.port)
        try:
            if self.url.scheme == "udpin":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _DatagramProtocol(self), local_addr=(self.url.host, self.url.port))
            else:
                infos = await loop.getaddrinfo(self.url.host, self.url.port, type=socket.SOCK_DGRAM)
                family, _, _, _, addr = infos[0]
                self.peer = addr
                bind = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _DatagramProtocol(self), local_addr=bind, family=family)
        except OSError as exc:
            what = "bind" if self.url.scheme == "udpin" else "resolve/open"
            hint = " (is another program using that port?)" if exc.errno == errno.EADDRINUSE else ""
            raise LinkError(f"{self.url} — cannot {what} {self.url.host}:{self.url.port}: "
                            f"{exc.strerror or exc}{hint}") from exc

    def _received(self, data: bytes, addr: tuple) -> None:
        self.on_data(data, addr)

    def set_peer(self, addr: tuple) -> None:
        """udpin: reply to *addr* from now on (udpout keeps its fixed address)."""
        if self.url.scheme == "udpin" and addr != self.peer:
            if self.peer is not None:
                log.info("%s — autopilot now at %s:%s (was %s:%s)", self.url, addr[0], addr[1], *self.peer[:2])
            self.peer = addr

    def write(self, data: bytes) -> bool:
        if self._transport is None or self.peer is None or self._transport.is_closing():
            self.tx_dropped += 1
            return False
        self._transport.sendto(data, self.peer)
        return True

    async def close(self) -> None:
        self.closed = True
        if self._transport is not None:
            self._transport.close()

    @property
    def local_address(self) -> tuple | None:
        return self._transport.get_extra_info("sockname") if self._transport else None


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, owner: TcpTransport) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner.on_data(data, None)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._lost(exc)


class TcpTransport(Transport):
    """TCP client. ``open`` retries every ``retry_s`` for ``connect_timeout`` seconds, then raises
    :class:`LinkError`. A connection lost later is re-dialled every ``reconnect_s`` in the background
    until :meth:`close`; writes while it is down are dropped and counted."""

    def __init__(self, url: LinkUrl, on_data: DataCallback, connect_timeout: float = 5.0,
                 retry_s: float = 0.5, reconnect_s: float = 1.0) -> None:
        super().__init__(url, on_data)
        self.connect_timeout = connect_timeout
        self.retry_s = retry_s
        self.reconnect_s = reconnect_s
        self._transport: asyncio.Transport | None = None
        self._reconnect_task: asyncio.Task | None = None

    async def _dial(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_connection(
            lambda: _StreamProtocol(self), self.url.host, self.url.port)
        sock = self._transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.connect_timeout
        while True:
            try:
                await self._dial()
                return
            except OSError as exc:
                if loop.time() + self.retry_s > deadline:
                    raise LinkError(
                        f"{self.url} — cannot connect to {self.url.host}:{self.url.port} within "
                        f"{self.connect_timeout:g} s: {exc.strerror or exc} (is the autopilot or SITL "
                        "running and listening on TCP there?)") from exc
                await asyncio.sleep(self.retry_s)

    def _lost(self, exc: Exception | None) -> None:
        self._transport = None
        if self.closed:
            return
        log.warning("%s — connection lost (%s); reconnecting every %g s", self.url, exc or "closed by peer",
                    self.reconnect_s)
        if self._reconnect_task is None or self._reconnect_task.done():
            self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self) -> None:
        while not self.closed and self._transport is None:
            await asyncio.sleep(self.reconnect_s)
            if self.closed:
                return
            try:
                await self._dial()
                self.reconnects += 1
                log.info("%s — reconnected", self.url)
            except OSError:
                continue

    @property
    def connected(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def write(self, data: bytes) -> bool:
        if not self.connected:
            self.tx_dropped += 1
            return False
        assert self._transport is not None
        self._transport.write(data)
        return True

    async def close(self) -> None:
        self.closed = True
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
        if self._transport is not None:
            self._transport.close()

    @property
    def local_address(self) -> tuple | None:
        return self._transport.get_extra_info("sockname") if self._transport else None


class SerialTransport(Transport):
    """A serial device in raw mode at the URL's baud rate; reads via ``loop.add_reader`` on the fd,
    writes non-blocking with the remainder queued to ``loop.add_writer``."""

    MAX_PENDING = 1 << 16

    def __init__(self, url: LinkUrl, on_data: DataCallback) -> None:
        super().__init__(url, on_data)
        self.fd: int | None = None
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"{self.url} — cannot open {self.url.device}: {exc.strerror} "
                            "(is the device plugged in and are you in the dialout group?)") from exc
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = BAUD_RATES[self.url.baud]
            attrs[4] = attrs[5] = speed
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise LinkError(f"{self.url} — {self.url.device} is not a serial port: {exc}") from exc
        self.fd = fd
        self._loop.add_reader(fd, self._readable)

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            self.errors += 1
            if exc.errno == errno.EIO:  # other end of a pty closed, or the device vanished
                log.warning("%s — read error %s; device gone?", self.url, exc.strerror)
                self._loop.remove_reader(self.fd)
            return
        if data:
            self.on_data(data, None)

    def _flush_pending(self) -> None:
        assert self.fd is not None and self._loop is not None
        try:
            n = os.write(self.fd, self._pending)
            del self._pending[:n]
        except BlockingIOError:
            pass
        except OSError:
            self.errors += 1
            self._pending.clear()
        if not self._pending:
            self._loop.remove_writer(self.fd)

    def write(self, data: bytes) -> bool:
        if self.fd is None:
            self.tx_dropped += 1
            return False
        if self._pending:
            if len(self._pending) + len(data) > self.MAX_PENDING:
                self.tx_dropped += 1
                return False
            self._pending += data
            return True
        try:
            n = os.write(self.fd, data)
        except BlockingIOError:
            n = 0
        except OSError:
            self.errors += 1
            self.tx_dropped += 1
            return False
        if n < len(data):
            self._pending += data[n:]
            assert self._loop is not None
            self._loop.add_writer(self.fd, self._flush_pending)
        return True

    async def close(self) -> None:
        self.closed = True
        if self.fd is not None and self._loop is not None:
            self._loop.remove_reader(self.fd)
            self._loop.remove_writer(self.fd)
            os.close(self.fd)
            self.fd = None


def make_transport(url: LinkUrl, on_data: DataCallback, connect_timeout: float = 5.0) -> Transport:
    """The transport for a parsed URL."""
    if url.scheme in ("udpin", "udpout"):
        return UdpTransport(url, on_data)
    if url.scheme == "tcp":
        return TcpTransport(url, on_data, connect_timeout=connect_timeout)
    return SerialTransport(url, on_data)
