"""UDP MAVLink links of the SITL, laid out like PX4 SITL's (``mavlink start -u 14580 -o 14540``).

A :class:`Link` binds one UDP port, sends to a configured remote (PX4: 14540 for the offboard API
link, 14550 for the GCS link) and also replies to every peer that talks to it (several clients at
once). Frames are parsed with pymavlink's codec (one parser per peer, MAVLink 1 and 2); MAVLink 2 is
sent, except to a peer that has only ever spoken MAVLink 1, which gets MAVLink 1 frames (messages
with ids above 255 cannot be sent to it and are skipped). Every bad frame (bad CRC, unknown message
id, garbage, truncated frame) is counted and never stops the link; MAVLink over UDP carries whole
frames per datagram, so a truncated frame does not swallow the next datagram.

Only loopback addresses are accepted unless ``allow_non_loopback`` is set.
"""

from __future__ import annotations

import ipaddress
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quad_offboard.config import ConfigError
from quad_offboard.link.signing import SigningState, share
from quad_offboard.link.signing import enable as enable_signing

#: At most this many datagrams are read per :meth:`Link.read` call, so a flood cannot starve the sim.
MAX_DATAGRAMS_PER_READ = 256
#: At most this many peers per link are remembered (and sent telemetry).
MAX_PEERS = 32


def parse_hostport(text: str, where: str, allow_non_loopback: bool = False) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port) with an actionable :class:`ConfigError` on bad input.

    The host must be an IPv4 literal; unless *allow_non_loopback*, it must be in 127.0.0.0/8.
    """
    if not isinstance(text, str) or ":" not in text:
        raise ConfigError(f"{where}: expected HOST:PORT such as 127.0.0.1:14580, got {text!r}")
    host, _, port_s = text.rpartition(":")
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"{where}: port must be an integer, got {port_s!r} in {text!r}") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"{where}: port must be in 0..65535, got {port}")
    try:
        addr = ipaddress.IPv4Address(host)
    except ValueError:
        raise ConfigError(f"{where}: host must be an IPv4 address such as 127.0.0.1, got {host!r}") from None
    if not allow_non_loopback and not addr.is_loopback:
        raise ConfigError(f"{where}: {host} is not a loopback address; the SITL serves 127.0.0.0/8 only "
                          "unless allow_non_loopback: true is set in the SITL config")
    return host, port


@dataclass
class Peer:
    """A client heard on a link (keyed by its UDP source address)."""

    addr: tuple[str, int]
    last_heard: float
    parser: mavlink.MAVLink
    mavlink2: bool = False
    messages: int = 0
    systems: set[tuple[int, int]] = field(default_factory=set)


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    bad_frames: int = 0
    tx_messages: int = 0
    tx_errors: int = 0


def _reset_parser(parser: mavlink.MAVLink) -> None:
    """Drop a partial frame left at the end of a datagram (UDP frames never span datagrams)."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


