"""Design maths against the paper's numbers (eq. 47-59) and the plant checks (1)-(4) of §3.1."""

import dataclasses
import json

import numpy as np
import pytest

from quad_offboard.design import DesignError, high_frequency_gain, interactor_degrees, nominal_design
from quad_offboard.design.checks import (
    controllability,
    minimum_phase,
    observability,
    plant_checks,
    transmission_zeros,
)
from quad_offboard.design.closed_loop import (
    characteristic_polynomial_deviation,
    closed_loop_plant,
    closed_loop_poles,
    expected_characteristic_polynomial,
    gc_deviation,
)
from quad_offboard.design.matching import decoupled_reference_model, matching_condition
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant
from quad_offboard.design.report import OperatingPointSpec, design_report, plant_at
from quad_offboard.vehicle import OperatingPoint, hover_operating_point

S_POINTS = [0.3, 1j, -1 + 2j, 2.5 - 0.5j, 7j, -0.7]


@pytest.fixture(scope="module")
def hover(params):
    return quadrotor_plant(params)


def test_eq47_submatrices_at_hover(hover):
    A, B = hover.A, hover.B
    np.testing.assert_allclose(A[6:9, 3:6], [[0, -9.8, 0], [9.8, 0, 0], [0, 0, 0]], atol=1e-15)  # A_t
    np.testing.assert_array_equal(A[9:12, 9:12], np.zeros((3, 3)))  # A_r
    np.testing.assert_allclose(B[6:9, 0], [0, 0, 1 / 0.6], rtol=1e-15)  # B_t = [0 0 1.667]^T
    np.testing.assert_allclose(B[9:12, 1:4], np.diag([50.0, 50.0, 20.0]), rtol=1e-15)  # B_r
    np.testing.assert_array_equal(A[0:6, 6:12], np.eye(6))
    assert hover.markov_parameter(0).shape == (4, 4)


@pytest.mark.parametrize("s", S_POINTS)
def test_eq48_transfer_matrix(hover, s):
    """G(s) = diag{1.667 s^2, 490, -490, 20 s^2} / s^4 with 1.667 = 1/m, 490 = g/Jx, 20 = 1/Jz."""
    expected = np.diag([s**2 / 0.6, 9.8 / 0.02, -9.8 / 0.02, s**2 / 0.05]) / s**4
    np.testing.assert_allclose(hover.transfer_matrix(s), expected, rtol=1e-12, atol=1e-14)


def test_interactor_and_eq53_high_frequency_gain(hover):
    assert interactor_degrees(hover) == [2, 4, 4, 2]
    Kp = high_frequency_gain(hover)
    np.testing.assert_allclose(Kp, np.diag([1 / 0.6, 490.0, -490.0, 20.0]), rtol=1e-14, atol=1e-12)
    # the paper prints |K_p| = 8003333; the determinant is negative (k_p3 = -490)
    assert np.linalg.det(Kp) == pytest.approx(-8_003_333.333333, rel=1e-12)
    # K_p is also the limit of xi(s) G(s) (eq. 52), evaluated at a large s
    s = 1e5
    xi = np.diag([s**2, s**4, s**4, s**2])
    np.testing.assert_allclose(xi @ hover.transfer_matrix(s).real, Kp, rtol=1e-9)


def _assert_eq59(design, xi_rows):
    """All closed-loop poles at -2 (via the characteristic polynomial) and G_c = xi_m^-1 to 1e-9."""
    n = design.plant.n
    charpoly = np.real(np.poly(closed_loop_plant(design).A))
    np.testing.assert_allclose(charpoly, np.poly([-2.0] * n), rtol=1e-9, atol=1e-9 * 2.0**n)
    assert characteristic_polynomial_deviation(design) < 1e-12
    # eig() of the defective matrix scatters around -2 by ~eps^(1/4): a loose, honest bound
    assert np.max(np.abs(closed_loop_poles(design) + 2.0)) < 1e-2
    cl = closed_loop_plant(design)
    for s in S_POINTS:
        expected = np.diag([1.0 / (s + 2.0) ** l for l in xi_rows])
        assert np.max(np.abs(cl.transfer_matrix(s) - expected)) < 1e-9
    assert gc_deviation(design, S_POINTS) < 1e-9


