"""Reference generation: analytic derivatives, r = xi_m(s)[y_d], config errors."""

import numpy as np
import pytest

from quad_offboard.config import ConfigError
from quad_offboard.design.nominal import modified_interactor, nominal_design
from quad_offboard.design.plant import quadrotor_plant
from quad_offboard.trajectories import build_trajectory, reference_input, rest_to_rest_blend
from quad_offboard.vehicle import load_vehicle

SPECS = {
    "circle": {"type": "circle", "radius_m": 0.5, "period_s": 4.0, "phase_deg": 30.0, "z_m": -1.0},
    "circle_ccw": {"type": "circle", "radius_m": 0.7, "period_s": 3.0, "direction": "counterclockwise"},
    "figure8": {"type": "figure8", "amplitude_x_m": 1.0, "amplitude_y_m": 0.5, "period_s": 6.0},
    "smooth_step": {"type": "smooth_step", "t_step_s": 1.0, "duration_s": 2.0, "end_m": [1.0, -2.0, -1.0],
                    "end_heading_deg": 45.0},
    "waypoints": {"type": "waypoints", "points": [[0, 0, 0, 0], [1, 0, -1, 90], [1, 2, -1, 90], [0, 0, 0, 0]],
                  "times_s": [0.0, 2.0, 4.5, 7.0]},
}


def _fd(traj, t, k, h=1e-4):
    """Central difference of derivative k-1 (so derivative k) at t."""
    return (traj.derivatives(t + h)[:, k - 1] - traj.derivatives(t - h)[:, k - 1]) / (2 * h)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_derivatives_are_consistent_with_finite_differences(name):
    traj = build_trajectory(SPECS[name])
    for t in (0.37, 1.6, 2.9, 5.3):
        d = traj.derivatives(t)
        assert d.shape == (4, 5)
        for k in range(1, 5):
            scale = max(1.0, np.max(np.abs(d[:, k])))
            np.testing.assert_allclose(d[:, k], _fd(traj, t, k), atol=2e-5 * scale,
                                       err_msg=f"{name} k={k} t={t}")


def test_output_order_is_z_y_x_psi():
    traj = build_trajectory({"type": "hover", "position_m": [1.0, 2.0, -3.0], "heading_deg": 90.0})
    np.testing.assert_allclose(traj.sample(5.0).y_d, [-3.0, 2.0, 1.0, np.pi / 2])
    assert np.all(traj.derivatives(5.0)[:, 1:] == 0)


