"""Per-call cost of the PX4-like control library's entry points (quad_offboard/control/px4/).

Times, as median and p99 over many calls after a warm-up (so compilation is excluded and reported
separately): the in-process rate loop (``RateLoop.torques``, every physics step of ``simulate --plant
rates``), the SITL's flight controller on a rates setpoint (the rate loop behind ``fly --output rates``)
and on a position setpoint (the full cascade of HOLD/TAKEOFF/LAND), and the ``pid`` baseline's step
(full cascade, thrust-torque). Prints the figures and writes ``bench/results/bench_px4lib.json``
(``--json FILE`` elsewhere, ``--label`` to tag a run, e.g. before/after a change).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _time(fn, n: int) -> dict:
    t = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        t[k] = time.perf_counter() - t0
    return {"median_us": float(np.median(t) * 1e6), "p99_us": float(np.percentile(t, 99) * 1e6), "calls": n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=20000, help="timed calls per entry point")
    ap.add_argument("--json", type=Path, default=RESULTS / "bench_px4lib.json")
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)

    t_import = time.perf_counter()
    from quad_offboard.control.factory import build_controller
    from quad_offboard.sim.rate_loop import RateLoop
    from quad_offboard.trajectories import build_trajectory  # noqa: F401  (import cost outside the timing)
    from quad_offboard.vehicle import load_vehicle
    from sitl.flight_control import FlightController
    from sitl.setpoints import PositionSetpoint, RatesSetpoint
    try:
        from quad_offboard.jit import JIT_AVAILABLE
    except ImportError:
        JIT_AVAILABLE = None
    import_s = time.perf_counter() - t_import

    p = load_vehicle("paper")
    rng = np.random.default_rng(0)
    xs = np.zeros((256, 12))
    xs[:, 2] = -10.0
    xs[:, 3:6] = rng.normal(0.0, 0.05, (256, 3))
    xs[:, 9:12] = rng.normal(0.0, 0.2, (256, 3))
    pqr = rng.normal(0.0, 0.2, (256, 3))

    # first calls (compilation, if any), timed separately
    first = {}
    loop = RateLoop(p)
    t0 = time.perf_counter()
    loop.torques(xs[0], pqr[0], 1e-3)
    first["rate_loop"] = time.perf_counter() - t0
    fc = FlightController(p, rate_hz=250.0)
    rsp = RatesSetpoint(body_rates=(0.1, -0.1, 0.05), thrust=p.hover_throttle)
    psp = PositionSetpoint(position=(0.5, -0.5, -10.0))
    t0 = time.perf_counter()
    fc.update(0.004, xs[0], rsp)
    first["sitl_rates"] = time.perf_counter() - t0
    fc2 = FlightController(p, rate_hz=250.0)
    t0 = time.perf_counter()
    fc2.update(0.004, xs[0], psp)
    first["sitl_position"] = time.perf_counter() - t0
    pid = build_controller("pid", p, plant_kind="thrust-torque", rate_hz=250.0)
    from quad_offboard.scenario import load_scenario
    traj = load_scenario("circle").trajectory()
    refs = [traj.sample(0.004 * k) for k in range(256)]
    pid.reset(0.0, xs[0])
    t0 = time.perf_counter()
    pid.step(0.0, xs[0], refs[0])
    first["pid_step"] = time.perf_counter() - t0

    for k in range(200):  # warm-up
        loop.torques(xs[k % 256], pqr[k % 256], 1e-3)
        fc.update(0.004, xs[k % 256], rsp)
        fc2.update(0.004, xs[k % 256], psp)
        pid.step(0.004 * k, xs[k % 256], refs[k % 256])

    n = args.n
    res = {
        "rate_loop_torques": _time(lambda k: loop.torques(xs[k & 255], pqr[k & 255], 1e-3), n),
        "sitl_update_rates": _time(lambda k: fc.update(0.004, xs[k & 255], rsp), n),
        "sitl_update_position": _time(lambda k: fc2.update(0.004, xs[k & 255], psp), n),
        "pid_step_thrust_torque": _time(lambda k: pid.step(0.004 * k, xs[k & 255], refs[k & 255]), n),
    }
    import os
    doc = {"benchmark": "bench_px4lib", "label": args.label, "jit": JIT_AVAILABLE, "import_s": import_s,
           "first_call_s": first, "results": res,
           "machine": {"python": platform.python_version(), "platform": platform.platform(),
                       "cpus": os.cpu_count(), "loadavg_1min": os.getloadavg()[0]}}
    print(f"bench_px4lib {args.label} (jit {JIT_AVAILABLE}, load {doc['machine']['loadavg_1min']:.2f})")
    for k, v in res.items():
        print(f"  {k:<24} median {v['median_us']:8.2f} us   p99 {v['p99_us']:8.2f} us")
    print("  first call (compile/cache load): " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in first.items()))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"  written {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
