"""The bundled scenarios say exactly what the paper's §5 says; bad scenario files are
reported with the key to fix."""

import numpy as np
import pytest

from quad_offboard.config import ConfigError, config_names
from quad_offboard.scenario import disturbance_at, load_scenario
from quad_offboard.trajectories import parse_reference

ALL = config_names("scenarios")


def test_bundled_set():
    assert set(ALL) >= {"elevation", "elevation-persistent", "circle", "payload", "heading", "hover",
                        "figure8", "waypoints"}


@pytest.mark.parametrize("name", ALL)
def test_every_scenario_loads_and_uses_the_110_percent_truth(name):
    sc = load_scenario(name)
    assert (sc.truth.mass_scale, sc.truth.inertia_scale) == (1.1, 1.1)
    traj = sc.trajectory()
    for t in np.linspace(0, sc.duration_s, 7):
        assert np.all(np.isfinite(traj.derivatives(t)))


@pytest.mark.parametrize("name, force_kind, duration", [("elevation", "force_pulse", 12.0),
                                                         ("elevation-persistent", "force_step", 14.0)])
def test_elevation_is_the_papers(name, force_kind, duration):
    sc = load_scenario(name)
    assert sc.metrics == "step" and sc.duration_s == duration
    np.testing.assert_allclose(sc.initial_state.as_state(), 0.0)
    traj = sc.trajectory()
    assert traj.sample(0.99).y_d[0] == 0.0 and traj.sample(1.0).y_d[0] == -1.0  # +1 m altitude, z down
    (ev,) = sc.events
    assert (ev.kind, ev.t_s, tuple(ev.value)) == (force_kind, 6.0, (0.0, 0.0, 2.0))
    assert disturbance_at(sc.events, 6.05).force_ned[2] == 2.0
    assert disturbance_at(sc.events, 6.2).force_ned[2] == (2.0 if force_kind == "force_step" else 0.0)


@pytest.mark.parametrize("name", ["circle", "payload", "heading"])
def test_circle_family_is_the_papers(name):
    sc = load_scenario(name)
    ref = parse_reference(sc.reference)
    assert (ref.radius_m, ref.period_s, tuple(ref.centre_m)) == (0.5, 4.0, (0.0, 0.0))
    start = sc.trajectory().position(0.0)
    np.testing.assert_allclose(sc.initial_state.as_state()[0:3] - start, [0.15, 0.15, 0.0], atol=1e-12)
    np.testing.assert_allclose(sc.initial_state.as_state()[6:], 0.0)  # at rest
    assert sc.metrics == "path"


def test_payload_and_heading_specifics():
    payload = load_scenario("payload")
    assert payload.duration_s == 25.0
    assert disturbance_at(payload.events, 9.99).mass_factor == 1.0
    assert disturbance_at(payload.events, 10.0).mass_factor == 1.3
    heading = load_scenario("heading")
    assert heading.heading_deg == 90.0
    assert heading.trajectory().sample(3.0).y_d[3] == pytest.approx(np.pi / 2)
    assert heading.initial_state.as_state()[5] == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("text, fragment", [
    ("reference: {type: circel}\n", "did you mean 'circle'"),
    ("reference: {type: circle, radius: 1.0}\n", "did you mean 'radius_m'"),
    ("duraton_s: 3\n", "did you mean 'duration_s'"),
    ("events: [{t_s: 1.0, kind: force_pulse, value: [0, 0, 1]}]\n", "pulse needs duration_s > 0"),
])
def test_bad_scenario_files_name_the_key(tmp_path, text, fragment):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_scenario(p)
