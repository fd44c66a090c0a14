"""In-process closed loop: truth, events, motor map, rate loop, divergence, sampling."""

import math

import numpy as np
import pytest
from scipy import signal

from quad_offboard.control.base import ControlOutput
from quad_offboard.design import nominal_design, quadrotor_plant, rate_plant
from quad_offboard.scenario import Event, InitialState, Scenario, TruthSpec
from quad_offboard.sim import RateLoop, SimConfig, actuate, divergence, simulate, true_params
from quad_offboard.trajectories import reference_input
from quad_offboard.vehicle import dynamics, hover_operating_point, load_vehicle, motor_map, rk4_step

EST = load_vehicle("paper")


class Nominal:
    """The fixed nominal controller u = u_hat + K_x (x - x_hat) + K_r r (eq. 20, 26), for these tests."""

    def __init__(self, kind="thrust-torque", psi=0.0, rate_hz=250.0):
        if kind == "rates":
            self.plant = rate_plant(EST, psi)
        else:
            self.plant = quadrotor_plant(EST, hover_operating_point(EST, psi))
        self.design = nominal_design(self.plant)
        self.name, self.period_s = "nominal", 1.0 / rate_hz
        self.calls = []

    def reset(self, t, x):
        self.calls = []

    def step(self, t, x, ref):
        self.calls.append(t)
        d = ref.derivs.copy()
        d[:, 0] -= self.plant.C @ self.plant.x_hat
        r = reference_input(self.design.xi_m, self.design.degrees, d)
        u = self.plant.u_hat + self.design.Kx @ (x - self.plant.x_hat) + self.design.Kr @ r
        y = self.plant.C @ x
        return ControlOutput(u=u, y=y, y_m=ref.y_d, e=y - ref.y_d, r=r,
                             diagnostics={"k": float(len(self.calls))})


class Constant:
    """Holds one input forever (to drive the truth somewhere on purpose)."""

    def __init__(self, u):
        self.plant = quadrotor_plant(EST)
        self.name, self.period_s, self.u = "constant", 0.004, np.asarray(u, float)

    def reset(self, t, x):
        pass

    def step(self, t, x, ref):
        return ControlOutput(u=self.u, y=np.zeros(4), y_m=np.zeros(4), e=np.zeros(4), r=np.zeros(4))


def scenario(duration=2.0, mass=1.0, inertia=1.0, reference=None, events=(), position=(0.0, 0.0, 0.0)):
    return Scenario(name="t", duration_s=duration, truth=TruthSpec("paper", mass, inertia),
                    initial_state=InitialState(position_m=position), reference=reference or {"type": "hover"},
                    events=tuple(events))


def test_exact_plant_holds_hover_exactly():
    rec = simulate(scenario(2.0), Nominal())
    assert not rec.summary["diverged"]
    assert np.max(np.abs(rec.x)) < 1e-12


def test_sampled_data_controller_runs_at_its_rate_with_zoh():
    c = Nominal(rate_hz=250.0)
    rec = simulate(scenario(1.0), c)
    assert len(c.calls) == 251 and len(rec) == 251
    np.testing.assert_allclose(np.diff(c.calls), 0.004, atol=1e-12)
    assert rec.diagnostics["k"][-1] == 251
    with pytest.raises(ValueError, match="integer multiple"):
        simulate(scenario(1.0), Nominal(rate_hz=300.0))


def test_small_altitude_step_follows_reference_model():
    """On the exact plant the closed loop is G_c = xi_m^{-1}: z follows 4/(s+2)^2 of the step."""
    ref = {"type": "step", "t_step_s": 0.5, "end_m": [0.0, 0.0, -0.05]}
    rec = simulate(scenario(5.0, reference=ref), Nominal())
    t = rec.t
    _, z_m, _ = signal.lsim(([4.0], [1.0, 4.0, 4.0]), np.where(t >= 0.5, -0.05, 0.0), t)
    assert np.max(np.abs(rec.y[:, 0] - z_m)) < 2e-4  # ZOH of a 250 Hz loop on a 2 rad/s design


def test_force_step_event_moves_the_truth_by_the_design_dc_gain():
    """z'' + 4 z' + 4 z = F_ext / m  ->  z_ss = F_ext / (4 m) (nominal z loop of eq. 26)."""
    ev = Event(t_s=0.5, kind="force_step", value=(0.0, 0.0, 0.24))
    rec = simulate(scenario(10.0, events=[ev]), Nominal())
    assert rec.y[-1, 0] == pytest.approx(0.24 / (4 * 0.6), abs=1e-5)
    assert np.max(np.abs(rec.y[rec.t < 0.5, 0])) < 1e-12


