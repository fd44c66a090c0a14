"""The one compiled truth stepper (quad_offboard/vehicle/truth.py) against the readable
specification (quad_offboard/vehicle/dynamics.py: eq. 4, eq. 5, RK4), its plain-Python fallback, and the
two users: ``simulate`` (figures unchanged) and the SITL's ``TruthVehicle``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from quad_offboard.control import build_controller
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import Event, TruthSpec, disturbance_at, disturbance_rows, load_scenario
from quad_offboard.sim.closed_loop import simulate
from quad_offboard.vehicle import (
    dynamics,
    euler_rates_to_body_rates,
    inverse_motor_map,
    load_vehicle,
    motor_map,
    net_rotor_speed,
    rk4_step,
    rotation_matrix,
)
from quad_offboard.vehicle.truth import (
    N_OUT,
    OUT_U,
    DisturbanceSchedule,
    TruthStepper,
    truth_substeps,
)
from sitl.vehicle import DragConfig, TruthVehicle, physics_config_from_dict

P = load_vehicle("paper").scaled(1.1, 1.1)
DRAG = DragConfig(linear_n_s_m=(0.3, 0.25, 0.5), quadratic_n_s2_m2=(0.05, 0.04, 0.1),
                  angular_nm_s_rad=(0.001, 0.002, 0.003))
EVENTS = (Event(t_s=0.1, kind="force_pulse", value=(1.0, -0.5, 0.3), duration_s=0.05),
          Event(t_s=0.12, kind="torque_step", value=(0.01, -0.02, 0.003)),
          Event(t_s=0.15, kind="mass_step", value=(1.2,)),
          Event(t_s=0.2, kind="motor_efficiency", value=(3, 0.7)))


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    x = np.concatenate([rng.normal(0, 5, 3), rng.uniform(-1.2, 1.2, 3), rng.normal(0, 3, 3), rng.normal(0, 2, 3)])
    u = np.array([-rng.uniform(0, 12), *rng.normal(0, 0.3, 3)])
    row = np.concatenate([rng.normal(0, 2, 3), rng.normal(0, 0.05, 3), [rng.uniform(0.5, 2.0)],
                          rng.uniform(0.3, 1.0, 4)])
    return x, u, float(rng.normal(0, 200)), row


def readable_drag(x: np.ndarray, wind: np.ndarray, d: DragConfig) -> tuple[np.ndarray, np.ndarray]:
    """sitl/vehicle.py's drag as it was written before the compiled stepper (the readable form)."""
    R = rotation_matrix(x[3], x[4], x[5])
    v_b = R.T @ (x[6:9] - wind)
    f_b = -np.asarray(d.linear_n_s_m) * v_b - np.asarray(d.quadratic_n_s2_m2) * np.abs(v_b) * v_b
    return R @ f_b, -np.asarray(d.angular_nm_s_rad) * euler_rates_to_body_rates(x[3], x[4], x[9:12])


def test_derivative_and_rk4_equal_the_readable_eq5():
    st = TruthStepper(P)
    rng = np.random.default_rng(7)
    for _ in range(200):
        x, u, om, row = random_case(rng)
        pm = P.scaled(row[6], 1.0)
        ref = dynamics(x, u, pm, om, row[0:3], row[3:6])
        assert rel_err(st.derivative(x, u, om, row), ref) < 1e-12
        xr = rk4_step(lambda s, u=u, pm=pm, om=om, row=row: dynamics(s, u, pm, om, row[0:3], row[3:6]), x, 1e-3)
        assert rel_err(st.rk4(x, u, om, 1e-3, row), xr) < 1e-12


