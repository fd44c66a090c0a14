"""Benchmark of the SITL's timing (bench_physics.py covers the truth model alone):

1. **tick cost** in process: one control period of the whole SITL (autopilot + flight controller +
   truth vehicle + the streams of both default links, encoded), hovering in OFFBOARD;
2. **real-time pacing**: ``quad-sitl`` as a subprocess at ``--speed 1`` and ``--speed 4``; a pymavlink
   client records ATTITUDE (50 Hz) arrival times against their simulated ``time_boot_ms``. Reported:
   the achieved speed (simulated / wall seconds), the drift of simulated time against the wall clock
   over the run, and the jitter (p50 / p99 / max of |arrival - schedule| after removing the offset);
3. **lockstep throughput**: ``quad-sitl --lockstep`` and a minimal pymavlink client that answers every
   tick burst with a setpoint at once (disarmed on the ground, then armed and hovering in OFFBOARD):
   ticks per wall second and simulated seconds per wall second.

4. **idle CPU**: ``quad-sitl`` disarmed with no client (both default links streaming to nobody), its
   CPU time (``/proc/PID/stat`` utime + stime) over ``--idle-seconds`` of wall time, as % of one core;
5. lockstep again with the client reading the state from ODOMETRY alone (ATTITUDE,
   ATTITUDE_QUATERNION and LOCAL_POSITION_NED switched off: a one-message tick burst, as ``fly`` does).

Each figure is repeated ``--repeat`` times (min / median / max): the machine is shared. The load average
is recorded with every run.

Writes ``bench/results/bench_sitl.json``.

    .venv/bin/python bench/bench_sitl.py [--seconds 8] [--ticks 3000] [--idle-seconds 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parents[1]
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from quad_offboard.service.sitl_process import start_sitl  # noqa: E402
from quad_offboard.vehicle.params import load_vehicle  # noqa: E402
from sitl.autopilot import px4_custom_mode  # noqa: E402
from sitl.client import Client  # noqa: E402
from sitl.config import LinkConfig, load_sitl_config  # noqa: E402
from sitl.runner import Sitl  # noqa: E402

M = mavlink
HOVER = load_vehicle("paper").hover_throttle


def tick_cost(n: int) -> dict:
    cfg = load_sitl_config("default")
    links = {name: LinkConfig("127.0.0.1:0", "127.0.0.1:9", dict(lc.streams))
             for name, lc in cfg.links.items()}
    sim = Sitl(cfg.replace(links=links), load_vehicle("paper"))
    try:
        sim.vehicle.spawn(np.array([0, 0, -5.0] + [0.0] * 9))
        enc = mavlink.MAVLink(None, 255, 190)
        sp = mavlink.MAVLink(None).decode(bytearray(
            enc.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, HOVER).pack(enc)))
        sim.autopilot.handle_setpoint(sp)
        sim.autopilot.arm()
        sim.autopilot.request_mode(px4_custom_mode(6))
        t0 = time.perf_counter()
        for _ in range(n):
            sim.autopilot.now = sim.time_s
            sim.autopilot.handle_setpoint(sp)
            sim.advance()
            sim.send_due_streams()
        dt = time.perf_counter() - t0
    finally:
        sim.close()
    return {"ticks": n, "us_per_tick": dt / n * 1e6, "max_realtime_factor": n * sim.period_us / 1e6 / dt}


def pacing(speed: float, seconds: float) -> dict:
    with start_sitl(extra=("--speed", f"{speed:g}")) as sitl:
        c = Client(sitl.app_port)
        for mid in (M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_HIGHRES_IMU,
                    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            # keep the client's own load small
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)
        c.drain()
        wall, sim = [], []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            m = c.conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if m is not None:
                wall.append(time.monotonic())
                sim.append(m.time_boot_ms / 1000.0)
        c.close()
        sitl.stop()
        summary = re.search(r"pacing late mean ([\d.]+) ms p99 ([\d.]+) ms max ([\d.]+) ms overruns (\d+)",
                            sitl.log())
    wall_a, sim_a = np.array(wall), np.array(sim)
    achieved = (sim_a[-1] - sim_a[0]) / (wall_a[-1] - wall_a[0])
    sched = (sim_a - sim_a[0]) / speed  # when each message should leave, wall s after the first
    err = (wall_a - wall_a[0]) - sched
    err -= np.median(err)
    drift_ms = float((err[-50:].mean() - err[:50].mean()) * 1e3)
    out = {"speed": speed, "seconds": seconds, "messages": len(sim), "achieved_speed": float(achieved),
           "drift_ms_over_run": drift_ms,
           "client_jitter_ms_p50": float(np.percentile(abs(err), 50) * 1e3),
           "client_jitter_ms_p99": float(np.percentile(abs(err), 99) * 1e3)}
    if summary:
        out.update(tick_late_ms_mean=float(summary.group(1)), tick_late_ms_p99=float(summary.group(2)),
                   tick_late_ms_max=float(summary.group(3)), overruns=int(summary.group(4)))
    return out


def idle_cpu(seconds: float) -> dict:
    """CPU of a disarmed ``quad-sitl`` that nobody talks to, % of one core."""
    with start_sitl(gcs=True) as sitl:
        time.sleep(2.0)  # start-up (imports, first compiled call) is not idling
        tick = os.sysconf("SC_CLK_TCK")

        def cpu() -> float:
            fields = Path(f"/proc/{sitl.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / tick
        c0, w0 = cpu(), time.monotonic()
        time.sleep(seconds)
        c1, w1 = cpu(), time.monotonic()
    return {"seconds": w1 - w0, "cpu_percent_of_one_core": 100.0 * (c1 - c0) / (w1 - w0),
            "load_1min": os.getloadavg()[0]}


def lockstep(ticks: int, fly: bool, odometry_only: bool = False) -> dict:
    with start_sitl(lockstep=True) as sitl:
        c = Client(sitl.app_port)
        thrust = HOVER if fly else 0.0
        last = "ODOMETRY" if odometry_only else "LOCAL_POSITION_NED"
        if odometry_only:
            for mid in (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)

        def burst(after: int | None) -> int:
            while True:
                m = c.conn.recv_match(type=last, blocking=True, timeout=5.0)
                if m is None:
                    raise RuntimeError("no tick burst")
                stamp = m.time_usec // 1000 if odometry_only else m.time_boot_ms
                if after is None or stamp > after:
                    return stamp

        t = burst(None)
        if fly:
            c.mav.set_attitude_target_send(t, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, thrust)
            t = burst(t)
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert c.set_mode_px4(6, armed=True) == M.MAV_RESULT_ACCEPTED
        t_first = t
        t0 = time.perf_counter()
        for _ in range(ticks):
            c.mav.set_attitude_target_send(t, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, thrust)
            t = burst(t)
        dt = time.perf_counter() - t0
        c.close()
    sim_s = (t - t_first) / 1000.0
    return {"ticks": ticks, "flying": fly, "odometry_only": odometry_only, "wall_s": dt, "ticks_per_s": ticks / dt,
            "sim_s": sim_s, "sim_s_per_wall_s": sim_s / dt, "load_1min": os.getloadavg()[0]}


def _range(vals: list[float]) -> dict:
    return {"min": min(vals), "median": float(np.median(vals)), "max": max(vals)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds per pacing run")
    ap.add_argument("--ticks", type=int, default=3000, help="lockstep ticks per run")
    ap.add_argument("--idle-seconds", type=float, default=10.0, help="wall seconds of the idle-CPU run")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each figure")
    args = ap.parse_args(argv)
    res = {"benchmark": "bench_sitl", "python": platform.python_version(), "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_avg_1min_at_start": os.getloadavg()[0], "repeat": args.repeat}
    res["tick_cost"] = tick_cost(2000)
    print(f"tick cost (hovering, both links' streams): {res['tick_cost']['us_per_tick']:.0f} us/tick "
          f"-> at most {res['tick_cost']['max_realtime_factor']:.1f}x real time", flush=True)
    res["idle"] = [idle_cpu(args.idle_seconds) for _ in range(args.repeat)]
    res["idle_cpu_percent"] = _range([r["cpu_percent_of_one_core"] for r in res["idle"]])
    print("idle quad-sitl (disarmed, no client): " + ", ".join(
        f"{r['cpu_percent_of_one_core']:.1f} % (load {r['load_1min']:.1f})" for r in res["idle"]) + " of a core",
        flush=True)
    res["pacing"] = []
    for speed in (1.0, 4.0):
        for _ in range(args.repeat):
            p = pacing(speed, args.seconds)
            p["load_1min"] = os.getloadavg()[0]
            res["pacing"].append(p)
            print(f"real time --speed {speed:g}: achieved {p['achieved_speed']:.4f}x, drift "
                  f"{p['drift_ms_over_run']:+.2f} ms over {args.seconds:g} s; tick start late mean "
                  f"{p.get('tick_late_ms_mean', math.nan):.3f} ms "
                  f"p99 {p.get('tick_late_ms_p99', math.nan):.3f} ms "
                  f"max {p.get('tick_late_ms_max', math.nan):.2f} ms; client-side jitter p99 "
                  f"{p['client_jitter_ms_p99']:.2f} ms (load {p['load_1min']:.1f})", flush=True)
    res["lockstep"] = []
    for fly, odo in ((False, False), (True, False), (True, True)):
        for _ in range(args.repeat):
            r = lockstep(args.ticks, fly, odo)
            res["lockstep"].append(r)
            print(f"lockstep ({'hovering in OFFBOARD' if fly else 'disarmed on the ground'}"
                  f"{', ODOMETRY-only burst' if odo else ''}): {r['ticks_per_s']:.0f} ticks/s = "
                  f"{r['sim_s_per_wall_s']:.2f} simulated s per wall s (load {r['load_1min']:.1f})", flush=True)
    out = ROOT / "bench" / "results" / "bench_sitl.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
