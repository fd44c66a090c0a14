"""The fault matrix: the circle flown by ``quad-offboard fly`` against ``quad-sitl`` through
``quad-offboard impair`` (three real processes on loopback), 0 / 5 / 20 % loss x 0 / 20±5 / 50±10 ms
one-way delay (both directions), plus a 0.5 s and a 2 s blackout, in real time for each output and in
lockstep. Each cell: tracking RMS over the last 4 s, whether a failsafe fired and why, whether the
vehicle ended safe (completed and handed back, or the failsafe's hold confirmed), controller-log rows lost.

In lockstep a delay or a blackout of wall time would only slow the simulation: there the relay keeps the
loss, and the SITL counts delays (the age of the state it reports: the round trip) and blackouts (nothing
passes while the simulation goes on, ``quad-sitl --lockstep-blackout``) in simulated time.

    python bench/fault_matrix.py                    # everything, ~15 min on 2 cores
    python bench/fault_matrix.py --quick            # real time, thrust-torque only
Writes bench/results/fault_matrix.json and .md, and the table between the README's markers."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from quad_offboard.service.faults import FaultCell, FaultResult, fly_through_impairment

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
MARK_BEGIN, MARK_END = "<!-- fault-matrix -->", "<!-- /fault-matrix -->"
LOSSES = (0.0, 0.05, 0.20)
DELAYS = ((0.0, 0.0), (20.0, 5.0), (50.0, 10.0))
BLACKOUTS = (((6.0, 0.5),), ((6.0, 2.0),))


def cells(quick: bool, controller: str, duration: float) -> list[FaultCell]:
    out = []
    outputs = ("thrust-torque",) if quick else ("thrust-torque", "rates")
    for output in outputs:
        for drop in LOSSES:
            for delay, jitter in DELAYS:
                out.append(FaultCell(drop=drop, delay_ms=delay, jitter_ms=jitter, output=output,
                                     controller=controller, duration_s=duration))
        for b in BLACKOUTS:
            out.append(FaultCell(blackouts=b, output=output, controller=controller, duration_s=duration))
    if not quick:
        out += lockstep_cells(controller, duration)
    return out


def lockstep_cells(controller: str, duration: float) -> list[FaultCell]:
    """Lockstep: loss in the relay; delays and blackouts counted in simulated time by the SITL."""
    out = [FaultCell(drop=drop, delay_ms=delay, jitter_ms=0.0, lockstep=True, controller=controller,
                     duration_s=duration) for drop in LOSSES for delay, _ in DELAYS]
    out += [FaultCell(blackouts=b, lockstep=True, controller=controller, duration_s=duration) for b in BLACKOUTS]
    return out


def row(r: FaultResult) -> str:
    c = r.cell
    mode = "lockstep" if c.lockstep else f"real time, {c.output}"
    # after a failsafe the "last 4 s" are those before the stop: not a tracking figure
    stopped = r.failsafe or r.stopped_by
    rms = f"{r.rms_error_last4s_m * 1e3:.2f} mm" if r.rms_error_last4s_m is not None and not stopped \
        else "— (stopped)" if stopped else "—"
    fs = (r.failsafe or (f"none; {r.stopped_by}" if r.stopped_by else "none")).split(" -> ")[0]
    safe = "yes" if r.ended_safe else "**no**"
    return f"| {mode} | {c.label} | {rms} | {fs} | {safe} | {r.rows_lost} | {r.exit_code} |"


def table(results: list[FaultResult]) -> str:
    head = ("| mode | link | RMS, last 4 s | failsafe | ended safe | log rows lost | exit |\n"
            "|---|---|---|---|---|---|---|")
    return "\n".join([head, *(row(r) for r in results)])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="real time, thrust-torque only")
    ap.add_argument("--controller", default="recommended")
    ap.add_argument("--duration", type=float, default=12.0, help="scenario seconds per flight")
    ap.add_argument("--no-readme", action="store_true", help="do not rewrite the README's table")
    ap.add_argument("--lockstep-only", action="store_true",
                    help="re-fly the lockstep cells only, keeping the real-time ones of the last full run")
    ap.add_argument("--render", action="store_true",
                    help="only re-render the table (README, .md) from bench/results/fault_matrix.json")
    args = ap.parse_args(argv)
    if args.lockstep_only:  # re-fly the lockstep cells, keep the real-time ones of the last full run
        doc = json.loads((RESULTS / "fault_matrix.json").read_text())
        kept = [_result_from_dict(c) for c in doc["cells"] if not c["cell"]["lockstep"]]
        with tempfile.TemporaryDirectory(prefix="fault-matrix-") as tmp:
            fresh = []
            for i, cell in enumerate(lockstep_cells(args.controller, args.duration)):
                r = fly_through_impairment(cell, Path(tmp) / f"cell{i}")
                fresh.append(r)
                print(row(r), f"({r.wall_s:.0f} s)", flush=True)
        results = kept + fresh
        doc["cells"] = [r.as_dict() for r in results]
        (RESULTS / "fault_matrix.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
        _write(table(results), ROOT / "README.md", args.no_readme)
        return 0
    if args.render:
        doc = json.loads((RESULTS / "fault_matrix.json").read_text())
        results = [_result_from_dict(c) for c in doc["cells"]]
        _write(table(results), ROOT / "README.md", args.no_readme)
        return 0
    results: list[FaultResult] = []
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as tmp:
        for i, cell in enumerate(cells(args.quick, args.controller, args.duration)):
            r = fly_through_impairment(cell, Path(tmp) / f"cell{i}")
            results.append(r)
            print(row(r), f"({r.wall_s:.0f} s)", flush=True)
    md = table(results)
    print(md)
    RESULTS.mkdir(parents=True, exist_ok=True)
    doc = {"controller": args.controller, "duration_s": args.duration, "wall_s": time.monotonic() - t0,
           "cells": [r.as_dict() for r in results]}
    (RESULTS / "fault_matrix.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    _write(md, ROOT / "README.md", args.no_readme or args.quick)
    return 0


def _write(md: str, readme: Path, skip_readme: bool) -> None:
    (RESULTS / "fault_matrix.md").write_text(md + "\n")
    text = readme.read_text()
    if not skip_readme and MARK_BEGIN in text and MARK_END in text:
        a, rest = text.split(MARK_BEGIN, 1)
        _, b = rest.split(MARK_END, 1)
        readme.write_text(f"{a}{MARK_BEGIN}\n{md}\n{MARK_END}{b}")


def _result_from_dict(d: dict) -> FaultResult:
    c = dict(d["cell"])
    c["blackouts"] = tuple(tuple(b) for b in c.get("blackouts", ()))
    fields = {k: v for k, v in d.items() if k not in ("cell", "label")}
    return FaultResult(cell=FaultCell(**c), **fields)


if __name__ == "__main__":
    sys.exit(main())
