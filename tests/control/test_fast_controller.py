"""The compiled controller step (control/fast.py) equals the readable specification (control/mrac.py).

Both controllers are stepped on the same states inside one closed loop (the readable one flies, the
compiled one is fed the same state and reference) and must give the same input u at every tick to
1e-9 relative, up to the divergence time of a preset that loses the vehicle (``paper``). The fast
lane flies a 2 s window per preset and plant; the slow lane every bundled scenario to the end (each
with one preset and plant, in turn).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from quad_offboard.config import config_names
from quad_offboard.control import build_controller
from quad_offboard.control.base import ControlOutput
from quad_offboard.control.fast import FastMRACController
from quad_offboard.control.mrac import MRACController
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.vehicle.params import load_vehicle

pytestmark = pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not available: only the plain path runs")

EST = load_vehicle("paper")
MRAC_PRESETS = ("recommended", "paper", "fixed")
PLANTS = ("thrust-torque", "rates")
RTOL, ATOL = 1e-9, 1e-12


class Twin:
    """Steps the readable controller (whose u flies) and the compiled one on the same inputs."""

    def __init__(self, preset: str, plant_kind: str) -> None:
        self.spec = build_controller(preset, EST, plant_kind=plant_kind, compiled=False)
        self.fast = build_controller(preset, EST, plant_kind=plant_kind, compiled=True)
        assert isinstance(self.spec, MRACController) and isinstance(self.fast, FastMRACController)
        self.name, self.period_s, self.plant = self.spec.name, self.spec.period_s, self.spec.plant
        self.ticks: list[tuple[float, np.ndarray, np.ndarray, ControlOutput, ControlOutput]] = []

    def reset(self, t, x):
        self.spec.reset(t, x)
        self.fast.reset(t, x)

    def step(self, t, x, ref):
        a = self.spec.step(t, x, ref)
        b = self.fast.step(t, x, ref)
        self.ticks.append((t, a, b))
        return a


def fly_twin(preset: str, plant_kind: str, scenario: str, duration: float | None = None):
    twin = Twin(preset, plant_kind)
    rec = simulate(load_scenario(scenario), twin, config=SimConfig(duration_s=duration))
    return twin, rec


def assert_equal_until_divergence(twin: Twin, rec) -> int:
    t_div = rec.summary["diverged_at_s"]
    checked = 0
    for t, a, b in twin.ticks:
        if t_div is not None and t >= t_div:
            break
        np.testing.assert_allclose(b.u, a.u, rtol=RTOL, atol=ATOL, err_msg=f"u at t = {t:.3f} s")
        for name in ("y", "y_m", "e", "r"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=RTOL, atol=ATOL,
                                       err_msg=f"{name} at t = {t:.3f} s")
        assert set(b.diagnostics) == set(a.diagnostics)
        for k, v in a.diagnostics.items():
            assert b.diagnostics[k] == pytest.approx(v, rel=RTOL, abs=ATOL), (k, t)
        checked += 1
    return checked


@pytest.mark.parametrize("plant_kind", PLANTS)
@pytest.mark.parametrize("preset", MRAC_PRESETS)
def test_compiled_step_equals_specification_2s(preset, plant_kind):
    twin, rec = fly_twin(preset, plant_kind, "circle", duration=2.0)
    n = assert_equal_until_divergence(twin, rec)
    assert n >= 100  # the paper law on the thrust-torque plant flips at 0.52 s: still 130 ticks compared


def test_compiled_parameters_are_views_of_the_live_state():
    twin, _ = fly_twin("recommended", "thrust-torque", "payload", duration=1.0)
    np.testing.assert_allclose(twin.fast.theta, twin.spec.theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(twin.fast.psi, twin.spec.psi, rtol=1e-9, atol=1e-12)
    for a, b in zip(twin.fast.lambdas, twin.spec.lambdas):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    assert not np.allclose(twin.fast.theta, twin.fast.theta0)  # it did adapt
    # attributes it does not hold itself are the specification's design data
    assert twin.fast.design is twin.fast.spec.design


def test_reset_restarts_both_alike():
    twin, _ = fly_twin("recommended", "thrust-torque", "circle", duration=0.5)
    sc = load_scenario("circle")
    x0 = sc.initial_state.as_state()
    twin.reset(0.0, x0)
    ref = sc.trajectory().sample(0.0)
    np.testing.assert_allclose(twin.fast.step(0.0, x0, ref).u, twin.spec.step(0.0, x0, ref).u, rtol=RTOL)


def test_non_finite_state_gives_finite_input_and_alarm():
    for compiled in (False, True):
        c = build_controller("recommended", EST, compiled=compiled)
        sc = load_scenario("circle")
        x = sc.initial_state.as_state()
        c.reset(0.0, x)
        x[0] = np.nan
        out = c.step(0.0, x, sc.trajectory().sample(0.0))
        assert np.all(np.isfinite(out.u)) and out.diagnostics["alarm"] == 1.0


def test_plain_path_without_numba_is_the_readable_controller():
    code = ("from quad_offboard.control import build_controller; from quad_offboard.vehicle.params import "
            "load_vehicle; c = build_controller('recommended', load_vehicle('paper')); print(type(c).__name__)")
    env = dict(os.environ, QUAD_OFFBOARD_NO_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "MRACController"
    code2 = code.replace("load_vehicle('paper'))", "load_vehicle('paper'), compiled=True)")
    out = subprocess.run([sys.executable, "-c", code2], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "QUAD_OFFBOARD_NO_JIT" in out.stderr and "numba" in out.stderr


def _scenarios() -> list[str]:
    return config_names("scenarios")


def _scenario_cases() -> list[tuple[str, str, str]]:
    """Every bundled scenario once, the (preset, plant) pairs cycling so that each preset and each plant
    flies several scenarios (every pair on every scenario would take the suite ~8 minutes: the readable
    controller costs ~1 ms a step)."""
    pairs = [(p, k) for k in PLANTS for p in MRAC_PRESETS]
    return [(sc, *pairs[i % len(pairs)]) for i, sc in enumerate(_scenarios())]


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "preset", "plant_kind"), _scenario_cases())
def test_compiled_step_equals_specification_on_every_scenario(scenario, preset, plant_kind):
    twin, rec = fly_twin(preset, plant_kind, scenario)
    n = assert_equal_until_divergence(twin, rec)
    assert n >= 100, (scenario, n)


def test_simulate_warns_without_the_compiled_path():
    env = dict(os.environ, QUAD_OFFBOARD_NO_JIT="1")
    out = subprocess.run([sys.executable, "-m", "quad_offboard", "simulate", "elevation", "--duration", "1"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "compiled path unavailable" in out.stderr and "QUAD_OFFBOARD_NO_JIT" in out.stderr


def test_realtime_refusal_of_a_slow_controller():
    from quad_offboard.control.speed import realtime_refusal

    fast = build_controller("recommended", EST, compiled=True)
    assert realtime_refusal(fast) is None
    slow = build_controller("recommended", EST, compiled=False, rate_hz=5000.0)  # 0.2 ms period: too short
    why = realtime_refusal(slow)
    assert why is not None and "--allow-slow" in why and "period" in why
    assert realtime_refusal(slow, allow_slow=True) is None
