"""Benchmark: every bundled scenario x controller preset in-process (``quad-offboard simulate``'s code):
the metrics of each run and the simulation speed (simulated s per wall-clock s).

Writes ``bench/results/bench_sim.json`` (one entry per run: the ``simulate --json`` keys plus
``wall_s`` and ``speed_x``) and prints a table. The figures for the README's claims table come from here.

    .venv/bin/python bench/bench_sim.py [--scenarios elevation circle ...] [--controllers fixed paper ...]
                                        [--plant thrust-torque|rates] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from quad_offboard.config import ConfigError, config_names
from quad_offboard.control.factory import build_controller
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim import simulate
from quad_offboard.vehicle import load_vehicle

PAPER_SCENARIOS = ("elevation", "elevation-persistent", "circle", "payload", "heading")
SHOWN = ("t90_s", "overshoot_pct", "steady_state_error_m", "disturbance_recovery_s", "error_at_3s_m",
         "time_to_1cm_s", "rms_error_last4s_m", "altitude_rms_last4s_m")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=list(PAPER_SCENARIOS))
    ap.add_argument("--controllers", nargs="+",
                    default=config_names("controllers"))
    ap.add_argument("--plant", default="thrust-torque", choices=("thrust-torque", "rates"))
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "bench_sim.json")
    args = ap.parse_args(argv)
    est = load_vehicle("paper")
    runs = []
    table = Table(title=f"in-process runs ({args.plant}, {args.rate:g} Hz); lengths in mm")
    for col in ("scenario", "controller", "diverged", *SHOWN, "speed_x"):
        head = col[:-2] + " (s)" if col.endswith("_s") else col[:-2] if col.endswith("_m") else col
        table.add_column(head.replace("_pct", " (%)"), justify="right")
    for name in args.scenarios:
        sc = load_scenario(name)
        for preset in args.controllers:
            try:
                ctl = build_controller(preset, est, plant_kind=args.plant,
                                       heading_rad=math.radians(sc.heading_deg), rate_hz=args.rate)
            except ConfigError as exc:
                print(f"skip {preset}: {exc}")
                continue
            t0 = time.perf_counter()
            rec = simulate(sc, ctl, estimated=est, controller_name=preset)
            wall = time.perf_counter() - t0
            m = compute_metrics(rec)
            m.update(plant_kind=args.plant, rate_hz=args.rate, wall_s=wall,
                     speed_x=(rec.t[-1] if len(rec) else 0.0) / wall)
            runs.append(m)
            cells = []
            for k in SHOWN:
                v = m.get(k)
                cells.append("" if k not in m else "n/a" if v is None else
                             f"{v * 1e3:.2f}" if k.endswith("_m") else f"{v:.2f}")
            table.add_row(name, preset, str(m["diverged"]).lower(), *cells, f"{m['speed_x']:.1f}")
    Console(width=200).print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                                    "runs": runs}, indent=2, default=float) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