def test_circle_geometry_and_direction():
    traj = build_trajectory({"type": "circle", "radius_m": 0.5, "period_s": 4.0, "centre_m": [1.0, -1.0]})
    for t in np.linspace(0, 4, 9):
        x, y, _ = traj.position(t)
        assert np.hypot(x - 1.0, y + 1.0) == pytest.approx(0.5)
    np.testing.assert_allclose(traj.position(0.0), [1.5, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(traj.position(1.0), [1.0, -0.5, 0.0], atol=1e-12)  # clockwise: north -> east
    np.testing.assert_allclose(traj.position(4.0), traj.position(0.0), atol=1e-12)
    ccw = build_trajectory({"type": "circle", "direction": "counterclockwise"})
    assert ccw.position(1.0)[1] == pytest.approx(-0.5)
    speed = np.hypot(*traj.derivatives(0.3)[[2, 1], 1])
    assert speed == pytest.approx(2 * np.pi * 0.5 / 4.0)


def test_figure8_is_lissajous_1_2():
    traj = build_trajectory(SPECS["figure8"])
    np.testing.assert_allclose(traj.position(0.0)[:2], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(traj.position(1.5)[:2], [1.0, 0.0], atol=1e-12)   # quarter period
    assert traj.position(0.75)[1] == pytest.approx(0.5)  # y peaks twice as often


def test_step_jumps_with_zero_derivatives_and_keeps_heading():
    spec = {"type": "step", "t_step_s": 1.0, "end_m": [0, 0, -1.0]}
    traj = build_trajectory(spec, default_heading_deg=90.0)
    assert traj.sample(0.999).y_d[0] == 0.0
    np.testing.assert_allclose(traj.sample(1.0).y_d, [-1.0, 0.0, 0.0, np.pi / 2])
    assert np.all(traj.derivatives(1.0)[:, 1:] == 0)


def test_rest_to_rest_blend_is_smooth_to_snap():
    for k in range(5):
        assert rest_to_rest_blend(1.0, 1.0, 2.0)[k] == pytest.approx(0.0, abs=1e-12)
        assert rest_to_rest_blend(3.0 - 1e-12, 1.0, 2.0)[k] == pytest.approx(1.0 if k == 0 else 0.0, abs=1e-6)
    assert rest_to_rest_blend(2.0, 1.0, 2.0)[0] == pytest.approx(0.5)
    s = np.array([rest_to_rest_blend(t, 0.0, 1.0)[0] for t in np.linspace(0, 1, 101)])
    assert np.all(np.diff(s) >= 0)  # monotone: no overshoot of the commanded step


def test_waypoints_pass_through_points_on_time_and_hold_ends():
    spec = SPECS["waypoints"]
    traj = build_trajectory(spec)
    for (x, y, z, psi), t in zip(spec["points"], spec["times_s"]):
        np.testing.assert_allclose(traj.sample(t).y_d, [z, y, x, np.radians(psi)], atol=1e-9)
    np.testing.assert_allclose(traj.derivatives(9.0)[:, 0], traj.derivatives(7.0)[:, 0])
    assert np.all(traj.derivatives(9.0)[:, 1:] == 0)
    # continuity up to snap across an interior knot
    np.testing.assert_allclose(traj.derivatives(2.0 - 1e-7), traj.derivatives(2.0 + 1e-7), atol=1e-4)


def test_waypoints_by_speed():
    traj = build_trajectory({"type": "waypoints", "points": [[0, 0, 0, 0], [3, 4, 0, 0]], "speed_m_s": 1.0,
                             "start_s": 2.0})
    np.testing.assert_allclose(traj.position(7.0), [3, 4, 0], atol=1e-12)
    np.testing.assert_allclose(traj.position(2.0), [0, 0, 0], atol=1e-12)


def test_reference_input_formula_by_hand():
    xi = modified_interactor([2, 4], -2.0)  # (s+2)^2 = s^2+4s+4, (s+2)^4 = s^4+8s^3+24s^2+32s+16
    derivs = np.array([[1.0, 2.0, 3.0, 9.0, 9.0], [1.0, 2.0, 3.0, 4.0, 5.0]])
    r = reference_input(xi, [2, 4], derivs)
    assert r[0] == pytest.approx(3 + 4 * 2 + 4 * 1)
    assert r[1] == pytest.approx(5 + 8 * 4 + 24 * 3 + 32 * 2 + 16 * 1)


def test_dc_gains_stay_inside_reference_input():
    """A user commands metres; r carries d_i(0) = 4 and 16 only internally."""
    design = nominal_design(quadrotor_plant(load_vehicle("paper")))
    traj = build_trajectory({"type": "hover", "position_m": [0.5, -0.25, -1.0]})
    r = reference_input(design.xi_m, design.degrees, traj.derivatives(3.0))
    np.testing.assert_allclose(r, design.dc_gains * traj.sample(3.0).y_d)
    np.testing.assert_allclose(design.dc_gains, [4, 16, 16, 4])


def test_reference_input_tracks_circle_through_reference_model():
    """y_m = xi_m^{-1}[r] with r from the circle's derivatives reproduces y_d (after transients)."""
    from scipy import signal

    design = nominal_design(quadrotor_plant(load_vehicle("paper")))
    traj = build_trajectory({"type": "circle"})
    t = np.linspace(0, 12, 6001)
    rs = np.array([reference_input(design.xi_m, design.degrees, traj.derivatives(ti)) for ti in t])
    i = 2  # x, degree 4
    _, y_m, _ = signal.lsim((np.array([1.0]), design.xi_m[i]), rs[:, i], t)
    x_d = np.array([traj.position(ti)[0] for ti in t])
    assert np.max(np.abs(y_m[t > 10] - x_d[t > 10])) < 1e-3


@pytest.mark.parametrize("spec, fragment", [
    ({"type": "cirle"}, "did you mean 'circle'"),
    ({"radius_m": 1.0}, "needs a 'type'"),
    ({"type": "circle", "raduis_m": 1.0}, "did you mean 'radius_m'"),
    ({"type": "circle", "radius_m": -1.0}, "must be positive"),
    ({"type": "smooth_step", "duration_s": 0.0}, "duration_s must be positive"),
    ({"type": "waypoints", "points": [[0, 0, 0, 0]], "speed_m_s": 1.0}, "at least two"),
    ({"type": "waypoints", "points": [[0, 0, 0, 0], [1, 0, 0, 0]]}, "exactly one of times_s"),
    ({"type": "waypoints", "points": [[0, 0, 0, 0], [1, 0, 0, 0]], "times_s": [1.0, 1.0]},
     "increase strictly"),
    ({"type": "waypoints", "points": [[0, 0, 0], [1, 0, 0]], "speed_m_s": 1.0}, "expected 4 items"),
])
def test_bad_reference_gives_actionable_error(spec, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(")):
        build_trajectory(spec)


def test_reference_input_rejects_mismatched_shapes():
    xi = modified_interactor([2, 4], -2.0)
    with pytest.raises(ValueError, match="needs derivatives up to order 4"):
        reference_input(xi, [2, 4], np.zeros((2, 3)))


def test_waypoints_do_not_overshoot_and_hold_still_axes():
    """PCHIP knot velocities: each segment stays (to < 1 mm) between its end points on every axis."""
    rng = np.random.default_rng(0)
    for _ in range(40):
        n = int(rng.integers(3, 7))
        pts = rng.uniform(-2, 2, (n, 4))
        pts[:, 3] *= 40
        times = np.cumsum(rng.uniform(0.5, 4, n))
        traj = build_trajectory({"type": "waypoints", "points": pts.tolist(), "times_s": times.tolist()})
        for k in range(n - 1):
            y = np.array([traj.position(t) for t in np.linspace(times[k], times[k + 1], 60)])
            lo, hi = np.minimum(pts[k, :3], pts[k + 1, :3]), np.maximum(pts[k, :3], pts[k + 1, :3])
            assert np.all(y >= lo - 1e-3) and np.all(y <= hi + 1e-3)
    box = build_trajectory({"type": "waypoints", "points": [[0, 0, 0, 0], [0, 0, -1, 0], [2, 0, -1, 0]],
                            "times_s": [0.0, 3.0, 6.0]})
    assert all(box.position(t)[0] == pytest.approx(0.0, abs=1e-12) for t in np.linspace(0, 3, 31))


def test_loiter_cycles_derivatives_are_consistent_and_continuous():
    """Hover and circle alternate with derivatives up to snap that are the numerical derivatives of the
    one below, and no jump at the blend ends or the cycle boundary."""
    import numpy as np

    from quad_offboard.trajectories import build_trajectory

    tr = build_trajectory({"type": "loiter_cycles", "radius_m": 1.0, "period_s": 8.0, "hover_s": 10.0,
                           "circle_s": 20.0, "blend_s": 4.0, "z_m": -1.0})
    h = 1e-4
    for t in (5.0, 11.3, 13.9, 20.0, 31.5, 37.0, 80.2):
        d = tr.position_derivatives(t)
        for k in range(4):
            num = (tr.position_derivatives(t + h)[:, k] - tr.position_derivatives(t - h)[:, k]) / (2 * h)
            np.testing.assert_allclose(num, d[:, k + 1], atol=1e-5 * (1 + np.abs(d[:, k + 1]).max()))
    for edge in (10.0, 14.0, 34.0, 38.0, 76.0):  # blend starts and ends, cycle boundaries
        np.testing.assert_allclose(tr.position_derivatives(edge - 1e-9), tr.position_derivatives(edge + 1e-9),
                                   atol=1e-6)
    assert np.allclose(tr.position(0.0), [0.0, 0.0, -1.0]) and np.isclose(np.linalg.norm(tr.position(24.0)[:2]), 1.0)
