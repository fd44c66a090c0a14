"""Flights through an impaired link: ``quad-sitl`` -> ``quad-offboard impair`` -> ``quad-offboard fly``,
three real processes on loopback, and the figures of one cell of a fault matrix (tracking RMS, whether a
failsafe fired and why, whether the vehicle ended safe, controller-log rows lost).

Used by ``bench/fault_matrix.py`` (the README's table) and by the tests (one impaired flight each)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from quad_offboard.logs.controller_log import LogFormatError, read_controller_log
from quad_offboard.service.sitl_process import free_udp_port, start_sitl


@dataclass(frozen=True)
class FaultCell:
    """One impaired flight: loss (0..1, both directions), one-way delay and jitter (ms), blackouts
    (start, duration) in s from the app's first datagram, and how to fly."""

    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()
    lockstep: bool = False
    scenario: str = "circle"
    controller: str = "recommended"
    output: str = "thrust-torque"
    duration_s: float | None = None
    seed: int = 1
    #: hostile datagrams per autopilot datagram (quad-offboard impair --hostile): app-end fuzzing
    hostile: float = 0.0

    @property
    def label(self) -> str:
        parts = [f"{self.drop * 100:g} % loss", f"{self.delay_ms:g}±{self.jitter_ms:g} ms"]
        parts += [f"blackout {d:g} s at {s:g} s" for s, d in self.blackouts]
        if self.hostile:
            parts.append(f"{self.hostile:g} hostile datagrams per datagram")
        return ", ".join(parts)


@dataclass
class FaultResult:
    cell: FaultCell
    exit_code: int
    rms_error_last4s_m: float | None
    failsafe: str | None
    stopped_by: str | None
    completed: bool
    ended_safe: bool
    ticks: int
    rows: int
    rows_lost: int
    relay: dict = field(default_factory=dict)
    wall_s: float = 0.0
    message: str = ""
    #: what fly refused, by reason (its --json "rejected"), and the flight's metrics
    rejected: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    crashed: bool = False

    def as_dict(self) -> dict:
        d = asdict(self)
        d["label"] = self.cell.label
        return d


def _impair_args(cell: FaultCell, listen: int, to: int, json_path: Path) -> list[str]:
    args = [sys.executable, "-m", "quad_offboard", "impair", "--listen", str(listen), "--to", str(to),
            "--drop", str(cell.drop), "--delay", str(cell.delay_ms), "--jitter", str(cell.jitter_ms),
            "--seed", str(cell.seed), "--hostile", str(cell.hostile), "--json", str(json_path)]
    for start, dur in cell.blackouts:
        args += ["--blackout", f"{start}:{dur}"]
    return args


def _lockstep_sitl_args(cell: FaultCell, workdir: Path) -> tuple[str, ...]:
    """The SITL's share of a lockstep cell: blackouts as ``--lockstep-blackout`` (simulated time, from
    scenario t = 0), and the delay as the age of the state it reports (``physics.latency_s``): the loop's
    round trip, twice the one-way delay (commands held over the period meet a state that old, which is
    what the delay of both directions does to the loop)."""
    if not cell.lockstep:
        return ()
    args: list[str] = []
    for start, dur in cell.blackouts:
        args += ["--lockstep-blackout", f"{start}:{dur}"]
    if cell.delay_ms > 0:
        cfg = workdir / "sitl-delay.yaml"
        cfg.write_text(f"physics:\n  latency_s: {2 * cell.delay_ms / 1e3}\n")
        args += ["--config", str(cfg)]
    return tuple(args)


