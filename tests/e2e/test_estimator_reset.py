"""Estimator frame resets: the jump is taken out of the controller's state, never chased.

Unit level: the frame maths (quad_offboard/vehicle/frames.py) and the detector on synthetic telemetry;
end to end: the bundled SITL resets its estimator mid-circle (ODOMETRY reset_counter) and the lockstep
flight equals ``simulate``'s circle, while the same flight with re-basing off does not.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link.telemetry import TelemetryState
from quad_offboard.service.estimator import EstimatorFrame
from quad_offboard.vehicle.frames import FrameShift, detect_reset


def _circle_state(t: float) -> np.ndarray:
    """A vehicle on a 2 m circle at 1 rad/s, turning with it: position, heading and their rates."""
    x = np.zeros(12)
    x[0:3] = [2 * math.cos(t), 2 * math.sin(t), -10.0]
    x[5] = math.atan2(math.sin(t + 1.0), math.cos(t + 1.0))
    x[6:9] = [-2 * math.sin(t), 2 * math.cos(t), 0.0]
    x[11] = 1.0
    return x


def test_frame_shift_round_trip_and_composition():
    rng = np.random.default_rng(1)
    x = rng.normal(size=12)
    a, b = FrameShift(0.7, (1.0, -2.0, 0.3), 1), FrameShift(-2.1, (0.5, 4.0, -1.0), 1)
    assert np.allclose(a.to_flight(a.to_autopilot(x))[[0, 1, 2, 6, 7, 8]], x[[0, 1, 2, 6, 7, 8]])
    ab = a.then(b)
    assert np.allclose(ab.to_autopilot(x)[0:9], b.to_autopilot(a.to_autopilot(x))[0:9])
    assert ab.count == 2
    # roll, pitch and the rates are untouched by a turn of the world about z
    assert np.array_equal(ab.to_autopilot(x)[[3, 4, 9, 10, 11]], x[[3, 4, 9, 10, 11]])


def test_no_reset_is_seen_in_ordinary_flight_even_with_noise():
    rng = np.random.default_rng(2)
    frame = EstimatorFrame()
    for k in range(2500):  # 10 s at 250 Hz
        t = k * 0.004
        x = _circle_state(t) + np.r_[0.02 * rng.normal(size=3), 0.01 * rng.normal(size=3),
                                     0.05 * rng.normal(size=6)]
        out, event = frame.observe(x, t)
        assert event is None and out is x
    assert not frame.events


@pytest.mark.parametrize("counted", [True, False])
def test_a_reset_is_taken_out_of_the_state(counted):
    """The autopilot's frame jumps by 3 m and turns 40 deg at t = 2 s; the re-based state stays the
    vehicle's (to the prediction error of the trapezoidal rule, micrometres at 250 Hz)."""
    jump = FrameShift(math.radians(40.0), (3.0, -1.5, 0.5), 1)
    frame = EstimatorFrame()
    worst = 0.0
    for k in range(1000):
        t = k * 0.004
        truth = _circle_state(t)
        reported = jump.to_autopilot(truth) if t >= 2.0 else truth
        counter = (1 if t >= 2.0 else 0) if counted else None
        out, event = frame.observe(reported, t, counter)
        if event is not None:
            assert abs(t - 2.0) < 1e-9 and event.counted == counted
            assert "re-based" in event.describe()
        err = np.abs(out - truth)
        err[5] = abs(math.remainder(out[5] - truth[5], 2 * math.pi))
        worst = max(worst, float(err[[0, 1, 2, 5, 6, 7, 8]].max()))
    assert len(frame.events) == 1
    assert worst < 1e-4, worst


def test_a_small_counted_reset_is_re_based_an_uncounted_one_is_not_seen():
    small = FrameShift(0.0, (0.2, 0.0, 0.0), 1)
    prev, new = _circle_state(0.0), small.to_autopilot(_circle_state(0.004))
    assert detect_reset(prev, 0.0, new, 0.004, counted=False) is None  # within what a vehicle can do
    j = detect_reset(prev, 0.0, new, 0.004, counted=True)
    assert j is not None and np.allclose(j.offset_m, (0.2, 0.0, 0.0), atol=1e-5)


