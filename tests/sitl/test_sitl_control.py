"""The SITL's internal PX4-like controllers (sitl/flight_control.py) flying the truth model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quad_offboard.config import ConfigError
from quad_offboard.interfaces import actuator_to_wrench, wrench_to_actuator
from quad_offboard.scenario import TruthSpec
from quad_offboard.vehicle import inverse_motor_map, load_vehicle, motor_map
from sitl.flight_control import FlightControlGains, FlightController, gains_from_dict
from sitl.setpoints import (
    ActuatorSetpoint,
    AttitudeClimbSetpoint,
    AttitudeSetpoint,
    IdleSetpoint,
    LandSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    SetpointError,
)
from sitl.vehicle import SitlPhysicsConfig, TruthVehicle

P = load_vehicle("paper")
RATE_HZ = 250.0
DT = 1.0 / RATE_HZ
#: the paper's truth: mass and inertia at 110 % of what the autopilot believes
TRUTH = TruthSpec(mass_scale=1.1, inertia_scale=1.1)


def make(x0: np.ndarray | None = None, hold: bool = False, truth: TruthSpec = TRUTH,
         config: SitlPhysicsConfig | None = None) -> tuple[TruthVehicle, FlightController]:
    veh = TruthVehicle(P, truth, config)
    veh.spawn(np.zeros(12) if x0 is None else x0, hold=hold)
    return veh, FlightController(P, rate_hz=RATE_HZ)


def fly(veh: TruthVehicle, fc: FlightController, setpoint, seconds: float) -> np.ndarray:
    """Fly *setpoint* for *seconds*; returns the true states (one row per control period)."""
    rows = []
    for _ in range(int(round(seconds * RATE_HZ))):
        u = fc.update(DT, veh.measurement(), setpoint)
        veh.step(DT, u)
        rows.append(veh.x.copy())
    return np.array(rows)


def hovering(z: float = -10.0, truth: TruthSpec = TRUTH) -> tuple[TruthVehicle, FlightController]:
    """A vehicle released from a held spawn while the controller holds it there (as a scenario starts)."""
    x0 = np.zeros(12)
    x0[2] = z
    veh, fc = make(x0, hold=True, truth=truth)
    sp = PositionSetpoint(position=(0.0, 0.0, z))
    fly(veh, fc, sp, 0.3)  # motors spin up while held
    veh.release_hold()
    return veh, fc


# --- closed loop: position, takeoff, landing ------------------------------------------------------------


def test_holds_position_with_the_true_plant_off_nominal():
    veh, fc = hovering(-10.0)
    traj = fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -10.0), yaw=0.0), 6.0)
    dev = np.linalg.norm(traj[:, 0:3] - [0.0, 0.0, -10.0], axis=1)
    assert dev.max() < 0.1  # the 10 % heavier vehicle sags until the hover-thrust estimate catches up
    assert dev[-int(RATE_HZ):].max() < 0.05
    assert np.abs(traj[-1, 6:9]).max() < 0.05


def test_takes_off_to_2_m_and_moves_to_a_new_position():
    veh, fc = make()
    assert veh.landed
    traj = fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -2.0)), 6.0)
    assert not veh.landed and not veh.crashed
    assert traj[:, 2].min() > -2.0 - 0.3  # little overshoot
    assert traj[-1, 2] == pytest.approx(-2.0, abs=0.1)
    traj = fly(veh, fc, PositionSetpoint(position=(2.0, -1.0, -2.0), yaw=math.radians(90)), 6.0)
    assert np.allclose(traj[-1, 0:3], [2.0, -1.0, -2.0], atol=0.1)
    assert traj[-1, 5] == pytest.approx(math.radians(90), abs=math.radians(2))
    assert np.degrees(traj[:, 5]).max() < 90 + 10  # the weak yaw axis is braked in time
    tilt = np.degrees(np.arccos(np.cos(traj[:, 3]) * np.cos(traj[:, 4])))
    assert tilt.max() <= fc.gains.tilt_max_deg + 2.0


def test_lands_and_reports_landed():
    veh, fc = hovering(-3.0)
    fly(veh, fc, PositionSetpoint(position=(0.5, 0.5, -3.0)), 3.0)
    land = LandSetpoint(descent_rate=0.7)
    traj = fly(veh, fc, land, 3.0 / 0.7 + 3.0)
    assert veh.landed and not veh.crashed
    assert fc.landed
    touchdown = int(np.argmax(traj[:, 2] >= 0.0))
    assert touchdown > 0
    assert np.abs(traj[touchdown - 1, 8]) < 1.0  # gentle: about the descent rate
    assert np.allclose(veh.x[0:2], [0.5, 0.5], atol=0.1)  # landed where the descent began
    assert np.all(fc.update(DT, veh.measurement(), land) == 0.0)  # motors to idle on the ground


def test_land_descends_fast_high_up_and_slows_to_the_land_speed_low_down():
    """PX4's profile: 1.5 m/s (MPC_Z_V_AUTO_DN) above 10 m, MPC_LAND_SPEED below 5 m."""
    veh, fc = hovering(-20.0)
    traj = fly(veh, fc, LandSetpoint(descent_rate=0.7), 9.0)
    vz, z = traj[:, 8], traj[:, 2]
    high = (z < -11.0) & (np.arange(len(z)) > RATE_HZ * 2)
    assert high.any() and vz[high].mean() == pytest.approx(1.5, abs=0.15)
    traj = fly(veh, fc, LandSetpoint(descent_rate=0.7), 12.0)
    low = (traj[:, 2] > -4.0) & (traj[:, 2] < -1.0)
    assert low.any() and traj[low, 8].mean() == pytest.approx(0.7, abs=0.1)
    assert veh.landed and not veh.crashed


