"""Delay compensation (quad_offboard/control/predictor.py): the prediction against the readable model
(vehicle/dynamics.py) for both plants, and real-time flights through a delaying relay that fail without
it and fly with it."""

from __future__ import annotations

import numpy as np
import pytest

from quad_offboard.control.predictor import DelayPredictor
from quad_offboard.service.faults import FaultCell, fly_through_impairment
from quad_offboard.vehicle.dynamics import dynamics, rate_plant_dynamics, rk4_step
from quad_offboard.vehicle.params import load_vehicle

P = load_vehicle("paper")


def reference(f, x, segments, h=0.0005):
    for u, d in segments:
        for _ in range(int(round(d / h))):
            x = rk4_step(lambda s, u=u: f(s, u), x, h)
    return x


def test_thrust_torque_prediction_is_eq5_under_the_commands_in_flight():
    pr = DelayPredictor(P, "thrust-torque")
    x = np.zeros(12)
    x[2], x[3], x[9], x[7] = -2.0, 0.1, 0.2, 0.5
    u0, u1, u2 = np.array([-5.9, 0, 0, 0]), np.array([-6.0, 0.01, -0.02, 0.001]), np.array([-5.5, -0.01, 0.02, 0])
    t = 10.0
    pr.sent(t - 0.08, u0)   # before the window: the command active when it opens
    pr.sent(t - 0.03, u1)
    pr.sent(t - 0.01, u2)
    got = pr.predict(x, t, 0.05)
    want = reference(lambda s, u: dynamics(s, u, P), x, [(u0, 0.02), (u1, 0.02), (u2, 0.01)])
    assert np.abs(got - want).max() < 1e-9
    assert np.array_equal(pr.predict(x, t, 0.0), x)  # no horizon: the measurement itself


def test_rate_plant_prediction_is_the_rate_plant_model():
    pr = DelayPredictor(P, "rates")
    x = np.zeros(9)
    x[3], x[6] = 0.1, 1.0
    u = np.array([-6.0, 0.1, 0.2, 0.3])
    pr.sent(9.97, u)
    got = pr.predict(x, 10.0, 0.03)
    want = reference(lambda s, uu: rate_plant_dynamics(s, uu, P), x, [(u, 0.03)])
    assert np.abs(got - want).max() < 1e-9


@pytest.mark.realtime
@pytest.mark.slow
def test_a_20_ms_link_each_way_flies_with_delay_compensation_and_tilts_without(tmp_path):
    # without compensation the vehicle tilts past the limit within 2 s of the circle: 6 s flown with it
    cell = FaultCell(delay_ms=20.0, jitter_ms=5.0, scenario="circle", duration_s=6, controller="recommended")
    off_cfg = tmp_path / "off.yaml"
    off_cfg.write_text("delay_compensation: off\n")
    on = fly_through_impairment(cell, tmp_path / "on")
    assert on.exit_code == 0 and on.completed and on.failsafe is None, on.message
    assert "delay compensation on" in (tmp_path / "on" / "log" / "fly.log").read_text()
    off = fly_through_impairment(cell, tmp_path / "off", extra_fly_args=("--config", str(off_cfg)))
    assert off.exit_code == 3 and off.failsafe is not None and off.failsafe.startswith("tilt"), off.message