def test_drag_on_the_air_relative_velocity():
    st = TruthStepper(P, drag=DRAG)
    rng = np.random.default_rng(8)
    for _ in range(100):
        x, u, om, row = random_case(rng)
        wind = rng.normal(0, 4, 3)
        force, torque = readable_drag(x, wind, DRAG)
        ref = dynamics(x, u, P.scaled(row[6], 1.0), om, row[0:3] + force, row[3:6] + torque)
        assert rel_err(st.derivative(x, u, om, row, wind), ref) < 1e-12
    # moving with the air, translational drag vanishes; no coefficients at all: exactly eq. 5
    x, u, om, row = random_case(rng)
    st_t = TruthStepper(P, drag=DragConfig(linear_n_s_m=DRAG.linear_n_s_m, quadratic_n_s2_m2=DRAG.quadratic_n_s2_m2))
    ref = dynamics(x, u, P.scaled(row[6], 1.0), om, row[0:3], row[3:6])
    assert rel_err(st_t.derivative(x, u, om, row, x[6:9]), ref) < 1e-12
    assert np.array_equal(TruthStepper(P, drag=DragConfig()).derivative(x, u, om, row, x[6:9] + 1.0),
                          TruthStepper(P).derivative(x, u, om, row))


def test_motor_map_saturation_and_efficiency():
    st = TruthStepper(P)
    rng = np.random.default_rng(9)
    for _ in range(200):
        u = np.array([-rng.uniform(-2, 1.3 * P.thrust_max_n), *rng.normal(0, 0.5 * P.roll_torque_max_nm, 2),
                      rng.normal(0, 0.5 * P.yaw_torque_max_nm)])
        w = st.motor_command(u)
        assert rel_err(w, inverse_motor_map(u, P, saturate=True)) < 1e-9
        assert np.all(w >= P.rotor_speed_min - 1e-9) and np.all(w <= P.rotor_speed_max + 1e-9)
        eff = rng.uniform(0.2, 1.0, 4)
        row = np.concatenate([np.zeros(6), [1.0], eff])
        rotor = np.zeros(4)
        om = st.motor_step(rotor, 1e-3, row)  # tau = 0: the rotors are the command
        assert np.array_equal(rotor, st.out[8:12])
        assert rel_err(st.out[OUT_U:OUT_U + 4], motor_map(rotor * np.sqrt(eff), P)) < 1e-12
        assert om == pytest.approx(net_rotor_speed(rotor), rel=1e-14, abs=1e-9)
    # achievable wrenches come back exactly
    u = np.array([-P.hover_thrust_n, 0.01, -0.02, 0.001])
    rotor = np.zeros(4)
    st.motor_command(u)
    st.motor_step(rotor, 1e-3)
    assert rel_err(st.out[OUT_U:OUT_U + 4], u) < 1e-12


def test_first_order_motor_lag_is_the_exact_exponential():
    tau, h = 0.02, 1e-3
    st = TruthStepper(P, motor_tau_s=tau)
    w_cmd = st.motor_command(np.array([-P.hover_thrust_n, 0.0, 0.0, 0.0]))
    rotor = np.full(4, 100.0)
    for _ in range(37):
        st.motor_step(rotor, h)
    np.testing.assert_allclose(rotor, w_cmd + (100.0 - w_cmd) * math.exp(-37 * h / tau), rtol=1e-12)


