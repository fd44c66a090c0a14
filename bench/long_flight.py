"""Long flights: do Theta, Psi and lambda stay bounded over an hour of noise, or drift (the classic failure
of MRAC without robust terms)?

The flight: ``loiter_cycles`` (30 s hover, a 5 s blend out to a 1 m circle of 8 s per lap, 50 s on it, the
blend back: hover and circles for the whole hour), the paper's 110 % plant, sensor noise, a 20 ms
measurement delay, a 20 ms motor lag, a 0.5 m/s wind with Dryden gusts through drag, and every 5 minutes
a roll or pitch torque pulse of 60 % of the vehicle's torque authority for 0.2 s (the motors saturate
while the controller fights it). Flown twice in-process (``simulate``'s loop, every 25th tick kept) with
``recommended`` (projection of Theta, the bias and Psi on: the robust terms) and with the same preset
with the robust terms off; then 10 minutes of the same over MAVLink (``fly --lockstep`` against
``quad-sitl --lockstep``) with ``recommended``.

    python bench/long_flight.py              # 1 h + 1 h in-process, 10 min over MAVLink (~10 min wall)
    python bench/long_flight.py --quick      # 10 min in-process, 2 min over MAVLink
Writes bench/results/long_flight.json and docs/figures/long_flight_drift.png."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from quad_offboard.config import build_dataclass, resolve_config
from quad_offboard.control.factory import build_controller
from quad_offboard.scenario import Scenario
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.vehicle.params import load_vehicle

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
FIGURE = ROOT / "docs" / "figures" / "long_flight_drift.png"
WINDOW_S = 600.0
RECORD_EVERY = 25  # 0.1 s at 250 Hz
PULSE_FRACTION = 0.6


def scenario_dict(duration_s: float) -> dict:
    """The long flight as a scenario mapping (written to YAML for the MAVLink run)."""
    veh = load_vehicle("paper")
    events = []
    for k, t in enumerate(np.arange(150.0, duration_s, 300.0)):
        # 60 % of the roll/pitch authority against a controller that must answer with more: the motors
        # saturate for a few ticks (the whole authority for 0.2 s tips the vehicle past 80 deg)
        push = PULSE_FRACTION * veh.roll_torque_max_nm * (1 if k % 2 == 0 else -1)
        axis = [push, 0.0, 0.0] if k % 4 < 2 else [0.0, push, 0.0]
        events.append({"t_s": float(t), "kind": "torque_pulse", "value": axis, "duration_s": 0.2})
    return {
        "name": "long-flight",
        "description": "hover + circles for a long time: noise, 20 ms delay and motor lag, gusts, "
                       "torque pulses that saturate the motors every 5 min",
        "duration_s": float(duration_s), "metrics": "path", "heading_deg": 0.0,
        "truth": {"vehicle": "paper", "mass_scale": 1.1, "inertia_scale": 1.1, "motor_tau_s": 0.02,
                  "delay_s": 0.02, "seed": 7,
                  "noise": {"position_m": 0.002, "velocity_m_s": 0.01, "attitude_rad": 0.0017,
                            "gyro_rad_s": 0.005},
                  "drag": {"linear_n_s_m": [0.2, 0.2, 0.3]},
                  "wind": {"mean_ned_m_s": [0.5, 0.0, 0.0], "gust_intensity_m_s": [0.5, 0.5, 0.25],
                           "gust_length_scale_m": [30.0, 30.0, 5.0]}},
        "initial_state": {"position_m": [0.0, 0.0, 0.0]},
        "reference": {"type": "loiter_cycles", "radius_m": 1.0, "period_s": 8.0, "hover_s": 30.0,
                      "circle_s": 50.0, "blend_s": 5.0},
        "events": events,
    }


def robust_off_preset(tmp: Path) -> Path:
    """``recommended`` with every robust term off (no projection of Theta, the bias or Psi)."""
    data = yaml.safe_load(resolve_config("recommended", "controllers").read_text())
    data["description"] = "recommended without its robust terms"
    data["robust"] = {"sigma": 0.0, "dead_zone": 0.0, "theta_bound_rel": None, "bias_bound": None,
                      "psi_min_rel": None}
    path = tmp / "recommended-no-robust.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def windows(t: np.ndarray, err: np.ndarray, diag: dict[str, np.ndarray]) -> list[dict]:
    """Per WINDOW_S: tracking RMS and maximum, and the largest parameter norms."""
    out = []
    for w0 in np.arange(0.0, t[-1] + 1e-9, WINDOW_S):
        m = (t >= w0) & (t < w0 + WINDOW_S)
        if not m.any():
            continue
        out.append({"t0_s": float(w0), "rms_error_m": float(np.sqrt(np.mean(err[m] ** 2))),
                    "max_error_m": float(err[m].max()),
                    **{f"{k}_max": float(np.nanmax(v[m])) for k, v in diag.items()}})
    return out


def in_process(preset: str | Path, label: str, duration_s: float) -> dict:
    sc = build_dataclass(Scenario, scenario_dict(duration_s))
    est = load_vehicle("paper")
    ctrl = build_controller(preset, est, rate_hz=250.0)
    t0 = time.perf_counter()
    rec = simulate(sc, ctrl, estimated=est, config=SimConfig(record_every=RECORD_EVERY, compiled_loop=False))
    wall = time.perf_counter() - t0
    err = np.linalg.norm(rec.x[:, 0:3] - np.stack([rec.y_d[:, 2], rec.y_d[:, 1], rec.y_d[:, 0]], axis=1), axis=1)
    diag = {k: np.asarray(rec.diagnostics[k], float) for k in ("theta_dev_norm", "psi_norm", "lambda_norm")}
    u = np.asarray(rec.u, float)
    sat = (u[:, 0] > est.thrust_max_n) | (np.abs(u[:, 1:3]).max(axis=1) > est.roll_torque_max_nm)
    return {"label": label, "preset": str(preset), "duration_s": duration_s, "wall_s": wall,
            "saturated_ticks_kept": int(sat.sum()), "ticks_kept": len(u),
            "diverged": rec.summary.get("diverged", False) if hasattr(rec, "summary") else None,
            "rms_error_m": float(np.sqrt(np.mean(err ** 2))), "max_error_m": float(err.max()),
            "windows": windows(rec.t, err, diag),
            "trace": {"t": rec.t.tolist()[::4], "error_m": err.tolist()[::4],
                      **{k: v.tolist()[::4] for k, v in diag.items()}}}


def over_mavlink(duration_s: float, tmp: Path) -> dict:
    """The same flight, *duration_s* long, ``fly --lockstep`` against ``quad-sitl --lockstep``."""
    from quad_offboard.logs.controller_log import read_controller_log
    from quad_offboard.service.sitl_process import start_sitl

    path = tmp / "long-flight.yaml"
    path.write_text(yaml.safe_dump(scenario_dict(duration_s)))
    cfg = tmp / "fly.yaml"
    cfg.write_text("safety:\n  telemetry_timeout_s: 1.0\n")
    sitl = start_sitl(str(path), lockstep=True, log_path=tmp / "sitl.log")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario",
                               str(path), "--lockstep", "--headless", "--end", "hold", "--config", str(cfg),
                               "--log", str(tmp / "log"), "--json", str(tmp / "fly.json")],
                              capture_output=True, text=True, timeout=max(1800.0, 4 * duration_s),
                              stdin=subprocess.DEVNULL)
    finally:
        sitl.stop()
    wall = time.perf_counter() - t0
    doc = json.loads((tmp / "fly.json").read_text()) if (tmp / "fly.json").exists() else {}
    rec = read_controller_log(tmp / "log" / "controller_log.csv")
    err = np.linalg.norm(rec.x[:, 0:3] - np.stack([rec.y_d[:, 2], rec.y_d[:, 1], rec.y_d[:, 0]], axis=1), axis=1)
    diag = {k: np.asarray(rec.diagnostics[k], float) for k in ("theta_dev_norm", "psi_norm", "lambda_norm")
            if k in rec.diagnostics}
    return {"label": "recommended over MAVLink (lockstep)", "duration_s": duration_s, "wall_s": wall,
            "exit_code": proc.returncode, "completed": doc.get("completed"), "failsafe": doc.get("failsafe"),
            "ticks": doc.get("ticks"), "rows": len(rec), "rows_lost": max(int(doc.get("ticks", 0)) - len(rec), 0),
            "rms_error_m": float(np.sqrt(np.mean(err ** 2))), "max_error_m": float(err.max()),
            "windows": windows(rec.t, err, diag), "stderr_tail": proc.stderr[-500:]}


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    keys = [("error_m", "position error (m)"), ("theta_dev_norm", "|Theta - Theta_0| (rel.)"),
            ("psi_norm", "|Psi|"), ("lambda_norm", "|lambda|")]
    for run in runs:
        tr = run["trace"]
        t = np.asarray(tr["t"]) / 60.0
        for ax, (k, name) in zip(axes, keys):
            ax.plot(t, tr[k], lw=0.6, label=run["label"])
            ax.set_ylabel(name)
    axes[0].set_yscale("log")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (min)")
    fig.suptitle("Long flight: hover + circles, noise, 20 ms delay, gusts, saturating torque pulses every 5 min")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=str(RESULTS / "long_flight.json"))
    ap.add_argument("--no-mavlink", action="store_true")
    args = ap.parse_args()
    hour = 600.0 if args.quick else 3600.0
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        runs = [in_process("recommended", "recommended (robust terms on)", hour),
                in_process(robust_off_preset(tmp), "recommended, robust terms off", hour)]
        mav = None if args.no_mavlink else over_mavlink(120.0 if args.quick else 600.0, tmp)
    plot(runs, FIGURE)
    doc = {"date": time.strftime("%Y-%m-%d %H:%M"), "scenario": scenario_dict(hour), "in_process": runs,
           "mavlink": mav}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(doc) + "\n")
    for r in runs + ([mav] if mav else []):
        print(f"{r['label']:42s} {r['duration_s'] / 60:5.0f} min  RMS {r['rms_error_m'] * 1e3:8.2f} mm  "
              f"max {r['max_error_m']:.3f} m  wall {r['wall_s']:.0f} s")
        for w in r["windows"]:
            extra = "  ".join(f"{k[:-4]} {v:.3g}" for k, v in w.items() if k.endswith("_max") and
                              not k.startswith("max") and math.isfinite(v))
            span = f"{w['t0_s'] / 60:4.0f}-{(w['t0_s'] + WINDOW_S) / 60:3.0f} min"
            print(f"    {span}  RMS {w['rms_error_m'] * 1e3:7.2f} mm  max {w['max_error_m']:.3f} m  {extra}")
    print(f"-> {args.json}, {FIGURE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