def test_flies_a_velocity_setpoint_and_turns_with_a_yaw_rate():
    veh, fc = hovering(-10.0)
    traj = fly(veh, fc, PositionSetpoint(position=None, velocity=(1.0, 0.5, -0.5), yaw_rate=0.5), 6.0)
    # PX4's velocity PI (MPC_XY_VEL_P/I_ACC 1.8/0.4) overshoots a step and settles over seconds
    assert np.allclose(traj[-1, 6:9], [1.0, 0.5, -0.5], atol=0.08)
    assert traj[:, 6].max() < 1.0 + 0.25
    assert traj[-1, 5] - traj[0, 5] == pytest.approx(0.5 * 6.0, abs=0.15)


# --- attitude, rates, thrust -------------------------------------------------------------------------------


def test_follows_an_attitude_setpoint():
    veh, fc = hovering(-20.0)
    target = Rotation.from_euler("ZYX", [math.radians(30), math.radians(-5), math.radians(10)])
    sp = AttitudeSetpoint(q=tuple(target.as_quat(scalar_first=True)), thrust=fc.hover_thrust)
    traj = fly(veh, fc, sp, 2.5)  # the paper's vehicle has little yaw authority (small c_m)
    reached = Rotation.from_euler("ZYX", traj[-1, [5, 4, 3]])
    assert np.degrees((reached.inv() * target).magnitude()) < 1.0
    assert np.allclose(fc.last_attitude_target.q, sp.q)
    assert fc.last_attitude_target.thrust == pytest.approx(sp.thrust)


def test_follows_a_rate_setpoint():
    veh, fc = hovering(-20.0)
    sp = RatesSetpoint(body_rates=(0.5, -0.3, 0.4), thrust=fc.hover_thrust)
    rates = []
    for _ in range(int(1.2 * RATE_HZ)):
        veh.step(DT, fc.update(DT, veh.measurement(), sp))
        rates.append(veh.measurement().body_rates)
    rates = np.array(rates)
    tail = rates[int(0.7 * RATE_HZ):]  # the paper's J_r couples the axes strongly while yaw spins up
    assert np.abs(tail - sp.body_rates).max() < 0.03
    assert np.allclose(fc.last_attitude_target.body_rates, sp.body_rates)


def test_tracks_thrust_climbs_above_hover_descends_below():
    for thrust, sign in ((0.55, -1.0), (0.30, 1.0)):
        veh, fc = hovering(-20.0, truth=TruthSpec())
        sp = RatesSetpoint(body_rates=(0.0, 0.0, 0.0), thrust=thrust)
        fly(veh, fc, sp, 0.5)
        assert -veh.u_applied[0] == pytest.approx(thrust * P.thrust_max_n, rel=0.01)
        vz0 = veh.x[8]
        fly(veh, fc, sp, 0.5)
        acc = (veh.x[8] - vz0) / 0.5
        # level: z'' = g - |F_z| / m
        assert acc == pytest.approx(P.g - thrust * P.thrust_max_n / P.mass_kg, rel=0.05)
        assert math.copysign(1.0, acc) == sign


