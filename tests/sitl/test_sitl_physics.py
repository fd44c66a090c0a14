"""The SITL truth model (sitl/vehicle.py, sitl/wind.py) against the shared model of eq. 1-5."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_offboard.config import ConfigError
from quad_offboard.scenario import Event, TruthSpec, disturbance_at
from quad_offboard.vehicle import (
    dynamics,
    inverse_motor_map,
    load_vehicle,
    motor_map,
    net_rotor_speed,
)
from sitl.vehicle import (
    SitlPhysicsConfig,
    TruthVehicle,
    physics_config_from_dict,
)
from sitl.wind import DrydenWind, WindConfig, discretise_shaping_filter, dryden_transfer_functions

P = load_vehicle("paper")


def airborne(z: float = -10.0, **att) -> np.ndarray:
    x = np.zeros(12)
    x[2] = z
    x[3], x[4], x[5] = att.get("phi", 0.0), att.get("theta", 0.0), att.get("psi", 0.0)
    return x


def hover_u(p=P) -> np.ndarray:
    return np.array([-p.hover_thrust_n, 0.0, 0.0, 0.0])


def spun_up(veh: TruthVehicle, u: np.ndarray, x0: np.ndarray, settle_s: float = 0.5) -> None:
    """Spawn held at x0, spin the motors up to u, release."""
    veh.spawn(x0, hold=True)
    for _ in range(int(settle_s / 0.01)):
        veh.step(0.01, u)
    veh.release_hold()


# --- hover, free fall, integrator ------------------------------------------------------------------------


def test_hover_at_documented_hover_throttle():
    """|F_z| = hover_throttle * thrust_max_n holds a level vehicle still; 2 % more climbs, 2 % less sinks."""
    thrust = P.hover_throttle * P.thrust_max_n
    assert thrust == pytest.approx(P.mass_kg * P.g)
    finals = {}
    for factor in (1.0, 1.02, 0.98):
        veh = TruthVehicle(P)
        spun_up(veh, np.array([-factor * thrust, 0, 0, 0]), airborne(-10.0))
        for _ in range(200):
            veh.step(0.01, np.array([-factor * thrust, 0, 0, 0]))
        finals[factor] = veh.x.copy()
    assert np.max(np.abs(finals[1.0] - airborne(-10.0))) < 1e-9
    assert finals[1.02][2] < -10.0 - 0.3 and finals[0.98][2] > -10.0 + 0.3


def test_hover_throttle_of_the_true_plant_is_scaled():
    """At 110 % mass the estimated hover thrust no longer holds the vehicle: it sinks at g (1 - 1/1.1)."""
    veh = TruthVehicle(P, TruthSpec(mass_scale=1.1, inertia_scale=1.1), SitlPhysicsConfig(motor_tau_s=0.0))
    spun_up(veh, hover_u(), airborne(-50.0), settle_s=0.05)
    veh.step(1.0, hover_u())
    assert veh.x[8] == pytest.approx(P.g * (1 - 1 / 1.1), rel=1e-6)


def test_free_fall_matches_g():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-100.0))
    for _ in range(100):
        veh.step(0.01, np.zeros(4))
    assert veh.t == pytest.approx(1.0)
    assert veh.x[2] == pytest.approx(-100.0 + 0.5 * P.g * 1.0**2, abs=1e-9)
    assert veh.x[8] == pytest.approx(P.g, abs=1e-9)
    assert not veh.landed and not veh.crashed
    # an accelerometer in free fall reads zero specific force
    assert np.allclose(veh.measurement().accel, 0.0, atol=1e-9)


@pytest.mark.parametrize("mass_scale,inertia_scale", [(1.0, 1.0), (1.1, 1.1)])
def test_one_step_matches_eq5_by_finite_differences(mass_scale, inertia_scale):
    """(x(h) - x(0)) / h -> f(x, u) of eq. 5 (rotor wrench of eq. 4, gyroscopic Omega_r) as h -> 0."""
    truth = P.scaled(mass_scale, inertia_scale)
    x0 = np.array([1.0, -2.0, -5.0, 0.2, -0.15, 0.7, 1.5, -0.5, 0.3, 0.4, -0.3, 0.25])
    u_cmd = np.array([-7.0, 0.05, -0.04, 0.01])
    w = inverse_motor_map(u_cmd, truth)
    f0 = dynamics(x0, motor_map(w, truth), truth, omega_r=net_rotor_speed(w))
    errors = []
    for h in (1e-3, 5e-4):
        veh = TruthVehicle(P, TruthSpec(mass_scale=mass_scale, inertia_scale=inertia_scale),
                           SitlPhysicsConfig(motor_tau_s=0.0, physics_rate_hz=1.0 / h))
        veh.spawn(x0)
        veh.step(h, u_cmd)
        errors.append(np.max(np.abs((veh.x - x0) / h - f0)))
    assert errors[0] < 2e-2
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.05)  # first-order difference quotient
    # and the wrench the rotors produce is eq. 4 of their speeds
    assert np.allclose(veh.u_applied, u_cmd, atol=1e-9)


def test_gyroscopic_term_uses_net_rotor_speed():
    """A yaw torque makes Omega_r nonzero; with a pitch rate that couples into roll (J_r term of eq. 5)."""
    x0 = airborne(-20.0)
    x0[10] = 1.0  # theta rate
    u_cmd = np.array([-P.hover_thrust_n, 0.0, 0.0, 0.05])
    w = inverse_motor_map(u_cmd, P)
    omega_r = net_rotor_speed(w)
    assert abs(omega_r) > 10
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=0.0))
    veh.spawn(x0)
    veh.step(1e-3, u_cmd)
    phidd = (veh.x[9] - x0[9]) / 1e-3
    assert phidd == pytest.approx(-P.jr / P.jx * 1.0 * omega_r, rel=1e-2)


# --- ground contact and crashes ---------------------------------------------------------------------------


def test_rests_on_the_ground_until_thrust_exceeds_weight():
    veh = TruthVehicle(P)
    veh.spawn(np.zeros(12))
    assert veh.landed
    for _ in range(100):
        veh.step(0.01, np.array([-0.95 * P.hover_thrust_n, 0.0, 0.0, 0.0]))
        assert veh.x[2] == 0.0 and veh.landed
    assert np.allclose(veh.measurement().accel, [0.0, 0.0, -P.g])
    for _ in range(100):
        veh.step(0.01, np.array([-1.1 * P.hover_thrust_n, 0.0, 0.0, 0.0]))
    assert veh.x[2] < -0.05 and veh.x[8] < 0 and not veh.landed


def test_never_falls_through_and_soft_touchdown_lands():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-0.25))
    zs = []
    for _ in range(100):
        veh.step(0.01, np.zeros(4))
        zs.append(veh.x[2])
    assert max(zs) == 0.0
    assert veh.landed and not veh.crashed
    assert np.all(veh.x[6:12] == 0.0)


def test_hard_touchdown_is_a_crash_with_reason():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-2.0))
    for _ in range(100):
        veh.step(0.01, np.zeros(4))
    assert veh.crashed and veh.x[2] == 0.0
    assert "touchdown at" in veh.crash_reason and "m/s" in veh.crash_reason


def test_tilt_near_ground_is_a_crash():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-0.3, phi=math.radians(85)), hold=False)
    veh.step(0.01, hover_u())
    assert veh.crashed and "tilted 85 deg" in veh.crash_reason


def test_held_spawn_stays_put_until_released():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-10.0), hold=True)
    for _ in range(50):
        veh.step(0.01, np.zeros(4))
    assert veh.x[2] == -10.0 and not veh.landed
    veh.release_hold()
    veh.step(0.1, np.zeros(4))
    assert veh.x[2] > -10.0


# --- actuators ---------------------------------------------------------------------------------------------


def test_thrust_and_torques_saturate_at_rotor_limits():
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=0.0))
    veh.spawn(np.zeros(12))
    veh.step(0.01, np.array([-100.0, 0.0, 0.0, 0.0]))
    assert veh.u_applied[0] == pytest.approx(-P.thrust_max_n)
    assert np.allclose(veh.rotor_speeds, P.rotor_speed_max)
    veh.step(0.01, np.array([-P.hover_thrust_n, 10.0, 0.0, 0.0]))
    assert abs(veh.u_applied[1]) <= P.roll_torque_max_nm + 1e-9
    assert veh.u_applied[1] == pytest.approx(P.roll_torque_max_nm)


def test_motor_lag_time_constant():
    tau = 0.05
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=tau))
    veh.spawn(airborne(-10.0), hold=True)
    w_final = inverse_motor_map(hover_u(), P)
    veh.step(tau, hover_u())
    assert np.allclose(veh.rotor_speeds, w_final * (1 - math.exp(-1)), rtol=1e-9)
    veh.step(4 * tau, hover_u())
    assert np.allclose(veh.rotor_speeds, w_final * (1 - math.exp(-5)), rtol=1e-9)


def test_ideal_motors_follow_at_once():
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=0.0))
    veh.spawn(np.zeros(12))
    veh.step(0.001, hover_u())
    assert np.allclose(veh.u_applied, hover_u())


# --- scripted events ----------------------------------------------------------------------------------------


def test_events_are_timed_from_start_events_and_use_disturbance_at():
    m = P.mass_kg
    events = (
        Event(t_s=0.5, kind="force_pulse", value=(0.0, 0.0, -m * P.g), duration_s=0.5),
        Event(t_s=1.0, kind="torque_step", value=(0.01, 0.0, 0.0)),
    )
    veh = TruthVehicle(P, events=events)
    veh.spawn(airborne(-100.0))
    veh.step(2.0, np.zeros(4))  # events not started: a plain free fall
    assert veh.x[9] == 0.0
    veh.start_events()
    v0 = veh.x[8]
    veh.step(0.5, np.zeros(4))
    assert veh.x[8] == pytest.approx(v0 + 0.5 * P.g, abs=1e-9)
    veh.step(0.5, np.zeros(4))  # pulse cancels gravity
    assert veh.x[8] == pytest.approx(v0 + 0.5 * P.g, abs=1e-9)
    assert veh.x[9] == 0.0
    veh.step(0.2, np.zeros(4))  # torque step: phidd = M_x / J_x
    assert veh.x[9] == pytest.approx(0.01 / P.jx * 0.2, rel=1e-3)
    assert np.allclose(veh.disturbance().torque_body, disturbance_at(events, veh.scenario_time).torque_body)


def test_mass_step_changes_the_true_mass():
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=0.0),
                       events=(Event(t_s=0.0, kind="mass_step", value=(1.25,)),))
    veh.spawn(airborne(-50.0))
    veh.start_events()
    veh.step(1.0, hover_u())
    assert veh.x[8] == pytest.approx(P.g * (1 - 1 / 1.25), rel=1e-6)


def test_motor_efficiency_loss_scales_one_rotor():
    veh = TruthVehicle(P, config=SitlPhysicsConfig(motor_tau_s=0.0),
                       events=(Event(t_s=0.0, kind="motor_efficiency", value=(1, 0.5)),))
    veh.spawn(airborne(-50.0))
    veh.start_events()
    veh.step(0.001, hover_u())
    w = inverse_motor_map(hover_u(), P)
    expected = motor_map(w * np.sqrt([0.5, 1.0, 1.0, 1.0]), P)
    assert np.allclose(veh.u_applied, expected)
    assert veh.u_applied[0] > -P.hover_thrust_n  # lost thrust
    assert abs(veh.u_applied[1]) > 0.1  # and a rolling moment


# --- wind, drag ---------------------------------------------------------------------------------------------


def test_wind_needs_drag_with_an_actionable_error():
    with pytest.raises(ConfigError, match="wind acts through drag"):
        physics_config_from_dict({"wind": {"mean_ned_m_s": [3.0, 0.0, 0.0]}})


def test_constant_wind_pushes_through_linear_drag():
    k = 0.3
    cfg = physics_config_from_dict({"motor_tau_s": 0.0, "physics_rate_hz": 200,
                                    "wind": {"mean_ned_m_s": [5.0, 0.0, 0.0]},
                                    "drag": {"linear_n_s_m": [k, k, k]}})
    veh = TruthVehicle(P, config=cfg)
    veh.spawn(airborne(-50.0))
    veh.step(0.005, hover_u())
    # dv/dt = k (w - v) / m: v = w (1 - exp(-k t / m))
    assert veh.x[6] == pytest.approx(5.0 * (1 - math.exp(-k * 0.005 / P.mass_kg)), rel=1e-6)
    veh.step(15.0, hover_u())  # terminal: moves with the air
    assert veh.x[6] == pytest.approx(5.0, rel=1e-3)


def test_dryden_filters_have_the_configured_variance():
    """Unit-intensity white noise through H_u, H_v, H_w gives variance sigma^2 (stationary Lyapunov)."""
    cfg = WindConfig(gust_intensity_m_s=(1.0, 0.8, 0.5), gust_length_scale_m=(10.0, 10.0, 5.0),
                     gust_airspeed_m_s=10.0)
    for (num, den), sigma in zip(dryden_transfer_functions(cfg), cfg.gust_intensity_m_s):
        for dt in (0.001, 0.5):
            Ad, Qd, C, Pss = discretise_shaping_filter(num, den, dt)
            assert (C @ Pss @ C.T).item() == pytest.approx(sigma**2, rel=1e-9)
            # exact discretisation: the stationary covariance is invariant under one discrete step
            assert np.allclose(Ad @ Pss @ Ad.T + Qd, Pss, atol=1e-12)


def test_dryden_samples_statistics_roughly_right():
    cfg = WindConfig(mean_ned_m_s=(0.0, 10.0, 0.0), gust_intensity_m_s=(1.0, 0.8, 0.5),
                     gust_length_scale_m=(10.0, 10.0, 5.0))
    dt = 0.05
    wind = DrydenWind(cfg, dt, np.random.default_rng(3))
    s = wind.sample(40000) - np.array(cfg.mean_ned_m_s)  # 2000 s of gusts
    gust_uvw = s @ wind.axes_ned  # back to u (along the wind, east here), v, w
    assert np.allclose(wind.axes_ned[:, 0], [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(gust_uvw.std(axis=0), cfg.gust_intensity_m_s, rtol=0.1)
    assert np.allclose(gust_uvw.mean(axis=0), 0.0, atol=0.15)
    # u: first-order Markov with time constant L_u / V = 1 s: correlation e^-1 at a lag of 1 s
    u = gust_uvw[:, 0] - gust_uvw[:, 0].mean()
    lag = int(round(1.0 / dt))
    rho = float(np.dot(u[:-lag], u[lag:]) / np.dot(u, u))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    # seeded: reproducible
    again = DrydenWind(cfg, dt, np.random.default_rng(3)).sample(10)
    assert np.array_equal(again, s[:10] + np.array(cfg.mean_ned_m_s))


# --- sensing ------------------------------------------------------------------------------------------
