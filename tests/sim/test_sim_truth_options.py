"""A scenario's truth options: motor lag, drag, mean wind + Dryden gusts, sensor noise and
measurement delay in-process. Each changes the flight; the Python loop and the compiled loop stay bit-equal
with all of them; the random streams are the SITL's; YAML mistakes are reported with the key to fix."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from quad_offboard.config import ConfigError
from quad_offboard.control import build_controller
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import Scenario, TruthSpec, load_scenario
from quad_offboard.sim.batch import BatchJob, Draw, run_batch
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.sim.environment import TruthOptions
from quad_offboard.vehicle.environment import DragConfig, DrydenWind, NoiseConfig, WindConfig
from quad_offboard.vehicle.params import load_vehicle

EST = load_vehicle("paper")
DRAG = DragConfig(linear_n_s_m=(0.2, 0.2, 0.3))
GUSTS = WindConfig(mean_ned_m_s=(1.0, 0.5, 0.0), gust_intensity_m_s=(1.0, 1.0, 0.5),
                   gust_length_scale_m=(30.0, 30.0, 5.0))
NOISE = NoiseConfig(position_m=0.002, velocity_m_s=0.01, attitude_rad=0.0017, gyro_rad_s=0.005)
needs_jit = pytest.mark.skipif(not JIT_AVAILABLE, reason="the compiled loop needs numba")


def with_truth(name: str = "circle", **opts) -> Scenario:
    sc = load_scenario(name)
    return dataclasses.replace(sc, truth=dataclasses.replace(sc.truth, **opts))


def fly(sc: Scenario, preset: str = "recommended", duration: float = 3.0, compiled: bool = True):
    ctrl = build_controller(preset, EST, heading_rad=math.radians(sc.heading_deg))
    return simulate(sc, ctrl, config=SimConfig(duration_s=duration, compiled_loop=compiled))


class Spy:
    """A controller that records the state it is given (the Python loop flies it)."""

    def __init__(self, inner) -> None:
        self.inner, self.seen = inner, []
        self.plant, self.period_s, self.name = inner.plant, inner.period_s, "spy"

    def reset(self, t, x):
        self.inner.reset(t, x)

    def step(self, t, x, ref):
        self.seen.append(np.array(x, dtype=float))
        return self.inner.step(t, x, ref)


@pytest.mark.parametrize("opts", [
    {"motor_tau_s": 0.02},
    {"drag": DRAG},
    {"drag": DRAG, "wind": WindConfig(mean_ned_m_s=(0.0, 2.0, 0.0))},
    {"drag": DRAG, "wind": GUSTS, "seed": 2},
    {"noise": NOISE, "seed": 2},
    {"delay_s": 0.02},
    {"delay_s": 0.013},
], ids=["lag", "drag", "wind", "gusts", "noise", "delay", "delay-off-tick"])
def test_each_option_changes_the_flight(opts):
    base = fly(load_scenario("circle"))
    rec = fly(with_truth(**opts))
    assert not np.array_equal(rec.x, base.x)
    assert np.all(np.isfinite(rec.x))


@needs_jit
@pytest.mark.parametrize("preset, opts", [
    ("recommended", {"motor_tau_s": 0.02, "drag": DRAG, "wind": GUSTS, "noise": NOISE, "delay_s": 0.013,
                     "seed": 5}),
    ("fixed", {"motor_tau_s": 0.03, "drag": DRAG, "wind": GUSTS, "delay_s": 0.008, "seed": 1}),
    ("recommended", {"noise": NoiseConfig(position_m=0.003), "delay_s": 0.02}),
])
def test_compiled_loop_equals_python_loop_with_every_option(preset, opts):
    sc = with_truth(**opts)
    fast, slow = fly(sc, preset, 3.0, compiled=True), fly(sc, preset, 3.0, compiled=False)
    assert "loop_wall_s" in fast.summary and "loop_wall_s" not in slow.summary
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.u, slow.u)
    for k in slow.diagnostics:
        np.testing.assert_array_equal(fast.diagnostics[k], slow.diagnostics[k])
    assert compute_metrics(fast) == compute_metrics(slow)


def test_delay_is_the_state_of_delay_s_ago():
    """20 ms at 250 Hz: the controller reads the truth of 5 ticks before (the held initial state first)."""
    sc = with_truth(delay_s=0.02)
    spy = Spy(build_controller("pid", EST))
    rec = simulate(sc, spy, config=SimConfig(duration_s=1.0))
    seen = np.array(spy.seen)
    x0 = sc.initial_state.as_state()
    for k in range(5):
        np.testing.assert_array_equal(seen[k], x0)
    np.testing.assert_array_equal(seen[5:], rec.x[:-5])


def test_noise_is_white_on_the_measured_state_only():
    sc = with_truth(noise=NoiseConfig(position_m=0.01), seed=4)
    spy = Spy(build_controller("pid", EST))
    rec = simulate(sc, spy, config=SimConfig(duration_s=4.0))
    err = np.array(spy.seen) - rec.x
    assert np.all(err[:, 3:] == 0.0)  # only the position is noisy
    assert np.std(err[:, 0:3]) == pytest.approx(0.01, rel=0.05)
    assert abs(np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]) < 0.05  # white
    # the same seed gives the same flight, another seed another one
    again = simulate(sc, build_controller("pid", EST), config=SimConfig(duration_s=4.0))
    np.testing.assert_array_equal(again.x, rec.x)
    other = simulate(with_truth(noise=NoiseConfig(position_m=0.01), seed=5), build_controller("pid", EST),
                     config=SimConfig(duration_s=4.0))
    assert not np.array_equal(other.x, rec.x)


def test_gyro_noise_goes_through_the_body_rates():
    """Gyro noise is on p, q, r; the Euler rates the controller reads follow at the measured attitude."""
    sc = with_truth(noise=NoiseConfig(gyro_rad_s=0.01), seed=3)
    spy = Spy(build_controller("pid", EST))
    rec = simulate(sc, spy, config=SimConfig(duration_s=2.0))
    err = np.array(spy.seen) - rec.x
    assert np.all(err[:, 0:9] == 0.0)
    assert np.std(err[:, 9:12]) == pytest.approx(0.01, rel=0.1)


def test_streams_are_the_sitls():
    """The gusts are DrydenWind's stream from the SITL's seed split; the SITL takes a scenario's options."""
    opts = TruthOptions.of(TruthSpec(drag=DRAG, wind=GUSTS, seed=7))
    rows = opts.wind_rows(1000.0, 500)
    wind_ss, _ = np.random.SeedSequence(7).spawn(2)
    ref = DrydenWind(GUSTS, 1e-3, np.random.default_rng(wind_ss)).sample(500)
    np.testing.assert_array_equal(rows, ref)
    from sitl.vehicle import SitlPhysicsConfig, TruthVehicle

    veh = TruthVehicle(EST, TruthSpec(motor_tau_s=0.05, drag=DRAG, wind=GUSTS, noise=NOISE, delay_s=0.03, seed=7),
                       SitlPhysicsConfig())
    cfg = veh.config
    assert (cfg.motor_tau_s, cfg.drag, cfg.wind, cfg.noise, cfg.latency_s, cfg.seed) == (0.05, DRAG, GUSTS, NOISE,
                                                                                          0.03, 7)
    assert TruthVehicle(EST, TruthSpec(), SitlPhysicsConfig()).config == SitlPhysicsConfig()


