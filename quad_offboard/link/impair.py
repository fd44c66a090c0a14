"""A link impairment relay for loopback UDP: what a radio or a loaded companion computer does to MAVLink,
between ``fly`` and the SITL (or any two UDP endpoints), in both directions.

Topology: the autopilot side sends to the relay's ``listen`` port (the SITL's ``--offboard-remote``);
the relay forwards to the app (``to``, the app's udpin port) from a second socket, and the app's replies
to that socket go back to whoever spoke on ``listen`` last with valid-looking traffic. Each direction
applies the same :class:`Impairment`:

* ``drop``: each datagram lost with this probability;
* ``delay_ms`` / ``jitter_ms``: delivered after delay + uniform(-jitter, +jitter) (never negative), so
  a jitter larger than the spacing of datagrams reorders them, as a real queue does;
* ``reorder``: with this probability a datagram is held back behind the next one;
* ``duplicate``: delivered twice;
* ``corrupt``: one random byte of it flipped (the receiver's CRC must catch it);
* ``blackouts``: windows (start, duration) in seconds in which nothing passes, counted from the app's
  first datagram (when ``fly`` connected: the moment a flight's timeline starts from).

:func:`plan` is the pure model (tested on its own); :class:`ImpairmentRelay` runs it on asyncio.
"""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.hostile import HostileFrames, VehicleClock, setpoint_is_finite

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Impairment:
    """What happens to the datagrams of one direction (probabilities in [0, 1], times in ms / s)."""

    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("drop", "reorder", "duplicate", "corrupt"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"impairment {name}: a probability in [0, 1], got {v!r}")
        for name in ("delay_ms", "jitter_ms"):
            v = getattr(self, name)
            if not 0.0 <= v <= 10_000.0:
                raise ValueError(f"impairment {name}: must be in [0, 10000] ms, got {v!r}")
        for start, dur in self.blackouts:
            if start < 0 or dur <= 0:
                raise ValueError(f"impairment blackout {start}:{dur}: need start >= 0 and duration > 0 (s)")

    @property
    def none(self) -> bool:
        return self == Impairment()

    def in_blackout(self, t: float) -> bool:
        """*t*: seconds since the app's first datagram (negative: not yet)."""
        return any(start <= t < start + dur for start, dur in self.blackouts)


@dataclass
class DirectionStats:
    """Counters of one direction."""

    received: int = 0
    delivered: int = 0
    dropped: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    corrupted: int = 0
    reordered: int = 0


@dataclass
class _Held:
    data: bytes | None = None


def plan(data: bytes, t: float, imp: Impairment, rng: random.Random, stats: DirectionStats,
         held: _Held) -> list[tuple[float, bytes]]:
    """The deliveries (delay in s from now, bytes) of one datagram received at *t* s since start."""
    stats.received += 1
    if imp.in_blackout(t):
        stats.blacked_out += 1
        return []
    if imp.drop and rng.random() < imp.drop:
        stats.dropped += 1
        return []
    if imp.corrupt and rng.random() < imp.corrupt and data:
        i = rng.randrange(len(data))
        data = data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:]
        stats.corrupted += 1
    out: list[bytes] = []
    if held.data is not None:  # the one held back goes out behind this one
        out = [data, held.data]
        held.data = None
    elif imp.reorder and rng.random() < imp.reorder:
        held.data = data
        stats.reordered += 1
        return []
    else:
        out = [data]
    if imp.duplicate and rng.random() < imp.duplicate:
        out.append(out[0])
        stats.duplicated += 1
    deliveries = []
    for d in out:
        delay = imp.delay_ms + (rng.uniform(-imp.jitter_ms, imp.jitter_ms) if imp.jitter_ms else 0.0)
        deliveries.append((max(delay, 0.0) / 1e3, d))
    stats.delivered += len(deliveries)
    return deliveries