def test_eq59_closed_loop_at_hover(hover):
    d = nominal_design(hover, -2.0)
    np.testing.assert_allclose(d.xi_m[1], [1, 8, 24, 32, 16])  # eq. 54
    np.testing.assert_allclose(d.xi_m[0], [1, 4, 4])  # eq. 55
    _assert_eq59(d, [2, 4, 4, 2])


def test_eq59_at_psi_90(params):
    plant = quadrotor_plant(params, hover_operating_point(params, psi=np.pi / 2))
    d = nominal_design(plant)
    assert list(d.degrees) == [2, 4, 4, 2]
    _assert_eq59(d, [2, 4, 4, 2])
    # at psi = 90 deg, y is moved by M_y and x by M_x: K_p is anti-diagonal in the middle block
    np.testing.assert_allclose(d.Kp[1:3, 1:3], [[0, -490], [-490, 0]], atol=1e-9)


def test_eq59_at_a_non_equilibrium_level_point(params):
    """Euler rates, a gyroscopic Omega_r and a non-trim thrust: A_r != 0, f(x_hat, u_hat) != 0."""
    spec = OperatingPointSpec(psi=0.7, euler_rates=(0.3, -0.2, 0.5), thrust=7.0, omega_r=300.0)
    plant = plant_at(params, spec)
    assert np.any(plant.A[9:12, 9:12] != 0)
    rep = design_report(plant, params=params, spec=spec)
    assert rep.equilibrium is False and abs(rep.f_hat[8]) > 1  # accelerating upwards
    _assert_eq59(rep.design, [2, 4, 4, 2])
    assert rep.passed


def test_tilted_point_has_no_diagonal_interactor(params):
    """Tilted, the thrust moves x/y at relative degree 2: K_p is singular and the error says what to do."""
    plant = plant_at(params, OperatingPointSpec(theta=np.radians(5), psi=np.pi / 2))
    with pytest.raises(DesignError, match=r"full_rank_interactor.*K_p is singular.*tilted operating point"):
        nominal_design(plant)
    rep = design_report(plant, params=params)
    assert not rep.passed and rep.equilibrium is False
    assert rep.to_dict()["checks"]["full_rank_interactor"] is False


def test_rate_plant_interactor(params):
    plant = rate_plant(params)
    assert interactor_degrees(plant) == [2, 3, 3, 1]
    np.testing.assert_allclose(high_frequency_gain(plant), np.diag([1 / 0.6, 9.8, -9.8, 1.0]), atol=1e-12)
    d = nominal_design(plant)
    _assert_eq59(d, [2, 3, 3, 1])
    assert rate_plant(params, psi=1.0).kind == "rates"


def test_checks_pass_on_the_paper_plant(hover):
    results = {r.name: r for r in plant_checks(hover)}
    assert all(r.passed for r in results.values())
    assert "rank 12 of 12" in results["controllable"].detail
    assert "rank 12 of 12" in results["observable"].detail
    assert transmission_zeros(hover).size == 0
    assert "Delta_4 = -8003333.3 (-)" in results["leading_minors"].detail
    assert results["leading_minors"].data["d_signs"] == [1, 1, -1, 1]


def test_zero_input_column_is_rejected_with_the_reason(hover):
    B = hover.B.copy()
    B[:, 3] = 0.0  # M_z acts on nothing
    bad = dataclasses.replace(hover, B=B)
    c = controllability(bad)
    assert not c.passed and "rank 10 of 12" in c.detail and "psi" in c.detail and "M_z" in c.detail
    with pytest.raises(DesignError, match=r"'controllable' failed.*rank 10 of 12"):
        nominal_design(bad)


def test_non_minimum_phase_plant_is_rejected(hover):
    """x measured 0.1 m along the body axis: y_x = x + 0.1 theta has zeros at +-sqrt(g / 0.1)."""
    C = hover.C.copy()
    C[2, 4] = 0.1
    nmp = dataclasses.replace(hover, C=C)
    z = transmission_zeros(nmp)
    np.testing.assert_allclose(np.sort(z.real), [-np.sqrt(98.0), np.sqrt(98.0)], rtol=1e-9)
    r = minimum_phase(nmp, interactor_degrees(nmp))
    assert not r.passed and "9.89949" in r.detail and "2 expected" in r.detail
    with pytest.raises(DesignError, match=r"'minimum_phase' failed.*not in the open left half plane"):
        nominal_design(nmp)


