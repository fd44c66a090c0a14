"""The batch runner (quad_offboard.sim.batch): many vehicles in one compiled loop, each the same flight
``simulate`` flies, in any mix of scenarios, presets and parameter draws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_offboard.control import build_controller
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.batch import BatchJob, Draw, run_batch
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.vehicle.params import load_vehicle

pytestmark = pytest.mark.skipif(not JIT_AVAILABLE, reason="the batch runner needs numba")
EST = load_vehicle("paper")


def python_loop(scenario: str, preset: str, duration: float | None = None):
    sc = load_scenario(scenario)
    ctrl = build_controller(preset, EST, heading_rad=math.radians(sc.heading_deg))
    return simulate(sc, ctrl, config=SimConfig(duration_s=duration, compiled_loop=False))


@pytest.mark.parametrize("scenario,preset", [("circle", "recommended"), ("payload", "recommended"),
                                             ("circle", "paper"), ("elevation", "fixed")])
def test_simulate_compiled_loop_equals_the_python_loop(scenario, preset):
    """simulate() with a compiled controller runs the batch path; it is the Python loop, bit for bit
    (the same kernels in the same order), including a preset that diverges (paper: tilt at 0.52 s)."""
    sc = load_scenario(scenario)
    ctrl = build_controller(preset, EST, heading_rad=math.radians(sc.heading_deg))
    fast = simulate(sc, ctrl, config=SimConfig(duration_s=6.0))
    assert "loop_wall_s" in fast.summary
    slow = python_loop(scenario, preset, 6.0)
    assert fast.u.shape == slow.u.shape
    np.testing.assert_array_equal(fast.u, slow.u)
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.t, slow.t)
    for k in slow.diagnostics:
        np.testing.assert_array_equal(fast.diagnostics[k], slow.diagnostics[k])
    assert fast.summary["divergence"] == slow.summary["divergence"]
    assert fast.summary["diverged_at_s"] == slow.summary["diverged_at_s"]
    assert compute_metrics(fast) == compute_metrics(slow)


def test_a_mixed_batch_equals_separate_flights():
    jobs = [BatchJob("circle", "recommended"), BatchJob("payload", "fixed"), BatchJob("heading", "recommended"),
            BatchJob("circle", "paper")]
    results, timing = run_batch(jobs, duration_s=8.0)
    assert timing["vehicles"] == 4 and timing["vehicle_seconds_per_s"] > 0
    for job, res in zip(jobs, results):
        ref = compute_metrics(python_loop(job.scenario, job.preset, 8.0))
        assert res.diverged == ref["diverged"]
        for key in ("rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m"):
            if ref[key] is None:
                assert getattr(res, key) is None
            else:
                assert getattr(res, key) == pytest.approx(ref[key], rel=1e-9), (job, key)
    assert results[3].divergence == "tilt beyond 80 deg" and 0.5 < results[3].diverged_at_s < 0.55


def test_draws_change_the_truth_as_a_scenario_would():
    """A mass/inertia draw equals the scenario with those truth scales; a steady force or a weak rotor
    from t = 2 s equals the scenario with the same event."""
    import dataclasses

    from quad_offboard.scenario import Event

    sc = load_scenario("circle")
    heavy = dataclasses.replace(sc, truth=dataclasses.replace(sc.truth, mass_scale=1.3, inertia_scale=0.9))
    pushed = dataclasses.replace(sc, events=(Event(kind="force_step", t_s=2.0, value=(0.4, 0.0, 0.0)),))
    weak = dataclasses.replace(sc, events=(Event(kind="motor_efficiency", t_s=2.0, value=(1, 0.9)),))
    jobs = [BatchJob("circle", "recommended", Draw(mass_scale=1.3, inertia_scale=0.9)),
            BatchJob("circle", "recommended", Draw(force_ned=(0.4, 0.0, 0.0), force_from_s=2.0)),
            BatchJob("circle", "recommended", Draw(rotor_efficiency=(0.9, 1.0, 1.0, 1.0), efficiency_from_s=2.0))]
    results, _ = run_batch(jobs, duration_s=6.0)
    for res, scen in zip(results, (heavy, pushed, weak)):
        ctrl = build_controller("recommended", EST)
        ref = compute_metrics(simulate(scen, ctrl, config=SimConfig(duration_s=6.0)))
        assert res.rms_error_last4s_m == pytest.approx(ref["rms_error_last4s_m"], rel=1e-9)
    # and the draws did change the flight
    base, _ = run_batch([BatchJob("circle", "recommended")], duration_s=6.0)
    assert all(abs(r.rms_error_last4s_m - base[0].rms_error_last4s_m) > 1e-6 for r in results)


def test_recorded_batch_gives_flight_records():
    results, _ = run_batch([BatchJob("circle", "recommended"), BatchJob("elevation", "fixed")], duration_s=3.0,
                           record=True)
    for r in results:
        assert r.record is not None and len(r.record) == 751
        assert r.record.meta["controller"] == r.job.preset


@pytest.mark.parametrize("scenario", ["figure8-gusts", "circle-noise-delay", "box-heading"])
def test_the_pid_baseline_in_a_batch_equals_its_python_loop(scenario):
    """The compiled twin of the pid cascade (control/fast_pid.py) flies what PIDController flies in
    simulate's Python loop: every tick's input to 1e-9 (dot products may round differently), and the
    metrics; with a mass draw and a weak rotor too."""
    sc = load_scenario(scenario)
    results, _ = run_batch([BatchJob(scenario, "pid")], duration_s=8.0, record=True)
    rec = results[0].record
    ref = python_loop(scenario, "pid", 8.0)
    np.testing.assert_allclose(rec.u, ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rec.x, ref.x, rtol=1e-9, atol=1e-12)
    m = compute_metrics(ref)
    assert results[0].rms_error_last4s_m == pytest.approx(m["rms_error_last4s_m"], rel=1e-9)
    import dataclasses

    from quad_offboard.scenario import Event

    heavy = dataclasses.replace(sc, truth=dataclasses.replace(sc.truth, mass_scale=1.4),
                                events=(*sc.events, Event(kind="motor_efficiency", t_s=2.0, value=(2, 0.8))))
    got, _ = run_batch([BatchJob(scenario, "pid", Draw(mass_scale=1.4, rotor_efficiency=(1.0, 0.8, 1.0, 1.0),
                                                        efficiency_from_s=2.0))], duration_s=8.0)
    ctrl = build_controller("pid", EST, heading_rad=math.radians(sc.heading_deg))
    want = compute_metrics(simulate(heavy, ctrl, config=SimConfig(duration_s=8.0)))
    assert got[0].rms_error_last4s_m == pytest.approx(want["rms_error_last4s_m"], rel=1e-9)
    assert got[0].max_error_m == pytest.approx(want["max_error_m"], rel=1e-9)


def test_clear_errors():
    with pytest.raises(ValueError, match="integer multiple"):
        run_batch([BatchJob("circle")], physics_hz=900.0, duration_s=1.0)
    with pytest.raises(ValueError, match="mass_scale"):
        Draw(mass_scale=0.0)
    assert run_batch([])[0] == []
