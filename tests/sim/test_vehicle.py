"""Vehicle model (eq. 1-16): rotation, motor map, trim, linearisation against numeric Jacobians."""

import numpy as np
import pytest

from quad_offboard.vehicle import (
    OperatingPoint,
    dynamics,
    hover_operating_point,
    inverse_motor_map,
    linearise,
    linearise_rate_plant,
    motor_map,
    numeric_jacobian,
    rate_plant_dynamics,
    rotation_matrix,
    trim_thrust,
)


def test_paper_parameters(params):
    assert (params.g, params.mass_kg, params.jx, params.jy, params.jz, params.jr) == (9.8, 0.6, 0.02, 0.02, 0.05, 0.001)


def test_rotation_matrix_is_orthonormal():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = rotation_matrix(*rng.uniform(-np.pi, np.pi, 3))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_motor_map_inverse_round_trip(params):
    w = np.array([600.0, 720.0, 650.0, 700.0])
    np.testing.assert_allclose(inverse_motor_map(motor_map(w, params), params), w, rtol=1e-12)


def test_hover_is_equilibrium(params):
    for psi in (0.0, 1.0, -2.5):
        op = hover_operating_point(params, psi)
        assert op.is_equilibrium(params)
    assert trim_thrust(params) == pytest.approx(-0.6 * 9.8)


@pytest.mark.parametrize("seed", range(8))
def test_linearisation_matches_numeric_jacobian_at_random_points(params, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=12) * 0.6
    u = np.array([-6.0 + rng.normal(), *(rng.normal(size=3) * 0.2)])
    omega_r = float(rng.normal() * 200)
    A, B = linearise(params, OperatingPoint(x, u, omega_r))
    An, Bn = numeric_jacobian(lambda xx, uu: dynamics(xx, uu, params, omega_r), x, u)
    np.testing.assert_allclose(A, An, atol=1e-6)
    np.testing.assert_allclose(B, Bn, atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_rate_plant_linearisation_matches_numeric_jacobian(params, seed):
    rng = np.random.default_rng(100 + seed)
    x = rng.normal(size=9) * 0.5
    u = np.array([-6.0, *rng.normal(size=3)])
    A, B = linearise_rate_plant(params, x, u)
    An, Bn = numeric_jacobian(lambda xx, uu: rate_plant_dynamics(xx, uu, params), x, u)
    np.testing.assert_allclose(A, An, atol=1e-6)
    np.testing.assert_allclose(B, Bn, atol=1e-6)
