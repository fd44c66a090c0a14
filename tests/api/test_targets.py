"""The live-target generator: a 2 m target step (and a target changed mid-transfer) gives a reference
continuous up to snap within the configured limits, and the in-process closed loop (nonlinear truth at
110 % mass and inertia, the recommended MRAC on both plants) flies it without overshoot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quad_offboard.config import ConfigError
from quad_offboard.control.factory import build_controller
from quad_offboard.scenario import InitialState, load_scenario
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.trajectories import Figure8Reference, Trajectory
from quad_offboard.trajectories.targets import TargetGenerator, TargetLimits
from quad_offboard.vehicle.params import load_vehicle

LIMITS = TargetLimits(speed_m_s=1.0, accel_m_s2=1.0, jerk_m_s3=2.0, snap_m_s4=5.0)
DT = 0.004  # the controller's period: what the loop samples
#: the grid the limits are checked on resolves a peak to this fraction (degree-9 polynomials, 257 points)
GRID_MARGIN = 1.002


def sampled(gen: TargetGenerator, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, states (n, 4, 5)) sampled as the loop samples: increasing t at the controller period."""
    ts = np.arange(t0, t1, DT)
    return ts, np.array([gen.derivatives(t)[[2, 1, 0, 3]] for t in ts])


def norms(states: np.ndarray, k: int) -> np.ndarray:
    return np.linalg.norm(states[:, 0:3, k], axis=1)


