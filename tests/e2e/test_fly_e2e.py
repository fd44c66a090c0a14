"""End to end: ``quad-offboard fly`` against the bundled SITL, both real processes on loopback UDP.

The SITL runs in lockstep (docs/lockstep.md) so a 12-20 s scenario takes a few wall seconds; the app
binds a free port (udpin://127.0.0.1:PORT) and the SITL is told to send there. Each test bounds its
processes with timeouts and kills them on every exit.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from _fly_harness import wait_rows

from quad_offboard.logs.controller_log import read_controller_log
from quad_offboard.service.sitl_process import SitlProcess, start_sitl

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


@pytest.fixture
def sitl_factory(tmp_path):
    """Start ``quad-sitl --lockstep --scenario S`` with ideal motors (motor_tau_s 0, like the truth of
    ``simulate``; the SITL's default 20 ms motor lag alone moves the circle's RMS by about 6 %)."""
    started: list[SitlProcess] = []
    ideal = tmp_path / "sitl-ideal-motors.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")

    def start(scenario: str, lockstep: bool = True, extra: tuple[str, ...] = ()) -> SitlProcess:
        log = tmp_path / f"sitl{len(started)}.log"
        sitl = start_sitl(scenario, lockstep=lockstep, extra=("--config", str(ideal), *extra), log_path=log)
        started.append(sitl)
        return sitl

    yield start
    for s in started:
        s.stop()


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
    assert doc["latency_p99_ms"] < 50.0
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
def test_sitl_killed_mid_flight_is_detected_by_the_link_watchdog(sitl_factory, tmp_path):
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        os.kill(sitl.proc.pid, signal.SIGKILL)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 4, err[-2000:]
    assert "link to the autopilot lost" in err and "telemetry timeout" in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe_kind"] == "telemetry"
    # the watchdog's own account (lockstep: wall silence against lockstep_link_timeout_s, polled every
    # 10 ms): it fired on the silence, not earlier, and at its first look past the limit
    silent, limit = map(float, re.search(r"nothing from the autopilot for ([0-9.]+) s of wall time in lockstep "
                                         r"\(limit ([0-9.]+) s\)", err).groups())
    assert limit < silent < limit + 0.1, (silent, limit)
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")  # complete: summary written
    assert rec.summary["failsafe"].startswith("telemetry") and len(rec) == doc["ticks"] >= 300
    assert "telemetry timeout" in (tmp_path / "log" / "fly.log").read_text()
    from pymavlink import mavutil  # the .tlog reads to its end, with the flight's setpoints in it

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    types = set()
    while (msg := tlog.recv_match()) is not None:
        types.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG"} <= types


@pytest.mark.slow
def test_frozen_telemetry_makes_the_supervisor_land(sitl_factory, tmp_path):
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        os.kill(sitl.proc.pid, signal.SIGSTOP)  # the autopilot freezes: no telemetry, no answers
        time.sleep(0.8)
        os.kill(sitl.proc.pid, signal.SIGCONT)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
        os.kill(sitl.proc.pid, signal.SIGCONT)
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert fly.returncode == 3, err[-2000:]
    assert doc["failsafe_kind"] == "telemetry" and doc["hand_back_confirmed"] is True
    assert "LAND confirmed" in (tmp_path / "log" / "fly.log").read_text() or "land confirmed" in \
        (tmp_path / "log" / "fly.log").read_text()


@pytest.mark.slow
def test_geofence_breach_commands_hold(sitl_factory, tmp_path):
    cfg = tmp_path / "tight.yaml"
    cfg.write_text("safety:\n  geofence_half_extent_m: [2.0, 0.3]\n")
    sitl = sitl_factory("circle")
    proc, doc = run_fly(sitl, "circle", tmp_path, "--config", str(cfg), controller=SUPERVISED)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert doc["failsafe_kind"] == "geofence"
    east = float(re.search(r"east ([+-]\d+\.\d+) m", doc["failsafe"]).group(1))
    assert abs(east) >= 0.295
    assert doc["hand_back_confirmed"] is True
    assert "hold" in doc["failsafe"]
    assert "mode HOLD confirmed" in (tmp_path / "log" / "fly.log").read_text()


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


def _processes_with(text: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.slow
def test_demo_on_sigterm_lands_and_stops_its_sitl(tmp_path):
    log = tmp_path / "demo"
    demo = subprocess.Popen([sys.executable, "-m", "quad_offboard", "demo", "--headless", "--lockstep",
                             "--controller", SUPERVISED, "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        wait_rows(log / "controller_log.csv", 200, 60, demo)
        ready = next(line for line in (log / "fly.log").read_text().splitlines() if "link open" in line)
        port = re.search(r"udpin://127\.0\.0\.1:(\d+)", ready).group(1)
        assert _processes_with(f"--offboard-remote {port}"), "the SITL child should be running"
        demo.send_signal(signal.SIGTERM)
        out, err = demo.communicate(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 143, err[-2000:]
    text = (log / "fly.log").read_text()
    assert "SIGTERM received" in text and "mode LAND confirmed in the heartbeat" in text
    assert not _processes_with(f"--offboard-remote {port}"), "the SITL child must be stopped"


@pytest.mark.slow
def test_real_time_flight_keeps_its_deadline_grid(sitl_factory, tmp_path):
    """Not lockstep: the SITL runs on the wall clock, the loop on absolute deadlines (no drift)."""
    sitl = sitl_factory("hover", lockstep=False)
    cmd = [a for a in fly_command(sitl, "hover", tmp_path, "--duration", "2", controller=SUPERVISED)
           if a != "--lockstep"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=FLY_TIMEOUT_S,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["lockstep"] is False and doc["failsafe"] is None
    assert doc["ticks"] + doc["timing"]["loop_overruns"] == 501  # t = 0, 4 ms, ..., 2 s
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    span_ms = float(np.nansum(rec.timing["loop_dt_ms"]))  # wall time from the first to the last tick
    assert span_ms == pytest.approx(2000.0, abs=15.0)  # the grid, not 500 x (4 ms + lateness)


@pytest.mark.slow
def test_adaptation_bound_alarm_holds_when_configured(sitl_factory, tmp_path):
    """||Theta - Theta_0|| above ``theta_dev_max`` is an adaptation alarm; here configured to hold."""
    cfg = tmp_path / "alarm.yaml"
    cfg.write_text("safety:\n  theta_dev_max: 0.005\n  on_adaptation_alarm: hold\n")
    sitl = sitl_factory("circle")
    proc, doc = run_fly(sitl, "circle", tmp_path, "--config", str(cfg))
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert doc["failsafe_kind"] == "adaptation" and "above 0.005" in doc["failsafe"]
    assert doc["hand_back_confirmed"] is True and doc["ticks"] < 1000
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    # the tick whose parameters crossed the bound was not sent: every flown tick is within it
    assert 0 < rec.diagnostics["theta_dev_norm"].max() <= 0.005


@pytest.mark.slow
def test_an_intruder_on_the_app_port_cannot_take_the_link(sitl_factory, tmp_path):
    """While ``fly`` flies, another local process sends the app's udpin port random bytes, truncated and
    bad-CRC frames and valid heartbeats of another autopilot and of a camera (tests/link/hostile_sender.py):
    the flight completes with the same figures as ``simulate`` (lockstep is deterministic) and the
    intruder receives nothing."""
    sitl = sitl_factory("elevation")
    fly = subprocess.Popen(fly_command(sitl, "elevation", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    intruder = None
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 50, 60, fly)
        port = int(sitl.url.rsplit(":", 1)[1])
        intruder = subprocess.Popen([sys.executable, str(HOSTILE_SENDER),
                                     "--port", str(port), "--duration", "60", "--period", "0.005"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _, err = fly.communicate(timeout=FLY_TIMEOUT_S)
    finally:
        if fly.poll() is None:
            fly.kill()
        if intruder is not None:
            intruder.send_signal(signal.SIGINT)
    out, ierr = intruder.communicate(timeout=10)
    assert fly.returncode == 0, err[-3000:]
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe"] is None and doc["completed"] and doc["hand_back_confirmed"], doc
    assert_metrics_agree(doc, simulate_metrics("elevation", SUPERVISED))
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, ierr[-2000:]
    summary = json.loads(lines[-1])
    assert sum(summary["sent"].values()) > 200 and summary["received"] == 0, summary


@pytest.mark.slow
def test_a_ground_station_taking_over_mid_flight_stops_the_app(sitl_factory, tmp_path):
    """A ground station switches the autopilot to HOLD mid-flight: ``fly`` freezes adaptation (no
    controller row after it), commands nothing (no hand-back), never re-engages, exits 6 and says why."""
    from pymavlink import mavutil

    sitl = sitl_factory("circle")
    sitl_port = int(re.search(r"offboard=127\.0\.0\.1:(\d+)->", sitl.ready_line).group(1))
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl_port}", source_system=255, source_component=190,
                                     dialect="common")
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 300, 60, fly)
        m = gcs.mav
        m.heartbeat_send(m.MAV_TYPE_GCS if hasattr(m, "MAV_TYPE_GCS") else 6, 8, 0, 0, 4)
        # DO_SET_MODE: custom mode, PX4 main mode 4 (AUTO) sub mode 3 (LOITER = Hold)
        m.command_long_send(1, 1, 176, 0, 1 | 128, 4, 3, 0, 0, 0, 0)
        _, err = fly.communicate(timeout=30)
    finally:
        if fly.poll() is None:
            fly.kill()
        gcs.close()
    assert fly.returncode == 6, err[-3000:]
    assert "the autopilot left OFFBOARD (now LOITER)" in err and "nothing commanded since" in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert doc["failsafe"] is None and doc["stopped_by"].startswith("takeover:")
    assert doc["hand_back_confirmed"] is None and not doc["completed"]
    rec = read_controller_log(tmp_path / "log" / "controller_log.csv")
    assert len(rec) == doc["ticks"] and rec.summary["stopped_by"].startswith("takeover:")
    assert "handed back" not in (tmp_path / "log" / "fly.log").read_text()
    modes = re.findall(r"mode (\S+) -> (\S+) at sim", (tmp_path / "sitl0.log").read_text())
    after = modes[modes.index(("OFFBOARD", "AUTO.LOITER")) + 1:]
    assert all(dst != "OFFBOARD" for _src, dst in after), modes  # never re-engaged


@pytest.mark.slow
def test_kill_9_of_fly_mid_flight_leaves_every_log_readable_to_its_last_row(sitl_factory, tmp_path):
    """Crash safety: ``fly`` killed with SIGKILL mid-flight (no handler, no flush at exit). The controller
    log reads back (no summary, as the flight never ended) with every row written before the kill
    complete, the .tlog reads to its end, fly.log has what came before the kill."""
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    log_csv = tmp_path / "log" / "controller_log.csv"
    try:
        wait_rows(log_csv, 600, 60, fly)
        seen = log_csv.read_text().count("\n")
        os.kill(fly.pid, signal.SIGKILL)
        fly.wait(timeout=10)
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == -signal.SIGKILL
    rec = read_controller_log(log_csv)
    assert len(rec) >= 500
    assert not rec.summary  # the summary row is written at the end of a flight, which never came
    assert np.all(np.isfinite(rec.t)) and np.all(np.diff(rec.t) > 0)
    text = log_csv.read_text()
    assert text.endswith("\n") and text.count("\n") >= seen  # rows are written whole, line by line
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    n = 0
    while tlog.recv_match() is not None:
        n += 1
    assert n > 1000
    assert "scenario t = 0" in (tmp_path / "log" / "fly.log").read_text()


@pytest.mark.slow
def test_absurd_state_spoofed_under_the_autopilot_ids_fails_safe_never_a_nonfinite_setpoint(sitl_factory,
                                                                                         tmp_path):
    """App-end fuzz: besides garbage and foreign heartbeats, ODOMETRY under the autopilot's own ids from
    another address with NaN / Inf / 1e30 and stale or future stamps. ``fly`` never sends a non-finite
    setpoint, and the flight's figures are those of ``simulate`` (the spoofer is dropped)."""
    sitl = sitl_factory("circle")
    fly = subprocess.Popen(fly_command(sitl, "circle", tmp_path, controller=SUPERVISED),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    go = tmp_path / "go"
    port = int(sitl.url.rsplit(":", 1)[1])
    # started now (its imports take a while), flooding once the flight is under way
    intruder = subprocess.Popen([sys.executable, str(HOSTILE_SENDER),
                                 "--port", str(port), "--duration", "60", "--period", "0.002", "--spoof",
                                 "--go-file", str(go)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_rows(tmp_path / "log" / "controller_log.csv", 100, 60, fly)
        go.touch()
        _, err = fly.communicate(timeout=FLY_TIMEOUT_S)
    finally:
        if fly.poll() is None:
            fly.kill()
        intruder.send_signal(signal.SIGINT)
    out, _ = intruder.communicate(timeout=10)
    summary = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert summary["sent"]["spoofed_state"] >= 50, (summary, err[-1500:])
    # the autopilot's ids from another address are dropped before any listener: the flight goes on as if
    # nothing were sent, and the spoofer gets nothing back
    assert fly.returncode == 0, err[-3000:]
    assert summary["received"] == 0 and "Traceback" not in err
    doc = json.loads((tmp_path / "fly.json").read_text())
    assert_metrics_agree(doc, simulate_metrics("circle", SUPERVISED))
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    setpoints = 0
    while (msg := tlog.recv_match(type="SET_ACTUATOR_CONTROL_TARGET")) is not None:
        setpoints += 1
        assert all(math.isfinite(c) for c in msg.controls), msg
    assert setpoints > 100
