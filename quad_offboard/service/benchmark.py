"""Benchmarks of ``quad-offboard fly`` against the bundled SITL (figures, not tests), run by
``bench/bench_fly.py`` and ``quad-offboard bench``.

Default: a 20 s **real-time** flight at 250 Hz (not lockstep). Measures the controller loop's wake-up
jitter against its absolute deadlines, the telemetry-to-setpoint latency (telemetry tick received ->
setpoint handed to the socket), the compute time per tick and the TIMESYNC link latency, and writes
``bench/results/bench_fly.json``.

``--repeat N`` repeats it and reports min / median / max of every figure (the machine is shared: one
run is not a figure), with the SITL's pacing lateness while flying (from its log) and the fly process's
peak RSS (wait4); ``--dashboard`` flies with the dashboard in a pseudo-terminal; ``--rt-priority N``
runs both fly and the SITL SCHED_FIFO. ``--lockstep``: the same flight in lockstep, the figure is the
simulated seconds per wall second of the control phase -> ``bench/results/bench_fly_lockstep.json``.

``--agreement S1 S2 ...``: lockstep ``fly`` (SITL with ideal motors) against ``simulate`` on each
scenario -> ``bench/results/bench_fly_agreement.json``.

``--rates-circle``: the paper's circle in lockstep with ``--output rates`` (the MRAC designed on the
rate plant, flown through the SITL's PX4-like rate loop) for each preset of ``--presets``; RMS
position error over the last 4 s -> ``bench/results/bench_fly_rates_circle.json``.

    .venv/bin/python bench/bench_fly.py [--duration 20] [--rate 250] [--scenario circle] [--controller P]
        [--repeat N] [--dashboard] [--rt-priority N] [--lockstep] [--out NAME.json]
    .venv/bin/python bench/bench_fly.py --rates-circle [--presets recommended fixed]
    .venv/bin/python bench/bench_fly.py --agreement elevation circle heading payload [--controller P]
    quad-offboard bench [same flags]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from quad_offboard.config import results_dir
from quad_offboard.service.sitl_process import start_sitl

KEYS = ("loop_jitter_p50_ms", "loop_jitter_p99_ms", "loop_jitter_max_ms", "latency_p50_ms", "latency_p99_ms",
        "latency_max_ms", "compute_p50_ms", "compute_p99_ms", "loop_overruns")


PACING_RE = re.compile(r"pacing late mean ([\d.]+) ms p99 ([\d.]+) ms max ([\d.]+) ms overruns (\d+)")


def fly_once(scenario: str, work: Path, lockstep: bool, flags: list[str], timeout: float,
             sitl_extra: tuple[str, ...] = (), dashboard: bool = False, extras: dict | None = None
             ) -> tuple[int, dict, float]:
    """Start the SITL, fly, stop the SITL; returns (exit code, fly --json document, wall s).

    *extras*, if given, receives ``fly_peak_rss_mb`` (the fly process's own maximum RSS, from wait4) and
    the SITL's pacing summary (``sitl_late_*_ms``, real time only) from its log."""
    work.mkdir(parents=True, exist_ok=True)
    sitl = start_sitl(scenario, lockstep=lockstep, log_path=work / "sitl.log", extra=sitl_extra)
    try:
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", scenario,
               "--dashboard" if dashboard else "--headless", "--end", "hold", "--log", str(work / "log"),
               "--json", str(work / "fly.json"), *(["--lockstep"] if lockstep else []), *flags]
        if dashboard:  # the dashboard needs a terminal: give it a pseudo-terminal of 120 x 40
            cmd = ["script", "-qfec", "stty cols 120 rows 40; " + shlex.join(cmd), "/dev/null"]
        with open(work / "fly.out", "w") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            try:
                _, status, usage = _wait4(proc.pid, timeout)
            except TimeoutError:
                proc.kill()
                proc.wait()
                raise
            proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.monotonic() - t0
    finally:
        sitl.stop()
    if extras is not None:
        extras["fly_peak_rss_mb"] = usage.ru_maxrss / 1024.0  # Linux: kB
        m = PACING_RE.search((work / "sitl.log").read_text()) if (work / "sitl.log").exists() else None
        if m:
            extras.update(sitl_late_mean_ms=float(m.group(1)), sitl_late_p99_ms=float(m.group(2)),
                          sitl_late_max_ms=float(m.group(3)), sitl_overruns=int(m.group(4)))
    if not (work / "fly.json").exists():
        print((work / "fly.out").read_text()[-3000:], file=sys.stderr)
        return proc.returncode or 1, {}, wall
    return proc.returncode, json.loads((work / "fly.json").read_text()), wall


def _wait4(pid: int, timeout: float):
    """``os.wait4`` with a timeout: (pid, status, rusage of that child alone)."""
    deadline = time.monotonic() + timeout
    while True:
        got, status, usage = os.wait4(pid, os.WNOHANG)
        if got == pid:
            return got, status, usage
        if time.monotonic() > deadline:
            raise TimeoutError(f"fly did not finish within {timeout:g} s")
        time.sleep(0.05)


def machine() -> dict:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "loadavg_1min_at_end": load[0]}


#: Figures of the same benchmark before the real-time loop ran on a fixed grid and lockstep without waits
#: (recommended controller, the committed bench/results/bench_fly.json, load 4.5; lockstep: circle, fixed, load 0.9)
BEFORE = {"loop_jitter_p50_ms": 0.886, "loop_jitter_p99_ms": 4.195, "latency_p50_ms": 1.764,
          "latency_p99_ms": 7.268, "lockstep_realtime_factor": 2.45}
