"""Benchmark: the one compiled truth stepper (quad_offboard/vehicle/truth.py).

Measures, as medians (and p99) over many repetitions on this machine:

1. one truth RK4 sub-step (eq. 4 motors + eq. 5, RK4) called from Python (``truth_substeps`` with n = 1,
   dispatch included) and inside one call of 1000 sub-steps (the kernel's own cost);
2. the plain reference path in the same run: :func:`quad_offboard.sim.closed_loop.actuate` +
   :func:`quad_offboard.vehicle.rk4_step` on :func:`quad_offboard.vehicle.dynamics` (what ``simulate``
   did per sub-step before the compiled stepper) and the ratio;
3. a SITL truth ``TruthVehicle.step(0.004, u)`` (4 sub-steps at 1 kHz), default physics and with drag,
   Dryden wind and scripted events.

Prints the figures and writes ``bench/results/bench_truth.json``.

    .venv/bin/python bench/bench_truth.py [--reps 20000]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from quad_offboard.jit import JIT_AVAILABLE, jit_disabled_reason
from quad_offboard.scenario import Event, TruthSpec
from quad_offboard.sim.closed_loop import actuate
from quad_offboard.vehicle import dynamics, load_vehicle, rk4_step
from quad_offboard.vehicle.truth import TruthStepper, truth_substeps
from sitl.vehicle import TruthVehicle, physics_config_from_dict

RESULTS = Path(__file__).resolve().parent / "results" / "bench_truth.json"
P = load_vehicle("paper")
P_TRUE = P.scaled(1.1, 1.1)
U = np.array([-1.1 * P.hover_thrust_n, 0.01, -0.01, 0.002])
#: measured on the development machine with the code before the compiled stepper (Python RK4 in
#: simulate and in the SITL)
BEFORE = {"plain_truth_substep_us_median": 55.6, "sitl_step_4ms_us_median": 304.1}


def stats(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99))}


def time_calls(fn, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_compiled(reps: int) -> dict:
    st = TruthStepper(P_TRUE)
    x, rotor = np.zeros(12), np.zeros(4)
    x[2] = -100.0
    dist, wind, out, tc = st._no_dist, st._no_wind, st.out, st.tc
    truth_substeps(tc, x, rotor, U, dist, wind, 1e-3, 1, out)  # compile / load from cache
    one = stats(time_calls(lambda: truth_substeps(tc, x, rotor, U, dist, wind, 1e-3, 1, out), reps))
    x[:] = 0.0
    x[2] = -100.0
    batch = [s / 1000 for s in time_calls(lambda: truth_substeps(tc, x, rotor, U, dist, wind, 1e-6, 1000, out),
                                          max(reps // 100, 50))]
    return {"call_n1": one, "in_kernel_per_substep": stats(batch)}


def bench_plain(reps: int) -> dict:
    x = np.zeros(12)
    eff = np.ones(4)
    zero3 = np.zeros(3)

    def substep() -> None:
        u_act, omega_r = actuate(U, P_TRUE, eff)
        rk4_step(lambda s: dynamics(s, u_act, P_TRUE, omega_r, zero3, zero3), x, 1e-3)

    return stats(time_calls(substep, reps))


def bench_sitl(reps: int, physics: dict, events=()) -> dict:
    veh = TruthVehicle(P, TruthSpec(mass_scale=1.1, inertia_scale=1.1), physics_config_from_dict(physics),
                       events=events)
    x0 = np.zeros(12)
    x0[2] = -1000.0
    veh.spawn(x0)
    veh.start_events()
    for _ in range(100):
        veh.step(0.004, U)
    return stats(time_calls(lambda: veh.step(0.004, U), reps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000)
    args = ap.parse_args()
    reps = args.reps
    compiled = bench_compiled(reps)
    plain = bench_plain(max(reps // 10, 200))
    sitl_default = bench_sitl(max(reps // 4, 200), {})
    events = (Event(t_s=0.1, kind="force_pulse", value=(1.0, 0.0, 0.0), duration_s=5.0),
              Event(t_s=0.2, kind="mass_step", value=(1.1,)), Event(t_s=0.3, kind="motor_efficiency", value=(2, 0.9)))
    sitl_full = bench_sitl(max(reps // 4, 200), {
        "drag": {"linear_n_s_m": [0.3, 0.3, 0.5], "angular_nm_s_rad": [0.001, 0.001, 0.002]},
        "wind": {"mean_ned_m_s": [3.0, 1.0, 0.0], "gust_intensity_m_s": [1.0, 1.0, 0.5]}}, events)
    res = {
        "truth_step_us_median": compiled["call_n1"]["median_us"],
        "truth_step_us_p99": compiled["call_n1"]["p99_us"],
        "truth_substep_in_kernel_us_median": compiled["in_kernel_per_substep"]["median_us"],
        "plain_truth_substep_us_median": plain["median_us"],
        "plain_truth_substep_us_p99": plain["p99_us"],
        "truth_step_speedup_vs_plain": plain["median_us"] / compiled["call_n1"]["median_us"],
        "sitl_step_4ms_us_median": sitl_default["median_us"],
        "sitl_step_4ms_us_p99": sitl_default["p99_us"],
        "sitl_step_4ms_drag_gusts_events_us_median": sitl_full["median_us"],
        "sitl_step_4ms_drag_gusts_events_us_p99": sitl_full["p99_us"],
        "before_compiled_truth": BEFORE,
        "jit": JIT_AVAILABLE,
        "jit_disabled_reason": jit_disabled_reason(),
        "machine": {"cpu": platform.processor() or platform.machine(), "python": platform.python_version(),
                    "numpy": np.__version__, "numba": _numba_version()},
    }
    for k, v in res.items():
        if isinstance(v, float):
            print(f"{k:45s} {v:10.2f}")
    print(f"{'jit':45s} {JIT_AVAILABLE} {jit_disabled_reason() or ''}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {RESULTS}")


def _numba_version() -> str | None:
    try:
        import numba

        return numba.__version__
    except ImportError:
        return None


if __name__ == "__main__":
    main()