def test_actuator_setpoint_is_mapped_through_the_documented_maxima():
    controls = (0.1, -0.2, 0.3, 0.5)
    u = actuator_to_wrench(controls, P)
    assert np.allclose(u, [-0.5 * P.thrust_max_n, 0.1 * P.roll_torque_max_nm,
                           -0.2 * P.pitch_torque_max_nm, 0.3 * P.yaw_torque_max_nm])
    assert np.allclose(wrench_to_actuator(u, P), controls)
    fc = FlightController(P)
    out = fc.update(DT, np.zeros(12), ActuatorSetpoint(controls))
    assert np.allclose(out, u)  # achievable: passed through unchanged
    assert np.all(fc.update(DT, np.zeros(12), IdleSetpoint()) == 0.0)


# --- mixer ---------------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(-25.0, 0.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-0.5, 0.5))
def test_mixer_output_is_always_achievable(fz, mx, my, mz):
    fc = FlightController(P)
    u = fc.mix(np.array([fz, mx, my, mz]))
    w2 = np.linalg.solve(np.array(_mixer()), u)
    assert np.all(w2 >= P.rotor_speed_min**2 - 1e-6) and np.all(w2 <= P.rotor_speed_max**2 + 1e-6)
    # what the mixer says is what the motors produce
    assert np.allclose(motor_map(inverse_motor_map(u, P), P), u, atol=1e-9)


def _mixer():
    from quad_offboard.vehicle import motor_mixer_matrix
    return motor_mixer_matrix(P)


def test_mixer_keeps_roll_pitch_and_sacrifices_yaw():
    fc = FlightController(P)
    # full thrust plus a roll torque: collective thrust gives way, the roll torque is kept
    u = fc.mix(np.array([-P.thrust_max_n, 0.5, 0.0, 0.0]))
    assert u[1] == pytest.approx(0.5) and -u[0] < P.thrust_max_n
    # roll and yaw both large at hover: roll kept, yaw reduced
    u = fc.mix(np.array([-P.hover_thrust_n, 0.9 * P.roll_torque_max_nm, 0.0, P.yaw_torque_max_nm]))
    assert u[1] == pytest.approx(0.9 * P.roll_torque_max_nm)
    assert 0 <= u[3] < P.yaw_torque_max_nm


# --- inputs and configuration ---------------------------------------------------------------------------


@pytest.mark.parametrize("make_sp,match", [
    (lambda: RatesSetpoint((math.nan, 0.0, 0.0), 0.5), "body_rates: values must be finite"),
    (lambda: RatesSetpoint((0.0, 0.0, 0.0), 1.5), r"thrust: must be in \[0, 1\]"),
    (lambda: RatesSetpoint((100.0, 0.0, 0.0), 0.5), "rad/s"),
    (lambda: AttitudeSetpoint((0.0, 0.0, 0.0, 0.0), 0.5), "quaternion norm"),
    (lambda: AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), math.inf), "thrust: must be finite"),
    (lambda: ActuatorSetpoint((2.0, 0.0, 0.0, 0.5)), r"torques must be in \[-1, 1\]"),
    (lambda: ActuatorSetpoint((0.0, 0.0, 0.0)), "expected 4 numbers"),
    (lambda: PositionSetpoint(None), "needs a position, a velocity or both"),
    (lambda: PositionSetpoint((0.0, 0.0, math.nan)), "position: values must be finite"),
    (lambda: PositionSetpoint((0.0, 0.0, -1.0), yaw=math.inf), "yaw: must be finite"),
    (lambda: LandSetpoint(descent_rate=-1.0), "descent_rate"),
])
def test_bad_setpoints_are_rejected_with_the_field_named(make_sp, match):
    with pytest.raises(SetpointError, match=match):
        make_sp()


def test_attitude_setpoint_quaternion_is_normalised():
    sp = AttitudeSetpoint((2.0 * 0.7, 0.0, 0.0, 0.0), 0.4)  # norm 1.4: normalised, not rejected
    assert sp.q == (1.0, 0.0, 0.0, 0.0)


