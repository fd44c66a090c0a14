"""``quad-offboard bench``: the speed figures of the project, measured on the machine it runs on.

Every figure is a median and a p99 over many repetitions where it is a per-call cost, and each compiled
figure is printed beside the plain (readable) path's, measured in the same run, with their ratio:

* ``controller_update_us_*``: one ``step`` of the ``recommended`` controller on the states of a circle
  flight (compiled :class:`~quad_offboard.control.fast.FastMRACController` vs the readable
  :class:`~quad_offboard.control.mrac.MRACController`), Python call and output objects included;
* ``truth_step_us_median``: one RK4 step of eq. 5 with the motor map (compiled kernel vs
  :mod:`quad_offboard.vehicle.dynamics`);
* ``closed_loop_realtime_factor``: ``simulate circle`` (1 kHz truth, 250 Hz controller), simulated
  seconds per wall second of the loop itself (designs, references and compilation excluded);
* ``batch_vehicle_seconds_per_s``: N vehicles (default 1000) of the circle in one batch
  (:mod:`quad_offboard.sim.batch`), over every core;
* ``lockstep_mavlink_realtime_factor``: ``fly --lockstep`` against ``quad-sitl --lockstep`` over loopback,
  simulated seconds per wall second of the controlled flight (first to last controller tick: the loop
  itself, both processes' start-up and the handshake excluded); ``lockstep_session_realtime_factor``
  is the whole session's (``fly`` start-up, take-off and engagement included);
* ``realtime_jitter_p99_ms``, ``realtime_latency_p99_ms``: ``fly`` at 250 Hz in real time against the
  SITL (wake-up jitter against the absolute deadlines, telemetry-to-setpoint latency);
* ``fly_peak_rss_mb``: the peak resident memory of that ``fly`` process;
* ``compile_s_cold`` / ``compile_s_cached``: the first-call cost of the compiled kernels in a fresh
  process with an empty numba cache, and again with the cache it left (what every later start pays);
* ``machine``: CPU model, cores, load, Python, numpy and numba versions.

``--quick`` shortens everything (fewer repetitions, N = 200, 6 s flights) for a smoke run. ``--json FILE``
writes the document (default ``bench/results/bench.json`` in a checkout).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from quad_offboard.config import results_dir


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def machine() -> dict[str, Any]:
    """What ran the benchmark."""
    import numpy

    from quad_offboard.jit import JIT_AVAILABLE, jit_disabled_reason

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import numba

        numba_version = numba.__version__
    except Exception:  # noqa: BLE001 - any import failure means: no numba
        numba_version = None
    return {"cpu_model": cpu, "cores": os.cpu_count(), "machine": platform.machine(),
            "python": platform.python_version(), "numpy": numpy.__version__, "numba": numba_version,
            "compiled_path": JIT_AVAILABLE, "compiled_path_off_because": jit_disabled_reason(),
            "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}


def _circle_ticks(seconds: float):
    """(controller-state, reference) pairs of a circle flight: the inputs a controller really sees."""
    from quad_offboard.control import build_controller
    from quad_offboard.scenario import load_scenario
    from quad_offboard.sim.closed_loop import SimConfig, simulate
    from quad_offboard.vehicle.params import load_vehicle

    est = load_vehicle("paper")
    sc = load_scenario("circle")
    rec = simulate(sc, build_controller("recommended", est), config=SimConfig(duration_s=seconds))
    traj = sc.trajectory()
    return est, [(float(t), np.ascontiguousarray(x), traj.sample(float(t))) for t, x in zip(rec.t, rec.x)]


def bench_controller(reps: int, plain_reps: int) -> dict[str, float]:
    """Per-call cost of ``step``: compiled and plain, on the same recorded circle states."""
    from quad_offboard.control import build_controller

    est, ticks = _circle_ticks(4.0)
    res: dict[str, float] = {}
    for label, compiled, n in (("", True, reps), ("plain_", False, plain_reps)):
        c = build_controller("recommended", est, compiled=compiled)
        times: list[float] = []
        done = 0
        while done < n:
            c.reset(0.0, ticks[0][1])
            for t, x, ref in ticks:
                t0 = time.perf_counter_ns()
                c.step(t, x, ref)
                times.append((time.perf_counter_ns() - t0) / 1e3)
                done += 1
                if done >= n:
                    break
        res[f"controller_update_us_{label}median"] = statistics.median(times)
        res[f"controller_update_us_{label}p99"] = _pct(times, 99)
    res["controller_update_speedup"] = res["controller_update_us_plain_median"] / res["controller_update_us_median"]
    return res


def bench_truth(reps: int) -> dict[str, float]:
    """One RK4 step of eq. 5 with the motor map: the compiled kernel against the readable functions."""
    from quad_offboard.vehicle.dynamics import dynamics, inverse_motor_map, motor_map, net_rotor_speed, rk4_step
    from quad_offboard.vehicle.params import load_vehicle
    from quad_offboard.vehicle.truth import N_WIND, TruthStepper, no_disturbance_row, truth_substeps

    p = load_vehicle("paper").scaled(1.1, 1.1)
    st = TruthStepper(p)
    x = np.zeros(12)
    x[2] = -1.0
    rotors = np.zeros(4)
    u = np.array([-p.mass_kg * p.g, 0.01, -0.01, 0.001])
    dist, wind = no_disturbance_row(), np.zeros((1, N_WIND))
    truth_substeps(st.tc, x, rotors, u, dist, wind, 1e-3, 1, st.out)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        truth_substeps(st.tc, x, rotors, u, dist, wind, 1e-3, 1, st.out)
        times.append((time.perf_counter_ns() - t0) / 1e3)
    plain = []
    xp = np.zeros(12)
    xp[2] = -1.0
    for _ in range(max(200, reps // 50)):
        t0 = time.perf_counter_ns()
        w = inverse_motor_map(u, p, saturate=True)
        ua, wr = motor_map(w, p), net_rotor_speed(w)
        xp = rk4_step(lambda s, ua=ua, wr=wr: dynamics(s, ua, p, wr), xp, 1e-3)
        plain.append((time.perf_counter_ns() - t0) / 1e3)
    return {"truth_step_us_median": statistics.median(times), "truth_step_us_p99": _pct(times, 99),
            "truth_step_us_plain_median": statistics.median(plain),
            "truth_step_speedup": statistics.median(plain) / statistics.median(times)}


def bench_closed_loop(duration: float) -> dict[str, float]:
    """``simulate circle`` compiled (the loop's own wall time) and plain (readable controller)."""
    from quad_offboard.control import build_controller
    from quad_offboard.scenario import load_scenario
    from quad_offboard.sim.closed_loop import SimConfig, simulate
    from quad_offboard.vehicle.params import load_vehicle

    est = load_vehicle("paper")
    sc = load_scenario("circle")
    simulate(sc, build_controller("recommended", est), config=SimConfig(duration_s=1.0))  # compile / cache
    best = math.inf
    for _ in range(3):
        rec = simulate(sc, build_controller("recommended", est), config=SimConfig(duration_s=duration))
        best = min(best, float(rec.summary.get("loop_wall_s", math.nan)))
    # the plain path: numba off in a fresh process (readable controller, truth kernels as plain Python)
    plain_d = min(duration, 2.0)
    env = dict(os.environ, QUAD_OFFBOARD_NO_JIT="1")
    p = subprocess.run([sys.executable, "-c", _PLAIN_PROBE.format(duration=plain_d)], env=env,
                       capture_output=True, text=True, timeout=600)
    plain = plain_d / float(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 else math.nan
    return {"closed_loop_realtime_factor": duration / best, "closed_loop_plain_realtime_factor": plain,
            "closed_loop_speedup": duration / best / plain}


def bench_batch(n: int, duration: float) -> dict[str, float]:
    """N circle vehicles with mass and inertia drawn in [0.8, 1.2] x nominal, over every core."""
    from quad_offboard.sim.batch import BatchJob, Draw, run_batch

    rng = np.random.default_rng(0)
    jobs = [BatchJob("circle", "recommended", Draw(mass_scale=float(a), inertia_scale=float(b)))
            for a, b in rng.uniform(0.8, 1.2, size=(n, 2))]
    run_batch(jobs[:2], duration_s=0.5)  # compile / cache
    results, timing = run_batch(jobs, duration_s=duration)
    diverged = sum(r.diverged for r in results)
    from quad_offboard.jit import JIT_AVAILABLE

    threads = None
    if JIT_AVAILABLE:
        import numba

        threads = numba.get_num_threads()
    return {"batch_vehicle_seconds_per_s": timing["vehicle_seconds_per_s"], "batch_vehicles": n,
            "batch_duration_s": duration, "batch_loop_s": timing["loop_s"], "batch_prepare_s": timing["prepare_s"],
            "batch_threads": threads, "batch_diverged": diverged}


def _fly(lockstep: bool, duration: float, output: str = "thrust-torque") -> dict[str, Any]:
    """``fly`` against a SITL child, lockstep or real time; the fly JSON, its wall time and peak RSS."""
    from quad_offboard.service.sitl_process import start_sitl

    work = Path(tempfile.mkdtemp(prefix="qo-bench-"))
    sitl = start_sitl("circle", lockstep=lockstep, log_path=work / "sitl.log")
    try:
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", "circle",
               "--headless", "--end", "hold", "--duration", str(duration), "--output", output,
               "--log", str(work / "log"), "--json", str(work / "fly.json"), *(["--lockstep"] if lockstep else [])]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        # os.wait4 gives this child's own peak RSS (RUSAGE_CHILDREN would mix in the SITL)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except ChildProcessError:
            status, usage = 0, None
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.monotonic() - t0
        err = proc.stderr.read() if proc.stderr else ""
    finally:
        sitl.stop()
    doc = json.loads((work / "fly.json").read_text()) if (work / "fly.json").exists() else {}
    return {"exit_code": proc.returncode, "wall_s": wall, "doc": doc, "stderr": err[-2000:],
            "peak_rss_mb": usage.ru_maxrss / 1024.0 if usage is not None else None}


def bench_lockstep(duration: float) -> dict[str, Any]:
    r = _fly(True, duration)
    doc = r["doc"]
    flown = float(doc.get("flown_s") or doc.get("duration_s") or duration) if doc else duration
    # the simulated time of the whole session (take-off climb and engagement included) per wall second
    sim_s = doc.get("sim_time_s") if doc else None
    ok = r["exit_code"] == 0
    loop_factor = doc.get("timing", {}).get("realtime_factor") if doc else None
    return {"lockstep_mavlink_realtime_factor": loop_factor if ok else None,
            "lockstep_session_realtime_factor": (sim_s or flown) / r["wall_s"] if ok else None,
            "lockstep_exit_code": r["exit_code"], "lockstep_wall_s": r["wall_s"],
            "lockstep_rms_error_last4s_m": doc.get("rms_error_last4s_m") if doc else None,
            **({"lockstep_stderr": r["stderr"]} if r["exit_code"] else {})}


def bench_realtime(duration: float) -> dict[str, Any]:
    r = _fly(False, duration)
    timing = r["doc"].get("timing", {}) if r["doc"] else {}
    return {"realtime_jitter_p50_ms": timing.get("loop_jitter_p50_ms"),
            "realtime_jitter_p99_ms": timing.get("loop_jitter_p99_ms"),
            "realtime_latency_p50_ms": timing.get("latency_p50_ms"),
            "realtime_latency_p99_ms": timing.get("latency_p99_ms"),
            "realtime_overruns": timing.get("loop_overruns"), "realtime_exit_code": r["exit_code"],
            "realtime_rms_error_last4s_m": r["doc"].get("rms_error_last4s_m") if r["doc"] else None,
            "fly_peak_rss_mb": r["peak_rss_mb"], **({"realtime_stderr": r["stderr"]} if r["exit_code"] else {})}


_PLAIN_PROBE = """
import time
from quad_offboard.control import build_controller
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.vehicle.params import load_vehicle
est = load_vehicle("paper")
sc = load_scenario("circle")
ctrl = build_controller("recommended", est)
t0 = time.perf_counter()
simulate(sc, ctrl, config=SimConfig(duration_s={duration}))
print(time.perf_counter() - t0)
"""

_COMPILE_PROBE = """
import time
t0 = time.perf_counter()
from quad_offboard.control import build_controller
from quad_offboard.sim.batch import run_batch, BatchJob
from quad_offboard.vehicle.params import load_vehicle
build_controller("recommended", load_vehicle("paper"))
run_batch([BatchJob("circle")], duration_s=0.1)
print(time.perf_counter() - t0)
"""


def bench_compile() -> dict[str, float | None]:
    """First-call cost of the kernels in a fresh process: with an empty cache, then with its cache."""
    from quad_offboard.jit import JIT_AVAILABLE

    if not JIT_AVAILABLE:
        return {"compile_s_cold": None, "compile_s_cached": None}
    cache = tempfile.mkdtemp(prefix="qo-numba-cache-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = {}
    for key in ("compile_s_cold", "compile_s_cached"):
        p = subprocess.run([sys.executable, "-c", _COMPILE_PROBE], env=env, capture_output=True, text=True,
                           timeout=600)
        out[key] = float(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 else None
    return out


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, N = 200, short flights")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE",
                    help="write the figures here (default bench/results/bench.json)")
    ap.add_argument("--vehicles", type=int, default=None, help="batch size (default 1000, --quick 200)")
    ap.add_argument("--skip", nargs="+", default=[], choices=("controller", "truth", "closed-loop", "batch",
                                                             "lockstep", "realtime", "compile"),
                    help="parts to leave out")


def run(args: argparse.Namespace) -> int:
    quick = bool(args.quick)
    doc: dict[str, Any] = {"benchmark": "quad-offboard bench", "quick": quick}
    parts = [
        ("compile", bench_compile),
        ("controller", lambda: bench_controller(3000 if quick else 20000, 300 if quick else 2000)),
        ("truth", lambda: bench_truth(5000 if quick else 50000)),
        ("closed-loop", lambda: bench_closed_loop(20.0)),
        ("batch", lambda: bench_batch(args.vehicles or (200 if quick else 1000), 20.0)),
        ("lockstep", lambda: bench_lockstep(8.0 if quick else 20.0)),
        ("realtime", lambda: bench_realtime(6.0 if quick else 20.0)),
    ]
    for name, fn in parts:
        if name in args.skip:
            continue
        t0 = time.perf_counter()
        try:
            figs = fn()
        except Exception as exc:  # noqa: BLE001 - a part that fails is reported, the others still run
            figs = {f"{name}_error": f"{type(exc).__name__}: {exc}"}
        doc.update(figs)
        print(f"{name} ({time.perf_counter() - t0:.1f} s)")
        for k, v in figs.items():
            if k.endswith("stderr"):
                continue
            print(f"  {k:<40} {v:.4g}" if isinstance(v, float) else f"  {k:<40} {v}")
    doc["machine"] = machine()
    doc["bench_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    m = doc["machine"]
    print(f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy {m['numpy']}, "
          f"numba {m['numba']}, load {m['loadavg_1min']:.2f}")
    out = args.json or (results_dir() / "bench.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    print(f"written {out}")
    return 1 if any(k.endswith("_error") for k in doc) else 0
