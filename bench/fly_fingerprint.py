"""Fingerprint of ``fly``'s behaviour: four lockstep flights against the bundled SITL (ideal motors,
``physics: {motor_tau_s: 0.0}``) - circle and elevation with ``--output thrust-torque``, circle with
``--output rates`` on the PX4 and on the ArduPilot flavour - each as its ``--json`` figures without the
wall-clock ones, plus a sha256 of its controller log without the timing columns.

Lockstep flights are deterministic, so a restructuring that keeps behaviour leaves every file equal:

    python bench/fly_fingerprint.py /tmp/before      # on the parent commit
    python bench/fly_fingerprint.py /tmp/after       # on the change
    diff -r /tmp/before /tmp/after                   # nothing
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from quad_offboard.service.sitl_process import start_sitl

#: (name, scenario, fly arguments, SITL arguments)
FLIGHTS = (
    ("circle-tt", "circle", ("--output", "thrust-torque"), ()),
    ("elevation-tt", "elevation", ("--output", "thrust-torque"), ()),
    ("circle-rates", "circle", ("--output", "rates"), ()),
    ("circle-rates-ardupilot", "circle", ("--output", "rates"), ("--flavour", "ardupilot")),
)
#: figures of the wall clock (loop timing, latency, the stop's wall time): not part of the fingerprint
WALL_CLOCK_KEYS = {"timing", "link_latency", "loop_jitter_p99_ms", "latency_p50_ms", "latency_p99_ms",
                   "stop_time_unix"}
TIMING_COLUMNS = ("loop_dt_ms", "compute_ms", "latency_ms")


def log_digest(path: Path) -> str:
    """sha256 of the controller log's header and rows without the wall-clock timing columns (the
    ``#`` lines carry the URL's port and are left out)."""
    rows = csv.reader(r for r in path.read_text().splitlines() if not r.startswith("#"))
    header = next(rows)
    keep = [i for i, c in enumerate(header) if c not in TIMING_COLUMNS]
    h = hashlib.sha256(",".join(header[i] for i in keep).encode())
    n = 0
    for row in rows:
        h.update(",".join(row[i] for i in keep if i < len(row)).encode())
        n += 1
    return f"{h.hexdigest()} ({n} rows)"


def fingerprint(name: str, scenario: str, fly_args: tuple[str, ...], sitl_args: tuple[str, ...],
                work: Path) -> dict:
    ideal = work / "ideal-motors.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")
    lenient = work / "lenient-watchdog.yaml"  # a CPU-starved SITL is not a lost link
    lenient.write_text("safety:\n  telemetry_timeout_s: 1.0\n")
    doc_path, log_dir = work / f"{name}.json", work / name
    with start_sitl(scenario, lockstep=True, extra=("--config", str(ideal), *sitl_args)) as sitl:
        cmd = [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", scenario,
               "--lockstep", "--headless", "--end", "hold", "--json", str(doc_path), "--config", str(lenient),
               "--log", str(log_dir), *fly_args]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    if not doc_path.exists():
        raise SystemExit(f"{name}: fly wrote no JSON (exit {proc.returncode}): {proc.stderr[-1000:]}")
    doc = json.loads(doc_path.read_text())
    out = {k: v for k, v in doc.items() if k not in WALL_CLOCK_KEYS}
    # telemetry duplicates of resent lockstep ticks: how many depends on wall time, not on the flight
    out["rejected"] = {k: v for k, v in out["rejected"].items() if k != "state_out_of_order"}
    out["controller_log_sha256"] = log_digest(log_dir / "controller_log.csv")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, help="one NAME.json per flight is written here")
    args = ap.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, scenario, fly_args, sitl_args in FLIGHTS:
            doc = fingerprint(name, scenario, fly_args, sitl_args, Path(tmp))
            (args.out_dir / f"{name}.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
            print(f"{name}: exit {doc['exit_code']}, {doc['ticks']} ticks, log {doc['controller_log_sha256'][:16]}",
                  flush=True)


if __name__ == "__main__":
    main()