RANGE_KEYS = ("loop_jitter_p50_ms", "loop_jitter_p99_ms", "latency_p50_ms", "latency_p99_ms", "compute_p99_ms",
              "sitl_late_p99_ms", "fly_peak_rss_mb", "rms_error_last4s_m", "realtime_factor", "load_1min")


def _ranges(runs: list[dict]) -> dict:
    out = {}
    for k in RANGE_KEYS:
        vals = [r[k] for r in runs if isinstance(r.get(k), (int, float))]
        if vals:
            out[k] = {"min": min(vals), "median": float(np.median(vals)), "max": max(vals)}
    return out


def realtime(args: argparse.Namespace) -> int:
    """Real time (or with ``--lockstep`` the lockstep speed-up), ``--repeat`` runs, ranges reported."""
    runs = []
    prio = ["--rt-priority", str(args.rt_priority)] if args.rt_priority else []
    for i in range(args.repeat):
        work = Path(tempfile.mkdtemp(prefix="bench-fly-"))
        extras: dict = {}
        flags = ["--rate", str(args.rate), "--duration", str(args.duration), "--output", args.output,
                 "--controller", args.controller, *prio]
        code, doc, wall = fly_once(args.scenario, work, args.lockstep, flags, args.duration + 120,
                                   sitl_extra=(f"--rt-priority={args.rt_priority}",) if prio else (),
                                   dashboard=args.dashboard, extras=extras)
        if not doc:
            runs.append({"exit_code": code, "failed": True, "load_1min": os.getloadavg()[0]})
            continue
        timing = doc["timing"]
        run = {"exit_code": code, "ticks": doc["ticks"], "wall_s": wall, **{k: timing.get(k) for k in KEYS},
               "realtime_factor": timing.get("realtime_factor"), "lockstep_resends": timing.get("lockstep_resends"),
               "timesync_latency_ms_p99": doc["link_latency"].get("timesync_latency_ms_p99"),
               "rms_error_last4s_m": doc.get("rms_error_last4s_m"), "failsafe": doc["failsafe"],
               "load_1min": os.getloadavg()[0], **extras}
        runs.append(run)

        def f(key: str, digits: int = 3, run: dict = run) -> str:
            v = run.get(key)
            return f"{v:.{digits}f}" if isinstance(v, (int, float)) else "-"
        print(f"  run {i + 1}/{args.repeat}: jitter p50/p99 {f('loop_jitter_p50_ms')}/{f('loop_jitter_p99_ms')} ms, "
              f"latency p50/p99 {f('latency_p50_ms')}/{f('latency_p99_ms')} ms, compute p99 "
              f"{f('compute_p99_ms')} ms, SITL late p99 {f('sitl_late_p99_ms')} ms, x real time "
              f"{f('realtime_factor', 2)}, fly RSS {f('fly_peak_rss_mb', 0)} MB, exit {code}, "
              f"load {f('load_1min', 1)}", flush=True)
    mode = "lockstep" if args.lockstep else "realtime"
    result = {
        "benchmark": f"bench_fly {mode}", "scenario": args.scenario, "controller": args.controller,
        "rate_hz": args.rate, "duration_s": args.duration, "output": args.output, "dashboard": args.dashboard,
        "rt_priority": args.rt_priority, "repeat": args.repeat, "ranges": _ranges(runs), "runs": runs,
        "before": BEFORE, "machine": machine(),
    }
    name = args.out or ("bench_fly_lockstep.json" if args.lockstep else "bench_fly.json")
    out = results_dir() / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"bench_fly {mode}: {args.duration:g} s at {args.rate:g} Hz ({args.output}, {args.controller}"
          f"{', dashboard' if args.dashboard else ''}{f', SCHED_FIFO {args.rt_priority}' if args.rt_priority else ''}"
          f"), {args.repeat} runs on {result['machine']['cpus']} cpus; min / median / max:")
    for k, r in result["ranges"].items():
        print(f"  {k:<24} {r['min']:.4g} / {r['median']:.4g} / {r['max']:.4g}")
    print(f"  written {out}")
    return 0 if all(r.get("exit_code") == 0 for r in runs) else 1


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
    out = results_dir() / "bench_fly_rates_circle.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "bench_fly rates circle (lockstep, SITL rate loop)",
                               "results": rows, "machine": machine()}, indent=2) + "\n")
    print(f"  written {out}")
    return 0 if all(r["exit_code"] == 0 for r in rows.values()) else 1


def simulate_metrics(scenario: str, controller: str, plant_kind: str = "thrust-torque",
                     rate_hz: float = 250.0) -> dict:
    """``simulate`` of *scenario* with *controller* (the in-process reference of the agreement check)."""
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
    out = results_dir() / "bench_fly_agreement.json"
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
    ap.add_argument("--repeat", type=int, default=1, help="runs of the real-time (or lockstep) benchmark")
    ap.add_argument("--lockstep", action="store_true",
                    help="fly + SITL in lockstep: simulated seconds per wall second of the control phase")
    ap.add_argument("--dashboard", action="store_true", help="fly with the dashboard (in a pseudo-terminal)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="SCHED_FIFO priority for fly and the SITL (0: ordinary scheduling)")
    ap.add_argument("--out", metavar="NAME", help="file name under bench/results/ (default by mode)")
    ap.add_argument("--presets", nargs="+", default=["recommended", "fixed"])
    ap.add_argument("--agreement", nargs="+", metavar="SCENARIO",
                    help="fly these scenarios in lockstep and compare the metrics with simulate")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark selected by *args*."""
    if args.agreement:
        return agreement(args)
    return rates_circle(args) if args.rates_circle else realtime(args)