def test_step_2m_within_limits_and_continuous() -> None:
    gen = TargetGenerator((0.0, 0.0, -2.5), limits=LIMITS)
    arrival = gen.set_target((2.0, 0.0, -2.5))
    ts, s = sampled(gen, 0.0, arrival + 1.0)
    for k, bound in ((1, LIMITS.speed_m_s), (2, LIMITS.accel_m_s2), (3, LIMITS.jerk_m_s3), (4, LIMITS.snap_m_s4)):
        assert norms(s, k).max() <= bound * GRID_MARGIN, f"derivative {k}"
    # a limit binds: not a needlessly slow transfer
    peaks = [norms(s, k).max() / b for k, b in ((1, 1.0), (2, 1.0), (3, 2.0), (4, 5.0))]
    assert max(peaks) > 0.99, peaks
    # no overshoot of the reference, monotone, and at rest at the target at arrival
    assert s[:, 0, 0].max() <= 2.0 + 1e-12
    assert np.all(np.diff(s[:, 0, 0]) >= -1e-12)
    np.testing.assert_allclose(gen.state(arrival)[:, 0], [2.0, 0.0, -2.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(gen.state(arrival)[:, 1:], 0.0, atol=1e-9)
    assert_continuous(s)


def assert_continuous(s: np.ndarray) -> None:
    """Between two ticks no order 0..3 changes by more than the limit on the next order allows, and the
    snap (whose own rate is not limited) by less than a tenth of its limit: no jump anywhere."""
    steps = np.abs(np.diff(s[:, 0:3, :], axis=0)).max(axis=(0, 1))
    bounds = np.array([LIMITS.speed_m_s, LIMITS.accel_m_s2, LIMITS.jerk_m_s3, LIMITS.snap_m_s4]) * DT
    assert np.all(steps[:4] <= bounds * 1.01), steps / DT
    assert steps[4] < 0.1 * LIMITS.snap_m_s4, steps[4]


def test_new_target_mid_transfer_replans_from_the_reference_state() -> None:
    gen = TargetGenerator((0.0, 0.0, -2.5), limits=LIMITS)
    gen.set_target((2.0, 0.0, -2.5))
    ts, before = sampled(gen, 0.0, 1.5)
    t_replan = gen.t_now
    state_then = gen.state(t_replan).copy()
    assert np.linalg.norm(state_then[0:3, 1]) > 0.3  # really moving when the target changes
    arrival = gen.set_target((1.0, 1.5, -3.0), yaw=np.radians(90.0))
    # what was sampled stays as it was, and the new plan starts from the same state
    np.testing.assert_array_equal(gen.state(t_replan), state_then)
    _, after = sampled(gen, t_replan + DT, arrival + 0.5)
    assert_continuous(np.concatenate([before, after]))
    for k, bound in ((1, 1.0), (2, 1.0), (3, 2.0), (4, 5.0)):
        assert norms(after, k).max() <= bound * GRID_MARGIN, f"derivative {k}"
    assert np.abs(after[:, 3, 1]).max() <= np.radians(LIMITS.yaw_rate_deg_s) * GRID_MARGIN
    np.testing.assert_allclose(gen.state(arrival)[:, 0], [1.0, 1.5, -3.0, np.radians(90.0)], atol=1e-9)


def test_moving_target_is_met_then_extrapolated_then_stopped() -> None:
    gen = TargetGenerator((0.0, 0.0, -2.5), limits=LIMITS)
    arrival = gen.set_target((1.0, 0.0, -2.5), velocity=(0.3, 0.0, 0.0))
    met = gen.state(arrival)
    np.testing.assert_allclose(met[0, 1], 0.3, atol=1e-9)  # moving with the target when it meets it
    np.testing.assert_allclose(met[0, 0], 1.0 + 0.3 * (arrival - 0.0), atol=1e-9)
    coast_end = arrival + LIMITS.coast_s
    np.testing.assert_allclose(gen.state(coast_end - 1e-6)[0, 1], 0.3, atol=1e-6)
    assert np.isfinite(gen.t_settled) and gen.t_settled > coast_end
    _, s = sampled(gen, 0.0, gen.t_settled + 0.5)
    assert norms(s, 4).max() <= LIMITS.snap_m_s4 * GRID_MARGIN
    np.testing.assert_allclose(s[-1, 0:3, 1:], 0.0, atol=1e-9)  # at rest in the end


def test_follow_joins_and_leaves_a_trajectory_smoothly() -> None:
    gen = TargetGenerator((0.0, 0.0, -2.5), limits=LIMITS)
    traj = Figure8Reference(amplitude_x_m=1.0, amplitude_y_m=0.5, period_s=12.0).build()
    t_in, t_out = gen.follow(traj, 12.0, offset=(0.0, 0.0, -2.5, 0.0))
    _, s = sampled(gen, 0.0, gen.t_settled + 0.5)
    assert_continuous(s)
    # on the figure-8 in between
    mid = 0.5 * (t_in + t_out)
    np.testing.assert_allclose(gen.state(mid)[0:3, 0], traj.position(mid - t_in) + [0, 0, -2.5], atol=1e-12)
    np.testing.assert_allclose(s[-1, 0:3, 1:], 0.0, atol=1e-9)


def test_bad_targets_and_limits_are_refused() -> None:
    gen = TargetGenerator((0.0, 0.0, -2.5))
    with pytest.raises(ValueError, match="finite"):
        gen.set_target((float("nan"), 0.0, -2.0))
    with pytest.raises(ValueError, match="speed limit"):
        gen.set_target((1.0, 0.0, -2.0), velocity=(5.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="snap_m_s4"):
        TargetLimits(snap_m_s4=0.0)


class _Retarget(Trajectory):
    """The generator, with a new target set once the loop's clock passes *t_change* (as a script does)."""

    def __init__(self, gen: TargetGenerator, t_change: float, target) -> None:
        self.gen, self.t_change, self.target, self.done = gen, t_change, target, False

    def derivatives(self, t: float) -> np.ndarray:
        d = self.gen.derivatives(t)
        if not self.done and t >= self.t_change:
            self.done = True
            self.gen.set_target(self.target)
        return d

    def position_derivatives(self, t: float) -> np.ndarray:
        return self.gen.position_derivatives(t)

    def heading_derivatives(self, t: float) -> np.ndarray:
        return self.gen.heading_derivatives(t)


@pytest.mark.parametrize("plant", ["thrust-torque", "rates"])
def test_closed_loop_2m_step_no_overshoot(plant: str) -> None:
    """The recommended MRAC on the nonlinear truth (110 % mass and inertia) flies a 2 m target step and
    then a second target set mid-transfer: the vehicle never passes a target by more than 1 % of the step
    (the reference itself never passes it), and tracks the reference within 2 cm throughout."""
    base = load_scenario("hover")
    scenario = dataclasses.replace(base, initial_state=InitialState(), duration_s=14.0)
    gen = TargetGenerator((0.0, 0.0, 0.0), limits=LIMITS)
    gen.set_target((2.0, 0.0, 0.0))
    traj = _Retarget(gen, 7.0, (2.0, 2.0, 0.0))
    ctrl = build_controller("recommended", load_vehicle("paper"), plant_kind=plant)
    rec = simulate(scenario, ctrl, trajectory=traj, config=SimConfig(compiled_loop=False))
    assert rec.summary.get("diverged") in (False, None) or not rec.summary["diverged"]
    north, east = rec.x[:, 0], rec.x[:, 1]
    overshoot_limit = 0.01 * 2.0
    assert north.max() <= 2.0 + overshoot_limit, north.max() - 2.0
    assert east.max() <= 2.0 + overshoot_limit, east.max() - 2.0
    err = np.linalg.norm(rec.y[:, 1:3] - rec.y_d[:, 1:3], axis=1)
    assert err.max() < 0.02, err.max()
    assert abs(north[-1] - 2.0) < 0.01 and abs(east[-1] - 2.0) < 0.01
    # the reference the controller got was continuous up to snap (no jump in r = xi_m(s)[y_d], eq. 24)
    assert np.abs(np.diff(rec.r, axis=0)).max() < 0.5, np.abs(np.diff(rec.r, axis=0)).max()
