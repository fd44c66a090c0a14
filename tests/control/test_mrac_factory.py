"""The controller factory: presets by name or path, both plant kinds, actionable configuration errors."""

from __future__ import annotations

import numpy as np
import pytest

from quad_offboard.config import ConfigError
from quad_offboard.control import Controller, ReferenceSample, build_controller
from quad_offboard.design import nominal_design
from quad_offboard.vehicle.params import load_vehicle

EST = load_vehicle("paper")


@pytest.mark.parametrize("plant_kind,n", [("thrust-torque", 12), ("rates", 9)])
def test_fixed_is_the_nominal_design(plant_kind, n):
    c = build_controller("fixed", EST, plant_kind=plant_kind)
    assert isinstance(c, Controller) and c.plant.n == n and c.period_s == pytest.approx(1 / 250)
    rng = np.random.default_rng(1)
    x = c.plant.x_hat + 0.05 * rng.standard_normal(n)
    # at heading 0 (held), zero angular rates, the heading frame is the identity and the drift torque zero
    x[5] = 0.0
    x[9:] = 0.0
    d = np.zeros((4, 5))
    d[:, 0] = [-1.0, 0.2, -0.3, 0.0]
    c.reset(0.0, x)
    out = c.step(0.0, x, ReferenceSample(0.0, d))
    nd = nominal_design(c.plant)
    r = np.array([dd[-1] for dd in nd.xi_m]) * (d[:, 0] - c.plant.C @ c.plant.x_hat)
    assert np.allclose(out.r, r)
    assert np.allclose(out.u, c.plant.u_hat + nd.Kx @ (x - c.plant.x_hat) + nd.Kr @ r)


def test_preset_by_path_and_unknown_key(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("type: mrac\nadapt: false\n")
    assert build_controller(p, EST).name == "mine"
    p.write_text("type: mrac\ntheta_gian: 2.0\n")
    with pytest.raises(ConfigError, match="theta_gian.*did you mean 'theta_gain'"):
        build_controller(p, EST)
    p.write_text("type: lqr\n")
    with pytest.raises(ConfigError, match="type: must be one of mrac, pid"):
        build_controller(p, EST)
    with pytest.raises(ConfigError, match="did you mean 'paper'"):
        build_controller("papr", EST)
    p.write_text("type: mrac\nfilter_pole: 1.0\n")
    with pytest.raises(ConfigError, match="filter_pole must be negative"):
        build_controller(p, EST)


def test_heading_90_reorders_inputs_for_lds():
    c = build_controller("paper", EST, heading_rad=np.pi / 2)
    # x is driven by M_x and y by M_y at psi = 90 deg: K_p P has nonzero leading minors.
    kp_p = c.design.Kp @ c.factors.perm
    assert np.all(np.abs(np.diag(kp_p)) > 1.0)
    assert np.allclose(c.factors.L @ c.factors.D @ c.factors.S, kp_p)
