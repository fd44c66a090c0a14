"""The control core beyond the paper's five scenarios (heading changes, any design heading, constant
and gusty disturbances, weak rotor, noise and delay): in-process, nonlinear truth, one test per claim of
docs/controller.md ("Beyond §5"). Scenarios live in config/scenarios/ and were written before tuning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_offboard.config import config_names
from quad_offboard.control import build_controller
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import simulate
from quad_offboard.vehicle.params import load_vehicle

SCENARIOS = config_names("scenarios")


def flown(scenario: str, preset: str, plant_kind: str = "thrust-torque", sc=None):
    sc = sc or load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    ctrl = build_controller(preset, est, plant_kind=plant_kind, heading_rad=math.radians(sc.heading_deg))
    return simulate(sc, ctrl, estimated=est)


def horizontal_rms(rec, t_from: float, t_to: float | None = None) -> float:
    sel = (rec.t >= t_from) & ((rec.t <= t_to) if t_to is not None else True)
    e = np.hypot(rec.x[sel, 0] - rec.y_d[sel, 2], rec.x[sel, 1] - rec.y_d[sel, 1])
    return float(np.sqrt(np.mean(e**2)))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_recommended_never_diverges_and_is_no_worse_than_pid(scenario):
    rec = compute_metrics(flown(scenario, "recommended"))
    pid = compute_metrics(flown(scenario, "pid"))
    assert not rec["diverged"] and not pid["diverged"], (rec.get("divergence"), pid.get("divergence"))
    if rec.get("rms_error_last4s_m") is not None:
        assert rec["rms_error_last4s_m"] <= pid["rms_error_last4s_m"], (rec, pid)


@pytest.mark.parametrize("scenario", ["figure8-wind", "figure8-rotor90"])
def test_constant_disturbance_rejected_within_8s(scenario):
    """A steady 0.4 N force or a rotor at 90 % from t = 4 s on the figure-8: back under 5 mm RMS within
    8 s of the event, altitude under 5 mm RMS (the fixed design keeps ~1 m)."""
    sc = load_scenario(scenario)
    t_event = min(ev.t_s for ev in sc.events)
    rec = flown(scenario, "recommended")
    assert horizontal_rms(rec, t_event + 8.0) < 5e-3
    m = compute_metrics(rec)
    assert m["altitude_rms_last4s_m"] < 5e-3
    fixed = compute_metrics(flown(scenario, "fixed"))
    assert fixed["rms_error_last4s_m"] > 0.2  # the disturbance is real: the nominal design does not reject it


def test_box_with_heading_turns():
    """Box waypoints while the heading turns 90 deg per leg: no divergence, RMS under 10 mm."""
    m = compute_metrics(flown("box-heading", "recommended"))
    assert not m["diverged"] and m["rms_error_last4s_m"] < 0.01


def test_full_turns_at_90_deg_per_s_while_translating():
    """Waypoints with a full heading turn per 4 s leg (90 deg/s) while moving: tracking stays millimetric."""
    import dataclasses

    sc = load_scenario("waypoints")
    pts = [[0.0, 0.0, -1.0, 0.0], [1.0, 0.0, -1.0, 360.0], [1.0, 1.0, -1.0, 720.0], [0.0, 1.0, -1.0, 1080.0],
           [0.0, 0.0, -1.0, 1440.0]]
    spin = dataclasses.replace(sc, reference={"type": "waypoints", "points": pts, "times_s": [0, 4, 8, 12, 16]},
                               duration_s=20.0,
                               initial_state=dataclasses.replace(sc.initial_state, position_m=(0.0, 0.0, -1.0)))
    rec = flown("", "recommended", sc=spin)
    m = compute_metrics(rec)
    assert not m["diverged"]
    assert horizontal_rms(rec, 1.0, 16.0) < 0.01  # during the turns


def test_design_at_45_deg_as_good_as_at_0():
    at0 = compute_metrics(flown("figure8", "recommended"))["rms_error_last4s_m"]
    at45 = compute_metrics(flown("figure8-heading45", "recommended"))["rms_error_last4s_m"]
    assert at45 <= 2.0 * at0


@pytest.mark.parametrize("scenario", ["box-heading", "figure8-wind", "figure8-rotor90", "figure8-gusts"])
def test_rate_plant_beyond_paper(scenario):
    """The same controller designed on the rate plant (fly --output rates) behind the PX4-like rate loop."""
    rec = compute_metrics(flown(scenario, "recommended", plant_kind="rates"))
    pid = compute_metrics(flown(scenario, "pid", plant_kind="rates"))
    assert not rec["diverged"] and rec["rms_error_last4s_m"] <= pid["rms_error_last4s_m"]


def test_delay_margin_at_least_30ms_with_20ms_motor_lag():
    """bench/delay_margin.py finds the margin by bisection; here the claim: with the SITL's 20 ms motor
    lag and 30 ms of measurement delay the circle still converges (RMS over the last 4 s < 5 cm)."""
    import dataclasses

    sc = load_scenario("circle")
    sc = dataclasses.replace(sc, truth=dataclasses.replace(sc.truth, motor_tau_s=0.02, delay_s=0.03))
    m = compute_metrics(flown("", "recommended", sc=sc))
    assert not m["diverged"] and m["rms_error_last4s_m"] < 0.05