def fly_through_impairment(cell: FaultCell, workdir: Path, timeout_s: float = 180.0,
                           extra_fly_args: tuple[str, ...] = ()) -> FaultResult:
    """Fly *cell* and return its figures; every process is stopped on every exit."""
    workdir.mkdir(parents=True, exist_ok=True)
    app_port, relay_port = free_udp_port(), free_udp_port()
    # in lockstep a delay or a blackout of wall time changes nothing in the flight (the SITL waits):
    # they are counted in simulated time by the SITL instead, the relay keeps the loss
    relay_cell = dataclasses.replace(cell, delay_ms=0.0, jitter_ms=0.0, blackouts=()) if cell.lockstep else cell
    relay = subprocess.Popen(_impair_args(relay_cell, relay_port, app_port, workdir / "impair.json"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    sitl = None
    t0 = time.monotonic()
    try:
        line = relay.stdout.readline()
        if not line.startswith("impair ready"):
            raise RuntimeError(f"the impairment relay did not start: {line!r} {relay.stderr.read()[-2000:]}")
        sitl = start_sitl(cell.scenario, lockstep=cell.lockstep, app_port=relay_port,
                          log_path=workdir / "sitl.log", extra=_lockstep_sitl_args(cell, workdir))
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", f"udpin://127.0.0.1:{app_port}",
               "--scenario", cell.scenario, "--headless", "--controller", cell.controller, "--output", cell.output,
               "--end", "hold", "--log", str(workdir / "log"), "--json", str(workdir / "fly.json")]
        if cell.lockstep:
            cmd.append("--lockstep")
        if cell.duration_s is not None:
            cmd += ["--duration", str(cell.duration_s)]
        if cell.hostile:  # the flood includes a second autopilot: say which one to fly
            cmd += ["--target-system", "1"]
        cmd += list(extra_fly_args)
        fly = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    finally:
        if sitl is not None:
            sitl.stop()
        if relay.poll() is None:
            relay.send_signal(signal.SIGINT)
        try:
            relay.wait(10)
        except subprocess.TimeoutExpired:
            relay.kill()
    wall = time.monotonic() - t0
    doc = json.loads((workdir / "fly.json").read_text()) if (workdir / "fly.json").exists() else {}
    try:
        rows = len(read_controller_log(workdir / "log" / "controller_log.csv"))
    except (OSError, LogFormatError):
        rows = 0
    relay_doc = json.loads((workdir / "impair.json").read_text()) if (workdir / "impair.json").exists() else {}
    ticks = int(doc.get("ticks", 0) or 0)
    rms = doc.get("rms_error_last4s_m")
    # safe: no crash, and the scenario completed and was handed back, or the vehicle ended in the
    # autopilot's hold / land / return (the app's hand-back, or the autopilot's own offboard-loss
    # failsafe when the app's commands could not get through), as the SITL's log says
    sitl_log = (workdir / "sitl.log").read_text() if (workdir / "sitl.log").exists() else ""
    modes = re.findall(r"mode \S+ -> (\S+) at sim", sitl_log)
    final_mode = modes[-1] if modes else None
    crashed = "Crash detected" in sitl_log
    ended_safe = not crashed and (bool(doc.get("hand_back_confirmed")) or
                                  (doc.get("completed") and fly.returncode == 0) or
                                  final_mode in ("AUTO.LOITER", "AUTO.LAND", "AUTO.RTL", "LOITER", "LAND", "RTL"))
    last = fly.stderr.strip().splitlines()[-1] if fly.stderr.strip() else ""
    return FaultResult(cell=cell, exit_code=fly.returncode,
                       rms_error_last4s_m=rms if isinstance(rms, float) and math.isfinite(rms) else None,
                       failsafe=doc.get("failsafe"), stopped_by=doc.get("stopped_by"),
                       completed=bool(doc.get("completed")), ended_safe=ended_safe, ticks=ticks, rows=rows,
                       rows_lost=max(ticks - rows, 0), relay=relay_doc, wall_s=wall, message=last,
                       rejected=doc.get("rejected", {}), crashed=crashed,
                       metrics={k: v for k, v in doc.items() if isinstance(v, (int, float)) and
                                not isinstance(v, bool) and k.endswith(("_m", "_s", "_deg", "_pct"))})
