"""Lower-triangular interactor xi(s) = diag{s^l_i} T at tilted operating points (eq. 59 there too)."""

import json

import numpy as np
import pytest

from quad_offboard.cli import main
from quad_offboard.design import DesignError, nominal_design
from quad_offboard.design.closed_loop import closed_loop_plant, gc_deviation
from quad_offboard.design.interactor import transformed_plant, triangular_interactor
from quad_offboard.design.plant import LinearPlant
from quad_offboard.design.report import OperatingPointSpec, design_report, plant_at

S_POINTS = [0.3, 1j, -1 + 2j, 2.5 - 0.5j, 7j]


def _check_triangular_design(plant, expected_degrees):
    T, degrees = triangular_interactor(plant)
    assert degrees == expected_degrees
    assert np.array_equal(T, np.tril(T)) and np.array_equal(np.diag(T), np.ones(4))
    d = nominal_design(transformed_plant(plant, T))
    n = plant.n
    charpoly = np.real(np.poly(closed_loop_plant(d).A))
    np.testing.assert_allclose(charpoly, np.poly([-2.0] * n), rtol=1e-9, atol=1e-9 * 2.0**n)
    assert gc_deviation(d, S_POINTS) < 1e-9  # y~ = T y: G_c = diag{1 / (s+2)^l_i}
    # from r to the physical outputs y the closed loop is T^-1 xi_m^-1(s)
    A_cl = plant.A + plant.B @ d.Kx
    for s in S_POINTS:
        G_y = plant.C @ np.linalg.solve(s * np.eye(n) - A_cl, plant.B @ d.Kr)
        expected = np.linalg.solve(T, np.diag([1 / (s + 2.0) ** l for l in degrees]))
        assert np.max(np.abs(G_y - expected)) < 1e-9
    return T


def test_tilted_point_eq59_with_triangular_interactor(params):
    theta = np.radians(5)
    plant = plant_at(params, OperatingPointSpec(theta=theta, psi=np.pi / 2))
    with pytest.raises(DesignError, match="--interactor triangular"):
        nominal_design(plant)
    T = _check_triangular_design(plant, [2, 4, 4, 2])
    # at psi = 90 deg a pitch tilts the thrust along y: y~ = y - tan(theta) z
    assert T[1, 0] == pytest.approx(-np.tan(theta), rel=1e-12)
    assert np.count_nonzero(T - np.eye(4)) == 1


@pytest.mark.parametrize("seed", range(4))
def test_random_tilted_non_equilibrium_points(params, seed):
    rng = np.random.default_rng(seed)
    phi, theta = rng.uniform(-0.4, 0.4, 2)
    spec = OperatingPointSpec(phi=phi, theta=theta, psi=rng.uniform(-np.pi, np.pi),
                              euler_rates=tuple(rng.normal(size=3) * 0.3), omega_r=float(rng.normal() * 200))
    _check_triangular_design(plant_at(params, spec), [2, 4, 4, 2])
    rate_spec = OperatingPointSpec(phi=phi, theta=theta, psi=spec.psi)
    _check_triangular_design(plant_at(params, rate_spec, "rates"), [2, 3, 3, 1])


def test_level_point_needs_no_transformation(params):
    T, degrees = triangular_interactor(plant_at(params))
    np.testing.assert_array_equal(T, np.eye(4))
    assert degrees == [2, 4, 4, 2]


def test_polynomial_interactor_case_is_a_clear_error():
    """y1 = u1 / s, y2 = (u1 + u2 / s) / s^2: G is full rank but y2 reaches u1 at degree 2 along the
    row of y1 (degree 1), so T would need an s-term (y2 - s y1): reported, not designed."""
    A = np.zeros((4, 4))
    A[1, 2] = A[2, 3] = 1.0  # x2' = x3, x3' = x4 + u1
    B = np.zeros((4, 2))
    B[0, 0] = B[2, 0] = 1.0
    B[3, 1] = 1.0
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 1] = 1.0
    plant = LinearPlant(A, B, C, np.zeros(4), np.zeros(2), ("a", "b", "c", "d"), ("u1", "u2"), ("y1", "y2"),
                        "generic")
    assert np.linalg.matrix_rank(plant.transfer_matrix(1.3 + 0.4j)) == 2
    with pytest.raises(DesignError, match="polynomial entries"):
        triangular_interactor(plant)


def test_report_and_cli_with_triangular_interactor(params, capsys):
    spec = OperatingPointSpec(theta=np.radians(5), psi=np.pi / 2)
    rep = design_report(plant_at(params, spec), params=params, spec=spec, interactor="triangular")
    assert rep.passed and rep.plant.output_names[1] == "y - 0.08749 z"
    rc = main(["design", "--operating-point", "psi=90,theta=5", "--interactor", "triangular", "--json", "-"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["interactor"] == "triangular" and data["passed"] is True
    assert data["interactor_degrees"] == [2, 4, 4, 2]
    assert data["interactor_T"][1][0] == pytest.approx(-np.tan(np.radians(5)))
    assert data["equilibrium"] is False
