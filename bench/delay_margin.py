"""Delay margin: for each preset, the largest measurement delay at which the paper's circle
still converges, with the SITL's 20 ms motor lag, in-process on the nonlinear 110 % truth.

"Converges" at a delay d: the run does not diverge (tilt > 80 deg or 100 m out at any tick) and the RMS
of the horizontal error over the last 4 s of the 20 s circle is below ``--rms-limit`` (default 5 cm, far
above any preset's figure without delay, far below a vehicle that circles off its path or oscillates).
The delay is the age of the state the controller reads (``truth.delay_s``, quantised to the 1 ms physics
step); no sensor noise.

Search: a sweep over ``0, step, 2 step, ... max`` (default 0-200 ms in 5 ms), then a bisection to the
physics step between the last converging delay of the sweep's first run of successes and the first
failure after it. The margin is that last converging delay (None when the delay-free run already
fails). A success again beyond the first failure would make the margin ambiguous; it is reported
(``passes_beyond_margin_ms``). The MRAC presets fly in the batch runner (every delay of the sweep in one
compiled call), ``pid`` through ``simulate``.

Writes ``bench/results/delay_margin.json`` and prints a table.

    .venv/bin/python bench/delay_margin.py [--presets recommended fixed pid paper] [--max-ms 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from quad_offboard.control.factory import build_controller, load_preset
from quad_offboard.metrics import path_metrics
from quad_offboard.scenario import Scenario, load_scenario
from quad_offboard.sim import simulate
from quad_offboard.sim.batch import BatchJob, Draw, run_batch
from quad_offboard.vehicle import load_vehicle

PRESETS = ("recommended", "fixed", "pid", "paper")
MOTOR_TAU_S = 0.02  # the SITL's default (config/sitl/default.yaml physics.motor_tau_s)
PHYSICS_HZ = 1000.0
OUT = Path(__file__).resolve().parent / "results" / "delay_margin.json"


@dataclasses.dataclass
class Trial:
    """One flight at one delay."""

    delay_ms: int
    rms_m: float | None
    diverged: bool
    divergence: str | None

    def converges(self, limit: float) -> bool:
        return not self.diverged and self.rms_m is not None and math.isfinite(self.rms_m) and self.rms_m < limit


def _scenario(base: Scenario, delay_ms: int) -> Scenario:
    truth = dataclasses.replace(base.truth, motor_tau_s=MOTOR_TAU_S, delay_s=delay_ms / 1e3)
    return dataclasses.replace(base, truth=truth)


def fly(preset: str, base: Scenario, delays_ms: list[int]) -> list[Trial]:
    """The circle at each delay (the batch runner for MRAC presets, simulate for pid)."""
    kind = load_preset(preset)[1].get("type")
    if kind == "mrac":
        jobs = [BatchJob(base, preset, Draw(motor_tau_s=MOTOR_TAU_S, delay_s=d / 1e3), tag=d) for d in delays_ms]
        results, _ = run_batch(jobs, physics_hz=PHYSICS_HZ)
        return [Trial(d, r.rms_error_last4s_m, r.diverged, r.divergence) for d, r in zip(delays_ms, results)]
    est = load_vehicle(base.truth.vehicle)
    out = []
    for d in delays_ms:
        ctrl = build_controller(preset, est, heading_rad=math.radians(base.heading_deg))
        rec = simulate(_scenario(base, d), ctrl, estimated=est, controller_name=preset)
        finite = bool(np.all(np.isfinite(rec.x)))
        m = path_metrics(rec.t, rec.x[:, 0:3], rec.y_d[:, [2, 1, 0]])
        out.append(Trial(d, m["rms_error_last4s_m"] if finite else None, bool(rec.summary["diverged"]),
                         rec.summary["divergence"]))
    return out


def margin(preset: str, base: Scenario, step_ms: int, max_ms: int, limit: float) -> dict:
    """Sweep, then bisect the first boundary to 1 ms; see the module docstring."""
    t0 = time.perf_counter()
    sweep = fly(preset, base, list(range(0, max_ms + 1, step_ms)))
    trials = {t.delay_ms: t for t in sweep}
    first_fail = next((t.delay_ms for t in sweep if not t.converges(limit)), None)
    if first_fail == 0:
        last_ok = None
    elif first_fail is None:
        last_ok = max_ms
    else:
        lo, hi = first_fail - step_ms, first_fail  # lo converges, hi does not
        while hi - lo > 1:
            mid = (lo + hi) // 2
            (t,) = fly(preset, base, [mid])
            trials[mid] = t
            lo, hi = (mid, hi) if t.converges(limit) else (lo, mid)
        last_ok, first_fail = lo, hi
    beyond = [t.delay_ms for t in sweep if first_fail is not None and t.delay_ms > first_fail and t.converges(limit)]
    fail = trials.get(first_fail) if first_fail is not None else None
    # the delay up to which nothing of the sweep diverged (stability rather than accuracy; sweep resolution)
    first_div = next((t.delay_ms for t in sweep if t.diverged), None)
    return {
        "preset": preset, "delay_margin_ms": last_ok, "first_failure_ms": first_fail,
        "failure": None if fail is None else (fail.divergence if fail.diverged else
                                              f"RMS {fail.rms_m:.3g} m >= {limit:g} m" if fail.rms_m is not None
                                              else "no RMS (non-finite)"),
        "rms_at_margin_m": None if last_ok is None else trials[last_ok].rms_m,
        "rms_at_0_m": trials[0].rms_m, "passes_beyond_margin_ms": beyond,
        "no_divergence_up_to_ms": None if first_div == 0 else (max_ms if first_div is None else first_div - step_ms),
        "sweep": [dataclasses.asdict(trials[d]) for d in sorted(trials)], "wall_s": time.perf_counter() - t0,
    }


def _mm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else format(v * 1e3, ".1f")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--step-ms", type=int, default=5)
    ap.add_argument("--max-ms", type=int, default=200)
    ap.add_argument("--rms-limit", type=float, default=0.05, help="convergence: RMS over the last 4 s below this (m)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    rows = []
    for p in args.presets:
        rows.append(margin(p, base, args.step_ms, args.max_ms, args.rms_limit))
        r = rows[-1]
        print(f"{p:12s} margin {str(r['delay_margin_ms']):>5s} ms  (first failure {r['first_failure_ms']} ms: "
              f"{r['failure']}; RMS at 0 ms {r['rms_at_0_m']}, {r['wall_s']:.1f} s)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "machine": platform.platform(), "scenario": args.scenario, "motor_tau_s": MOTOR_TAU_S,
        "physics_hz": PHYSICS_HZ, "rms_limit_m": args.rms_limit, "step_ms": args.step_ms, "max_ms": args.max_ms,
        "presets": rows}, indent=1) + "\n")
    print(f"\n{'preset':12s} | {'delay margin (ms)':>17s} | {'first failure':>13s} | {'RMS at margin (mm)':>18s} | "
          f"{'RMS at 0 ms (mm)':>16s} | {'no divergence to (ms)':>21s}")
    for r in rows:
        rms = r["rms_at_margin_m"]
        print(f"{r['preset']:12s} | {str(r['delay_margin_ms']):>17s} | {str(r['first_failure_ms']):>13s} | "
              f"{'-' if rms is None else format(rms * 1e3, '.1f'):>18s} | {_mm(r['rms_at_0_m']):>16s} | "
              f"{str(r['no_divergence_up_to_ms']):>21s}")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
