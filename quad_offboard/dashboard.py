"""The flight dashboard: a pure rendering of a :class:`DashboardSnapshot` (fits 80 x 24) and a rich
``Live`` runner with non-blocking keys (l land, h hold, q quit).

The service fills the snapshot (``quad_offboard/service/dashboard_feed.py``); this module only
draws it, so a test renders it to a fixed-size ``rich.console.Console`` and checks the text.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import math
import os
import sys
import termios
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

log = logging.getLogger(__name__)

KEYS = {"l": "land", "h": "hold", "q": "quit"}
WIDTH, HEIGHT = 80, 24
_DASH = "—"


@dataclass
class DashboardSnapshot:
    """Everything the dashboard shows, at one instant. Every field has a neutral default."""

    # link
    url: str = ""
    heartbeat_age_s: float = math.inf
    rates_hz: dict[str, float] = field(default_factory=dict)
    loss_fraction: float = 0.0
    latency_ms_p50: float = math.nan
    latency_ms_p99: float = math.nan
    # vehicle
    flavour: str = ""
    mode: str = "unknown"
    armed: bool = False
    landed: str = "undefined"
    # control: outputs against references (paper order y = [z, y, x, psi])
    t: float = math.nan
    output_names: Sequence[str] = ("z", "y", "x", "psi")
    y: Sequence[float] | None = None
    y_m: Sequence[float] | None = None
    #: desired outputs y_d (what the user commands, metres / rad); r = xi_m(s)[y_d] carries the DC
    #: gains d_i(0) and stays in the controller log, not on the screen.
    y_d: Sequence[float] | None = None
    r: Sequence[float] | None = None
    e: Sequence[float] | None = None
    # inputs with their limits
    input_names: Sequence[str] = ("F_z", "M_x", "M_y", "M_z")
    u: Sequence[float] | None = None
    u_min: Sequence[float] | None = None
    u_max: Sequence[float] | None = None
    # adaptation
    theta_dev: float | None = None
    eps_over_m: float | None = None
    # loop
    loop_hz: float = math.nan
    loop_target_hz: float = math.nan
    jitter_ms_p99: float = math.nan
    # safety
    safety: str = ""
    failsafe: str | None = None
    messages: Sequence[str] = ()


def _num(v: float | None, fmt: str = "{:+.3f}") -> str:
    if v is None:
        return _DASH
    try:
        f = float(v)
    except (TypeError, ValueError):
        return _DASH
    if not math.isfinite(f):
        return "inf" if f == math.inf else _DASH
    return fmt.format(f)


def _item(values: Sequence[float] | None, i: int) -> float | None:
    if values is None:
        return None
    arr = np.asarray(values, dtype=float).ravel()
    return float(arr[i]) if i < arr.size else None


def saturation_mark(u: float | None, lo: float | None, hi: float | None, rel_tol: float = 1e-3) -> str:
    """'▲' at the upper limit, '▼' at the lower one, '' inside (tolerance relative to the span)."""
    if u is None or lo is None or hi is None or not all(math.isfinite(v) for v in (u, lo, hi)):
        return ""
    tol = rel_tol * max(hi - lo, 1e-12)
    if u >= hi - tol:
        return "▲"
    if u <= lo + tol:
        return "▼"
    return ""


def _bar(u: float | None, lo: float | None, hi: float | None, width: int = 10) -> Text:
    if u is None or lo is None or hi is None or not all(math.isfinite(v) for v in (u, lo, hi)) or hi <= lo:
        return Text(" " * width)
    frac = min(max((u - lo) / (hi - lo), 0.0), 1.0)
    pos = min(int(round(frac * (width - 1))), width - 1)
    cells = ["·"] * width
    cells[pos] = "█"
    return Text("".join(cells), style="red" if saturation_mark(u, lo, hi) else "cyan")


def _link_table(s: DashboardSnapshot) -> Table:
    t = Table.grid(padding=(0, 1))
    t.add_column(style="bold", width=9)
    t.add_column(width=28, no_wrap=True, overflow="ellipsis")
    hb_style = "green" if s.heartbeat_age_s <= 1.5 else ("yellow" if s.heartbeat_age_s <= 3.0 else "bold red")
    age = "never" if s.heartbeat_age_s == math.inf else _num(s.heartbeat_age_s, "{:.2f} s") + " ago"
    t.add_row("heartbeat", Text(age, style=hb_style))
    t.add_row("loss", Text(_num(100.0 * s.loss_fraction, "{:.2f} %"),
                           style="green" if s.loss_fraction < 0.01 else "yellow"))
    p50, p99 = _num(s.latency_ms_p50, "{:.2f}"), _num(s.latency_ms_p99, "{:.2f}")
    t.add_row("latency", f"p50 {p50} / p99 {p99} ms")
    top = sorted(s.rates_hz.items(), key=lambda kv: -kv[1])[:3]
    short = {"LOCAL_POSITION_NED": "LPOS", "ATTITUDE": "ATT", "ATTITUDE_QUATERNION": "ATTQ",
             "HEARTBEAT": "HB", "EXTENDED_SYS_STATE": "ESS", "ODOMETRY": "ODOM", "TIMESYNC": "TSYNC"}
    rates = " ".join(f"{short.get(k, k[:6])} {v:.0f}" for k, v in top) or _DASH
    t.add_row("rx Hz", rates)
    return t


def _vehicle_table(s: DashboardSnapshot) -> Table:
    t = Table.grid(padding=(0, 1))
    t.add_column(style="bold", width=8)
    t.add_column(width=28, no_wrap=True, overflow="ellipsis")
    t.add_row("mode", Text(f"{s.mode}" + (f" ({s.flavour})" if s.flavour else ""), style="bold"))
    t.add_row("armed", Text("ARMED", style="bold red") if s.armed else Text("disarmed", style="green"))
    t.add_row("landed", s.landed)
    t.add_row("safety", Text("FAILSAFE", style="bold white on red") if s.failsafe
              else Text(s.safety or "ok", style="green"))
    return t


def _outputs_table(s: DashboardSnapshot) -> Table:
    t = Table(title="outputs", title_justify="left", title_style="bold", box=None, padding=(0, 1),
              show_edge=False, header_style="dim")
    t.add_column("", width=4, no_wrap=True)
    for name in ("y", "y_d", "y_m", "e"):
        t.add_column(name, justify="right", width=8, no_wrap=True)
    for i, name in enumerate(s.output_names):
        e = _item(s.e, i)
        e_style = "" if e is None or abs(e) < 0.05 else "yellow"
        t.add_row(str(name)[:4], _num(_item(s.y, i)), _num(_item(s.y_d, i)), _num(_item(s.y_m, i)),
                  Text(_num(e), style=e_style))
    return t


def _inputs_table(s: DashboardSnapshot) -> Table:
    t = Table(title="inputs", title_justify="left", title_style="bold", box=None, padding=(0, 1),
              show_edge=False, header_style="dim")
    t.add_column("", width=4, no_wrap=True)
    t.add_column("u", justify="right", width=8, no_wrap=True)
    t.add_column("range", width=10, no_wrap=True)
    t.add_column("", width=1, no_wrap=True)
    for i, name in enumerate(s.input_names):
        u, lo, hi = _item(s.u, i), _item(s.u_min, i), _item(s.u_max, i)
        mark = saturation_mark(u, lo, hi)
        t.add_row(str(name)[:4], _num(u), _bar(u, lo, hi), Text(mark, style="bold red"))
    return t


def _status_line(s: DashboardSnapshot) -> Text:
    line = Text()
    line.append("adapt ", style="bold")
    line.append(f"‖Θ-Θ₀‖ {_num(s.theta_dev, '{:.3g}')}  ε/m {_num(s.eps_over_m, '{:.3g}')}   ")
    line.append("loop ", style="bold")
    ok = math.isfinite(s.loop_hz) and math.isfinite(s.loop_target_hz) and \
        abs(s.loop_hz - s.loop_target_hz) <= 0.05 * s.loop_target_hz
    line.append(f"{_num(s.loop_hz, '{:.1f}')}/{_num(s.loop_target_hz, '{:.0f}')} Hz",
                style="green" if ok else "yellow")
    line.append(f"  jitter p99 {_num(s.jitter_ms_p99, '{:.2f}')} ms")
    return line


def render_dashboard(s: DashboardSnapshot) -> RenderableType:
    """The dashboard for one snapshot (pure; at most 80 columns and 24 lines)."""
    title = Text(no_wrap=True, overflow="ellipsis")
    title.append(" quad-offboard ", style="bold reverse")
    title.append(f" {s.url or _DASH}  t = {_num(s.t, '{:.2f} s')}")
    top = Table.grid(padding=(0, 2))
    top.add_column(width=38)
    top.add_column(width=38)
    top.add_row(_link_table(s), _vehicle_table(s))
    mid = Table.grid(padding=(0, 2))
    mid.add_column(width=43)
    mid.add_column(width=33)
    mid.add_row(_outputs_table(s), _inputs_table(s))
    messages = [Text(str(m), no_wrap=True, overflow="ellipsis", style="dim") for m in list(s.messages)[-4:]]
    lines: list[RenderableType] = [_status_line(s)]
    if s.failsafe:
        lines.append(Text(f"FAILSAFE: {s.failsafe}", style="bold white on red", no_wrap=True,
                          overflow="ellipsis"))
    if s.failsafe and s.safety:
        lines.append(Text(f"safety: {s.safety}", no_wrap=True, overflow="ellipsis"))
    keys = Text(" [l] land   [h] hold   [q] quit", style="bold")
    return Group(title, Text(""), top, Text(""), mid, Text(""), *lines, *messages, keys)


class KeyReader:
    """Single key presses from a terminal stdin without blocking the loop (termios cbreak +
    ``loop.add_reader``); a no-op when stdin is not a tty. Terminal settings restored on stop."""

    def __init__(self, on_key: Callable[[str], object], stream=None) -> None:
        self.on_key = on_key
        self.stream = sys.stdin if stream is None else stream
        self._fd: int | None = None
        self._saved: list | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> bool:
        try:
            fd = self.stream.fileno()
        except (AttributeError, OSError, ValueError):
            return False
        if not os.isatty(fd):
            return False
        self._loop = asyncio.get_running_loop()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._fd = fd
        self._loop.add_reader(fd, self._readable)
        return True

    def _readable(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, 64)
        except OSError:
            return
        for ch in data.decode(errors="ignore").lower():
            if ch in KEYS:
                result = self.on_key(ch)
                if inspect.isawaitable(result):
                    asyncio.ensure_future(result)

    def stop(self) -> None:
        if self._fd is not None and self._loop is not None:
            self._loop.remove_reader(self._fd)
            if self._saved is not None:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._fd = None


class Dashboard:
    """``async with Dashboard(get_snapshot, refresh_hz=10, on_key=...)``: a rich ``Live`` redrawn at
    ``refresh_hz``, and keys l/h/q passed to ``on_key`` (sync or async).

    The snapshot is taken on the event loop (``get_snapshot`` reads the flight's state, which only the
    loop may touch), the drawing is done by rich's own refresh thread from the last snapshot. Drawing a
    frame takes 2-5 ms of pure Python, more than a 250 Hz period: on the loop it delayed one tick in every
    25 (loop jitter p99 = the frame time); in the thread it yields the GIL to the waking control loop
    after the interpreter's switch interval (0.5 ms during a flight, docs/fly.md).
    """

    def __init__(self, get_snapshot: Callable[[], DashboardSnapshot], refresh_hz: float = 10.0,
                 on_key: Callable[[str], object] | None = None, console: Console | None = None) -> None:
        if refresh_hz < 10.0:
            raise ValueError(f"refresh_hz must be at least 10 (got {refresh_hz:g})")
        self.get_snapshot = get_snapshot
        self.refresh_hz = refresh_hz
        self.console = console or Console()
        self.keys = KeyReader(on_key) if on_key is not None else None
        self._live: Live | None = None
        self._task: asyncio.Task | None = None
        self._latest: RenderableType = Text("")
        self.frames = 0

    def _snapshot(self) -> RenderableType:
        try:
            return render_dashboard(self.get_snapshot())
        except Exception as exc:  # a bad snapshot must not kill the flight
            log.exception("dashboard snapshot failed")
            return Text(f"dashboard: snapshot failed: {exc}", style="red")

    def _render(self) -> RenderableType:
        # called by rich's refresh thread: the renderable was built on the loop, the thread lays it out
        self.frames += 1
        return self._latest

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.refresh_hz
        next_t = loop.time()
        while True:
            # building the renderable tree is cheap; laying it out and writing it is the thread's
            self._latest = self._snapshot()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def __aenter__(self) -> Dashboard:
        self._latest = self._snapshot()
        self._live = Live(console=self.console, auto_refresh=True, refresh_per_second=self.refresh_hz,
                          get_renderable=self._render, redirect_stdout=True, redirect_stderr=True)
        self._live.start(refresh=True)
        if self.keys is not None:
            self.keys.start()
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.keys is not None:
            self.keys.stop()
        if self._live is not None:
            self._latest = self._snapshot()
            self._live.refresh()
            self._live.stop()
