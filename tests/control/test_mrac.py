"""The adaptive law (eq. 28-46) on the LINEAR plant: filter exactness, the Lyapunov function of eq. 45,
stability of every preset at 250 Hz, the effective adaptation rates behind the recommended gamma_i."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from quad_offboard.config import ConfigError
from quad_offboard.control import build_controller
from quad_offboard.control.factory import design_plant
from quad_offboard.control.filters import VectorFilter, monic_power
from quad_offboard.control.mrac import effective_adaptation_rates, integral_of_decay, lyapunov_function
from quad_offboard.design import nominal_design
from quad_offboard.trajectories import build_trajectory
from quad_offboard.vehicle.params import load_vehicle

EST = load_vehicle("paper")
TRUE = EST.scaled(1.1, 1.1)
H = 1 / 250


def fly_linear(ctrl, truth, traj, duration, x0=None, with_trim_error=False, on_step=None):
    """The design plant of *truth* (exact ZOH discretisation, as the held input really is) under *ctrl*.

    Without ``with_trim_error`` the truth shares the controller's trim u_hat (the pure linear error
    model of eq. 30); with it the truth needs its own -m g. Returns (t, y - y_d, u).
    """
    h = ctrl.period_s
    Ad, Bd, *_ = scipy.signal.cont2discrete((truth.A, truth.B, truth.C, np.zeros((4, 4))), h)
    u_trim = truth.u_hat if with_trim_error else ctrl.plant.u_hat
    x = truth.x_hat.copy() if x0 is None else np.array(x0, float)
    ctrl.reset(0.0, x)
    T, E, U = [], [], []
    for k in range(int(round(duration / h)) + 1):
        t = k * h
        ref = traj.sample(t)
        out = ctrl.step(t, x, ref)
        if on_step is not None:
            on_step(ctrl)
        x = truth.x_hat + Ad @ (x - truth.x_hat) + Bd @ (out.u - u_trim)
        T.append(t)
        E.append(out.y - ref.y_d)
        U.append(out.u)
    return np.array(T), np.array(E), np.array(U)


# -- filters -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_filters_are_exact_discretisations(hold):
    """F, xi_m F and xi_m^-1 stepped at 250 Hz equal scipy.signal.lsim of the continuous filter."""
    rng = np.random.default_rng(3)
    f = monic_power(-2.0, 4)
    d2 = np.poly([-2.0, -2.0])
    n = 300
    t = np.arange(n) * H
    v = np.cumsum(rng.standard_normal(n)) * 0.1
    for num, den in [((1.0,), f), (tuple(d2), f), (tuple(f), f), ((1.0,), d2)]:
        flt = VectorFilter(np.asarray(den), (np.asarray(num),), 1, H, hold=hold)
        out = np.array([flt.step(v[k : k + 1])[0, 0] for k in range(n)])
        _, ref, _ = scipy.signal.lsim((num, den), v, t, interp=(hold == "foh"))
        assert np.max(np.abs(out - ref)) < 1e-9 * max(1.0, np.max(np.abs(ref)))


def test_zoh_advance_and_reference_model_initial_state():
    f = monic_power(-3.0, 3)
    flt = VectorFilter(f, (np.array([1.0]),), 2, H, hold="zoh")
    v = np.array([[1.0, -2.0]] * 50)
    out = np.array([flt.advance(vk)[0] for vk in v])
    _, ref_next, _ = scipy.signal.lsim(([1.0], f), np.ones(51), np.arange(51) * H, interp=False)
    assert np.allclose(out[:, 0], ref_next[1:], atol=1e-12)
    assert np.allclose(out[:, 1], -2 * ref_next[1:], atol=1e-12)
    # a reference model started at [y, y'] = [1, -0.5] with no input follows the free response
    d = np.poly([-2.0, -2.0])
    rm = VectorFilter(d, (np.array([1.0]),), 1, H)
    rm.reset(np.array([[1.0], [-0.5]]))
    ys = [rm.step(np.zeros(1))[0, 0] for _ in range(101)]
    tt = np.arange(101) * H
    free = (1.0 + (2.0 * 1.0 - 0.5) * tt) * np.exp(-2.0 * tt)
    assert np.allclose(ys, free, atol=1e-12)


def test_integral_of_decay_equals_block_exponential():
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-6, 1.0, 50.0, 5e4):
        B = rng.standard_normal((4, 4))
        A = scale * (B @ B.T + 0.1 * np.eye(4)) + scale * 0.3 * rng.standard_normal((4, 4))
        M = np.zeros((8, 8))
        M[:4, :4] = -A * H
        M[:4, 4:] = np.eye(4) * H
        ref = scipy.linalg.expm(M)[:4, 4:]
        assert np.allclose(integral_of_decay(A, H), ref, rtol=1e-10, atol=1e-15)


# -- Lyapunov function (eq. 45-46) -------------------------------------------------------------------


def test_lyapunov_function_non_increasing_along_paper_law():
    """V of eq. 45 with the TRUE Theta*, Psi* = DS, lambda* = 0 (diagonal K_p) never increases.

    Linear 110 % plant, zero initial conditions (eq. 30's initial-condition term vanishes), the
    printed law (paper preset) at 1 kHz (the error model holds up to the sampling of omega).
    """
    ctrl = build_controller("paper", EST, rate_hz=1000.0)
    truth = design_plant(TRUE)
    star = nominal_design(truth)
    S = np.linalg.solve(ctrl.factors.D, star.Kp)  # K_p* = L* D S*, L* = I
    assert np.allclose(S, np.diag(np.diag(S))) and np.all(np.diag(S) > 0)
    cfg = ctrl.config
    V, V_theta = [], []

    def record(c):
        V.append(lyapunov_function(c.theta - star.theta, S, c.psi - star.Kp, cfg.psi_gain,
                                   c.lambdas[1:], cfg.lambda_gain, cfg.theta_gain))
        V_theta.append(lyapunov_function(c.theta - star.theta, S, 0 * c.psi, 1.0, [], 1.0, cfg.theta_gain))

    fly_linear(ctrl, truth, _smooth_multi_reference(), 4.0, on_step=record)
    V, V_theta = np.array(V), np.array(V_theta)
    assert np.all(np.isfinite(V))
    drop = V[0] - V[-1]
    assert drop > 0 and V_theta[-1] < V_theta[0], "V did not decrease: the law did not adapt"
    rises = np.diff(V)
    # a wrong sign anywhere in eq. 42-44 makes V grow at the rate it now falls
    assert np.max(rises) <= 1e-3 * drop, f"V increased by {np.max(rises):.3g} (total decrease {drop:.3g})"


class _smooth_multi_reference:
    """y_d starting at rest at zero (so r(0) = 0): every output moves, all derivatives analytic."""

    def sample(self, t: float):
        from quad_offboard.control.base import ReferenceSample

        w = np.array([1.3, 0.9, 1.1, 0.7])
        a = np.array([-0.3, 0.2, 0.25, 0.1])
        k = np.arange(5)
        derivs = np.zeros((4, 5))
        for i in range(4):
            # a (1 - cos(w t))^2 / 4 ... use a sin^4-free form: a (1 - cos w t): derivatives analytic
            c = np.cos(w[i] * t + k * np.pi / 2) * w[i] ** k
            derivs[i] = -a[i] * c
            derivs[i, 0] += a[i]
        return ReferenceSample(t, derivs)


# -- stability at 250 Hz ------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["paper", "recommended", "fixed"])
@pytest.mark.parametrize("plant_kind", ["thrust-torque", "rates"])
def test_every_preset_stays_finite_at_250_hz_on_the_linear_plant(preset, plant_kind):
    ctrl = build_controller(preset, EST, plant_kind=plant_kind)
    truth = design_plant(TRUE, plant_kind)
    traj = build_trajectory({"type": "circle", "radius_m": 0.5, "period_s": 4.0})
    x0 = truth.x_hat.copy()
    x0[:2] = [0.65, 0.15]
    _, E, U = fly_linear(ctrl, truth, traj, 8.0, x0=x0, with_trim_error=True)
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(E))
    if preset == "recommended":
        assert np.sqrt(np.mean(E[-500:, :3] ** 2)) < 2e-3


def test_explicit_euler_of_the_paper_law_blows_up_and_the_exact_step_does_not(tmp_path):
    """With D = K_p_hat the x/y rates are ~2e5/s: h * rate >> 2 at 250 Hz, so explicit Euler diverges."""
    p = tmp_path / "paper-euler.yaml"
    p.write_text("type: mrac\nintegrator: euler\n")
    truth = design_plant(TRUE)
    traj = _smooth_multi_reference()
    _, _, U_euler = fly_linear(build_controller(p, EST), truth, traj, 4.0)
    _, _, U_exact = fly_linear(build_controller("paper", EST), truth, traj, 4.0)
    torque_exact = np.max(np.abs(U_exact[:, 1:3]))
    assert np.all(np.isfinite(U_exact)) and torque_exact < 1.0
    with np.errstate(invalid="ignore"):
        assert not np.all(np.isfinite(U_euler)) or np.max(np.abs(U_euler[:, 1:3])) > 1e4 * torque_exact


def test_effective_adaptation_rates_paper_vs_recommended():
    """Paper (gamma_i = |k_pi|): k_pi^2 -> ~2.5/s altitude, ~2e5/s x and y; recommended: ~gain on all."""
    kp_true = nominal_design(design_plant(TRUE)).Kp
    paper = build_controller("paper", EST)
    rec = build_controller("recommended", EST)
    rp = effective_adaptation_rates(kp_true, paper.factors, paper.config.theta_gain)
    rr = effective_adaptation_rates(kp_true, rec.factors, rec.config.theta_gain)
    assert 2.0 < rp[0] < 3.0 and rp[1] > 1e5 and rp[2] > 1e5
    assert np.max(rp) / np.min(rp) > 1e4
    assert np.allclose(rr / rec.config.theta_gain, 1 / 1.1, rtol=0.02)  # 110 % plant: k_p / k_p_hat
    assert np.max(rp) * H > 2 and np.max(rr) * H < 2  # explicit-Euler stability bound h * rate < 2


def test_diagnostics_and_bad_options(tmp_path):
    ctrl = build_controller("recommended", EST)
    traj = build_trajectory({"type": "hover", "position_m": [0.0, 0.0, -0.5]})
    out = ctrl.step(0.0, ctrl.plant.x_hat, traj.sample(0.0))
    for key in ("theta_dev_norm", "eps_over_m", "m2", "alarm", "psi_norm", "lambda_norm"):
        assert key in out.diagnostics and np.isfinite(out.diagnostics[key])
    p = tmp_path / "bad.yaml"
    p.write_text("type: mrac\nbias: true\nbias_inputs: [7]\n")
    with pytest.raises(ConfigError, match="bias_inputs"):
        build_controller(p, EST)
    p.write_text("type: mrac\ngamma: [1.0, 2.0]\n")
    with pytest.raises(ConfigError, match="gamma needs 4 entries"):
        build_controller(p, EST)
    p.write_text("type: mrac\nrobust: {sigma: -1.0}\n")
    with pytest.raises(ConfigError, match="sigma"):
        build_controller(p, EST)


def test_projection_bounds_raise_the_alarm(tmp_path):
    """A tight projection clips Theta at its bound and reports it through the alarm diagnostic."""
    p = tmp_path / "tight.yaml"
    p.write_text("type: mrac\ngamma: inverse-hfg\npsi_init: hfg\ntheta_gain: 50.0\n"
                 "regressor_scaling: nominal\nrobust: {theta_bound_rel: 0.001}\n")
    ctrl = build_controller(p, EST)
    alarms = []
    truth = design_plant(TRUE)
    fly_linear(ctrl, truth, _smooth_multi_reference(), 2.0, on_step=lambda c: alarms.append(c._hit_bound))
    assert any(alarms)
    dev = np.abs(ctrl.theta - ctrl.theta0)
    assert np.all(dev <= 0.001 * ctrl._theta_scale + 1e-15)


def _variant(tmp_path, name: str, **overrides) -> object:
    import yaml

    from quad_offboard.config import load_yaml, resolve_config

    data = load_yaml(resolve_config("recommended", "controllers"))
    data.update(overrides)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return build_controller(p, EST)


def test_bias_entry_removes_the_trim_residual_at_zero_reference(tmp_path):
    """The trim -m_hat g leaves 0.59 N at 110 % mass; at zero reference only the bias entry (or the
    disturbance observer, which sees it as a vertical force) can absorb it."""
    truth = design_plant(TRUE)
    hover = build_trajectory({"type": "hover", "position_m": [0.0, 0.0, 0.0]})
    no_dob = {"dob_force_bandwidth": 0.0, "dob_torque_bandwidth": 0.0}
    _, E_bias, _ = fly_linear(_variant(tmp_path, "bias", **no_dob), truth, hover, 8.0, with_trim_error=True)
    no_bias = _variant(tmp_path, "nobias", bias=False, **no_dob)
    _, E_none, _ = fly_linear(no_bias, truth, hover, 8.0, with_trim_error=True)
    _, E_dob, _ = fly_linear(_variant(tmp_path, "dob", bias=False), truth, hover, 8.0, with_trim_error=True)
    assert np.max(np.abs(E_bias[-250:, 0])) < 1e-3
    assert np.max(np.abs(E_dob[-250:, 0])) < 1e-3
    assert np.min(np.abs(E_none[-250:, 0])) > 1e-2


def test_reference_model_started_at_the_plant(tmp_path):
    """reference_model_init: plant -> y_m(0) = y(0) and e(0) = 0; at rest -> e(0) is the initial offset."""
    x0 = np.zeros(12)
    x0[:2] = [0.65, 0.15]
    traj = build_trajectory({"type": "circle", "radius_m": 0.5, "period_s": 4.0})
    for init, e0 in (("plant", 0.0), ("rest", 0.65)):
        c = _variant(tmp_path, init, reference_model_init=init)
        c.reset(0.0, x0)
        out = c.step(0.0, x0, traj.sample(0.0))
        assert out.e[2] == pytest.approx(e0, abs=1e-12)
