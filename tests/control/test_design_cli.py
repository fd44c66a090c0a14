"""``quad-offboard design``: JSON keys and values, operating points, exit codes and error messages."""

import json
import subprocess
import sys

import numpy as np
import pytest

from quad_offboard.cli import main


def run_json(capsys, *argv):
    rc = main(["design", "--json", "-", *argv])
    out = capsys.readouterr()
    return rc, (json.loads(out.out) if out.out.strip() else None), out.err


def test_json_paper_design(capsys):
    rc, data, _ = run_json(capsys)
    assert rc == 0
    for key in ("interactor_degrees", "high_frequency_gain", "high_frequency_gain_det",
                "leading_principal_minors", "Kx", "Kr", "closed_loop_poles", "checks", "lds",
                "matching_residual", "transmission_zeros"):
        assert key in data, key
    assert data["interactor_degrees"] == [2, 4, 4, 2]
    np.testing.assert_allclose(data["high_frequency_gain"], np.diag([1 / 0.6, 490, -490, 20]), atol=1e-12)
    assert data["high_frequency_gain_det"] == pytest.approx(-8003333.333, rel=1e-9)
    assert np.sign(data["leading_principal_minors"]).tolist() == [1, 1, -1, -1]
    assert np.shape(data["Kx"]) == (4, 12) and np.shape(data["Kr"]) == (4, 4)
    np.testing.assert_allclose(data["Kr"], np.linalg.inv(np.diag([1 / 0.6, 490, -490, 20])), atol=1e-15)
    poles = np.array(data["closed_loop_poles"])
    assert poles.shape == (12, 2) and np.max(np.abs(poles[:, 0] + 2)) < 1e-2
    assert data["gc_deviation"] < 1e-9 and data["characteristic_polynomial_deviation"] < 1e-12
    assert data["checks"] == {"controllable": True, "observable": True, "minimum_phase": True,
                              "full_rank_interactor": True, "leading_minors": True}
    np.testing.assert_allclose(data["lds"]["D"], np.diag([1 / 0.6, 490, -490, 20]))
    assert data["matching_residual"] > 1.0 and data["matching"]["satisfiable"] is False
    assert data["equilibrium"] is True
    assert data["transfer_matrix"][1][1] == "490 / s^4"


def test_json_psi_90_and_gamma(capsys):
    rc, data, _ = run_json(capsys, "--operating-point", "psi=90", "--gamma", "2")
    assert rc == 0  # the nominal design verifies ...
    assert data["checks"]["leading_minors"] is False  # ... but Delta_2 = 0: the LDS needs reordered inputs
    assert data["lds"] is None and data["mrac_ready"] is False
    assert "['F_z', 'M_y', 'M_x', 'M_z']" in data["check_details"]["leading_minors"]
    rc, data, _ = run_json(capsys, "--operating-point", "psi=30", "--gamma", "2,3,4,5")
    assert rc == 0 and data["mrac_ready"] is True
    assert np.abs(np.diag(data["lds"]["D"])).tolist() == [2, 3, 4, 5]


def test_json_tilted_point_fails_with_reason(capsys, tmp_path):
    rc, data, _ = run_json(capsys, "--operating-point", "psi=90,theta=5")
    assert rc == 1
    assert data["equilibrium"] is False and data["Kx"] is None
    assert "tilted operating point" in data["errors"]["design"]


def test_rate_plant_and_poles(capsys):
    rc, data, _ = run_json(capsys, "--plant", "rates", "--poles", "-3")
    assert rc == 0 and data["interactor_degrees"] == [2, 3, 3, 1]
    assert np.shape(data["Kx"]) == (4, 9)
    assert np.max(np.abs(np.array(data["closed_loop_poles"])[:, 0] + 3)) < 1e-2
    rc, data, _ = run_json(capsys, "--poles=-1,-2,-3,-4")
    assert rc == 0 and data["xi_m"][3] == [1.0, 8.0, 16.0]


@pytest.mark.parametrize("argv, message", [
    (["--operating-point", "pzi=90"], "did you mean 'psi'"),
    (["--operating-point", "psi=abc"], "not a number"),
    (["--operating-point", "theta=95"], "within (-90, 90)"),
    (["--operating-point", "phid=10,p=3"], "not both"),
    (["--poles", "2"], "must be negative"),
    (["--poles=-1,-2"], "one per output"),
    (["--gamma", "-1"], "must be positive"),
    (["--plant", "torque"], "invalid choice"),
    (["--plant", "rates", "--operating-point", "omega_r=100"], "omega_r does not apply"),
    (["--vehicle", "papr"], "did you mean 'paper'"),
])
def test_bad_arguments_exit_2(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        rc = main(["design", *argv])
        raise SystemExit(rc)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_report_and_json_file_via_subprocess(tmp_path):
    out = tmp_path / "design.json"
    proc = subprocess.run([sys.executable, "-m", "quad_offboard", "design", "--json", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for text in ("rank 12 of 12", "490 / s^4", "det K_p = -8003333.333", "no K_x exists", "design verified"):
        assert text in proc.stdout
    assert json.loads(out.read_text())["interactor_degrees"] == [2, 4, 4, 2]


def test_unwritable_json_path_is_a_clear_error(capsys, tmp_path):
    rc = main(["design", "--json", str(tmp_path / "no-such-dir" / "d.json")])
    assert rc == 2
    assert "cannot write" in capsys.readouterr().err
