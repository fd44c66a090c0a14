"""Helpers shared by the fly end-to-end tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quad_offboard.service.sitl_process import SitlProcess


def wait_rows(path: Path, rows: int, timeout: float, proc: subprocess.Popen) -> None:
    """Wait until the controller log at *path* has more than *rows* lines; fail if *proc* exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") > rows:
            return
        if proc.poll() is not None:
            pytest.fail(f"fly exited early: {proc.communicate()[1][-2000:]}")
        time.sleep(0.02)
    pytest.fail(f"no {rows} controller-log rows within {timeout} s")


FLY_TIMEOUT_S = 90.0
HOSTILE_SENDER = Path(__file__).resolve().parents[1] / "link" / "hostile_sender.py"
CONTROLLER = os.environ.get("QUAD_E2E_CONTROLLER", "recommended")
#: Where the service (supervisor, dialects, signals) is under test rather than the control law, the
#: cheap nominal controller keeps the flights short.
SUPERVISED = "fixed"


def fly_command(sitl: SitlProcess, scenario: str, tmp: Path, *extra: str,
                controller: str = CONTROLLER) -> list[str]:
    return [sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url, "--scenario", scenario,
            "--lockstep", "--headless", "--end", "hold", "--controller", controller,
            "--log", str(tmp / "log"), "--json", str(tmp / "fly.json"), *extra]


def run_fly(sitl: SitlProcess, scenario: str, tmp: Path, *extra: str,
            controller: str = CONTROLLER) -> tuple[subprocess.CompletedProcess, dict]:
    if "--config" not in extra:
        # Flights that do not test the watchdog get a 1 s telemetry timeout, so a CPU-starved SITL on a
        # loaded 2-core CI machine is not mistaken for a lost link (the watchdog tests use the 0.3 s default).
        tmp.mkdir(parents=True, exist_ok=True)
        lenient = tmp / "lenient-watchdog.yaml"
        lenient.write_text("safety:\n  telemetry_timeout_s: 1.0\n")
        extra = (*extra, "--config", str(lenient))
    proc = subprocess.run(fly_command(sitl, scenario, tmp, *extra, controller=controller),
                          capture_output=True, text=True,
                          timeout=FLY_TIMEOUT_S, stdin=subprocess.DEVNULL)
    doc = json.loads((tmp / "fly.json").read_text()) if (tmp / "fly.json").exists() else {}
    return proc, doc


def simulate_metrics(scenario: str, controller: str = CONTROLLER,
                     plant_kind: str = "thrust-torque") -> dict:
    """The in-process simulation of the same scenario with the same controller preset."""
    import math as _m

    from quad_offboard.control.factory import build_controller
    from quad_offboard.metrics import compute_metrics
    from quad_offboard.scenario import load_scenario
    from quad_offboard.sim.closed_loop import simulate
    from quad_offboard.vehicle.params import load_vehicle

    sc = load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    ctrl = build_controller(controller, est, plant_kind=plant_kind, heading_rad=_m.radians(sc.heading_deg),
                            rate_hz=250.0)
    return compute_metrics(simulate(sc, ctrl, estimated=est))


def assert_metrics_agree(fly: dict, sim: dict) -> None:
    """Every simulate metric within 5 % or 0.2 mm (whichever is larger)."""
    numeric = {k: v for k, v in sim.items() if isinstance(v, float) or v is None}
    assert numeric, sim
    bad = []
    for key, ref in numeric.items():
        got = fly.get(key)
        if ref is None or got is None:
            if ref is not got:
                bad.append(f"{key}: fly {got} vs simulate {ref}")
            continue
        if abs(got - ref) > max(0.05 * abs(ref), 2e-4):
            bad.append(f"{key}: fly {got:.6g} vs simulate {ref:.6g}")
    assert not bad, "; ".join(bad)
