"""Benchmarks of ``quad-offboard fly`` against the bundled SITL (figures, not tests), run by
``bench/bench_fly.py`` and ``quad-offboard bench``.

Default: a 20 s **real-time** flight at 250 Hz (not lockstep). Measures the controller loop's wake-up
jitter against its absolute deadlines, the telemetry-to-setpoint latency (telemetry tick received ->
setpoint handed to the socket), the compute time per tick and the TIMESYNC link latency, and writes
``bench/results/bench_fly.json``.

``--rates-circle``: the paper's circle in lockstep with ``--output rates`` (the MRAC designed on the
rate plant, flown through the SITL's PX4-like rate loop) for each preset of ``--presets``; RMS
position error over the last 4 s -> ``bench/results/bench_fly_rates_circle.json``.

    .venv/bin/python bench/bench_fly.py [--duration 20] [--rate 250] [--scenario circle] [--controller P]
    .venv/bin/python bench/bench_fly.py --rates-circle [--presets recommended fixed]
    quad-offboard bench [same flags]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quad_offboard.service.sitl_process import start_sitl

#: ``bench/results`` of the checkout (the package sits next to ``bench/``)
RESULTS = Path(__file__).resolve().parents[2] / "bench" / "results"
KEYS = ("loop_jitter_p50_ms", "loop_jitter_p99_ms", "loop_jitter_max_ms", "latency_p50_ms", "latency_p99_ms",
        "latency_max_ms", "compute_p50_ms", "compute_p99_ms", "loop_overruns")


def fly_once(scenario: str, work: Path, lockstep: bool, flags: list[str], timeout: float,
             sitl_extra: tuple[str, ...] = ()) -> tuple[int, dict, float]:
    """Start the SITL, fly, stop the SITL; returns (exit code, fly --json document, wall s)."""
    work.mkdir(parents=True, exist_ok=True)
    sitl = start_sitl(scenario, lockstep=lockstep, log_path=work / "sitl.log", extra=sitl_extra)
    try:
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", scenario,
               "--headless", "--end", "hold", "--log", str(work / "log"), "--json", str(work / "fly.json"),
               *(["--lockstep"] if lockstep else []), *flags]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        wall = time.monotonic() - t0
    finally:
        sitl.stop()
    if not (work / "fly.json").exists():
        print(proc.stderr[-3000:], file=sys.stderr)
        return proc.returncode or 1, {}, wall
    return proc.returncode, json.loads((work / "fly.json").read_text()), wall


def machine() -> dict:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "loadavg_1min_at_end": load[0]}


def realtime(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="bench-fly-"))
    code, doc, wall = fly_once(args.scenario, work, False,
                               ["--rate", str(args.rate), "--duration", str(args.duration), "--output",
                                args.output, "--controller", args.controller], args.duration + 90)
    if not doc:
        return 1
    timing = doc["timing"]
    result = {
        "benchmark": "bench_fly realtime", "scenario": args.scenario, "controller": args.controller,
        "rate_hz": args.rate, "duration_s": args.duration, "output": args.output, "exit_code": code,
        "ticks": doc["ticks"], "wall_s": wall, **{k: timing.get(k) for k in KEYS},
        "timesync_latency_ms_p50": doc["link_latency"].get("timesync_latency_ms_p50"),
        "timesync_latency_ms_p99": doc["link_latency"].get("timesync_latency_ms_p99"),
        "rms_error_last4s_m": doc.get("rms_error_last4s_m"), "failsafe": doc["failsafe"],
        "machine": machine(),
    }
    out = RESULTS / "bench_fly.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"bench_fly: {args.duration:g} s real time at {args.rate:g} Hz ({args.output}, {args.controller}), "
          f"{doc['ticks']} ticks, load {result['machine']['loadavg_1min_at_end']:.1f} on "
          f"{result['machine']['cpus']} cpus")
    for k in KEYS:
        v = timing.get(k)
        print(f"  {k:<24} {v:.4g}" if isinstance(v, (int, float)) else f"  {k:<24} {v}")
    print(f"  timesync latency p50/p99 {result['timesync_latency_ms_p50']} / "
          f"{result['timesync_latency_ms_p99']} ms")
    print(f"  exit {code}, failsafe {doc['failsafe']}; written {out}")
    return 0 if code == 0 else 1


def rates_circle(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="bench-fly-rates-"))
    rows = {}
    for preset in args.presets:
        code, doc, wall = fly_once("circle", work / preset, True,
                                   ["--output", "rates", "--controller", preset], 600)
        keys = ("rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m", "error_at_3s_m",
                "time_to_1cm_s", "failsafe")
        rows[preset] = {"exit_code": code, "wall_s": wall, **{k: doc.get(k) for k in keys}}
        r = rows[preset]
        rms = r["rms_error_last4s_m"]
        alt = r["altitude_rms_last4s_m"]
        print(f"  circle, --output rates, {preset:<12} RMS last 4 s "
              f"{'-' if rms is None else f'{rms * 1e3:.3f} mm'}, altitude RMS "
              f"{'-' if alt is None else f'{alt * 1e3:.3f} mm'}, exit {code}, failsafe {r['failsafe']}")
    out = RESULTS / "bench_fly_rates_circle.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "bench_fly rates circle (lockstep, SITL rate loop)",
                               "results": rows, "machine": machine()}, indent=2) + "\n")
    print(f"  written {out}")
    return 0 if all(r["exit_code"] == 0 for r in rows.values()) else 1


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The benchmark's flags (shared by ``bench/bench_fly.py`` and ``quad-offboard bench``)."""
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--controller", default="recommended")
    ap.add_argument("--output", default="thrust-torque", choices=("thrust-torque", "rates"))
    ap.add_argument("--rates-circle", action="store_true", help="the rates-output comparison instead")
    ap.add_argument("--presets", nargs="+", default=["recommended", "fixed"])


def run(args: argparse.Namespace) -> int:
    """Run the benchmark selected by *args*."""
    return rates_circle(args) if args.rates_circle else realtime(args)
