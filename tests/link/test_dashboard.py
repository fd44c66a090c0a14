"""Dashboard: rendered to a fixed-size 80 x 24 rich Console; Live refresh rate; keys over a pty."""

from __future__ import annotations

import asyncio
import io
import math
import os
import termios

import pytest
from _virtual_time import run_virtual
from rich.console import Console

from quad_offboard.dashboard import (
    Dashboard,
    DashboardSnapshot,
    KeyReader,
    render_dashboard,
    saturation_mark,
)


def flying() -> DashboardSnapshot:
    return DashboardSnapshot(
        url="udpin://0.0.0.0:14540", heartbeat_age_s=0.42,
        rates_hz={"ATTITUDE": 250.0, "LOCAL_POSITION_NED": 249.6, "HEARTBEAT": 1.0, "TIMESYNC": 1.0},
        loss_fraction=0.0012, latency_ms_p50=0.31, latency_ms_p99=1.7, flavour="px4", mode="OFFBOARD",
        armed=True, landed="in_air", t=12.34,
        y=[-1.0, 0.5, 0.2, 0.1], y_m=[-1.01, 0.49, 0.21, 0.1], y_d=[-1.0, 0.5, 0.2, 0.1],
        r=[-4.0, 8.0, 3.2, 0.4],
        e=[0.0123, 0.01, -0.01, 0.0],
        u=[-14.52, 0.1, -0.2, 0.1162], u_min=[-14.52, -1.452, -1.452, -0.1162],
        u_max=[0.0, 1.452, 1.452, 0.1162],
        theta_dev=0.123, eps_over_m=0.0042, loop_hz=249.9, loop_target_hz=250.0, jitter_ms_p99=0.8,
        safety="flying | ok", messages=["armed", "OFFBOARD confirmed in heartbeat"])


def render_text(snapshot: DashboardSnapshot) -> list[str]:
    console = Console(width=80, height=24, record=True, file=io.StringIO(), color_system=None)
    console.print(render_dashboard(snapshot))
    return console.export_text().splitlines()


def test_flying_snapshot_fits_80x24_and_shows_everything() -> None:
    lines = render_text(flying())
    assert len(lines) <= 24 and max(len(ln) for ln in lines) <= 80
    text = "\n".join(lines)
    for needle in ("udpin://0.0.0.0:14540", "t = 12.34 s", "0.42 s ago", "0.12 %", "p50 0.31 / p99 1.70 ms",
                   "ATT 250", "LPOS 250", "OFFBOARD (px4)", "ARMED", "in_air", "flying | ok",
                   "‖Θ-Θ₀‖ 0.123", "ε/m 0.0042", "249.9/250 Hz", "jitter p99 0.80 ms",
                   "OFFBOARD confirmed in heartbeat", "[l] land", "[h] hold", "[q] quit"):
        assert needle in text, needle
    cells = [ln.split() for ln in lines]
    row = {c[0]: c for c in cells if c and c[0] in ("z", "y", "x", "psi")}
    assert row["z"][1:5] == ["-1.000", "-1.000", "-1.010", "+0.012"]  # y, y_d, y_m, e
    assert row["psi"][1:5] == ["+0.100", "+0.100", "+0.100", "+0.000"]
    # inputs: F_z at its lower limit and M_z at its upper one carry saturation marks, M_x does not
    assert row["z"][-1] == "▼" and row["z"][5] == "F_z"
    assert row["psi"][-1] == "▲" and row["psi"][5] == "M_z"
    assert row["y"][-1] != "▲" and row["y"][-1] != "▼"


def test_empty_snapshot_renders_placeholders() -> None:
    lines = render_text(DashboardSnapshot())
    text = "\n".join(lines)
    assert len(lines) <= 24 and max(len(ln) for ln in lines) <= 80
    assert "heartbeat never" in text and "disarmed" in text and "unknown" in text
    assert "nan" not in text.lower()


def test_failsafe_is_shown_in_full() -> None:
    snap = flying()
    snap.failsafe = "telemetry timeout: no LOCAL_POSITION_NED for 0.31 s"
    snap.messages = [f"message {k}" for k in range(10)]
    lines = render_text(snap)
    assert len(lines) <= 24 and max(len(ln) for ln in lines) <= 80
    text = "\n".join(lines)
    assert "FAILSAFE: telemetry timeout: no LOCAL_POSITION_NED for 0.31 s" in text
    assert "message 9" in text and "message 5" not in text  # the last four messages only


