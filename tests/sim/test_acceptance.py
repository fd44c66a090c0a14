"""Acceptance on the NONLINEAR 110 % plant through the in-process simulator.

recommended: elevation overshoot < 1 %, t90 <= 3.0 s, steady-state error < 1 mm, pulse back within
2 cm in <= 4.0 s; elevation-persistent back within 2 cm in <= 6.5 s; circle RMS position error over the
last 4 s <= 1 mm and altitude RMS <= 1 mm while fixed stays >= 5 mm. paper: every scenario without NaN.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from quad_offboard.config import config_names
from quad_offboard.control import build_controller
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import simulate
from quad_offboard.vehicle.params import load_vehicle

SCENARIOS = config_names("scenarios")


@functools.cache
def run(scenario: str, preset: str):
    sc = load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    ctrl = build_controller(preset, est, heading_rad=np.radians(sc.heading_deg))
    rec = simulate(sc, ctrl, estimated=est)
    return rec, compute_metrics(rec)


def test_recommended_elevation():
    _, m = run("elevation", "recommended")
    assert not m["diverged"]
    assert m["overshoot_pct"] < 1.0
    assert m["t90_s"] is not None and m["t90_s"] <= 3.0
    assert m["steady_state_error_m"] < 1e-3
    assert m["disturbance_recovery_s"] is not None and m["disturbance_recovery_s"] <= 4.0


def test_recommended_elevation_persistent():
    _, m = run("elevation-persistent", "recommended")
    assert not m["diverged"]
    assert m["disturbance_recovery_s"] is not None and m["disturbance_recovery_s"] <= 6.5


def test_recommended_circle_beats_fixed():
    _, m = run("circle", "recommended")
    _, f = run("circle", "fixed")
    assert not m["diverged"] and not f["diverged"]
    assert m["rms_error_last4s_m"] <= 1e-3
    assert m["altitude_rms_last4s_m"] <= 1e-3
    assert f["rms_error_last4s_m"] >= 5e-3


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_paper_never_produces_nan(scenario):
    """The printed law runs every scenario to the end and stays numerically finite; where it flies the
    vehicle out of the envelope the simulator reports ``diverged`` and when, and flies on
    (docs/claims.md says where and how badly)."""
    rec, m = run(scenario, "paper")
    assert len(rec.t) > 0
    assert np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.y_m)) and np.all(np.isfinite(rec.e))
    for name, series in rec.diagnostics.items():
        assert np.all(np.isfinite(series)), name
    assert np.all(np.isfinite(rec.x))
    assert rec.t[-1] == pytest.approx(load_scenario(scenario).duration_s, abs=0.01)
    if m["diverged"]:
        assert 0.0 <= m["diverged_at_s"] < rec.t[-1]


def test_recommended_heading_90_no_false_alarm():
    """Another operating point (A_t changes, inputs reordered for the LDS): same accuracy, no alarm."""
    rec, m = run("heading", "recommended")
    assert not m["diverged"]
    assert m["rms_error_last4s_m"] <= 1e-3 and m["altitude_rms_last4s_m"] <= 1e-3
    assert np.max(rec.diagnostics["alarm"]) == 0.0