def test_substeps_equal_the_readable_loop_with_events_and_guard():
    st = TruthStepper(P, motor_tau_s=0.02, drag=DRAG, z_guard=-0.5)
    h, n = 1e-3, 300
    t = (np.arange(n) + 0.5) * h
    rows = disturbance_rows(EVENTS, t)
    wind = np.tile([2.0, -1.0, 0.3], (n, 1))
    x0 = np.zeros(12)
    x0[2], x0[3], x0[10] = -20.0, 0.1, 0.3
    u_cmd = np.array([-1.05 * P.hover_thrust_n, 0.003, -0.002, 0.0005])
    x, rotor = x0.copy(), np.full(4, 500.0)
    assert truth_substeps(st.tc, x, rotor, u_cmd, rows, wind, h, n, st.out) == n
    # the readable path: lag, eq. 4 with efficiency, eq. 5 with drag, RK4 (sitl/vehicle.py before the compiled stepper)
    xr, wr = x0.copy(), np.full(4, 500.0)
    w_cmd = inverse_motor_map(u_cmd, P)
    alpha = 1.0 - math.exp(-h / 0.02)
    for i in range(n):
        d = disturbance_at(EVENTS, t[i])
        wr = wr + alpha * (w_cmd - wr)
        ua, om, pm = motor_map(wr * np.sqrt(d.motor_efficiency), P), net_rotor_speed(wr), P.scaled(d.mass_factor, 1.0)

        def f(s, ua=ua, om=om, pm=pm, d=d, i=i):
            force, torque = readable_drag(s, wind[i], DRAG)
            return dynamics(s, ua, pm, om, d.force_ned + force, d.torque_body + torque)

        xr = rk4_step(f, xr, h)
    assert rel_err(x, xr) < 1e-10 and rel_err(rotor, wr) < 1e-12
    # the guard: falling towards z = -0.5 stops before the sub-step that reaches it, leaving no trace
    x = np.zeros(12)
    x[2], x[8] = -0.52, 5.0
    rotor = np.zeros(4)
    done = truth_substeps(st.tc, x, rotor, np.zeros(4), rows[:1], wind[:1], h, 10, st.out)
    assert 0 < done < 10 and x[2] < -0.5 and x[2] + 5.0 * h >= -0.5 - 1e-3
    rotor_before = rotor.copy()
    assert truth_substeps(st.tc, x, rotor, np.zeros(4), rows[:1], wind[:1], h, 10, st.out) == 0
    assert np.array_equal(rotor, rotor_before)


def test_disturbance_rows_and_schedule_equal_disturbance_at():
    t = np.linspace(0.0, 0.3, 3001)
    rows = disturbance_rows(EVENTS, t)
    sched = DisturbanceSchedule(EVENTS)
    for i, ti in enumerate(t):
        d = disturbance_at(EVENTS, ti)
        ref = np.concatenate([d.force_ned, d.torque_body, [d.mass_factor], d.motor_efficiency])
        assert np.array_equal(rows[i], ref)
        got = sched.rows(t[i:i + 4])
        assert np.array_equal(got, rows[i:i + 4] if got.shape[0] > 1 else rows[i:i + 1])
        assert got.shape[0] == 1 or len(np.unique(got, axis=0)) > 1


# figures of `simulate` with the paper's law as printed (a preset that never changes), recorded when the
# compiled truth replaced the Python RK4 one: they pin the truth model, not a tuning
REFERENCE_FIGURES = {("elevation", "steady_state_error_m"): 0.19295516856513917,
                     ("elevation-persistent", "disturbance_peak_m"): 0.8977107893428837,
                     ("waypoints", "rms_error_last4s_m"): 0.003742341151844458}


@pytest.mark.parametrize(("scenario", "metric"), sorted(REFERENCE_FIGURES))
def test_simulate_figures_unchanged(scenario, metric):
    sc = load_scenario(scenario)
    est = load_vehicle(sc.truth.vehicle)
    rec = simulate(sc, build_controller("paper", est, heading_rad=np.radians(sc.heading_deg)), estimated=est)
    m = compute_metrics(rec)
    assert not m["diverged"]
    assert m[metric] == pytest.approx(REFERENCE_FIGURES[(scenario, metric)], rel=1e-8)


