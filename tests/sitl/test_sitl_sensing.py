"""The SITL's sensing: measurements against eq. 1, telemetry latency, sensor noise, seeded wind, angle
wrapping; the physics configuration's errors and refused commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_sitl_physics import airborne, hover_u  # noqa: E402  (the shared states of the physics tests)

from quad_offboard.config import ConfigError
from quad_offboard.vehicle import (
    euler_rates_to_body_rates,
    load_vehicle,
    rotation_matrix,
)
from sitl.vehicle import (
    DragConfig,
    SitlPhysicsConfig,
    TruthVehicle,
    euler_to_quaternion,
    physics_config_from_dict,
)

P = load_vehicle("paper")


def test_measurement_attitude_quaternion_and_body_rates_match_eq1():
    rng = np.random.default_rng(0)
    x = airborne(-5.0, phi=0.3, theta=-0.2, psi=2.0)
    x[9:12] = rng.normal(size=3)
    veh = TruthVehicle(P)
    veh.spawn(x, hold=True)
    m = veh.measurement()
    from scipy.spatial.transform import Rotation
    R = Rotation.from_quat(m.q, scalar_first=True).as_matrix()
    assert np.allclose(R, rotation_matrix(0.3, -0.2, 2.0))
    assert np.allclose(euler_to_quaternion(m.euler), m.q)
    assert np.allclose(m.body_rates, euler_rates_to_body_rates(0.3, -0.2, x[9:12]))


def test_telemetry_latency_delays_measurements():
    cfg = SitlPhysicsConfig(latency_s=0.1)
    veh = TruthVehicle(P, config=cfg)
    veh.spawn(airborne(-100.0))
    history = {}
    for _ in range(100):
        veh.step(0.01, np.zeros(4))
        history[round(veh.t, 6)] = veh.x[2]
    m = veh.measurement()
    assert m.time_s == pytest.approx(veh.t - 0.1)
    assert m.position[2] == pytest.approx(history[round(m.time_s, 6)])


def test_sensor_noise_has_the_configured_std():
    cfg = physics_config_from_dict({"noise": {"position_m": 0.05, "gyro_rad_s": 0.01}, "seed": 7})
    veh = TruthVehicle(P, config=cfg)
    veh.spawn(np.zeros(12))
    pos, gyro = [], []
    for _ in range(2000):
        veh.step(0.001, np.zeros(4))
        m = veh.measurement()
        pos.append(m.position)
        gyro.append(m.body_rates)
    assert np.std(pos) == pytest.approx(0.05, rel=0.1)
    assert np.std(gyro) == pytest.approx(0.01, rel=0.1)
    assert veh.x[2] == 0.0  # the truth is untouched


# --- configuration ------------------------------------------------------------------------------------


def test_physics_config_from_yaml_mapping_with_did_you_mean():
    cfg = physics_config_from_dict({"physics_rate_hz": 500, "drag": {"linear_n_s_m": [0.1, 0.1, 0.2]}})
    assert cfg.physics_rate_hz == 500.0 and cfg.drag == DragConfig(linear_n_s_m=(0.1, 0.1, 0.2))
    with pytest.raises(ConfigError, match="did you mean 'physics_rate_hz'"):
        physics_config_from_dict({"physics_rate": 500})
    with pytest.raises(ConfigError, match="motor_tau_s: must be >= 0"):
        physics_config_from_dict({"motor_tau_s": -1})
    with pytest.raises(ConfigError, match=r"physics\.noise\.gyro_rad_s: expected a number"):
        physics_config_from_dict({"noise": {"gyro_rad_s": "lots"}})


def test_bad_commands_are_refused_clearly():
    veh = TruthVehicle(P)
    with pytest.raises(ValueError, match="u_cmd must be 4 finite numbers"):
        veh.step(0.01, np.array([np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="dt must be positive"):
        veh.step(0.0, np.zeros(4))
    with pytest.raises(ValueError, match="x0 must be 12 finite numbers"):
        veh.spawn(np.zeros(3))


def test_seeded_wind_is_reproducible_and_independent_of_telemetry_reads():
    cfg = physics_config_from_dict({"drag": {"linear_n_s_m": [0.3, 0.3, 0.3]}, "seed": 11,
                                    "wind": {"gust_intensity_m_s": [1.0, 1.0, 0.5]},
                                    "noise": {"position_m": 0.01}, "physics_rate_hz": 200})
    finals = []
    for reads in (0, 3):
        veh = TruthVehicle(P, config=cfg)
        veh.spawn(airborne(-50.0))
        for _ in range(100):
            veh.step(0.01, hover_u())
            for _ in range(reads):
                veh.measurement()
        finals.append(veh.x.copy())
    assert np.array_equal(finals[0], finals[1])
    assert np.abs(finals[0][6:8]).max() > 1e-3  # the gusts did push it
    other = TruthVehicle(P, config=cfg, seed=12)
    other.spawn(airborne(-50.0))
    other.step(1.0, hover_u())
    assert not np.allclose(other.x, finals[0])


def test_telemetry_wraps_angles_but_the_state_stays_continuous():
    veh = TruthVehicle(P)
    veh.spawn(airborne(-5.0, psi=2 * math.pi + 0.5, phi=-0.1), hold=True)
    m = veh.measurement()
    assert m.euler[2] == pytest.approx(0.5) and m.euler[0] == pytest.approx(-0.1)
    assert veh.x[5] == pytest.approx(2 * math.pi + 0.5)
    assert np.allclose(np.abs(m.q), np.abs(euler_to_quaternion(np.array([-0.1, 0.0, 0.5]))))