@dataclass
class ImpairmentSpec:
    """Both directions: ``up`` = app -> autopilot (setpoints, commands), ``down`` = autopilot -> app."""

    up: Impairment = field(default_factory=Impairment)
    down: Impairment = field(default_factory=Impairment)
    seed: int = 0
    #: hostile datagrams (quad_offboard/link/hostile.py) injected towards the app after each datagram of
    #: the autopilot, on average, from the autopilot's own address: the fuzzing of the app's end. With
    #: it on, the relay also checks that every setpoint the app sends is finite.
    hostile_per_datagram: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.hostile_per_datagram <= 1000.0:
            raise ValueError(f"hostile: datagrams per autopilot datagram in [0, 1000], got {self.hostile_per_datagram}")


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: ImpairmentRelay, which: str) -> None:
        self.relay, self.which = relay, which

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.relay._received(self.which, data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable while a side is not up
        self.relay.errors += 1


class ImpairmentRelay:
    """The relay on asyncio: ``async with ImpairmentRelay(listen_port, to_port, spec) as relay``.

    ``listen`` faces the autopilot (it sends there); ``to`` is the app's udpin port."""

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], spec: ImpairmentSpec) -> None:
        for host, _ in (listen, to):
            if not host.startswith("127."):
                raise ValueError(f"the impairment relay is for loopback only, got {host}")
        self.listen, self.to, self.spec = listen, to, spec
        self.rng = random.Random(spec.seed)
        self.stats = {"up": DirectionStats(), "down": DirectionStats()}
        self._held = {"up": _Held(), "down": _Held()}
        self.errors = 0
        self._autopilot: tuple | None = None
        self._app_t0: float | None = None
        self._sock: dict[str, asyncio.DatagramTransport] = {}
        self.hostile: HostileFrames | None = None
        #: setpoints from the app checked for finiteness, and those that were not (must stay 0)
        self.setpoints_checked = 0
        self.nonfinite_setpoints = 0
        if spec.hostile_per_datagram > 0:
            self.hostile = HostileFrames(seed=spec.seed + 1, clock=VehicleClock())
            self._parsers = {"down": mavlink.MAVLink(None), "up": mavlink.MAVLink(None)}
            for p in self._parsers.values():
                p.robust_parsing = True

    async def __aenter__(self) -> ImpairmentRelay:
        loop = asyncio.get_running_loop()
        self._sock["autopilot"], _ = await loop.create_datagram_endpoint(
            lambda: _Side(self, "autopilot"), local_addr=self.listen)
        self._sock["app"], _ = await loop.create_datagram_endpoint(
            lambda: _Side(self, "app"), local_addr=(self.listen[0], 0))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for s in self._sock.values():
            s.close()

    @property
    def port(self) -> int:
        return self._sock["autopilot"].get_extra_info("sockname")[1]

    def _received(self, which: str, data: bytes, addr: tuple) -> None:
        loop = asyncio.get_running_loop()
        if which == "app" and self._app_t0 is None:
            self._app_t0 = loop.time()
        t = loop.time() - self._app_t0 if self._app_t0 is not None else -1.0
        if which == "autopilot":
            self._autopilot = addr
            direction, out, dest, imp = "down", self._sock["app"], self.to, self.spec.down
        else:
            if self._autopilot is None:
                return  # nobody to forward to yet
            direction, out, dest, imp = "up", self._sock["autopilot"], self._autopilot, self.spec.up
        if self.hostile is not None:
            self._inspect(direction, data)
        for delay, d in plan(data, t, imp, self.rng, self.stats[direction], self._held[direction]):
            if delay <= 0.0:
                out.sendto(d, dest)
            else:
                loop.call_later(delay, _send, out, d, dest)
        if self.hostile is not None and direction == "down":
            self._inject()

    def _inspect(self, direction: str, data: bytes) -> None:
        """Follow the autopilot's clock (the hostile stamps are relative to it); check the app's setpoints."""
        try:
            msgs = self._parsers[direction].parse_buffer(data) or []
        except Exception:
            return
        for m in msgs:
            if direction == "down":
                stamp = getattr(m, "time_boot_ms", None)
                if stamp is None and m.get_type() == "ODOMETRY":
                    stamp = m.time_usec // 1000
                if isinstance(stamp, int) and m.get_srcComponent() == 1:
                    assert self.hostile is not None
                    self.hostile.clock.time_boot_ms = max(self.hostile.clock.time_boot_ms, stamp)
            else:
                ok = setpoint_is_finite(m)
                if ok is not None:
                    self.setpoints_checked += 1
                    if not ok:
                        self.nonfinite_setpoints += 1
                        log.error("the app sent a non-finite setpoint: %s", m)

    def _inject(self) -> None:
        assert self.hostile is not None
        rate = self.spec.hostile_per_datagram
        n = int(rate) + (1 if self.rng.random() < rate - int(rate) else 0)
        sock = self._sock["app"]
        for _ in range(n):
            _, data = self.hostile.draw()
            sock.sendto(data, self.to)


def _send(sock: asyncio.DatagramTransport, data: bytes, dest: tuple) -> None:
    if not sock.is_closing():
        sock.sendto(data, dest)


def parse_blackouts(items: Sequence[str]) -> tuple[tuple[float, float], ...]:
    """``["5:0.5", "12:2"]`` -> ((5.0, 0.5), (12.0, 2.0)): START:DURATION in seconds."""
    out = []
    for item in items:
        start, sep, dur = item.partition(":")
        try:
            if not sep:
                raise ValueError
            out.append((float(start), float(dur)))
        except ValueError:
            raise ValueError(f"--blackout {item!r}: expected START:DURATION in seconds, e.g. 5:0.5") from None
    return tuple(out)
