"""Metrics on synthetic signals whose answers are known in closed form."""

import numpy as np
import pytest

from quad_offboard.logs.controller_log import FlightRecord
from quad_offboard.metrics import (
    MetricSpec,
    compute_metrics,
    metric_spec,
    path_metrics,
    step_metrics,
    time_entering_band_for_good,
)
from quad_offboard.scenario import load_scenario

T = np.arange(0, 12.0 + 1e-9, 0.004)


def first_order_step(t, t_step=1.0, tau=0.5, amp=-1.0):
    """y = amp (1 - exp(-(t - t_step)/tau)) after t_step: 10-90 % rise = tau ln 9, no overshoot."""
    return np.where(t >= t_step, amp * (1 - np.exp(-(t - t_step) / tau)), 0.0)


def test_first_order_step_figures():
    y = first_order_step(T)
    y_d = np.where(T >= 1.0, -1.0, 0.0)
    m = step_metrics(T, y, y_d, t_step=1.0)
    assert m["rise_time_s"] == pytest.approx(0.5 * np.log(9), abs=1e-4)
    assert m["t90_s"] == pytest.approx(0.5 * np.log(10), abs=1e-4)
    assert m["overshoot_pct"] == 0.0
    # |y - y1| = exp(-(t-1)/tau) < 0.02  <=>  t - 1 > tau ln 50
    assert m["settling_time_s"] == pytest.approx(0.5 * np.log(50), abs=0.005)
    ss = np.mean(np.exp(-(T[T >= 11.0] - 1.0) / 0.5))
    assert m["steady_state_error_m"] == pytest.approx(ss, rel=0.02)
    assert m["disturbance_peak_m"] is None and m["disturbance_recovery_s"] is None


def test_overshoot_and_disturbance_recovery():
    # underdamped second order: overshoot exp(-zeta pi / sqrt(1 - zeta^2))
    zeta, wn = 0.5, 4.0
    wd = wn * np.sqrt(1 - zeta**2)
    s = np.clip(T - 1.0, 0, None)
    y = -(1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * s)))
    # disturbance at 6 s: a 0.1 m bump decaying with tau = 0.25 s -> back within 2 cm after 0.25 ln 5
    bump = np.where(T >= 6.0, 0.1 * np.exp(-(T - 6.0) / 0.25), 0.0)
    y = y + bump
    y_d = np.where(T >= 1.0, -1.0, 0.0)
    m = step_metrics(T, y, y_d, t_step=1.0, t_disturbance=6.0)
    assert m["overshoot_pct"] == pytest.approx(100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2)), rel=1e-3)
    assert m["disturbance_peak_m"] == pytest.approx(0.1, abs=1e-3)
    assert m["disturbance_recovery_s"] == pytest.approx(0.25 * np.log(5), abs=0.005)


def test_step_never_reached_gives_none():
    y = 0.5 * first_order_step(T)  # stalls at half the step
    m = step_metrics(T, y, np.where(T >= 1.0, -1.0, 0.0), t_step=1.0)
    assert m["t90_s"] is None and m["rise_time_s"] is None and m["settling_time_s"] is None
    assert m["steady_state_error_m"] == pytest.approx(0.5, abs=1e-3)


def test_band_entry_requires_staying_inside():
    t = np.arange(0, 10, 0.1)
    err = np.where((t > 2) & (t < 5), 0.0, 1.0)  # inside only for a while, leaves again
    assert time_entering_band_for_good(t, err, 0.5, 0.0) is None
    err2 = np.where(t < 3.05, 1.0, 0.0)
    assert time_entering_band_for_good(t, err2, 0.5, 0.0) == pytest.approx(3.1)


def test_path_figures_on_decaying_circle_error():
    t = np.arange(0, 20 + 1e-9, 0.004)
    w = 2 * np.pi / 4
    pos_d = np.column_stack([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), np.zeros_like(t)])
    err0, tau = 0.15 * np.sqrt(2), 1.0
    e = err0 * np.exp(-t / tau)
    pos = pos_d + np.column_stack([e / np.sqrt(2), e / np.sqrt(2), 0.003 * np.ones_like(t)])
    m = path_metrics(t, pos, pos_d)
    assert m["max_error_m"] == pytest.approx(err0)
    assert m["error_at_3s_m"] == pytest.approx(err0 * np.exp(-3.0), rel=1e-6)
    assert m["time_to_1cm_s"] == pytest.approx(tau * np.log(err0 / 0.01), abs=0.005)
    last = t > 16.0
    assert m["rms_error_last4s_m"] == pytest.approx(np.sqrt(np.mean(e[last] ** 2)), rel=1e-9)
    assert m["altitude_rms_last4s_m"] == pytest.approx(0.003)


def test_short_path_run_leaves_window_figures_undetermined():
    t = np.arange(0, 2, 0.01)
    m = path_metrics(t, np.zeros((t.size, 3)), np.zeros((t.size, 3)))
    assert m["error_at_3s_m"] is None and m["rms_error_last4s_m"] is None
    assert m["time_to_1cm_s"] == 0.0


def test_metric_spec_from_scenarios():
    s = metric_spec(load_scenario("elevation"))
    assert (s.kind, s.t_step_s, s.t_disturbance_s, s.axis) == ("step", 1.0, 6.0, "z")
    p = metric_spec(load_scenario("payload"))
    assert p.kind == "path" and p.t_disturbance_s is None  # a mass step is not a force disturbance
    assert MetricSpec.from_dict(s.as_dict()) == s


def test_compute_metrics_on_record_keys():
    n = T.size
    y = np.zeros((n, 4))
    y[:, 0] = first_order_step(T)
    y_d = np.zeros((n, 4))
    y_d[:, 0] = np.where(T >= 1.0, -1.0, 0.0)
    x = np.zeros((n, 12))
    x[:, 2] = y[:, 0]
    rec = FlightRecord(meta={"scenario": "syn", "controller": "c",
                             "metric_spec": MetricSpec("step", "syn", 1.0, None).as_dict()},
                       t=T, x=x, y=y, y_m=y_d, y_d=y_d, e=y - y_d, r=y_d, u=np.zeros((n, 4)))
    m = compute_metrics(rec)
    assert set(m) >= {"scenario", "controller", "diverged", "rise_time_s", "t90_s", "overshoot_pct",
                      "settling_time_s", "steady_state_error_m", "disturbance_peak_m",
                      "disturbance_recovery_s"}
    assert m["scenario"] == "syn" and m["diverged"] is False
    assert m["t90_s"] == pytest.approx(0.5 * np.log(10), abs=1e-4)
