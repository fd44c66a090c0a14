"""Beyond the paper: every bundled scenario x {recommended, fixed, pid} in-process (nonlinear truth, the
scenario's own truth options: motor lag, drag, wind, gusts, noise, delay), reported, never tuned.

Per run: RMS of the horizontal error over the last 4 s, RMS of the altitude error over the last 4 s,
the maximum horizontal error, and whether (and when, and why) it diverged (tilt > 80 deg or 100 m out,
:func:`quad_offboard.sim.closed_loop.divergence`). Path figures are computed for every scenario, step
scenarios included (there the horizontal error is the hold error and the altitude RMS the step's tail),
so one table covers them all. Each controller is designed at the scenario's ``heading_deg``.

Writes ``bench/results/beyond_paper.json`` and prints a table.

    .venv/bin/python bench/beyond_paper.py [--scenarios box-heading ...] [--presets recommended ...]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from quad_offboard.config import config_names
from quad_offboard.control.factory import build_controller
from quad_offboard.metrics import path_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim import simulate
from quad_offboard.vehicle import load_vehicle

PRESETS = ("recommended", "fixed", "pid")
ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "results" / "beyond_paper.json"


def fly(scenario: str, preset: str) -> dict:
    """One in-process flight and its figures."""
    sc = load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    ctrl = build_controller(preset, est, heading_rad=math.radians(sc.heading_deg))
    t0 = time.perf_counter()
    rec = simulate(sc, ctrl, estimated=est, controller_name=preset)
    wall = time.perf_counter() - t0
    m = path_metrics(rec.t, rec.x[:, 0:3], rec.y_d[:, [2, 1, 0]])
    finite = bool(np.all(np.isfinite(rec.x)))
    return {"scenario": scenario, "preset": preset, "rms_error_last4s_m": m["rms_error_last4s_m"] if finite else None,
            "altitude_rms_last4s_m": m["altitude_rms_last4s_m"] if finite else None,
            "max_error_m": m["max_error_m"] if finite else None, "diverged": bool(rec.summary["diverged"]),
            "divergence": rec.summary["divergence"], "diverged_at_s": rec.summary["diverged_at_s"],
            "wall_s": wall}


def _mm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else (f"{v * 1e3:.1f}" if v < 10 else f"{v:.3g} m!")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bundled = config_names("scenarios")
    ap.add_argument("--scenarios", nargs="+", default=bundled)
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rows = []
    for scenario in args.scenarios:
        for preset in args.presets:
            rows.append(fly(scenario, preset))
            r = rows[-1]
            div = f"DIVERGED {r['divergence']} at {r['diverged_at_s']:.2f} s" if r["diverged"] else ""
            print(f"{scenario:22s} {preset:12s} rms {_mm(r['rms_error_last4s_m']):>9s} mm  alt "
                  f"{_mm(r['altitude_rms_last4s_m']):>9s} mm  max {_mm(r['max_error_m']):>9s} mm  {div}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                                    "units": "metres", "window_s": 4.0, "runs": rows}, indent=1) + "\n")
    # the table: one row per scenario, RMS last 4 s / altitude RMS / max (mm) per preset
    head = f"{'scenario':22s}" + "".join(f" | {p + ' rms/alt/max mm':>30s}" for p in args.presets)
    print("\n" + head + "\n" + "-" * len(head))
    by = {(r["scenario"], r["preset"]): r for r in rows}
    for scenario in args.scenarios:
        cells = []
        for p in args.presets:
            r = by[(scenario, p)]
            cell = f"{_mm(r['rms_error_last4s_m'])}/{_mm(r['altitude_rms_last4s_m'])}/{_mm(r['max_error_m'])}"
            cells.append(f" | {(cell + (' DIV' if r['diverged'] else '')):>30s}")
        print(f"{scenario:22s}" + "".join(cells))
    print(f"\nwrote {args.out}")
    table = markdown_table(rows, args.scenarios, args.presets)
    for doc in (ROOT / "docs" / "controller.md", ROOT / "README.md"):
        if replace_between_markers(doc, "beyond-table", table):
            print(f"updated the table in {doc}")
    return 0


def markdown_table(rows: list[dict], scenarios: list[str], presets: list[str]) -> str:
    """RMS of the horizontal error over the last 4 s and altitude RMS, mm, per scenario and preset."""
    by = {(r["scenario"], r["preset"]): r for r in rows}
    lines = ["| scenario | " + " | ".join(f"{p} RMS / alt (mm)" for p in presets) + " |",
             "|---|" + "---|" * len(presets)]
    for sc in scenarios:
        cells = []
        for p in presets:
            r = by[(sc, p)]
            if r["rms_error_last4s_m"] is None:  # a step scenario: no path metric
                cells.append(f"- / {_mm(r['altitude_rms_last4s_m'])}" + (" (diverged)" if r["diverged"] else ""))
            else:
                cells.append(f"{_mm(r['rms_error_last4s_m'])} / {_mm(r['altitude_rms_last4s_m'])}"
                             + (" (diverged)" if r["diverged"] else ""))
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_between_markers(path: Path, name: str, body: str) -> bool:
    """Put *body* between ``<!-- name -->`` and ``<!-- /name -->`` in *path* (False if no markers)."""
    text = path.read_text()
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if start not in text or end not in text:
        return False
    a = text.index(start) + len(start)
    b = text.index(end)
    path.write_text(text[:a] + "\n" + body + "\n" + text[b:])
    return True


if __name__ == "__main__":
    raise SystemExit(main())
