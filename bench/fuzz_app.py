"""App-end fuzzing: ``quad-offboard fly`` flies the circle while ``quad-offboard impair --hostile N``
injects N hostile datagrams (quad_offboard/link/hostile.py: garbage, truncated, oversized and
bad-length frames, bad CRCs, NaN/Inf/1e30 state, stale, replayed and future stamps, other systems and
components, a second autopilot) after every datagram of the SITL, from the SITL's own address, and checks
every setpoint fly sends for finiteness.

Lockstep: the flight with the flood must be the clean flight to the last digit (nothing hostile reached
the controller); real time: it must complete. Each run: packets injected by kind, what fly rejected by
reason, non-finite setpoints (must be 0), fly's exit code (must be 0).

    python bench/fuzz_app.py                 # >= 100,000 hostile datagrams in lockstep, plus real time
    python bench/fuzz_app.py --quick         # ~10,000, lockstep only
Writes bench/results/fuzz_app.json."""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from quad_offboard.service.faults import FaultCell, FaultResult, fly_through_impairment

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


def summary(name: str, r: FaultResult) -> dict:
    sent = r.relay.get("hostile_sent", {})
    return {"run": name, "exit_code": r.exit_code, "completed": r.completed, "wall_s": round(r.wall_s, 1),
            "hostile_sent": sum(sent.values()), "hostile_by_kind": sent,
            "setpoints_checked": r.relay.get("setpoints_checked", 0),
            "nonfinite_setpoints": r.relay.get("nonfinite_setpoints", 0),
            "rejected": r.rejected, "rejected_total": sum(r.rejected.values()),
            "rms_error_last4s_m": r.rms_error_last4s_m, "max_error_m": r.metrics.get("max_error_m"),
            "failsafe": r.failsafe, "crashed": r.crashed, "rows_lost": r.rows_lost}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--hostile", type=float, default=None, help="hostile datagrams per SITL datagram")
    ap.add_argument("--json", default=str(RESULTS / "fuzz_app.json"))
    args = ap.parse_args()
    n = args.hostile if args.hostile is not None else (2.0 if args.quick else 20.0)
    runs: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        clean = fly_through_impairment(FaultCell(lockstep=True), base / "clean")
        runs.append(summary("lockstep, clean", clean))
        flood = fly_through_impairment(FaultCell(lockstep=True, hostile=n), base / "flood", timeout_s=900)
        runs.append(summary(f"lockstep, {n:g} hostile per datagram", flood))
        identical = (clean.rms_error_last4s_m == flood.rms_error_last4s_m and
                     clean.metrics.get("max_error_m") == flood.metrics.get("max_error_m"))
        if not args.quick:
            for output in ("thrust-torque", "rates"):
                r = fly_through_impairment(FaultCell(hostile=n / 4, output=output), base / f"rt-{output}")
                runs.append(summary(f"real time {output}, {n / 4:g} hostile per datagram", r))
    total = sum(r["hostile_sent"] for r in runs)
    ok = all(r["exit_code"] == 0 and r["nonfinite_setpoints"] == 0 and not r["crashed"] and r["rows_lost"] == 0
             for r in runs) and identical
    doc = {"machine": {"cpu": platform.processor() or platform.machine(), "python": platform.python_version()},
           "date": time.strftime("%Y-%m-%d %H:%M"), "hostile_total": total,
           "lockstep_flood_identical_to_clean": identical, "ok": ok, "runs": runs}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"{'run':48s} {'exit':>4s} {'hostile':>8s} {'rejected':>9s} {'NaN sp':>6s} {'RMS mm':>8s} {'wall s':>7s}")
    for r in runs:
        rms = f"{r['rms_error_last4s_m'] * 1e3:.3f}" if r["rms_error_last4s_m"] is not None else "-"
        print(f"{r['run']:48s} {r['exit_code']:4d} {r['hostile_sent']:8d} {r['rejected_total']:9d} "
              f"{r['nonfinite_setpoints']:6d} {rms:>8s} {r['wall_s']:7.1f}")
    print(f"hostile datagrams in all: {total}; lockstep flood identical to clean: {identical}; "
          f"{'PASS' if ok else 'FAIL'} -> {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
