"""Benchmark: the SITL truth model and internal flight controller.

1. physics sub-steps per second (eq. 4 motors + eq. 5 RK4 at ``physics_rate_hz``) for the default
   configuration, and with drag + Dryden wind + sensor noise + telemetry latency + scripted events;
2. flight-controller updates per second for each kind of setpoint (position, attitude, rates, actuator);
3. closed loop (controller at 250 Hz, physics at 1 kHz, the paper's 110 % truth) in simulated seconds
   per wall second: the ceiling a lockstep client can reach before any MAVLink cost;
4. flight figures of the built-in controllers on the 110 % truth (simulated, so independent of the
   machine): takeoff to 2 m, hold, landing touchdown speed, rate-step response, hover-thrust learning.

Prints the figures and writes ``bench/results/bench_physics.json``.

    .venv/bin/python bench/bench_physics.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from quad_offboard.scenario import Event, TruthSpec
from quad_offboard.vehicle import load_vehicle
from sitl.flight_control import FlightController
from sitl.setpoints import ActuatorSetpoint, AttitudeSetpoint, LandSetpoint, PositionSetpoint, RatesSetpoint
from sitl.vehicle import SitlPhysicsConfig, TruthVehicle, physics_config_from_dict

RESULTS = Path(__file__).resolve().parent / "results" / "bench_physics.json"
P = load_vehicle("paper")
TRUTH = TruthSpec(mass_scale=1.1, inertia_scale=1.1)
EVENTS = (Event(t_s=0.5, kind="force_pulse", value=(1.0, 0.0, 0.0), duration_s=0.5),
          Event(t_s=1.0, kind="mass_step", value=(1.1,)),
          Event(t_s=1.5, kind="motor_efficiency", value=(2, 0.9)))


def physics_rate(config: SitlPhysicsConfig, seconds: float, events=()) -> dict:
    veh = TruthVehicle(P, TRUTH, config, events=events)
    x0 = np.zeros(12)
    x0[2] = -1000.0
    veh.spawn(x0)
    veh.start_events()
    u = np.array([-P.hover_thrust_n * 1.1, 0.01, -0.01, 0.002])
    period = 0.004  # one 250 Hz control period per call
    n = int(seconds / period)
    t0 = time.perf_counter()
    for _ in range(n):
        veh.step(period, u)
        veh.measurement()
    wall = time.perf_counter() - t0
    return {"substeps": veh.steps, "substeps_per_s": veh.steps / wall,
            "physics_rate_hz": config.physics_rate_hz, "realtime_factor": n * period / wall}


def controller_rate(seconds: float) -> dict:
    out = {}
    veh = TruthVehicle(P, TRUTH)
    x0 = np.zeros(12)
    x0[2] = -10.0
    x0[3:6] = [0.05, -0.03, 0.4]
    veh.spawn(x0, hold=True)
    m = veh.measurement()
    setpoints = {
        "position": PositionSetpoint(position=(1.0, 2.0, -10.0), yaw=0.3),
        "attitude": AttitudeSetpoint(q=(0.99, 0.05, 0.0, 0.1), thrust=0.45),
        "rates": RatesSetpoint(body_rates=(0.1, 0.0, 0.2), thrust=0.45),
        "actuator": ActuatorSetpoint(controls=(0.01, 0.0, 0.0, 0.45)),
    }
    for name, sp in setpoints.items():
        fc = FlightController(P, rate_hz=250.0)
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / 4:
            for _ in range(100):
                fc.update(0.004, m, sp)
            n += 100
        wall = time.perf_counter() - t0
        out[name] = {"updates_per_s": n / wall, "us_per_update": 1e6 * wall / n}
    return out


def closed_loop(seconds: float) -> dict:
    veh = TruthVehicle(P, TRUTH)
    fc = FlightController(P, rate_hz=250.0)
    veh.spawn(np.zeros(12))
    sp = PositionSetpoint(position=(0.0, 0.0, -2.0))
    dt = 0.004
    n = int(seconds / dt)
    t0 = time.perf_counter()
    for k in range(n):
        if k == n // 2:
            sp = PositionSetpoint(position=(2.0, -1.0, -3.0), yaw=1.0)
        veh.step(dt, fc.update(dt, veh.measurement(), sp))
    wall = time.perf_counter() - t0
    err = float(np.linalg.norm(veh.x[0:3] - np.array(sp.position)))
    return {"sim_s": n * dt, "wall_s": wall, "sim_s_per_wall_s": n * dt / wall, "final_position_error_m": err,
            "control_rate_hz": 250.0, "physics_rate_hz": veh.config.physics_rate_hz}


def _fly(veh: TruthVehicle, fc: FlightController, sp, seconds: float, dt: float = 0.004) -> np.ndarray:
    rows = []
    for _ in range(int(round(seconds / dt))):
        veh.step(dt, fc.update(dt, veh.measurement(), sp))
        rows.append(np.concatenate([[veh.t], veh.x, veh.measurement().body_rates, [fc.hover_thrust]]))
    return np.array(rows)


def flight_figures() -> dict:
    out = {}
    # takeoff from the ground to 2 m
    veh, fc = TruthVehicle(P, TRUTH), FlightController(P, rate_hz=250.0)
    veh.spawn(np.zeros(12))
    tr = _fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -2.0)), 8.0)
    z = -tr[:, 3]
    out["takeoff_2m"] = {"t_95pct_s": float(tr[np.argmax(z >= 1.9), 0]), "overshoot_m": float(z.max() - 2.0),
                         "final_error_m": float(abs(z[-1] - 2.0))}
    # hold at 2 m for 5 s (after the takeoff), then land
    tr = _fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -2.0)), 5.0)
    out["hold"] = {"max_deviation_m": float(np.abs(tr[:, 1:4] - [0.0, 0.0, -2.0]).max()),
                   "hover_thrust_estimate": float(tr[-1, -1]), "hover_thrust_true": veh.params.hover_throttle,
                   "hover_thrust_parameter": P.hover_throttle}
    tr = _fly(veh, fc, LandSetpoint(descent_rate=0.7), 6.0)
    touch = int(np.argmax(tr[:, 3] >= 0.0))
    out["land"] = {"landed": bool(veh.landed), "crashed": bool(veh.crashed),
                   "touchdown_speed_m_s": float(tr[touch - 1, 9]),
                   "time_to_touchdown_s": float(tr[touch, 0] - tr[0, 0])}
    # roll-rate step 1 rad/s from hover at 20 m
    veh, fc = TruthVehicle(P, TRUTH), FlightController(P, rate_hz=250.0)
    x0 = np.zeros(12)
    x0[2] = -20.0
    veh.spawn(x0, hold=True)
    _fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -20.0)), 0.3)
    veh.release_hold()
    _fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -20.0)), 2.0)
    tr = _fly(veh, fc, RatesSetpoint(body_rates=(1.0, 0.0, 0.0), thrust=fc.hover_thrust), 0.8)
    p = tr[:, 13]
    t0 = tr[0, 0] - 0.004
    out["roll_rate_step_1rad_s"] = {"t_63pct_s": float(tr[np.argmax(p >= 0.632), 0] - t0),
                                    "overshoot_pct": float(100.0 * (p.max() - 1.0)),
                                    "final_error_rad_s": float(abs(p[-1] - 1.0))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0,
                    help="simulated seconds per physics run (default 5)")
    args = ap.parse_args(argv)
    full = physics_config_from_dict({
        "drag": {"linear_n_s_m": [0.3, 0.3, 0.5], "angular_nm_s_rad": [0.002, 0.002, 0.002]},
        "wind": {"mean_ned_m_s": [3.0, 1.0, 0.0], "gust_intensity_m_s": [1.0, 1.0, 0.5]},
        "noise": {"position_m": 0.02, "velocity_m_s": 0.02, "attitude_rad": 0.002, "gyro_rad_s": 0.005,
                  "accel_m_s2": 0.05},
        "latency_s": 0.02,
    })
    results = {
        "benchmark": "bench_physics",
        "physics_default": physics_rate(SitlPhysicsConfig(), args.seconds),
        "physics_ideal_motors": physics_rate(SitlPhysicsConfig(motor_tau_s=0.0), args.seconds),
        "physics_full": physics_rate(full, args.seconds, EVENTS),
        "controller": controller_rate(max(args.seconds / 2.5, 0.4)),
        "closed_loop": closed_loop(2.0 * args.seconds),
        "flight": flight_figures(),
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "numpy": np.__version__},
    }
    for key in ("physics_default", "physics_ideal_motors", "physics_full"):
        r = results[key]
        print(f"{key:22s} {r['substeps_per_s']:10.0f} physics steps/s  "
              f"({r['realtime_factor']:.1f}x real time at {r['physics_rate_hz']:.0f} Hz)")
    for name, r in results["controller"].items():
        print(f"controller {name:11s} {r['updates_per_s']:10.0f} updates/s  ({r['us_per_update']:.0f} us)")
    c = results["closed_loop"]
    print(f"closed loop (250 Hz ctrl, 1 kHz physics) {c['sim_s_per_wall_s']:.1f} sim s / wall s, "
          f"final error {c['final_position_error_m']:.3f} m")
    fl = results["flight"]
    to, hold = fl["takeoff_2m"], fl["hold"]
    print(f"takeoff to 2 m: 95 % at {to['t_95pct_s']:.2f} s, overshoot {to['overshoot_m']:.3f} m; "
          f"hold: max deviation {hold['max_deviation_m']:.3f} m, hover thrust "
          f"{hold['hover_thrust_parameter']:.3f} -> {hold['hover_thrust_estimate']:.4f} "
          f"(true {hold['hover_thrust_true']:.4f})")
    print(f"land: touchdown {fl['land']['touchdown_speed_m_s']:.2f} m/s after "
          f"{fl['land']['time_to_touchdown_s']:.2f} s, landed={fl['land']['landed']}, "
          f"crashed={fl['land']['crashed']}")
    r = fl["roll_rate_step_1rad_s"]
    print(f"roll-rate step 1 rad/s: t63 {1000 * r['t_63pct_s']:.0f} ms, "
          f"overshoot {r['overshoot_pct']:.0f} %, final error {r['final_error_rad_s']:.3f} rad/s")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