def test_gains_from_yaml_mapping():
    g = gains_from_dict({"att_p_roll": 5.0, "tilt_max_deg": 30})
    assert g == FlightControlGains(att_p_roll=5.0, tilt_max_deg=30.0)
    with pytest.raises(ConfigError, match="did you mean 'att_p_roll'"):
        gains_from_dict({"att_p_rol": 5.0})
    with pytest.raises(ConfigError, match="thrust_min < thrust_max"):
        gains_from_dict({"thrust_min": 0.9, "thrust_max": 0.5})


def test_hover_thrust_parameter():
    fc = FlightController(P)
    assert fc.hover_thrust == pytest.approx(P.hover_throttle)
    fc.hover_thrust = 0.5
    assert fc.hover_thrust == 0.5
    with pytest.raises(ValueError, match="hover thrust must be in"):
        fc.hover_thrust = 1.2


def test_quaternion_helpers_agree_with_scipy():
    from sitl.flight_control import _dcm_z, _qconj, _qmul, _shortest_arc, attitude_from_thrust_vector
    a, b = Rotation.random(random_state=1), Rotation.random(random_state=2)
    qa, qb = a.as_quat(scalar_first=True), b.as_quat(scalar_first=True)
    assert np.allclose(Rotation.from_quat(_qmul(qa, qb), scalar_first=True).as_matrix(), (a * b).as_matrix())
    assert np.allclose(Rotation.from_quat(_qconj(qa), scalar_first=True).as_matrix(), a.inv().as_matrix())
    assert np.allclose(_dcm_z(qa), a.as_matrix()[:, 2])
    v1, v2 = a.as_matrix()[:, 0], b.as_matrix()[:, 1]
    arc = Rotation.from_quat(_shortest_arc(v1, v2), scalar_first=True)
    assert np.allclose(arc.apply(v1), v2)
    assert arc.magnitude() == pytest.approx(math.acos(float(v1 @ v2)))
    assert np.allclose(Rotation.from_quat(_shortest_arc(v1, -v1), scalar_first=True).apply(v1), -v1)
    # attitude from a thrust direction and heading: body z along it, nose at the heading
    body_z = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    R = Rotation.from_quat(attitude_from_thrust_vector(body_z, 0.7), scalar_first=True).as_matrix()
    assert np.allclose(R[:, 2], body_z)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(0.7)


def test_hover_thrust_estimator_learns_the_true_hover_thrust():
    """MPC_THR_HOVER is the estimated vehicle's (0.405); the true vehicle at 110 % needs 10 % more."""
    veh, fc = hovering(-10.0)
    truth_hover = veh.params.hover_throttle
    assert fc.hover_thrust == pytest.approx(truth_hover / 1.1)
    fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -10.0)), 4.0)
    assert fc.hover_thrust == pytest.approx(truth_hover, rel=0.01)
    assert fc.hte.rejected == 0
    # switched off, the parameter is used as it is
    fc2 = FlightController(P, gains_from_dict({"use_hover_thrust_estimator": False}), rate_hz=RATE_HZ)
    veh2, _ = hovering(-10.0)
    fly(veh2, fc2, PositionSetpoint(position=(0.0, 0.0, -10.0)), 1.0)
    assert fc2.hover_thrust == P.hover_throttle


def test_holds_position_with_sensor_noise_and_telemetry_latency():
    from sitl.vehicle import physics_config_from_dict
    cfg = physics_config_from_dict({"noise": {"position_m": 0.02, "velocity_m_s": 0.05, "attitude_rad": 0.003,
                                              "gyro_rad_s": 0.01, "accel_m_s2": 0.1},
                                    "latency_s": 0.02, "seed": 5})
    x0 = np.zeros(12)
    x0[2] = -5.0
    veh, fc = make(x0, hold=True, config=cfg)
    sp = PositionSetpoint(position=(0.0, 0.0, -5.0))
    fly(veh, fc, sp, 0.3)
    veh.release_hold()
    traj = fly(veh, fc, sp, 4.0)
    assert np.abs(traj[:, 0:3] - [0.0, 0.0, -5.0]).max() < 0.1
    assert np.degrees(np.abs(traj[:, 3:5])).max() < 5.0
    assert fc.hover_thrust == pytest.approx(veh.params.hover_throttle, rel=0.03)


