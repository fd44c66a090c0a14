"""Benchmarks of ``quad-offboard fly`` against the bundled SITL (figures, not tests), run by
``bench/bench_fly.py`` and ``quad-offboard bench``.

Default: a 20 s **real-time** flight at 250 Hz (not lockstep). Measures the controller loop's wake-up
jitter against its absolute deadlines, the telemetry-to-setpoint latency (telemetry tick received ->
setpoint handed to the socket), the compute time per tick and the TIMESYNC link latency, and writes
``bench/results/bench_fly.json``.

``--agreement S1 S2 ...``: lockstep ``fly`` (SITL with ideal motors) against ``simulate`` on each
scenario -> ``bench/results/bench_fly_agreement.json``.

``--rates-circle``: the paper's circle in lockstep with ``--output rates`` (the MRAC designed on the
rate plant, flown through the SITL's PX4-like rate loop) for each preset of ``--presets``; RMS
position error over the last 4 s -> ``bench/results/bench_fly_rates_circle.json``.

    .venv/bin/python bench/bench_fly.py [--duration 20] [--rate 250] [--scenario circle] [--controller P]
    .venv/bin/python bench/bench_fly.py --rates-circle [--presets recommended fixed]
    .venv/bin/python bench/bench_fly.py --agreement elevation circle heading payload [--controller P]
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


def simulate_metrics(scenario: str, controller: str, plant_kind: str = "thrust-torque",
                     rate_hz: float = 250.0) -> dict:
    """``simulate`` of *scenario* with *controller* (the in-process reference of the agreement check)."""
    import math

    from quad_offboard.control.factory import build_controller
    from quad_offboard.metrics import compute_metrics
    from quad_offboard.scenario import load_scenario
    from quad_offboard.sim.closed_loop import simulate
    from quad_offboard.vehicle.params import load_vehicle

    sc = load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    ctrl = build_controller(controller, est, plant_kind=plant_kind, heading_rad=math.radians(sc.heading_deg),
                            rate_hz=rate_hz)
    return compute_metrics(simulate(sc, ctrl, estimated=est))


def agreement(args: argparse.Namespace) -> int:
    """Lockstep ``fly`` on the SITL (ideal motors, like simulate's truth) against ``simulate``."""
    work = Path(tempfile.mkdtemp(prefix="bench-fly-agree-"))
    ideal = work / "sitl-ideal-motors.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")
    rows: dict[str, dict] = {}
    worst = worst_any = 0.0
    for scenario in args.agreement:
        code, doc, wall = fly_once(scenario, work / scenario, True, ["--controller", args.controller], 600,
                                   sitl_extra=("--config", str(ideal)))
        sim = simulate_metrics(scenario, args.controller)
        print(f"  {scenario} ({args.controller}), fly --lockstep exit {code}, {wall:.1f} s wall")
        rows[scenario] = {"exit_code": code, "metrics": {}}
        for key, ref in sim.items():
            if not isinstance(ref, float):
                continue
            got = doc.get(key)
            rel = None if got is None or ref == 0 else (got - ref) / abs(ref)
            rows[scenario]["metrics"][key] = {"simulate": ref, "fly": got, "rel_diff": rel}
            if rel is not None:
                worst_any = max(worst_any, abs(rel))
                if abs(got - ref) > 2e-4:
                    worst = max(worst, abs(rel))
            print(f"    {key:<24} simulate {ref:<12.6g} fly {got if got is None else f'{got:<12.6g}'} "
                  f"{'' if rel is None else f'{100 * rel:+.4f} %'}")
    out = RESULTS / "bench_fly_agreement.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "fly --lockstep vs simulate", "controller": args.controller,
                               "worst_rel_diff": worst_any, "worst_rel_diff_beyond_0.2mm": worst,
                               "results": rows,
                               "machine": machine()}, indent=2) + "\n")
    print(f"  worst relative difference {100 * worst_any:.4f} % (where above 0.2 mm: {100 * worst:.4f} %); "
          f"written {out}")
    return 0 if worst <= 0.05 and all(r["exit_code"] == 0 for r in rows.values()) else 1


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The benchmark's flags (shared by ``bench/bench_fly.py`` and ``quad-offboard bench``)."""
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--controller", default="recommended")
    ap.add_argument("--output", default="thrust-torque", choices=("thrust-torque", "rates"))
    ap.add_argument("--rates-circle", action="store_true", help="the rates-output comparison instead")
    ap.add_argument("--presets", nargs="+", default=["recommended", "fixed"])
    ap.add_argument("--agreement", nargs="+", metavar="SCENARIO",
                    help="fly these scenarios in lockstep and compare the metrics with simulate")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark selected by *args*."""
    if args.agreement:
        return agreement(args)
    return rates_circle(args) if args.rates_circle else realtime(args)