def test_saturation_mark() -> None:
    assert saturation_mark(1.0, -1.0, 1.0) == "▲"
    assert saturation_mark(-1.0, -1.0, 1.0) == "▼"
    assert saturation_mark(0.5, -1.0, 1.0) == ""
    assert saturation_mark(math.nan, -1.0, 1.0) == ""
    assert saturation_mark(None, -1.0, 1.0) == ""


def test_live_refreshes_at_least_10_hz() -> None:
    """The loop builds a new frame every 1/refresh_hz s of loop time, asserted on simulated time
    (tests/_virtual_time.py): 0.5 s at 20 Hz is exactly 10 frames after the first; rich's own
    refresh thread (wall clock) then only has to show one of them, which the synchronous first and
    last refreshes guarantee."""
    out = io.StringIO()
    console = Console(file=out, width=80, height=24, force_terminal=True)
    built: list[float] = []

    def snap() -> DashboardSnapshot:
        s = flying()
        built.append(asyncio.get_running_loop().time())
        s.t = len(built) * 0.1
        return s

    async def main() -> Dashboard:
        async with Dashboard(snap, refresh_hz=20, console=console) as dash:
            await asyncio.sleep(0.5)
        return dash

    dash = run_virtual(main())
    # one at entry, one per period (0, 0.05, ..., 0.5 s: the 0.5 s one runs before the sleep returns)
    # and one at exit
    assert built[1:-1] == pytest.approx([0.05 * k for k in range(11)], abs=1e-9)
    assert dash.frames >= 2 and "quad-offboard" in out.getvalue()
    with pytest.raises(ValueError, match="at least 10"):
        Dashboard(flying, refresh_hz=5)


def test_keys_read_from_a_tty_without_blocking() -> None:
    master, slave = os.openpty()
    stream = os.fdopen(slave, "rb", buffering=0, closefd=False)
    before = termios.tcgetattr(slave)
    got: list[str] = []

    async def main() -> None:
        reader = KeyReader(got.append, stream=stream)
        assert reader.start()
        assert not termios.tcgetattr(slave)[3] & termios.ICANON  # cbreak: no line buffering
        os.write(master, b"lxH")  # no newline: cbreak delivers keys one by one
        for _ in range(100):
            if len(got) == 2:
                break
            await asyncio.sleep(0.01)
        os.write(master, b"q")
        await asyncio.sleep(0.05)
        reader.stop()

    try:
        asyncio.run(asyncio.wait_for(main(), 10))
        assert got == ["l", "h", "q"]
        assert termios.tcgetattr(slave) == before  # terminal restored
    finally:
        stream.close()
        os.close(master)
        os.close(slave)


def test_keys_ignored_when_not_a_tty() -> None:
    async def main() -> bool:
        return KeyReader(lambda k: None, stream=io.StringIO()).start()

    assert asyncio.run(main()) is False


def test_the_dashboard_child_process_draws_the_newest_frame(capfd) -> None:
    """DashboardProcess: the flight's process only pickles snapshots into a pipe; the child process draws
    them (here onto the test's stdout, not a terminal: rich prints the last frame when Live stops)."""
    from quad_offboard.dashboard_process import DashboardProcess

    n = []

    def snap() -> DashboardSnapshot:
        s = flying()
        n.append(1)
        s.t = 12.345 + len(n)
        return s

    async def main() -> DashboardProcess:
        async with DashboardProcess(snap, refresh_hz=20) as dash:
            await asyncio.sleep(0.3)
        return dash

    dash = asyncio.run(main())
    assert dash.frames >= 3 and dash.dropped == 0
    assert dash._proc is not None and dash._proc.returncode == 0  # ended on EOF, not killed
    out = capfd.readouterr().out
    assert "quad-offboard" in out and f"{12.345 + len(n):.2f}"[:5] in out


def test_frames_are_length_prefixed_pickles() -> None:
    import pickle

    from quad_offboard.dashboard_process import _frames

    a, b = pickle.dumps(flying()), pickle.dumps({"x": 1})
    buf = bytearray(len(a).to_bytes(4, "little") + a + len(b).to_bytes(4, "little") + b[:3])
    got = _frames(buf)
    assert len(got) == 1 and isinstance(got[0], DashboardSnapshot)
    buf += b[3:]
    assert _frames(buf) == [{"x": 1}] and not buf