def test_sitl_truth_uses_the_same_stepper_as_simulate():
    """Airborne with events, drag and a mean wind, the SITL equals the kernels fed the same rows."""
    cfg = physics_config_from_dict({"motor_tau_s": 0.02, "drag": {"linear_n_s_m": [0.3, 0.3, 0.5]},
                                    "wind": {"mean_ned_m_s": [3.0, 1.0, 0.0]}})
    veh = TruthVehicle(load_vehicle("paper"), TruthSpec(mass_scale=1.1, inertia_scale=1.1), cfg, events=EVENTS)
    x0 = np.zeros(12)
    x0[2] = -30.0
    veh.spawn(x0)
    veh.start_events()
    st = TruthStepper(P, 0.02, cfg.drag, z_guard=-cfg.ground.crash_tilt_height_m)
    x, rotor, out = x0.copy(), np.zeros(4), np.zeros(N_OUT)
    wind = np.array([[3.0, 1.0, 0.0]])
    u = np.array([-1.1 * P.hover_thrust_n, 0.002, -0.001, 0.0003])
    for k in range(75):
        veh.step(0.004, u)
        t = k * 0.004 + (np.arange(4) + 0.5) * 0.001
        assert truth_substeps(st.tc, x, rotor, u, disturbance_rows(EVENTS, t), wind, 0.001, 4, out) == 4
    assert rel_err(veh.x, x) < 1e-12 and rel_err(veh.rotor_speeds, rotor) < 1e-12
    assert np.array_equal(veh.u_applied, out[OUT_U:OUT_U + 4]) and veh.steps == 300


_FALLBACK = """
import json, numpy as np
from quad_offboard import jit
from quad_offboard.vehicle.truth import TruthStepper, truth_substeps
from quad_offboard.vehicle import load_vehicle
st = TruthStepper(load_vehicle("paper").scaled(1.1, 1.1), motor_tau_s=0.02)
x = np.zeros(12); x[2] = -5.0; x[3] = 0.1
rotor = np.zeros(4)
n = truth_substeps(st.tc, x, rotor, np.array([-7.0, 0.01, 0.0, 0.001]), st._no_dist, st._no_wind, 1e-3, 20, st.out)
print(json.dumps({"jit": jit.JIT_AVAILABLE, "reason": jit.jit_disabled_reason(), "n": n, "x": x.tolist(),
                  "compiled": hasattr(truth_substeps, "py_func")}))
"""


@pytest.mark.slow
def test_plain_python_fallback_gives_the_same_numbers():
    env = dict(os.environ, QUAD_OFFBOARD_NO_JIT="1")
    res = subprocess.run([sys.executable, "-c", _FALLBACK], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["jit"] is False and "QUAD_OFFBOARD_NO_JIT" in got["reason"] and got["compiled"] is False
    st = TruthStepper(P, motor_tau_s=0.02)
    x = np.zeros(12)
    x[2], x[3] = -5.0, 0.1
    assert st.substeps(x, np.zeros(4), np.array([-7.0, 0.01, 0.0, 0.001]), 1e-3, 20) == got["n"] == 20
    assert rel_err(got["x"], x) < 1e-12


def test_jit_module_decorator_forms():
    from quad_offboard import jit

    assert jit.ENV_DISABLE == "QUAD_OFFBOARD_NO_JIT"
    assert (jit.jit_disabled_reason() is None) == jit.JIT_AVAILABLE


def test_a_nan_command_propagates_as_with_the_readable_map():
    st = TruthStepper(P)
    u = np.array([np.nan, 0.0, 0.0, 0.0])
    assert np.all(np.isnan(st.motor_command(u))) and np.all(np.isnan(inverse_motor_map(u, P)))


def test_telemetry_quaternion_equals_scipy():
    """The closed-form Euler -> quaternion of the SITL's telemetry is scipy's, up to the sign of q."""
    from scipy.spatial.transform import Rotation

    from quad_offboard.vehicle import rotation_matrix
    from sitl.vehicle import euler_to_quaternion

    rng = np.random.default_rng(0)
    for _ in range(500):
        e = np.array([rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)])
        q = euler_to_quaternion(e)
        ref = Rotation.from_matrix(rotation_matrix(*e)).as_quat(scalar_first=True)
        ref = -ref if ref[0] < 0 else ref
        np.testing.assert_allclose(q, ref, atol=1e-12)
        assert q[0] >= 0
