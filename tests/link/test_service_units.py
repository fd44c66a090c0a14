"""Unit tests of the offboard service's pure parts: setpoint mapping, supervisor checks, ticker."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from _virtual_time import run_virtual
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.service.outputs import (
    ATTITUDE_IGNORE,
    NonFiniteSetpoint,
    OutputLimits,
    actuator_controls,
    attitude_rate_target,
    encode_setpoint,
    hover_setpoint,
)
from quad_offboard.service.supervisor import (
    SafetyConfig,
    Supervisor,
    check_command,
    check_state,
    check_telemetry,
)
from quad_offboard.service.timing import FixedRateClock, TimingStats
from quad_offboard.vehicle.params import load_vehicle

P = load_vehicle("paper")
ORIGIN = np.array([0.0, 0.0, -10.0])


def test_actuator_controls_normalise_with_the_documented_maxima():
    u = np.array([-P.hover_thrust_n, 0.3 * P.roll_torque_max_nm, -0.2 * P.pitch_torque_max_nm,
                  0.5 * P.yaw_torque_max_nm])
    sp = actuator_controls(u, P)
    assert sp.controls[:4] == pytest.approx([0.3, -0.2, 0.5, P.hover_throttle])
    assert sp.controls[4:] == (0.0, 0.0, 0.0, 0.0)
    assert not sp.any_saturated
    sat = actuator_controls(np.array([-2 * P.thrust_max_n, 3 * P.roll_torque_max_nm, 0, 0]), P)
    assert sat.controls[3] == 1.0 and sat.controls[0] == 1.0
    assert sat.saturated == (True, True, False, False)
    up = actuator_controls(np.array([+1.0, 0, 0, 0]), P)  # F_z down: rotors cannot push
    assert up.controls[3] == 0.0 and up.saturated[0]


def test_rates_output_thrust_scale_and_rate_clip():
    lim = OutputLimits(body_rate_max_rad_s=(1.0, 1.0, 0.5))
    sp = attitude_rate_target(np.array([-P.hover_thrust_n, 0.2, -3.0, 0.7]), P, lim)
    assert sp.thrust == pytest.approx(P.hover_throttle)
    assert sp.body_rates == pytest.approx((0.2, -1.0, 0.5))
    assert sp.saturated == (False, False, True, True)


def test_thrust_window_of_the_limits_is_applied():
    lim = OutputLimits(thrust_min=0.1, thrust_max=0.6)
    assert actuator_controls(np.array([0.0, 0, 0, 0]), P, lim).controls[3] == 0.1
    assert attitude_rate_target(np.array([-P.thrust_max_n, 0, 0, 0]), P, lim).thrust == 0.6


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_never_become_setpoints(bad):
    with pytest.raises(NonFiniteSetpoint, match="non-finite"):
        actuator_controls(np.array([-5.0, bad, 0, 0]), P)
    with pytest.raises(NonFiniteSetpoint):
        attitude_rate_target(np.array([bad, 0, 0, 0]), P)


def test_encoded_messages_carry_the_fields():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    sp = hover_setpoint("thrust-torque", P)
    msg = encode_setpoint(mav, sp, 1, 1, time_boot_ms=1234, time_usec=1234000)
    back = mav.decode(bytearray(msg.pack(mav)))
    assert back.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and back.group_mlx == 0
    assert back.controls[3] == pytest.approx(P.hover_throttle, abs=1e-6)
    sp = hover_setpoint("rates", P)
    back = mav.decode(bytearray(encode_setpoint(mav, sp, 1, 1, 5, 5000).pack(mav)))
    assert back.get_type() == "SET_ATTITUDE_TARGET" and back.type_mask == ATTITUDE_IGNORE
    assert back.thrust == pytest.approx(P.hover_throttle, abs=1e-6)
    assert (back.target_system, back.target_component) == (1, 1)


def test_telemetry_timeout_names_the_stale_source():
    cfg = SafetyConfig(telemetry_timeout_s=0.3)
    assert check_telemetry({"LOCAL_POSITION_NED": 0.01, "ATTITUDE": 0.29}, cfg) is None
    trig = check_telemetry({"LOCAL_POSITION_NED": 0.01, "ATTITUDE": 0.45}, cfg)
    assert trig.kind == "telemetry" and "ATTITUDE" in trig.cause and "0.450" in trig.cause
    assert trig.action == "land"
    never = check_telemetry({"LOCAL_POSITION_NED": math.inf}, cfg)
    assert "never received" in never.cause


def test_geofence_altitude_tilt_and_nan_checks():
    cfg = SafetyConfig(geofence_half_extent_m=(1.0, 2.0), altitude_min_m=2.0, altitude_max_m=12.0,
                       tilt_max_deg=30.0)
    x = np.zeros(12)
    x[0:3] = ORIGIN
    assert check_state(x, ORIGIN, cfg, in_scenario=True) is None
    out = x.copy()
    out[0] += 1.2
    trig = check_state(out, ORIGIN, cfg, True)
    assert trig.kind == "geofence" and trig.action == "hold" and "north +1.20 m" in trig.cause
    high = x.copy()
    high[2] = -12.5
    assert check_state(high, ORIGIN, cfg, True).kind == "altitude"
    ground = x.copy()
    ground[2] = 0.0
    assert check_state(ground, ORIGIN, cfg, in_scenario=False) is None  # taking off
    assert "below" in check_state(ground, ORIGIN, cfg, in_scenario=True).cause
    tilted = x.copy()
    tilted[4] = math.radians(31)
    assert check_state(tilted, ORIGIN, cfg, True).kind == "tilt"
    nan = x.copy()
    nan[7] = math.nan
    assert check_state(nan, ORIGIN, cfg, True).kind == "nonfinite"


def test_adaptation_alarm_and_nonfinite_command():
    cfg = SafetyConfig(theta_dev_max=10.0)
    assert check_command(np.zeros(4), {"theta_dev_norm": 3.0, "alarm": 0.0}, cfg) is None
    assert check_command(np.zeros(4), {"alarm": 1.0, "theta_dev_norm": 3.0}, cfg).action == "warn"
    assert "above 10" in check_command(np.zeros(4), {"theta_dev_norm": 11.0}, cfg).cause
    assert check_command(np.array([math.nan, 0, 0, 0]), {}, cfg).kind == "nonfinite"


def test_supervisor_latches_the_first_stop_and_each_warning_once():
    sup = Supervisor(SafetyConfig())
    warn = check_command(np.zeros(4), {"alarm": 1.0}, sup.cfg)
    assert sup.offer(warn, 1.0) is not None and sup.offer(warn, 1.1) is None
    assert sup.state.startswith("WARN")
    first = check_telemetry({"ATTITUDE": 1.0}, sup.cfg)
    assert sup.offer(first, 2.0).t == 2.0
    assert sup.offer(check_telemetry({"LOCAL_POSITION_NED": 2.0}, sup.cfg), 3.0) is None
    assert sup.tripped.cause == first.cause and sup.state == "LAND: telemetry"
    assert len(sup.history) == 2


def test_bad_safety_config_is_rejected_with_the_key():
    with pytest.raises(ValueError, match="tilt_max_deg"):
        SafetyConfig(tilt_max_deg=95)
    with pytest.raises(ValueError, match="altitude_min_m"):
        SafetyConfig(altitude_min_m=5, altitude_max_m=4)


def test_clock_deadlines_are_absolute_late_ticks_run_and_stalls_skip():
    """On simulated time (tests/_virtual_time.py): exact deadlines, no wall-clock window."""
    async def run():
        loop = asyncio.get_running_loop()
        stats = TimingStats()
        clock = FixedRateClock(0.01, stats, max_lag_s=0.05, spin_s=0.0)
        ks = [await clock.tick() for _ in range(5)]
        on_grid = [loop.time() - clock.deadline(k) for k in ks[-1:]]
        loop.stall(0.025)  # late by 2.5 periods: the missed ticks still run, back to back
        late = [await clock.tick() for _ in range(3)]
        late_lateness = list(stats.jitter_s[-3:])
        overruns_before = stats.overruns
        loop.stall(0.2)  # a stall longer than max_lag_s: skip to the grid
        k = await clock.tick()
        end = loop.time()
        k_next = await clock.tick()
        return clock, ks, on_grid, late, late_lateness, overruns_before, k, end, k_next, loop.time(), stats

    clock, ks, on_grid, late, late_lateness, overruns_before, k, end, k_next, end_next, stats = run_virtual(run())
    assert ks == [0, 1, 2, 3, 4] and on_grid == [0.0]
    assert late == [5, 6, 7] and overruns_before == 0
    # tick 5 was due 0.015 s before the loop woke (0.04 + 0.025 = 0.065 against 0.05), 6 at 0.005 s, 7 on time
    assert late_lateness == pytest.approx([0.015, 0.005, 0.0], abs=1e-12)
    # woken at 0.27 s: the ticks more than max_lag_s behind (8 .. 25) are skipped, none repeated, and the
    # first one run is at most a period late; the next is on the original grid, not shifted by the stall
    assert stats.overruns == k - 8 == 18
    assert 0.0 <= end - clock.deadline(k) <= clock.period_s + 1e-12
    assert k_next == k + 1 and end_next == pytest.approx(clock.deadline(k_next), abs=1e-12)
    summary = stats.summary_ms()
    assert summary["loop_overruns"] == 18
    assert summary["loop_jitter_p99_ms"] == pytest.approx(np.percentile(np.array(stats.jitter_s) * 1e3, 99))
    assert summary["loop_jitter_p99_ms"] > 1.0  # the 15 ms late tick shows in the tail


def test_clock_spins_only_the_last_stretch_and_keeps_absolute_deadlines():
    from quad_offboard.service.timing import SPIN_S_COARSE, SPIN_S_PRECISE, precise_event_loop

    async def run():
        clock = FixedRateClock(0.004)
        ends = []
        for _ in range(20):
            k = await clock.tick()
            ends.append(asyncio.get_running_loop().time() - clock.deadline(k))
        return clock, ends

    loop = precise_event_loop()
    try:
        clock, ends = loop.run_until_complete(run())
    finally:
        loop.close()
    assert clock.spin_s == SPIN_S_PRECISE and min(ends) >= 0.0  # never early
    clock2, _ = asyncio.run(run())  # the default (epoll) loop rounds timeouts to ms: a longer spin
    assert clock2.spin_s == SPIN_S_COARSE


def test_phase_lock_moves_the_grid_just_after_the_telemetry():
    from quad_offboard.service.timing import PhaseLock

    async def run():
        clock = FixedRateClock(0.004)
        lock = PhaseLock(0.004, margin_s=0.0005, window=16)
        t0 = clock.t0
        for i in range(16):  # telemetry arrives 1.3 ms after each deadline, so it waits 2.7 ms to be used
            clock.k = i + 1
            lock.observe(clock.deadline(i) + 0.0013, clock, free=True)
        return t0, clock, lock

    t0, clock, lock = asyncio.run(run())
    assert lock.shifts == 1
    # the deadlines moved 1.8 ms later: now 0.5 ms after each arrival
    assert abs((clock.t0 - t0) - 0.0018) < 1e-6


def test_gc_guard_freezes_start_up_and_gives_everything_back():
    import gc
    import sys

    from quad_offboard.service.timing import GcGuard

    threshold, switch = gc.get_threshold(), sys.getswitchinterval()
    guard = GcGuard(refreeze_ticks=2)
    guard.start()
    try:
        assert gc.get_freeze_count() > 0 and sys.getswitchinterval() == pytest.approx(0.0005)
        guard.tick()
        guard.tick()
    finally:
        guard.stop()
    assert gc.get_freeze_count() == 0 and gc.get_threshold() == threshold and sys.getswitchinterval() == switch


def test_stream_burst_leaves_out_switched_off_streams_and_due_is_cheap_between():
    from pymavlink.dialects.v20 import ardupilotmega as m

    from sitl.streams import TICK_BURST, StreamScheduler

    s = StreamScheduler({m.MAVLINK_MSG_ID_ATTITUDE: 50, m.MAVLINK_MSG_ID_ODOMETRY: 50,
                         m.MAVLINK_MSG_ID_HEARTBEAT: 1})
    assert s.burst() == TICK_BURST
    for mid in (m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        assert s.set_interval(mid, -1, 0)
    assert s.burst() == (m.MAVLINK_MSG_ID_ODOMETRY,)
    assert s.set_interval(m.MAVLINK_MSG_ID_ODOMETRY, -1, 0)
    assert s.burst() == TICK_BURST  # never an empty tick
    s.set_interval(m.MAVLINK_MSG_ID_ODOMETRY, 0, 0)
    assert sorted(s.due(0)) == sorted([m.MAVLINK_MSG_ID_ODOMETRY, m.MAVLINK_MSG_ID_HEARTBEAT])
    assert s.due(4000) == [] and s.due(16000) == []
    assert s.due(20000) == [m.MAVLINK_MSG_ID_ODOMETRY]  # 50 Hz: every 20 ms, no drift


def test_stop_message_never_claims_a_hand_back_it_did_not_command():
    from quad_offboard.service.result import stop_message
    from quad_offboard.service.supervisor import Trigger

    q = Trigger("pilot", "key 'q' pressed", "land")
    assert stop_message(q, engaged=False, confirmed=None) == \
        "stopped by the pilot (key 'q' pressed): before engagement, nothing to hand back " \
        "(neither armed nor in offboard)"
    assert stop_message(q, engaged=True, confirmed=True) == "stopped by the pilot (key 'q' pressed): land confirmed"
    assert stop_message(q, engaged=True, confirmed=False).endswith("land NOT confirmed")
    # armed by the app for its take-off, not yet engaged: the land it commanded is reported as such
    assert stop_message(q, engaged=False, confirmed=True).endswith("before engagement: land confirmed")
    sig = Trigger("signal", "SIGINT received", "land")
    assert stop_message(sig, engaged=True, confirmed=True) == "interrupted (SIGINT received): land confirmed"
    tilt = Trigger("tilt", "tilt 62 deg", "land")
    assert stop_message(tilt, engaged=True, confirmed=False) == "failsafe tilt: tilt 62 deg -> land (NOT confirmed)"
    assert stop_message(tilt, engaged=True, confirmed=None) == "failsafe tilt: tilt 62 deg -> land"


def _numpy_check_state(x, origin, cfg, in_scenario):
    """The supervisor's state check written with numpy arrays and scalars, as a reference: the float
    version must take the same decisions with the same words."""
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        bad = [i for i, v in enumerate(x) if not np.isfinite(v)]
        return "nonfinite", f"non-finite state entries {bad} in telemetry"
    rel = x[0:3] - np.asarray(origin, dtype=float)
    hx, hy = cfg.geofence_half_extent_m
    if abs(rel[0]) > hx or abs(rel[1]) > hy:
        return "geofence", (f"geofence breach: north {rel[0]:+.2f} m, east {rel[1]:+.2f} m from the scenario "
                            f"origin (box +-{hx:g} x +-{hy:g} m)")
    alt = -x[2]
    if alt > cfg.altitude_max_m:
        return "altitude", f"altitude {alt:.2f} m above the limit {cfg.altitude_max_m:g} m"
    if in_scenario and alt < cfg.altitude_min_m:
        return "altitude", f"altitude {alt:.2f} m below the limit {cfg.altitude_min_m:g} m"
    tilt = math.degrees(max(abs(x[3]), abs(x[4])))
    if tilt > cfg.tilt_max_deg:
        return "tilt", (f"tilt {tilt:.1f} deg above the limit {cfg.tilt_max_deg:g} deg (roll "
                        f"{math.degrees(x[3]):+.1f}, pitch {math.degrees(x[4]):+.1f})")
    return None


def test_state_check_on_floats_decides_and_words_as_with_numpy():
    """Random states about the limits (and non-finite ones): the same trigger, or none, and the same cause."""
    rng = np.random.default_rng(9)
    cfg = SafetyConfig()
    kinds = set()
    for _ in range(4000):
        x = ORIGIN.tolist() + [0.0] * 9 + rng.normal(size=12) * rng.choice([0.1, 1.0, 8.0], size=12)
        if rng.random() < 0.05:
            x[rng.integers(12)] = rng.choice([math.nan, math.inf, -math.inf])
        x = np.asarray(x)
        in_scenario = bool(rng.random() < 0.5)
        trig = check_state(x, ORIGIN, cfg, in_scenario)
        want = _numpy_check_state(x, ORIGIN, cfg, in_scenario)
        assert (None if trig is None else (trig.kind, trig.cause)) == want
        kinds.add(None if want is None else want[0])
    assert kinds == {None, "nonfinite", "geofence", "altitude", "tilt"}
