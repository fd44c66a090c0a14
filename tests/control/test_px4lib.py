"""The one PX4-like control library (quad_offboard/control/px4/): the rate loop behind ``simulate
--plant rates`` and the SITL's behind ``fly --output rates`` are the same law, call for call."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_offboard.control.px4 import RateControlGains, attitude_error, bodyz_to_attitude, euler_to_quat
from quad_offboard.control.px4.rate_control import RateController
from quad_offboard.sim.rate_loop import RateLoop, RateLoopGains
from quad_offboard.vehicle import euler_rates_to_body_rates, load_vehicle, rotation_matrix
from sitl.flight_control import FlightController
from sitl.setpoints import RatesSetpoint

P = load_vehicle("paper")


def test_in_process_rate_loop_equals_the_sitl_rate_loop_exactly():
    """Same states, same setpoints, one 4 ms period each: identical torques (bit for bit) from
    ``RateLoop.torques`` (simulate --plant rates) and ``FlightController.update`` (the SITL)."""
    rng = np.random.default_rng(7)
    loop = RateLoop(P)  # defaults: the SITL's gains at 250 Hz
    fc = FlightController(P, rate_hz=250.0)
    dt = 1.0 / 250.0
    thrust = P.hover_throttle
    for k in range(400):
        x = np.zeros(12)
        x[2] = -10.0
        x[3:6] = rng.normal(0.0, 0.1, 3)
        x[9:12] = rng.normal(0.0, 0.3, 3)
        pqr = rng.normal(0.0, 0.3, 3)
        f_z = -thrust * P.thrust_max_n
        m_sim = loop.torques(x, pqr, dt, f_z)
        u_sitl = fc.update(dt, x, RatesSetpoint(body_rates=tuple(pqr), thrust=thrust))
        # the SITL's rate law output (before its mixer's float round trip) equals the in-process one
        tau = fc.last_torque_sp * fc.rate_control.torque_max
        assert np.array_equal(loop.controller.state, fc.rate_control.state), k
        np.testing.assert_array_equal(loop.controller.torque_sp, fc.last_torque_sp)
        np.testing.assert_allclose(m_sim, u_sitl[1:4], rtol=0, atol=1e-12)
        assert np.all(np.abs(tau) <= fc.rate_control.torque_max + 1e-12)
    assert RateLoopGains() == RateLoopGains(**{f: getattr(fc.gains.rate_control_gains(), f)
                                               for f in RateControlGains.__dataclass_fields__})


def test_rate_loop_holds_between_periods():
    loop = RateLoop(P)
    x = np.zeros(12)
    x[2] = -5.0
    first = loop.torques(x, np.array([0.3, 0.0, 0.0]), 1e-3, -P.hover_thrust_n)
    for _ in range(3):  # sub-steps of the same 4 ms period: held
        x[9] += 0.01
        np.testing.assert_array_equal(loop.torques(x, np.array([0.3, 0.0, 0.0]), 1e-3, -P.hover_thrust_n), first)
    assert not np.array_equal(loop.torques(x, np.array([0.3, 0.0, 0.0]), 1e-3, -P.hover_thrust_n), first)


def test_pure_px4_law_is_p_i_d_ff_in_normalised_torque():
    g = RateControlGains(p=(0.2, 0.2, 0.3), i=(0.5, 0.5, 0.5), d=(0.0, 0.0, 0.0), ff=(0.1, 0.1, 0.0),
                         drift_compensation=False)
    rc = RateController(P, g)
    m = rc.update(0.0, 0.0, np.array([0.1, 0.0, 0.0]), np.array([0.5, 0.0, 0.2]), 0.004).copy()
    tau = np.array([0.2 * 0.4 + 0.1 * 0.5, 0.0, 0.3 * 0.2])
    np.testing.assert_allclose(rc.torque_sp, tau, rtol=1e-12)
    np.testing.assert_allclose(m, tau * rc.torque_max, rtol=1e-12)  # no J anywhere
    i_factor = 1.0 - (0.4 / math.radians(400.0)) ** 2
    assert rc.integral[0] == pytest.approx(i_factor * 0.5 * 0.4 * 0.004, rel=1e-12)
    rc.update(0.0, 0.0, np.zeros(3), np.zeros(3), 0.004, landed=True)
    assert rc.integral[2] == pytest.approx(0.5 * 0.2 * 0.004 * (1 - (0.2 / math.radians(400)) ** 2), rel=1e-12)


def test_integrator_stops_at_a_saturated_mixer():
    rc = RateController(P, RateControlGains(drift_compensation=False))
    rc.mixer_limited(np.array([1.0, 0.0, -1.0]))
    rc.update(0.0, 0.0, np.zeros(3), np.array([0.5, 0.5, -0.5]), 0.004)
    assert rc.integral[0] == 0.0 and rc.integral[1] > 0.0 and rc.integral[2] == 0.0


def test_attitude_kernels_agree_with_the_rotation_matrix():
    rng = np.random.default_rng(1)
    for _ in range(50):
        e = rng.uniform(-1.0, 1.0, 3)
        q = euler_to_quat(*e)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R, rotation_matrix(*e), atol=1e-12)
        np.testing.assert_allclose(attitude_error(q, q, 0.4), 0.0, atol=1e-12)
        q2 = bodyz_to_attitude(rotation_matrix(*e)[:, 2], e[2])
        np.testing.assert_allclose(euler_rates_to_body_rates(0, 0, np.zeros(3)), 0.0)
        assert abs(abs(float(np.dot(q, q2))) - 1.0) < 1e-9