def test_stable_zeros_are_cancelled_and_verified(hover):
    """y_x = x + 0.25 xd: G_x(s) = -490 (1 + 0.25 s) / s^4, one zero at -4, relative degree 3.

    The design cancels it: the closed-loop polynomial is prod d_i(s) (s + 4) and G_c = xi_m^-1 still.
    """
    C = hover.C.copy()
    C[2, 6] = 0.25
    plant = dataclasses.replace(hover, C=C)
    assert interactor_degrees(plant) == [2, 4, 3, 2]
    z = transmission_zeros(plant)
    np.testing.assert_allclose(z, [-4.0], rtol=1e-9)
    assert minimum_phase(plant, [2, 4, 3, 2]).passed
    d = nominal_design(plant)
    assert characteristic_polynomial_deviation(d, z) < 1e-12
    assert characteristic_polynomial_deviation(d) == float("inf")  # without the zero the degree is wrong
    assert gc_deviation(d) < 1e-9
    assert expected_characteristic_polynomial(d, z).size == plant.n + 1


def test_unobservable_plant(hover):
    C = hover.C.copy()
    C[3, 5] = 0.0
    C[3, 11] = 1.0  # measure psid instead of psi: psi itself is unobservable
    r = observability(dataclasses.replace(hover, C=C))
    assert not r.passed and "rank 11 of 12" in r.detail and "psi" in r.detail


def test_matching_condition_cannot_be_met(hover, params):
    A_m = decoupled_reference_model(hover, -2.0)
    assert np.all(np.linalg.eigvals(A_m).real < 0)
    np.testing.assert_array_equal(A_m[0:6], hover.A[0:6])  # eq. 21: kinematic rows fixed
    m = matching_condition(hover, A_m)
    assert m.rank_B == 4 and m.rank_augmented > m.rank_B and not m.satisfiable
    assert m.residual > 1.0
    # only the x and y acceleration rows are out of reach: thrust acts on z alone at hover
    bad_rows = {hover.state_names[i] for i, r in enumerate(m.row_residuals) if r > 1e-9}
    assert bad_rows == {"xd", "yd"}
    # a reachable A_m (the nominal closed loop itself) has zero residual: the test can fail
    d = nominal_design(hover)
    ok = matching_condition(hover, hover.A + hover.B @ d.Kx)
    assert ok.satisfiable and ok.residual < 1e-9


def test_generic_square_plant_design():
    """A 2x2 plant that is not a quadrotor: the design is general (eq. 24-27)."""
    A = np.array([[0.0, 1.0, 0.0], [-2.0, -3.0, 1.0], [0.0, 0.0, -1.0]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    plant = LinearPlant(A, B, C, np.zeros(3), np.zeros(2), ("a", "b", "c"), ("u1", "u2"), ("y1", "y2"),
                        "generic")
    d = nominal_design(plant, [-3.0, -1.5])
    assert list(d.degrees) == [2, 1]
    assert gc_deviation(d) < 1e-12
    assert characteristic_polynomial_deviation(d) < 1e-12


def test_operating_point_plant_and_rates(params):
    op = OperatingPoint(x=np.zeros(12), u=np.array([-params.mass_kg * params.g, 0, 0, 0]))
    np.testing.assert_array_equal(quadrotor_plant(params, op).A, plant_at(params).A)
    with pytest.raises(DesignError, match="omega_r does not apply"):
        plant_at(params, OperatingPointSpec(omega_r=10.0), "rates")
    with pytest.raises(DesignError, match="unknown plant kind"):
        plant_at(params, OperatingPointSpec(), "thrust")


def test_non_square_plant_is_rejected(hover):
    tall = dataclasses.replace(hover, C=np.vstack([hover.C, np.eye(12)[6]]),
                               output_names=(*hover.output_names, "xd"))
    results = {r.name: r for r in plant_checks(tall)}
    assert not results["full_rank_interactor"].passed
    assert "5 x 4" in results["full_rank_interactor"].detail
    with pytest.raises(DesignError, match="5 x 4.*need a square plant"):
        nominal_design(tall)
    rep = design_report(tall)
    assert not rep.passed
    json.dumps(rep.to_dict(), allow_nan=False)  # strict JSON even when figures are missing