class Link:
    """One UDP endpoint: bind address, default remote, peers, pymavlink encoder with its own sequence."""

    def __init__(self, name: str, bind: str, remote: str, system_id: int, component_id: int,
                 allow_non_loopback: bool = False, peer_timeout_s: float = 10.0,
                 signing_key: bytes | None = None, require_signing: bool = False, link_id: int = 0) -> None:
        self.name = name
        #: a simulated blackout: nothing is sent (and the SITL drops what arrives)
        self.muted = False
        self.bind_addr = parse_hostport(bind, f"links.{name}.bind", allow_non_loopback)
        self.remote = parse_hostport(remote, f"links.{name}.remote", allow_non_loopback) if remote else None
        self.allow_non_loopback = allow_non_loopback
        self.peer_timeout_s = peer_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(self.bind_addr)
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"links.{name}.bind: cannot bind {bind} ({exc.strerror or exc}); is another "
                              "SITL running? choose another port") from exc
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        #: MAVLink 2 signing of this link (None: off); one state shared by the encoder and every parser
        self.signing: SigningState | None = None
        if signing_key is not None:
            self.signing = SigningState(require=require_signing)
            enable_signing(self.mav, signing_key, self.signing, link_id=link_id)
        self.peers: dict[tuple[str, int], Peer] = {}
        self.stats = LinkStats()

    @property
    def port(self) -> int:
        """The bound port (useful with port 0)."""
        return self.sock.getsockname()[1]

    def describe(self) -> str:
        remote = f"{self.remote[0]}:{self.remote[1]}" if self.remote else "none"
        return f"{self.name} {self.bind_addr[0]}:{self.port} -> {remote}"

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # --- receive ---------------------------------------------------------------------------------------

    def read(self, now: float | None = None) -> list[tuple[mavlink.MAVLink_message, Peer]]:
        """Read pending datagrams (at most :data:`MAX_DATAGRAMS_PER_READ`) and return the good messages."""
        now = time.monotonic() if now is None else now
        out: list[tuple[mavlink.MAVLink_message, Peer]] = []
        for _ in range(MAX_DATAGRAMS_PER_READ):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on some platforms
                self.stats.tx_errors += 1
                continue
            self.stats.rx_datagrams += 1
            peer = self.peers.get(addr)
            if peer is None:
                if not self.allow_non_loopback and not ipaddress.IPv4Address(addr[0]).is_loopback:
                    continue
                if len(self.peers) >= MAX_PEERS:  # a flood from many ports: forget the stalest peer
                    del self.peers[min(self.peers, key=lambda a: self.peers[a].last_heard)]
                parser = mavlink.MAVLink(None)
                parser.robust_parsing = True
                if self.signing is not None:
                    share(parser, self.mav)
                peer = self.peers[addr] = Peer(addr=addr, last_heard=now, parser=parser)
            peer.last_heard = now
            try:
                msgs = peer.parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some malformed payloads even in robust mode
                msgs = []
                self.stats.bad_frames += 1
            if peer.parser.buf_len() > 0:
                self.stats.bad_frames += 1  # truncated frame at the end of the datagram
            _reset_parser(peer.parser)
            for m in msgs:
                if isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)):
                    self.stats.bad_frames += 1
                    continue
                header = m.get_header()
                if getattr(header, "srcSystem", None) is None:
                    continue
                if m.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2:
                    peer.mavlink2 = True
                peer.messages += 1
                peer.systems.add((m.get_srcSystem(), m.get_srcComponent()))
                self.stats.rx_messages += 1
                out.append((m, peer))
        return out

    # --- send -----------------------------------------------------------------------------------------

    def destinations(self, now: float | None = None) -> list[tuple[tuple[str, int], bool]]:
        """(address, speaks MAVLink 2) of everyone we send to: the remote plus recently heard peers."""
        now = time.monotonic() if now is None else now
        stale = [a for a, p in self.peers.items() if now - p.last_heard > self.peer_timeout_s]
        for a in stale:
            del self.peers[a]
        dests: list[tuple[tuple[str, int], bool]] = []
        if self.remote is not None and self.remote not in self.peers:
            dests.append((self.remote, True))
        # only peers that have sent a valid MAVLink message get telemetry (garbage earns nothing)
        dests.extend((a, p.mavlink2) for a, p in self.peers.items() if p.messages > 0)
        return dests

    def send(self, msg: mavlink.MAVLink_message, to: Peer | None = None, now: float | None = None) -> None:
        """Encode *msg* once (one sequence number) and send it to *to* or to every destination."""
        self.send_batch([msg], to, now)

    def send_batch(self, msgs: list[mavlink.MAVLink_message], to: Peer | None = None,
                   now: float | None = None) -> None:
        """Send *msgs* in order, packed several frames per datagram (up to :data:`MAX_DATAGRAM`
        bytes, as PX4 fills its UDP packets), each frame encoded once with its own sequence number."""
        if self.muted:
            return  # a simulated link blackout (lockstep.blackouts_s): nothing leaves
        dests = [(to.addr, to.mavlink2)] if to is not None else self.destinations(now)
        if not dests or not msgs:
            return
        frames_v2: list[bytes] = []
        frames_v1: list[bytes | None] = []
        need_v1 = any(not v2 for _, v2 in dests)
        for msg in msgs:
            frames_v2.append(msg.pack(self.mav))
            if need_v1:
                frames_v1.append(msg.pack(self.mav, force_mavlink1=True) if msg.get_msgId() <= 255 else None)
            self.mav.seq = (self.mav.seq + 1) % 256
        for addr, v2 in dests:
            frames = frames_v2 if v2 else [f for f in frames_v1 if f is not None]
            for datagram, count in _datagrams(frames):
                try:
                    self.sock.sendto(datagram, addr)
                    self.stats.tx_messages += count
                except OSError:
                    self.stats.tx_errors += 1


#: Largest UDP payload the SITL sends (frames are never split; a longer frame goes alone).
MAX_DATAGRAM = 1200


def _datagrams(frames: list[bytes]) -> list[tuple[bytes, int]]:
    """Group whole frames into datagrams of at most :data:`MAX_DATAGRAM` bytes."""
    out: list[tuple[bytes, int]] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        if cur and size + len(f) > MAX_DATAGRAM:
            out.append((b"".join(cur), len(cur)))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append((b"".join(cur), len(cur)))
    return out
