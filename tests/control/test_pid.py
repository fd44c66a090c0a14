"""The PX4-style cascade PID baseline (the 'pid' preset): structure, limits, closed loop."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quad_offboard.config import ConfigError, load_yaml
from quad_offboard.control.base import Controller
from quad_offboard.control.pid import (
    PIDController,
    attitude_error,
    build_from_config,
    desaturate,
    thrust_attitude,
)
from quad_offboard.scenario import InitialState, Scenario, TruthSpec
from quad_offboard.sim import SimConfig, simulate
from quad_offboard.trajectories import build_trajectory
from quad_offboard.vehicle import inverse_motor_map, load_vehicle, motor_map, motor_mixer_matrix

EST = load_vehicle("paper")


def preset():
    from quad_offboard.config import resolve_config

    return load_yaml(resolve_config("pid", "controllers"))


def run(reference, duration, kind="thrust-torque", position=(0.0, 0.0, 0.0), psi_deg=0.0):
    sc = Scenario(name="t", duration_s=duration, truth=TruthSpec("paper", 1.1, 1.1),
                  initial_state=InitialState(position_m=position, attitude_deg=(0.0, 0.0, psi_deg)),
                  reference=reference, heading_deg=psi_deg)
    ctl = build_from_config(preset(), EST, kind, np.radians(psi_deg))
    return simulate(sc, ctl, config=SimConfig(duration_s=duration)), ctl


def test_preset_builds_a_controller_through_the_factory():
    from quad_offboard.control.factory import build_controller

    ctl = build_controller("pid", EST, plant_kind="rates", heading_rad=0.5, rate_hz=100.0)
    assert isinstance(ctl, PIDController) and isinstance(ctl, Controller)
    assert ctl.period_s == pytest.approx(0.01) and ctl.plant.kind == "rates"


def test_hover_recovers_offset_on_the_110_percent_plant():
    rec, _ = run({"type": "hover"}, 5.0, position=(0.3, -0.3, 0.3))
    assert not rec.summary["diverged"]
    assert np.max(np.abs(rec.x[-1, 0:3])) < 0.02
    # the velocity integrator has taken up the 10 % mass error: no altitude sag left
    assert abs(rec.x[-1, 2]) < 0.01


def test_step_climbs_without_overshoot_and_heading_is_held():
    rec, _ = run({"type": "step", "t_step_s": 0.2, "end_m": [0.0, 0.0, -0.5]}, 3.0, psi_deg=90.0)
    z = rec.x[:, 2]
    assert z[-1] == pytest.approx(-0.5, abs=0.03)
    assert np.min(z) > -0.5 - 0.02  # no overshoot beyond 2 cm
    np.testing.assert_allclose(rec.x[:, 5], np.pi / 2, atol=0.02)


def test_rates_output_is_thrust_and_bounded_body_rates():
    circle = {"type": "circle", "radius_m": 0.5, "period_s": 4.0}
    rec, ctl = run(circle, 2.0, kind="rates", position=(0.5, 0.0, 0.0))
    assert not rec.summary["diverged"]
    assert rec.meta["input_names"] == ["F_z", "p", "q", "r"]
    assert np.all(rec.u[:, 0] < 0)
    assert np.all(np.abs(rec.u[:, 1:4]) <= np.asarray(ctl.config.body_rate_max) + 1e-12)
    err = np.hypot(rec.x[:, 0] - rec.y_d[:, 2], rec.x[:, 1] - rec.y_d[:, 1])
    assert err[-1] < 0.1


def test_circle_feedforward_helps():
    """Acceleration/velocity feed-forward from the trajectory is used (and matters)."""
    ref = {"type": "circle", "radius_m": 0.5, "period_s": 4.0}
    sc = Scenario(name="t", duration_s=3.0, initial_state=InitialState(position_m=(0.5, 0.0, 0.0)),
                  reference=ref)
    errs = {}
    for ff in (True, False):
        ctl = build_from_config({**preset(), "feedforward": ff}, EST)
        rec = simulate(sc, ctl)
        late = rec.t > 2.0
        errs[ff] = np.max(np.hypot(rec.x[late, 0] - rec.y_d[late, 2], rec.x[late, 1] - rec.y_d[late, 1]))
    assert errs[True] < 0.5 * errs[False]


def test_desaturate_keeps_rotors_within_limits_and_thrust():
    rng = np.random.default_rng(1)
    for _ in range(200):
        u = np.array([-rng.uniform(1, 13), *rng.uniform(-2, 2, 2), rng.uniform(-0.3, 0.3)])
        v = desaturate(u, EST)
        w2 = np.linalg.solve(motor_mixer_matrix(EST), v)
        assert np.all(w2 >= -1e-6) and np.all(w2 <= EST.rotor_speed_max**2 * (1 + 1e-9))
        assert v[0] == u[0]
        assert np.all(np.abs(v[1:]) <= np.abs(u[1:]) + 1e-12)
        # roll:pitch direction kept
        assert v[1] * u[2] == pytest.approx(v[2] * u[1], abs=1e-9)
    feasible = np.array([-6.0, 0.1, -0.1, 0.01])
    np.testing.assert_allclose(desaturate(feasible, EST), feasible)
    np.testing.assert_allclose(motor_map(inverse_motor_map(feasible, EST), EST), feasible, atol=1e-9)


def test_thrust_attitude_and_attitude_error():
    f = np.array([1.0, -2.0, -6.0])
    rot = thrust_attitude(f, 0.7)
    np.testing.assert_allclose(rot.as_matrix()[:, 2], -f / np.linalg.norm(f), atol=1e-12)
    assert rot.as_euler("ZYX")[0] == pytest.approx(0.7, abs=0.05)
    same = Rotation.from_euler("ZYX", [0.3, 0.1, -0.2])
    np.testing.assert_allclose(attitude_error(same, same), 0.0, atol=1e-12)
    rolled = Rotation.from_euler("ZYX", [0.0, 0.0, 0.1])
    e = attitude_error(Rotation.identity(), rolled)
    assert e[0] == pytest.approx(2 * np.sin(0.05), rel=1e-9) and abs(e[1]) < 1e-12
    # the short way round through +-pi in heading
    a, b = Rotation.from_euler("ZYX", [3.1, 0, 0]), Rotation.from_euler("ZYX", [-3.1, 0, 0])
    assert attitude_error(a, b)[2] == pytest.approx(2 * np.sin((2 * np.pi - 6.2) / 2), rel=1e-9)


def test_attitude_error_yaw_weight_gives_tilt_priority():
    """PX4's reduced attitude: with yaw weight 0 a heading error alone asks for nothing, and a tilt error
    is corrected about a horizontal axis whatever the heading error."""
    yawed = Rotation.from_euler("ZYX", [0.5, 0.0, 0.0])
    np.testing.assert_allclose(attitude_error(Rotation.identity(), yawed, 0.0), 0.0, atol=1e-12)
    assert attitude_error(Rotation.identity(), yawed, 1.0)[2] == pytest.approx(2 * np.sin(0.25))
    tilted_and_yawed = Rotation.from_euler("ZYX", [0.5, 0.0, 0.1])
    e = attitude_error(Rotation.identity(), tilted_and_yawed, 0.0)
    assert abs(e[2]) < 1e-12 and np.hypot(e[0], e[1]) == pytest.approx(2 * np.sin(0.05), rel=1e-9)


@pytest.mark.parametrize("change, fragment", [
    ({"velocty_p": [1, 1, 1]}, "did you mean 'velocity_p'"),
    ({"rate_p": [-1.0, 1.0, 1.0]}, "gains must be >= 0"),
    ({"tilt_max_deg": 95.0}, "tilt_max_deg"),
    ({"thrust_max_fraction": 0.01}, "thrust_min_fraction < thrust_max_fraction"),
    ({"position_p": [1.0, 1.0]}, "expected 3 items"),
])
def test_bad_pid_config_is_reported(change, fragment):
    with pytest.raises(ConfigError, match=fragment):
        build_from_config({**preset(), **change}, EST)


def test_reference_sample_is_all_it_needs():
    ctl = build_from_config(preset(), EST)
    ctl.reset(0.0, np.zeros(12))
    out = ctl.step(0.0, np.zeros(12), build_trajectory({"type": "hover"}).sample(0.0))
    assert out.u[0] == pytest.approx(-EST.mass_kg * EST.g)
    np.testing.assert_allclose(out.u[1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(out.e, 0.0)
