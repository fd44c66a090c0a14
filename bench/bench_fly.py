"""Benchmark: a real-time flight at 250 Hz against the bundled SITL (not lockstep).

Measures the controller loop's wake-up jitter against its absolute deadlines and the
telemetry-to-setpoint latency (telemetry tick received -> setpoint handed to the socket), plus the
link latency from TIMESYNC, and writes them to ``bench/results/bench_fly.json``.

    .venv/bin/python bench/bench_fly.py [--duration 20] [--rate 250] [--scenario circle]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quad_offboard.service.sitl_process import start_sitl

KEYS = ("loop_jitter_p50_ms", "loop_jitter_p99_ms", "loop_jitter_max_ms", "latency_p50_ms", "latency_p99_ms",
        "latency_max_ms", "compute_p50_ms", "compute_p99_ms", "loop_overruns")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--output", default="thrust-torque", choices=("thrust-torque", "rates"))
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "bench_fly.json")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-fly-"))
    sitl = start_sitl(args.scenario, lockstep=False, log_path=work / "sitl.log")
    try:
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url,
               "--scenario", args.scenario,
               "--rate", str(args.rate), "--duration", str(args.duration), "--output", args.output,
               "--headless", "--end", "hold", "--log", str(work / "log"), "--json", str(work / "fly.json")]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.duration + 60)
        wall = time.monotonic() - t0
    finally:
        sitl.stop()
    if not (work / "fly.json").exists():
        print(proc.stderr[-3000:], file=sys.stderr)
        return 1
    doc = json.loads((work / "fly.json").read_text())
    timing = doc["timing"]
    result = {
        "benchmark": "bench_fly", "scenario": args.scenario, "rate_hz": args.rate,
        "duration_s": args.duration,
        "output": args.output, "exit_code": proc.returncode, "ticks": doc["ticks"], "wall_s": wall,
        **{k: timing.get(k) for k in KEYS},
        "timesync_latency_ms_p50": doc["link_latency"].get("timesync_latency_ms_p50"),
        "rms_error_last4s_m": doc.get("rms_error_last4s_m"),
        "failsafe": doc["failsafe"],
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": __import__("os").cpu_count()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"bench_fly: {args.duration:g} s real time at {args.rate:g} Hz ({args.output}), "
          f"{doc['ticks']} ticks")
    for k in KEYS:
        v = timing.get(k)
        print(f"  {k:<22} {v:.4g}" if isinstance(v, (int, float)) else f"  {k:<22} {v}")
    print(f"  timesync latency p50  {result['timesync_latency_ms_p50']}")
    print(f"  exit {proc.returncode}, failsafe {doc['failsafe']}; written {args.out}")
    return 0 if proc.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