def test_attitude_with_climb_rate_holds_altitude_and_climbs():
    """ArduPilot GUIDED_NOGPS semantics: attitude + climb rate (thrust 0.5 = hold altitude)."""
    veh, fc = hovering(-10.0)
    tilted = Rotation.from_euler("ZYX", [0.0, 0.0, math.radians(10)]).as_quat(scalar_first=True)
    traj = fly(veh, fc, AttitudeClimbSetpoint(q=tuple(tilted), climb_rate=0.0), 3.0)
    assert np.abs(traj[:, 2] + 10.0).max() < 0.1  # altitude held while tilted
    assert math.degrees(traj[-1, 3]) == pytest.approx(10.0, abs=0.5)
    assert traj[-1, 7] > 1.0  # and it drifts east, as a tilted vehicle does
    traj = fly(veh, fc, AttitudeClimbSetpoint(q=(1.0, 0.0, 0.0, 0.0), climb_rate=1.0), 2.5)
    assert traj[-1, 8] == pytest.approx(-1.0, abs=0.05)
    with pytest.raises(SetpointError, match="climb_rate: must be finite"):
        AttitudeClimbSetpoint(q=(1.0, 0.0, 0.0, 0.0), climb_rate=math.nan)



def _reverse_during_yaw(gains: FlightControlGains | None, within_deg: float, late_ticks: int
                        ) -> tuple[float, np.ndarray, bool]:
    """MAVSDK's offboard_velocity example as a client flies it: east at 1 m/s turning to heading 90 deg,
    then, *late_ticks* periods after the heading first came within *within_deg* of 90 (still yawing,
    up to ~45 deg/s), backwards at 1 m/s in the body frame with yaw rate 0, converted to NED at the
    heading of each 20 Hz setpoint. Returns the largest tilt (deg), the final NED velocity and whether
    the vehicle crashed."""
    veh = TruthVehicle(P, TruthSpec(), SitlPhysicsConfig())
    x0 = np.zeros(12)
    x0[2] = -2.5
    veh.spawn(x0, hold=True)
    fc = FlightController(P, gains, rate_hz=RATE_HZ)
    fly(veh, fc, PositionSetpoint(position=(0.0, 0.0, -2.5)), 0.3)
    veh.release_hold()
    fly(veh, fc, PositionSetpoint(position=(3.0, 0.0, -2.5)), 4.0)
    east = PositionSetpoint(None, velocity=(0.0, 1.0, 0.0), yaw=math.pi / 2)
    n = 0
    for _ in range(int(6 * RATE_HZ)):
        veh.step(DT, fc.update(DT, veh.measurement(), east))
        n += abs(math.degrees(veh.measurement().euler[2]) - 90.0) < within_deg
        if n > late_ticks:
            break
    assert n > late_ticks, "the heading never came near 90 deg"
    tilt, sp = 0.0, None
    for k in range(int(5 * RATE_HZ)):
        m = veh.measurement()
        if k % 12 == 0:
            c, s = math.cos(m.euler[2]), math.sin(m.euler[2])
            sp = PositionSetpoint(None, velocity=(-c, -s, 0.0), yaw_rate=0.0)
        veh.step(DT, fc.update(DT, m, sp))
        tilt = max(tilt, math.degrees(math.acos(min(1.0, math.cos(m.euler[0]) * math.cos(m.euler[1])))))
        if veh.crashed:
            break
    return tilt, veh.measurement().velocity, veh.crashed


#: when the reversal starts: heading within 20 / 10 / 5 deg of the target, 0-8 periods later
REVERSAL_STARTS = [(w, late) for w in (20.0, 10.0, 5.0) for late in (0, 4, 8)]


def test_velocity_reversal_during_a_fast_yaw_stays_upright():
    # a saturated mixer's commanded net rotor speed flips by ~900 rad/s each period; the gyroscopic
    # compensation fed with it drove the roll/pitch loop into a growing limit cycle and a crash
    for within, late in REVERSAL_STARTS:
        tilt, v, crashed = _reverse_during_yaw(None, within, late)
        assert not crashed and tilt < 35.0, (within, late, tilt, v)
        assert np.hypot(v[0], v[1]) == pytest.approx(1.0, abs=0.15), (within, late, v)


def test_gyroscopic_compensation_on_the_raw_command_is_what_crashed():
    # the same flights with the rotor-lag model off (the former law) must show the failure, or the test
    # above proves nothing
    crashes = [_reverse_during_yaw(FlightControlGains(rate_rotor_lag_s=0.0), w, late)[2]
               for w, late in REVERSAL_STARTS]
    assert any(crashes), crashes