def test_mass_step_changes_the_true_mass():
    """Trim -m_hat g: a heavier truth settles at z = (m_true - m_hat) g / (4 m_hat)."""
    ev = Event(t_s=0.5, kind="mass_step", value=(1.3,))
    rec = simulate(scenario(10.0, events=[ev]), Nominal())
    assert rec.y[-1, 0] == pytest.approx(0.3 * 9.8 / 4, rel=1e-4)


def test_truth_is_scaled_estimate():
    p = true_params(scenario(mass=1.1, inertia=1.1), EST)
    assert (p.mass_kg, p.jx, p.jz) == pytest.approx((0.66, 0.022, 0.055))


def test_actuation_saturates_and_scales_per_rotor():
    hover = np.array([-EST.mass_kg * EST.g, 0, 0, 0])
    u, omega_r = actuate(hover, EST, np.ones(4))
    np.testing.assert_allclose(u, hover, atol=1e-9)
    assert omega_r == pytest.approx(0.0, abs=1e-9)
    big, _ = actuate(np.array([-100.0, 0, 0, 0]), EST, np.ones(4))
    assert big[0] == pytest.approx(-EST.thrust_max_n)
    weak, _ = actuate(hover, EST, np.array([0.5, 1, 1, 1]))
    assert weak[0] == pytest.approx(hover[0] * 7 / 8)  # one rotor of four at half thrust
    assert weak[1] > 0 and weak[2] < 0 and abs(weak[3]) > 0  # and the torques it leaves behind
    yaw, omega_r = actuate(np.array([-6.0, 0, 0, 0.05]), EST, np.ones(4))
    assert omega_r != 0.0  # gyroscopic term fed from the same rotor speeds


def test_motor_efficiency_event_disturbs_attitude():
    ev = Event(t_s=0.2, kind="motor_efficiency", value=(1.0, 0.9))
    rec = simulate(scenario(1.0, events=[ev]), Nominal())
    assert np.max(np.abs(rec.x[rec.t < 0.2, 3:5])) < 1e-12
    assert np.max(np.abs(rec.x[:, 3:5])) > 1e-3


def test_divergence_is_marked_and_the_run_flies_on_without_exception():
    rec = simulate(scenario(5.0), Constant([-5.0, 0.5, 0.0, 0.0]))
    assert rec.summary["diverged"] and "tilt" in rec.summary["divergence"]
    assert rec.summary["diverged_at_s"] < 2.0
    assert rec.t[-1] == 5.0 and np.all(np.isfinite(rec.x))
    stopped = simulate(scenario(5.0), Constant([-5.0, 0.5, 0.0, 0.0]), config=SimConfig(stop_on_divergence=True))
    assert stopped.t[-1] == pytest.approx(rec.summary["diverged_at_s"], abs=0.005)
    nan = simulate(scenario(1.0), Constant([math.nan, 0, 0, 0]))
    assert nan.summary["diverged"] and nan.summary["divergence"] == "non-finite state"
    assert divergence(np.r_[200.0, np.zeros(11)]) == "position beyond 100 m"
    assert divergence(np.zeros(12)) is None


def test_rate_loop_tracks_commanded_body_rate():
    loop = RateLoop(EST)
    x = np.zeros(12)
    dt = 0.001
    u_f = -EST.mass_kg * EST.g
    for _ in range(1000):  # yaw is the slow axis (6 rad/s bandwidth, small yaw authority)
        m = loop.torques(x, np.array([0.5, -0.2, 0.1]), dt)
        x = rk4_step(lambda s, m=m: dynamics(s, np.r_[u_f, m], EST), x, dt)
    # eq. 5 drives Euler-angle accelerations, the loop measures body rates: the kinematic coupling
    # leaves a slowly integrated residual on the weak yaw axis
    err = np.abs(loop.body_rates(x) - [0.5, -0.2, 0.1])
    assert err[0] < 0.01 and err[1] < 0.01 and err[2] < 0.025


def test_rate_plant_closed_loop_recovers_offset():
    """Nominal design on the rate plant (degrees [2, 3, 3, 1]) behind the PX4-like rate loop."""
    rec = simulate(scenario(6.0, position=(0.1, -0.1, 0.1)), Nominal("rates"))
    assert rec.meta["plant_kind"] == "rates" and rec.meta["input_names"][1] == "p"
    assert not rec.summary["diverged"]
    assert np.max(np.abs(rec.x[-1, 0:3])) < 5e-3
    assert np.max(np.abs(rec.x[:, 3:5])) > 1e-3  # it did tilt to get there


def test_physics_rate_and_duration_override():
    rec = simulate(scenario(5.0), Nominal(), config=SimConfig(physics_hz=500.0, duration_s=0.5))
    assert rec.t[-1] == pytest.approx(0.5) and rec.meta["physics_hz"] == 500.0


def test_motor_map_matches_thrust_maximum():
    assert motor_map(np.full(4, EST.rotor_speed_max), EST)[0] == pytest.approx(-EST.thrust_max_n)
