"""End to end: ``quad-offboard fly`` against the bundled SITL, both real processes on loopback UDP.

The SITL runs in lockstep (docs/lockstep.md) so a 12-20 s scenario takes a few wall seconds; the app
binds a free port (udpin://127.0.0.1:PORT) and the SITL is told to send there. Each test bounds its
processes with timeouts and kills them on every exit.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import pytest
from _fly_harness import (
    FLY_TIMEOUT_S,
    SUPERVISED,
    assert_metrics_agree,
    run_fly,
    simulate_metrics,
)

from quad_offboard.logs.controller_log import read_controller_log


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["elevation", "circle"])
def test_lockstep_flight_matches_simulate(scenario, sitl_factory, tmp_path):
    sitl = sitl_factory(scenario)
    with ProcessPoolExecutor(1) as pool:  # simulate in parallel with the flight (2 cores)
        sim = pool.submit(simulate_metrics, scenario)
        proc, doc = run_fly(sitl, scenario, tmp_path)
        sim_metrics = sim.result(timeout=FLY_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert doc["failsafe"] is None and doc["completed"] and doc["hand_back_confirmed"]
    for key in ("loop_jitter_p99_ms", "latency_p50_ms", "latency_p99_ms", "failsafe", "scenario", "diverged"):
        assert key in doc
    assert doc["latency_p99_ms"] is not None and doc["latency_p99_ms"] > 0.0  # measured (wall time: no bound)
    assert_metrics_agree(doc, sim_metrics)
    # the logs: controller log readable with one row per tick, the .tlog opens with pymavlink's reader
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    assert len(rec) == doc["ticks"] and rec.summary.get("failsafe") is None
    assert rec.t[1] - rec.t[0] == pytest.approx(0.004)
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT",
                           str(tmp_path / "log" / "flight.tlog")], capture_output=True, text=True, timeout=60)
    if dump.returncode != 0:  # older pymavlink: the tool is a script, not a module
        pytest.fail(dump.stderr[-1000:])
    assert "HEARTBEAT" in dump.stdout


@pytest.mark.slow
def test_rates_output_flies_circle_on_the_sitl_rate_loop(sitl_factory, tmp_path):
    """SET_ATTITUDE_TARGET body rates + thrust, the MRAC designed on the rate plant, the SITL's own
    PX4-like rate loop in between (bench/bench_fly.py --rates-circle compares it with ``fixed``)."""
    sitl = sitl_factory("circle")
    proc, doc = run_fly(sitl, "circle", tmp_path, "--output", "rates", "--duration", "12")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert doc["output"] == "rates" and doc["failsafe"] is None and not doc["diverged"]
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    assert rec.meta["plant_kind"] == "rates" and rec.input_names == ("F_z", "p", "q", "r")
    print(f"rates output, circle RMS over 8-12 s: {doc['rms_error_last4s_m'] * 1e3:.3f} mm")
    assert doc["rms_error_last4s_m"] < 0.005  # fixed on the same path: about 10 mm


@pytest.mark.slow
def test_ardupilot_dialect_flies_guided_nogps_with_rates(sitl_factory, tmp_path):
    sitl = sitl_factory("circle", extra=("--flavour", "ardupilot"))
    proc, doc = run_fly(sitl, "circle", tmp_path, "--output", "rates", "--duration", "1",
                        controller=SUPERVISED)
    assert proc.returncode == 0, proc.stderr[-2000:]
    log = (tmp_path / "log" / "fly.log").read_text()
    assert "(ardupilot)" in log and "mode GUIDED_NOGPS confirmed in the heartbeat" in log
    assert "mode LOITER confirmed" in log and doc["ticks"] == 251
    # ArduPilot takes no torque-level setpoint: thrust-torque is refused with the way out
    refused, _ = run_fly(sitl, "circle", tmp_path / "tt", "--duration", "1", controller=SUPERVISED)
    assert refused.returncode == 5 and "use --output rates" in refused.stderr


@pytest.mark.slow
def test_vehicle_on_the_ground_takes_off_to_the_start_point_first(sitl_factory, tmp_path):
    scenario = tmp_path / "low-hover.yaml"  # a 2 m origin keeps the climb short
    scenario.write_text("duration_s: 1.0\nmetrics: path\nspawn_altitude_m: 2.0\n"
                        "initial_state: {position_m: [0.3, 0.2, 0.0]}\nreference: {type: hover}\n")
    sitl = sitl_factory(None)  # no scenario: the SITL's vehicle sits on the ground at home
    proc, doc = run_fly(sitl, str(scenario), tmp_path, controller=SUPERVISED)
    assert proc.returncode == 0, proc.stderr[-2000:]
    log = (tmp_path / "log" / "fly.log").read_text()
    assert "on the ground" in log and "take-off done" in log
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")  # t = 0 at the start point
    assert abs(rec.x[0, 0] - 0.3) < 0.1 and abs(rec.x[0, 1] - 0.2) < 0.1 and abs(rec.x[0, 2]) < 0.1