def test_motor_lag_starts_at_hover():
    """The controller takes over a flying vehicle: with motor lag the rotors are already at hover speed."""
    rec = fly(with_truth("hover", motor_tau_s=0.05), duration=0.2)
    # rotors starting at rest would drop the vehicle ~0.2 m in 0.2 s; at hover it sinks only while the
    # controller learns the 10 % mass error (the trim is the estimated vehicle's)
    assert abs(rec.x[-1, 2] - rec.x[0, 2]) < 0.05


@needs_jit
def test_draws_equal_the_scenario_options():
    opts = {"motor_tau_s": 0.02, "drag": DRAG, "wind": GUSTS, "noise": NOISE, "delay_s": 0.01, "seed": 9}
    (res,), _ = run_batch([BatchJob("circle", "recommended", Draw(**opts))], duration_s=5.0)
    ref = compute_metrics(fly(with_truth(**opts), duration=5.0))
    # the same flight; the batch sums the RMS on the fly, compute_metrics over the record (rounding only)
    assert res.rms_error_last4s_m == pytest.approx(ref["rms_error_last4s_m"], rel=1e-12)
    assert res.max_error_m == pytest.approx(ref["max_error_m"], rel=1e-12)  # sqrt vs hypot
    assert res.as_dict()["wind"]["gust_intensity_m_s"] == GUSTS.gust_intensity_m_s
    # mixed batch: gusty, still and noisy vehicles share one call and fly as they would alone
    jobs = [BatchJob("circle", "recommended", Draw(**opts)), BatchJob("circle", "recommended"),
            BatchJob("circle", "fixed", Draw(noise=NOISE, seed=1))]
    results, _ = run_batch(jobs, duration_s=5.0)
    for job, r in zip(jobs, results):
        (alone,), _ = run_batch([job], duration_s=5.0)
        assert r.rms_error_last4s_m == alone.rms_error_last4s_m


def _write(tmp_path: Path, truth: str) -> Path:
    p = tmp_path / "s.yaml"
    p.write_text("duration_s: 5.0\nreference: {type: hover}\ntruth: " + truth + "\n")
    return p


@pytest.mark.parametrize("truth, match", [
    ("{delay: 0.02}", "did you mean 'delay_s'"),
    ("{noise: {positon_m: 0.01}}", "did you mean 'position_m'"),
    ("{wind: {mean_ned_m_s: [1.0, 0.0, 0.0]}}", "wind acts through drag"),
    ("{drag: {linear_n_s_m: [0.2, 0.2]}}", "linear_n_s_m: expected 3 items"),
    ("{delay_s: -0.01}", "delay_s: must be in"),
    ("{motor_tau_s: -1.0}", "motor_tau_s: must be >= 0"),
    ("{wind: {gust_intensity_m_s: [1.0, -1.0, 0.0]}, drag: {linear_n_s_m: [1, 1, 1]}}", "gust_intensity_m_s"),
])
def test_yaml_errors_name_the_key(tmp_path, truth, match):
    with pytest.raises(ConfigError, match=match):
        load_scenario(_write(tmp_path, truth))


@pytest.mark.parametrize("name", ["box-heading", "figure8-wind", "figure8-steady-wind", "figure8-rotor90",
                                  "figure8-heading45", "box-payload-drop", "figure8-gusts", "circle-noise-delay"])
def test_the_beyond_paper_scenarios_are_bundled(name):
    sc = load_scenario(name)
    assert sc.metrics == "path" and (sc.truth.mass_scale, sc.truth.inertia_scale) == (1.1, 1.1)


def test_box_heading_turns_90_deg_per_leg():
    traj = load_scenario("box-heading").trajectory()
    for t, psi in ((4.0, 0.0), (8.0, 90.0), (12.0, 180.0), (16.0, 270.0), (20.0, 360.0)):
        assert math.degrees(traj.sample(t).y_d[3]) == pytest.approx(psi, abs=1e-9)