def _msg(builder, *args):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    m = getattr(mav, builder)(*args)
    m.pack(mav)
    return m


class _Source:
    def add_listener(self, cb):
        return lambda: None


def test_telemetry_drops_non_finite_and_absurd_state_messages():
    tel = TelemetryState(_Source())  # type: ignore[arg-type]
    tel.handle(_msg("local_position_ned_encode", 1000, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0), now=1.0)
    tel.handle(_msg("attitude_encode", 1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0), now=1.0)
    before = tel.x_p.copy()
    for bad in (math.nan, math.inf, 1e30):
        tel.handle(_msg("local_position_ned_encode", 1004, bad, 2.0, -10.0, 0.0, 0.0, 0.0), now=1.004)
        tel.handle(_msg("attitude_encode", 1004, 0.0, bad, 0.5, 0.0, 0.0, 0.0), now=1.004)
    tel.handle(_msg("attitude_quaternion_encode", 1004, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), now=1.004)
    assert np.array_equal(tel.x_p, before)
    assert tel.rejected["LOCAL_POSITION_NED non-finite value"] == 2
    assert tel.rejected["LOCAL_POSITION_NED absurd value"] == 1
    assert tel.rejected["ATTITUDE non-finite value"] == 2 and tel.rejected["ATTITUDE absurd value"] == 1
    assert tel.rejected["ATTITUDE_QUATERNION bad quaternion"] == 1
    tel.handle(_msg("local_position_ned_encode", 1008, 1.1, 2.0, -10.0, 0.0, 0.0, 0.0), now=1.008)
    assert tel.x_p[0] == pytest.approx(1.1)  # good data is taken again at once


#: the bundled circle with an estimator reset at 8 s (3 m, 25 deg) appended
RESET = "estimator_resets:\n  - {t_s: 8.0, shift_m: [3.0, -2.0, 0.5], yaw_deg: 25.0}\n"


@pytest.mark.slow
def test_sitl_estimator_reset_mid_circle_is_flown_through(tmp_path):
    from _fly_harness import assert_metrics_agree, simulate_metrics

    from quad_offboard.config import resolve_config
    from quad_offboard.scenario import load_scenario
    from quad_offboard.service.sitl_process import start_sitl

    path = tmp_path / "circle-estimator-reset.yaml"
    path.write_text(resolve_config("circle", "scenarios").read_text() + RESET)
    assert load_scenario(path).estimator_resets
    ideal = tmp_path / "ideal.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")
    docs = {}
    # re-based, the whole circle (its figures are simulate's); ignored, 2 s past the reset show its effect
    for mode, duration in (("rebase", ()), ("ignore", ("--duration", "10"))):
        cfg = tmp_path / f"{mode}.yaml"
        cfg.write_text(f"estimator_reset: {mode}\nsafety:\n  telemetry_timeout_s: 1.0\n")
        sitl = start_sitl(str(path), lockstep=True, extra=("--config", str(ideal)),
                          log_path=tmp_path / f"sitl-{mode}.log")
        try:
            proc = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url,
                                   "--scenario", str(path), "--lockstep", "--headless", "--end", "hold",
                                   "--config", str(cfg), "--json", str(tmp_path / f"{mode}.json"), *duration],
                                  capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL)
        finally:
            sitl.stop()
        docs[mode] = json.loads((tmp_path / f"{mode}.json").read_text())
        docs[mode]["stderr"] = proc.stderr
    ok = docs["rebase"]
    assert ok["completed"] and ok["failsafe"] is None, ok["stderr"][-3000:]
    assert ok["estimator_resets"] == 1
    assert "estimator reset at vehicle t=" in ok["stderr"] and "ODOMETRY reset_counter" in ok["stderr"]
    assert_metrics_agree(ok, simulate_metrics("circle"))  # as if nothing had happened
    bad = docs["ignore"]
    assert bad["estimator_resets"] == 0
    # flown as it comes, the 3.6 m jump is a tracking error of its size
    assert bad["failsafe"] is not None or bad["max_error_m"] > 2.0, bad
